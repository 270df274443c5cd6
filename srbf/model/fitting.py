"""First level: per-pixel fits of the spherical functions (paper §5).

For every pixel-channel the M sampled radiances β are approximated by k basis
functions, ``β ≈ G w`` with ``G`` the (M, k) basis matrix.  All pixels share ``G``,
so one eigendecomposition ``GᵀG = U S Uᵀ`` (eq. 20) serves every pixel and the fit
reduces to the projections ``z = Uᵀ Gᵀ β`` (k per pixel-channel) and

* unconstrained (eq. 10):  ``w = U S⁻¹ z``
* ridge:                   ``w = U (S + λI)⁻¹ z`` with one fixed λ
* constrained (eqs. 17–21): the smallest λ ≥ 0 with ``‖w(λ)‖² = Σ z_i²/(s_i+λ)² ≤ N_o``,
  ``N_o = Energy/ρ`` per pixel-channel (eq. 16).  Pixels whose unconstrained solution
  meets the bound keep it (λ = 0).

``Energy = ∫ P(L)² dL`` and ``ρ = ∫ G_i² dL`` use the same quadrature over the
sampled directions (:mod:`srbf.model.quadrature`: exact cell solid angles for a θ×φ grid,
spherical-Voronoi areas otherwise); ρ is the mean over the centres (they differ only
where a centre's lobe leaves the sampled region).

λ is found per pixel-channel by a safeguarded Newton iteration on
``ψ(λ) = ‖w(λ)‖⁻¹`` (nearly linear in λ) inside a bracket ``[lo, hi]`` with
``‖w(lo)‖² > N_o ≥ ‖w(hi)‖²``, falling back to bisection whenever a step leaves the
bracket, until ``hi − lo ≤ tol · hi``; the feasible end ``hi`` is returned, so
``‖w‖² ≤ N_o`` and ``(1 − tol) λ`` violates the bound.  ``solver="bisection"`` is the
paper's plain binary search, for comparison.

Work is done in tiles of pixel-channels, so memory stays bounded; from a
:class:`~srbf.Dataset` the images are streamed in batches and the (M, H, W, 3) stack
is never held whole (except for PCA, which needs the light-by-light Gram matrix).
Projections and energies are summed batch by batch in the same order for an array and a
dataset (float32 sgemm per batch, float64 energies light by light), so the two agree
exactly.
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from threadpoolctl import threadpool_limits

from .._checks import check_unit
from .._errors import SrbfError
from .._threads import map_threads, plane_threads
from ..io._exrzip import max_abs
from ..registry import linear_names
from ..registry import spec as basis_spec
from .bases import HSHBasis, PCABasis, PTMBasis, SHBasis, SRBFBasis
from .constraint import solve_constrained
from .projection import MAX_VALUE, batch_size, project_array, project_stream
from .quadrature import dataset_weights, voronoi_weights
from .sphere import Frame

log = logging.getLogger("srbf")

__all__ = ["FitResult", "fit", "make_basis", "solve_constrained", "centre_cap"]

METHODS = ("constrained", "unconstrained", "ridge")
#: the bases :func:`fit` fits (the registry's linear ones, :mod:`srbf.registry`)
BASES = linear_names()
#: the RTI bases: the registry's rows whose default method is the ridge (:data:`RTI_RIDGE`)
RTI_BASES = tuple(n for n in BASES if basis_spec(n).default_method == "ridge")
#: ridge λ of the RTI bases, relative to the largest eigenvalue of GᵀG
RTI_RIDGE = 1e-6


@dataclass
class FitResult:
    """Output of :func:`fit`.

    Attributes
    ----------
    maps : ndarray, shape (k, H, W, 3), float32
        The relighting maps (weights w_i(x, y) per channel).
    basis : SRBFBasis | SHBasis | PCABasis
    lam : ndarray, shape (H, W, 3), float32
        λ per pixel-channel (0 where unconstrained sufficed / other methods: the fixed λ).
    n_o : ndarray, shape (H, W, 3), float32
        The bound N_o per pixel-channel (constrained fit only; else NaN).
    info : dict
        Method, ρ, timings, iteration counts; ``dataset``: the real path of the dataset
        it was fitted from (absent for an image array).
    directions : ndarray, shape (M, 3), float64, or None
        The lights it was fitted to (:func:`srbf.encode` refuses a fit whose lights are
        not the ones it codes).
    """

    maps: np.ndarray
    basis: object
    lam: np.ndarray
    n_o: np.ndarray
    info: dict = field(default_factory=dict)
    directions: np.ndarray | None = None

    @property
    def k(self) -> int:
        return self.maps.shape[0]


def centre_cap(directions, frame: Frame):
    """Where SRBF centres go for these lights: ('upper'|'full', theta_max or None)."""
    th, _ = frame.to_angles(directions)
    tmax = float(th.max())
    if tmax > np.pi / 2 + 1e-6:
        return "full", None
    if tmax > 0.8 * np.pi / 2:
        return "upper", None
    # a cone of lights (e.g. a capture dome seen from the camera): centres over the cone
    return "upper", min(np.pi / 2, tmax * 1.08)


def make_basis(kind: str, k: int, directions, frame: Frame):
    """The SRBF, SH, PTM or HSH basis of ``k`` functions for lights ``directions`` in ``frame``."""
    if kind not in ("srbf", "sh", "ptm", "hsh"):
        raise SrbfError(f"basis must be one of srbf, sh, ptm, hsh here, not {kind!r}" if kind in BASES or kind == "neural"
                        else f"basis must be one of {', '.join(BASES)}, not {kind!r}")
    k = basis_spec(kind).check_k(k)
    if kind == "ptm":
        return PTMBasis(frame)
    if kind == "hsh":
        return HSHBasis.with_k(k, frame)
    if kind == "srbf":
        hemi, tmax = centre_cap(directions, frame)
        return SRBFBasis.hammersley(k, frame, hemi, tmax)
    return SHBasis.with_k(k, frame)


def _check_images(images) -> np.ndarray:
    a = np.asarray(images)
    if a.ndim != 4 or a.shape[-1] != 3:
        raise SrbfError(f"images must have shape (M, H, W, 3), got {a.shape}")
    if a.dtype != np.float32:
        a = a.astype(np.float32)
    return a


class _Problem:
    """Shared precomputation: G, its eigendecomposition, ρ, quadrature weights."""

    def __init__(self, basis, directions, weights):
        self.G = basis.evaluate(directions).astype(np.float64)  # (M, k)
        s, U = np.linalg.eigh(self.G.T @ self.G)
        s = np.maximum(s, 0.0)
        self.s, self.U = s, U
        self.A = (self.G @ U).astype(np.float32)  # G' = G U (eq. 21), (M, k)
        self.w_q = np.asarray(weights, np.float64)
        self.rho = float(np.mean(self.w_q @ (self.G**2)))
        cut = s.max() * 1e-10 if s.max() > 0 else 0.0
        self.s_inv = np.where(s > cut, 1.0 / np.where(s > cut, s, 1.0), 0.0)


@njit(cache=True, nogil=True)
def _constrained_coef(z, s, s_inv, lam):
    """``z / (s + λ)`` where λ > 0, else ``s⁺ z``, and 0 where ``s + λ`` is not finite
    (eq. 21), in place over ``z`` (k, T) in one pass: the numpy expression
    ``where(isfinite(den), where(λ > 0, z / den, s_inv z), 0)`` element for element."""
    k, T = z.shape
    for i in range(k):
        si, sv = s[i], s_inv[i]
        for j in range(T):
            den = si + lam[j]
            if not np.isfinite(den):
                z[i, j] = 0.0
            elif lam[j] > 0:
                z[i, j] = z[i, j] / den
            else:
                z[i, j] = sv * z[i, j]
    return z


def _solve_tile(prob: _Problem, z, energy, method, tol, solver, ridge):
    """Weights (k, T) float32, λ (T,), N_o (T,) for one tile of projections."""
    T = z.shape[1]
    if method == "unconstrained":
        coef = prob.s_inv[:, None] * z
        lam = np.zeros(T)
        n_o = np.full(T, np.nan)
    elif method == "ridge":
        coef = z / (prob.s[:, None] + ridge)
        lam = np.full(T, ridge)
        n_o = np.full(T, np.nan)
    else:
        n_o = energy / prob.rho
        lam, _ = solve_constrained(z, prob.s, n_o, tol=tol, solver=solver)
        coef = _constrained_coef(z, prob.s, prob.s_inv, lam)  # in place, over the tile's copy
    w = (prob.U @ coef).astype(np.float32)
    return w, lam, n_o


def fit(
    data,
    directions=None,
    *,
    basis="srbf",
    k: int | None = None,
    method: str | None = None,
    weights=None,
    frame: Frame | None = None,
    ridge: float | None = None,
    tol: float = 1e-3,
    solver: str = "newton",
    tile: int = 1 << 14,
    batch: int = 64,
    progress=None,
    spread_scale: float = 1.0,
) -> FitResult:
    """Fit k basis functions to every pixel-channel of a light stack.

    Parameters
    ----------
    data : ndarray (M, H, W, 3) float32, or srbf.Dataset
        The reference images.  A dataset is streamed from disk in batches of ``batch``
        lights (at most ``STREAM_BATCH_BYTES`` each); an array is projected with the
        same batches, so both give the same weights bit for bit.
    directions : ndarray, shape (M, 3), optional
        Unit light directions (taken from the dataset when ``data`` is one).
    basis : {'srbf', 'sh', 'pca', 'ptm', 'hsh'} or a basis object
        The linear bases of :mod:`srbf.registry` (``neural`` is trained:
        :func:`srbf.model.neural.train_neural`).
    k : int, optional
        Number of maps (SH, HSH: a square; PTM: 6).  Default: the registry's (25; PTM 6;
        HSH 9); a basis object has its own.
    method : {'constrained', 'unconstrained', 'ridge'}, optional
        Default: the registry's — 'ridge' for PTM and HSH (as RTI tools fit them), else
        'constrained'.
    weights : ndarray, shape (M,), optional
        Quadrature weights (solid angles); default from the dataset's sampling, else
        spherical-Voronoi areas.
    frame : Frame, optional
        Lighting frame (default: the dataset's, else pole +z).
    ridge : float, optional
        λ for ``method='ridge'`` (default ``1e-3 · max eig(GᵀG)``; PTM and HSH:
        ``1e-6 · max eig(GᵀG)``, the small ridge RTI tools fit with).
    tol : float
        Relative tolerance on λ of the constrained fit.
    solver : {'newton', 'bisection'}
    tile : int
        Pixel-channels per tile of the λ search (the results do not depend on it).
    batch : int
        Lights per batch when streaming a dataset (capped by ``STREAM_BATCH_BYTES``).
    progress : callable, optional
        Called with 1 per image read.
    spread_scale : float or 'auto'
        SRBF only: multiply the paper's spread (mean distance to the nearest centre) by
        this, in [0.1, 4].  ``'auto'`` picks it from ``SPREAD_SCALES`` by hold-out on a
        pixel sample (every 8th light held out; one extra pass over the images); the
        result is in ``info['spread_search']``.

    Returns
    -------
    FitResult
        ``maps`` of shape (k, H, W, 3) float32.
    """
    t0 = time.perf_counter()
    k, method = _defaults(data, basis, k, method)
    if method not in METHODS:
        raise SrbfError(f"method must be one of {', '.join(METHODS)}, not {method!r}")
    if solver not in ("newton", "bisection"):
        raise SrbfError(f"solver must be 'newton' or 'bisection', not {solver!r}")
    if not (0 < tol < 0.5):
        raise SrbfError(f"tol must be in (0, 0.5), got {tol}")
    ds, images, directions, weights, frame = _inputs(data, directions, weights, frame)
    src = ds if ds is not None else images
    M = len(directions)
    H, W = (ds.height, ds.width) if ds is not None else images.shape[1:3]

    if not (isinstance(spread_scale, (int, float)) and spread_scale == 1.0) and not (isinstance(basis, str) and basis == "srbf"):
        what = repr(basis) if isinstance(basis, str) else f"a {getattr(basis, 'kind', type(basis).__name__)} basis object"
        raise SrbfError(f"a spread scale applies to basis='srbf' only (a basis object carries its own spread), not {what}")
    if isinstance(basis, str) and basis == "pca":
        return _sourced(_fit_pca(src, directions, k, frame, progress, t0), ds)
    basis, search = _resolve_basis(src, basis, k, directions, frame, method, tol, solver, spread_scale)
    k = basis.k
    if k > M:
        log.warning("k = %d basis functions from only %d lights: the fit is underdetermined%s", k, M,
                    " (the unconstrained fit has no unique solution)" if method == "unconstrained" else "; the constraint decides the weights")
    prob = _Problem(basis, directions, weights)
    if method == "ridge" and ridge is None:
        ridge = (RTI_RIDGE if basis.kind in RTI_BASES else 1e-3) * float(prob.s.max())
    if method == "ridge" and not (ridge >= 0 and np.isfinite(ridge)):
        raise SrbfError(f"ridge lambda must be finite and >= 0, got {ridge}")

    t1 = time.perf_counter()
    z, energy = _project(prob, ds, images, weights, batch, progress)
    t2 = time.perf_counter()
    maps, lam, n_o = _solve_tiles(prob, z, energy, method, tol, solver, ridge, tile)
    t3 = time.perf_counter()
    info = {
        "spread_search": search,
        "method": method,
        "solver": solver if method == "constrained" else None,
        "tol": tol,
        "rho": prob.rho,
        "ridge": ridge,
        "eigenvalues": prob.s.tolist(),
        "fraction_constrained": float(np.mean(lam > 0)) if method == "constrained" else 0.0,
        "seconds_project": t2 - t1,
        "seconds_solve": t3 - t2,
        "seconds": t3 - t0,
    }
    return _sourced(FitResult(maps.reshape(k, H, W, 3), basis, lam.reshape(H, W, 3), n_o.reshape(H, W, 3), info, directions), ds)


def _defaults(data, basis, k, method):
    """``(k, method)`` with the registry's defaults for a named basis (a basis object has its own k)."""
    if isinstance(basis, str):
        if basis not in BASES:
            raise SrbfError(f"basis must be one of {', '.join(BASES)}, not {basis!r}" + (" (a neural representation is trained: "
                            "srbf.encode(..., basis='neural') or srbf.model.neural.train_neural)" if basis == "neural" else ""))
        if k is None:
            k = basis_spec(basis).default_k
            if basis == "pca":
                k = min(k, data.n_lights if hasattr(data, "n_lights") else len(data))
        if method is None:
            method = "constrained" if basis == "pca" else basis_spec(basis).default_method
    elif method is None:
        method = "ridge" if getattr(basis, "kind", None) in RTI_BASES else "constrained"
    return k, method


def _inputs(data, directions, weights, frame):
    """``(dataset or None, images or None, directions, weights, frame)``, checked: a dataset
    brings its own lights, frame and quadrature weights; an image array needs directions."""
    if hasattr(data, "load_image") and hasattr(data, "manifest"):
        ds, images = data, None
        directions, frame = data.directions, frame or data.frame
        M = data.n_lights
        if weights is None:
            weights = dataset_weights(data)
    else:
        ds, images = None, _check_images(data)
        M = images.shape[0]
        if directions is None:
            raise SrbfError("directions are required with an image array")
    directions = check_unit(directions, "light direction")
    if directions.shape != (M, 3):
        raise SrbfError(f"directions must have shape ({M}, 3), got {directions.shape}")
    frame = frame or Frame()
    if weights is None:
        weights = voronoi_weights(directions, frame.pole)
    weights = np.asarray(weights, np.float64)
    if weights.shape != (M,) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise SrbfError(f"weights must be {M} finite non-negative numbers")
    return ds, images, directions, weights, frame


def _resolve_basis(src, basis, k, directions, frame, method, tol, solver, spread_scale):
    """The basis object to fit (a named SRBF basis at its spread scale, searched for
    ``'auto'``) and the search's record (or None)."""
    search = None
    if isinstance(spread_scale, str) and spread_scale == "auto":
        spread_scale, search = _search_spread(src, directions, k, frame, method, tol, solver)
    try:
        spread_scale = float(spread_scale)
    except (TypeError, ValueError):
        raise SrbfError(f"spread scale must be a number in [0.1, 4] or 'auto', got {spread_scale!r}") from None
    if isinstance(basis, str):
        basis = make_basis(basis, k, directions, frame)
        if basis.kind == "srbf":
            basis = basis.scaled(spread_scale)
    return basis, search


def _project(prob, ds, images, weights, batch, progress):
    """The projections ``z = (GU)ᵀ β`` and energies per pixel-channel, streamed from a
    dataset or computed on an array in the same batches (the same bits either way)."""
    M = len(weights)
    P = (ds.height * ds.width if ds is not None else images.shape[1] * images.shape[2]) * 3
    wq32 = weights.astype(np.float32)
    if ds is not None:
        # streamed: float32 projections (the size of the maps) and two batches of images
        # of at most STREAM_BATCH_BYTES each, whatever M is.  The readers keep every core
        # busy decoding, so BLAS runs on one thread (with two, ding512 took 1.9 s longer)
        with threadpool_limits(1, user_api="blas"):
            return project_stream(ds, prob.A, wq32, batch_size(batch, M, P), progress)
    X = images.reshape(M, P)
    amax = max_abs(X)  # one pass: NaN if a value is NaN, inf if one is infinite
    if not np.isfinite(amax):
        raise SrbfError("images contain NaN or Inf")
    if not amax <= MAX_VALUE:
        raise SrbfError(f"images: values reach {amax:.3g}; the fit takes |value| <= {MAX_VALUE:g} (its squares are summed in float32)")
    # the streamed fit's arithmetic on the same batches of lights, so that an array
    # and a dataset of the same images give the same weights bit for bit
    with threadpool_limits(1, user_api="blas"):  # the column tiles run in threads instead
        return project_array(X, prob.A, wq32, batch_size(batch, M, P))


def _solve_tiles(prob, z, energy, method, tol, solver, ridge, tile):
    """Weights, λ and N_o per pixel-channel, tile by tile in threads; the weights are
    written over float32 projections (the streamed fit's), else into a new array."""
    k, P = z.shape
    maps = z if z.dtype == np.float32 else np.empty((k, P), np.float32)
    lam = np.empty(P, np.float32)
    n_o = np.empty(P, np.float32)

    def solve(c0):
        c1 = min(P, c0 + tile)
        w, l, n = _solve_tile(prob, z[:, c0:c1].astype(np.float64), energy[c0:c1], method, tol, solver, ridge)
        maps[:, c0:c1] = w  # (over z's own tile when streamed: already read above)
        lam[c0:c1] = l
        n_o[c0:c1] = n

    # tiles are independent and numpy releases the GIL in their array operations
    starts = list(range(0, P, tile))
    map_threads(lambda i: solve(starts[i]), len(starts), plane_threads(len(starts), P))
    return maps, lam, n_o


def _sourced(res: FitResult, ds) -> FitResult:
    """``res`` with the dataset it was fitted from recorded (``info['dataset']``: its real path)."""
    if ds is not None:
        res.info["dataset"] = os.path.realpath(str(ds.path))
    return res


def _fit_pca(data, directions, k, frame, progress, t0) -> FitResult:
    images = data.load_images(progress=progress) if hasattr(data, "load_images") else data
    M, H, W, _ = images.shape
    if not (1 <= k <= M):
        raise SrbfError(f"PCA needs 1 <= k <= number of lights ({M}), got {k}")
    X = images.reshape(M, -1)
    C = np.zeros((M, M), np.float64)
    step = 1 << 15
    for c0 in range(0, X.shape[1], step):
        Xt = X[:, c0 : c0 + step].astype(np.float64)
        C += Xt @ Xt.T
    s, U = np.linalg.eigh(C)
    order = np.argsort(s)[::-1][:k]
    B = U[:, order] * np.sqrt(M)  # (M, k): eigen-functions at the samples, mean square 1
    maps = np.empty((k, X.shape[1]), np.float32)
    Bt = (B.T / M).astype(np.float32)
    for c0 in range(0, X.shape[1], step):
        maps[:, c0 : c0 + step] = Bt @ X[:, c0 : c0 + step]
    basis = PCABasis(directions, B.astype(np.float32), frame)
    z = np.zeros((H, W, 3), np.float32)
    info = {"method": "pca", "seconds": time.perf_counter() - t0, "explained": float(s[order].sum() / max(s.sum(), 1e-300))}
    return FitResult(maps.reshape(k, H, W, 3), basis, z, np.full((H, W, 3), np.nan, np.float32), info, np.asarray(directions, np.float64))


SPREAD_SCALES = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.25, 1.5, 1.75, 2.0)


def _search_spread(data, directions, k, frame, method, tol, solver, n_pixels: int = 8192, seed: int = 0):
    """Choose the SRBF spread scale by hold-out: fit a random sample of pixels from the
    lights other than every 8th (every 4th below 32 lights) and predict those held out.

    Returns ``(scale, {"held_out": n, "pixels": n, "psnr_db": {scale: dB}})``; the PSNR is
    docs/design.md §2's (clamped to [0, 1]) over the held-out images of the sample.
    """
    M = len(directions)
    is_ds = hasattr(data, "load_image")
    H, W = (data.height, data.width) if is_ds else data.shape[1:3]
    rng = np.random.default_rng(seed)
    sel = np.sort(rng.choice(H * W, size=min(n_pixels, H * W), replace=False))
    if is_ds:
        X = np.stack([img.reshape(H * W, 3)[sel] for _, img in data.iter_images()])
    else:
        X = np.asarray(data, np.float32).reshape(M, H * W, 3)[:, sel]
    stride = 8 if M >= 32 else 4
    held = np.arange(M) % stride == stride // 2
    if held.sum() < 1 or (~held).sum() < 2:
        return 1.0, None
    tr = ~held
    Xt, Xh = X[tr][:, None], np.clip(X[held], 0.0, 1.0)
    base = make_basis("srbf", k, directions, frame)
    wt = voronoi_weights(directions[tr], frame.pole)
    scores = {}
    for s in SPREAD_SCALES:
        b = base.scaled(s)
        r = fit(Xt, directions[tr], basis=b, method=method, weights=wt, frame=frame, tol=tol, solver=solver)
        pred = np.clip((b.evaluate(directions[held]) @ r.maps.reshape(r.k, -1)).reshape(Xh.shape), 0.0, 1.0)
        mse = float(np.mean((pred - Xh) ** 2))
        scores[s] = 10.0 * np.log10(1.0 / max(mse, 1e-20))
    best = max(scores, key=lambda s: (round(scores[s], 6), -abs(s - 1.0)))
    return float(best), {"held_out": int(held.sum()), "pixels": int(sel.size), "psnr_db": {str(s): v for s, v in scores.items()}}
