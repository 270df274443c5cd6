"""The compiled kernels of the fit: the constrained λ search of eqs. 16–20 (Newton,
safeguarded by a bracket, column by column) with its vectorized numpy reference, and
the streamed fit's energy pass."""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["solve_constrained"]


@njit(cache=True, nogil=True)
def _g(z, j, s, x, k):
    g = 0.0
    for i in range(k):
        r = 1.0 / (s[i] + x)
        g += z[i, j] * z[i, j] * (r * r)
    return g


@njit(cache=True, nogil=True)
def _newton_columns(z, s, n_o, tol, max_iter, lam):
    """:func:`solve_constrained`'s safeguarded Newton search, one column at a time
    (sums over k in order, as numpy's axis-0 sums run); returns the most iterations."""
    k, T = z.shape
    smax = 1e-300
    for i in range(k):
        smax = max(smax, s[i])
    most = 0
    for j in range(T):
        no = max(n_o[j], 0.0)
        g0 = 0.0
        zn = 0.0
        for i in range(k):
            z2 = z[i, j] * z[i, j]
            zn += z2
            if s[i] > 0:
                g0 += z2 / (s[i] * s[i])
        if not g0 > no:
            lam[j] = 0.0
            continue
        if no <= 0:
            lam[j] = np.inf
            continue
        lo = 0.0
        hi = np.sqrt(zn) / np.sqrt(max(no, 1e-300))
        x = min(1e-12 * smax, 0.5 * hi)
        rno = 1.0 / np.sqrt(no)
        it = 0
        while it < max_iter:
            it += 1
            g = 0.0
            dg = 0.0
            for i in range(k):  # one reciprocal per term (a division costs as much as ten products)
                r = 1.0 / (s[i] + x)
                z2r2 = z[i, j] * z[i, j] * (r * r)
                g += z2r2
                dg += z2r2 * r
            dg = -2.0 * dg
            if g <= no:
                hi = min(hi, x)
            else:
                lo = max(lo, x)
            rg = 1.0 / np.sqrt(g)  # g^-1/2, and g^-3/2 = rg³
            step = x + (rno - rg) / (0.5 * (rg * rg * rg) * -dg)
            inside = step > lo and step < hi and np.isfinite(step)
            nxt = step if inside else 0.5 * (lo + hi)
            trial = nxt * (1 + 0.5 * tol)
            if _g(z, j, s, trial, k) <= no and trial < hi:
                hi = trial
                if inside:
                    lo = max(lo, nxt)
            x = nxt
            if hi - lo <= tol * hi:
                break
        most = max(most, it)
        lam[j] = hi
    return most


def solve_constrained(z, s, n_o, tol: float = 1e-3, solver: str = "newton", max_iter: int = 200, vectorized: bool = False):
    """Smallest λ ≥ 0 with ``Σ z²/(s+λ)² ≤ n_o`` for each column of ``z``.

    Parameters
    ----------
    z : ndarray, shape (k, T), float64
        Projections onto the eigenvectors of GᵀG.
    s : ndarray, shape (k,)
        Eigenvalues of GᵀG (≥ 0).
    n_o : ndarray, shape (T,)
        Bounds.
    tol : float
        Relative width of the final bracket.
    solver : {'newton', 'bisection'}
    vectorized : bool
        Newton in numpy over all columns at once (the reference of the compiled loop).

    Returns
    -------
    lam : ndarray, shape (T,), float64
    iterations : int
    """
    z = np.asarray(z, np.float64)
    if solver == "newton" and not vectorized:  # compiled, column by column: the same iteration as below
        lam = np.empty(z.shape[1])
        it = _newton_columns(np.ascontiguousarray(z), np.asarray(s, np.float64), np.asarray(n_o, np.float64), float(tol),
                             int(max_iter), lam)
        return lam, it
    s = np.asarray(s, np.float64)[:, None]
    n_o = np.maximum(np.asarray(n_o, np.float64), 0.0)
    z2 = z * z
    T = z.shape[1]
    lam = np.zeros(T)
    with np.errstate(divide="ignore", invalid="ignore"):
        g0 = np.sum(z2 / np.where(s > 0, s, np.inf) ** 2, axis=0)
    active = np.flatnonzero(g0 > n_o)
    if active.size == 0:
        return lam, 0
    zz = z2[:, active]
    no = n_o[active]
    znorm = np.sqrt(zz.sum(axis=0))
    lo = np.zeros(active.size)
    hi = znorm / np.sqrt(np.maximum(no, 1e-300))  # g(hi) <= |z|^2/hi^2 = N_o
    zero_bound = no <= 0
    hi = np.where(zero_bound, np.inf, hi)
    # start just right of 0 (g(0) may be infinite when G^T G is singular)
    x = np.where(zero_bound, np.inf, np.minimum(1e-12 * max(float(s.max()), 1e-300), 0.5 * hi))
    it = 0
    todo = np.flatnonzero(~zero_bound)

    def g_of(lmb, cols):
        return np.sum(zz[:, cols] / (s + lmb[None, :]) ** 2, axis=0)

    while todo.size and it < max_iter:
        it += 1
        xs = x[todo]
        if solver == "newton":
            d = s + xs[None, :]
            zt = zz[:, todo]
            g = np.sum(zt / d**2, axis=0)
            feas = g <= no[todo]
            hi[todo] = np.where(feas, np.minimum(hi[todo], xs), hi[todo])
            lo[todo] = np.where(feas, lo[todo], np.maximum(lo[todo], xs))
            # Newton on psi = 1/|w| (concave, increasing): from the left it stays left of the root
            dg = -2.0 * np.sum(zt / d**3, axis=0)
            step = xs + (no[todo] ** -0.5 - g**-0.5) / (0.5 * g**-1.5 * -dg)
            inside = (step > lo[todo]) & (step < hi[todo]) & np.isfinite(step)
            nxt = np.where(inside, step, 0.5 * (lo[todo] + hi[todo]))
            # certify: is a point just right of the new iterate feasible?  then the bracket is tight
            trial = nxt * (1 + 0.5 * tol)
            ok = (g_of(trial, todo) <= no[todo]) & (trial < hi[todo])
            hi[todo] = np.where(ok, trial, hi[todo])
            lo[todo] = np.where(ok, np.maximum(lo[todo], np.where(inside, nxt, lo[todo])), lo[todo])
            x[todo] = nxt
        else:
            g = g_of(xs, todo)
            feas = g <= no[todo]
            hi[todo] = np.where(feas, xs, hi[todo])
            lo[todo] = np.where(feas, lo[todo], xs)
            x[todo] = 0.5 * (lo[todo] + hi[todo])
        done = (hi[todo] - lo[todo]) <= tol * hi[todo]
        todo = todo[~done]
        if solver == "bisection":
            x[todo] = 0.5 * (lo[todo] + hi[todo])
    lam[active] = np.where(zero_bound, np.inf, hi)
    return lam, it


