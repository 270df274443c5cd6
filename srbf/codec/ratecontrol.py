"""Rate control of the map codec: base quantizer steps per plane so that the whole file
meets a target size (docs/bitstream.md §8 says what the decoder needs of it: nothing).

Bytes are split between maps (equally, as in the paper, or by variance) and within a
map Y:U:V by a split (the paper's 2:1:1).  Each plane's step comes from a *model* of its
bytes against log Δ, corrected by a few walks of the real coder:

* one pass over the coefficients gives a histogram of ``|c|·g_s`` in 1/8-octave bins,
  and from it a proxy rate ``P(Δ) = Σ_{|c|g ≥ Δ} (log2(|c|g/Δ) + 2)`` at any step;
* the coder's ideal code length (:func:`~.coder.estimate_bytes`) at the model's step
  calibrates ``b(Δ) = κ(Δ)·P(Δ)`` — κ constant after one walk, log-linear in log Δ
  after two — and the next step solves ``κ·P = target`` inside the bracket the walks
  have found;
* a plane within ``rtol`` of its target is not walked again.

Then the real coder runs and the targets are rescaled until the file lands within
``tol`` of the target.  Typically 3–4 walks per plane, against about forty for the
bisection this replaced.
"""
from __future__ import annotations

import numpy as np

from .._errors import SrbfError
from .._threads import map_threads, plane_threads
from .coder import encode_planes, estimate_bytes
from .transform import subband_gains, subbands

__all__ = ["Estimator", "search_steps", "allocation_shares", "chroma_floor_steps", "code_to_rate", "code_one_step", "RateModel"]

_BINS_PER_OCTAVE = 8
#: coded bits per proxy bit before a plane's first walk has measured it (typical of maps)
KAPPA_PRIOR = 1.9
#: the steepest log κ per log step the model believes (a jump in a plane's bytes would
#: otherwise make it extrapolate wildly)
KAPPA_SLOPE = 1.0
#: the one-step search's rate model reads every HIST_STRIDE-th row and column of a subband
HIST_STRIDE = 2
_LOG2_LO, _LOG2_HI = -160, 130  # histogram range of log2(|c| g) (float32 values fit)


class Estimator:
    """Ideal bytes of (a subset of) the planes ``coef (N, H, W)`` at given steps, coded by
    ``workers`` threads sharing ``coef``; counts the plane walks it ran (``walks``)."""

    def __init__(self, coef, levels, workers: int | None = None, version: int = 1):
        self.coef, self.levels, self.version = coef, int(levels), int(version)
        N = coef.shape[0]
        self.workers = plane_threads(N, coef.size) if workers is None else max(1, int(workers))
        self.walks = 0

    def __call__(self, steps, idx=None):
        idx = np.arange(self.coef.shape[0]) if idx is None else np.asarray(idx, np.int64)
        steps = np.asarray(steps, np.float64).reshape(-1)
        self.walks += idx.size
        if idx.size == self.coef.shape[0] and np.array_equal(idx, np.arange(idx.size)):
            return estimate_bytes(self.coef, steps, self.levels, threads=self.workers, version=self.version)
        out = np.empty(idx.size)

        def one(j):
            out[j] = estimate_bytes(self.coef[idx[j] : idx[j] + 1], steps[j : j + 1], self.levels, threads=1, version=self.version)[0]

        map_threads(one, idx.size, self.workers if idx.size * self.coef[0].size >= 1 << 16 else 1)
        return out

    def encode(self, steps) -> list:
        """The chunk payloads of all planes at ``steps`` (the real coder)."""
        return encode_planes(self.coef, np.asarray(steps, np.float64).reshape(-1), self.levels, threads=self.workers, version=self.version)


def _log2_hist(coef, levels, workers, version=1, stride=1):
    """Per plane, counts of ``log2(|c|·g_s)`` in 1/8-octave bins (``(N, nbins)``); with
    ``stride`` > 1 from every stride-th row and column of each subband, counts scaled up."""
    N, H, W = coef.shape
    gains = subband_gains(H, W, levels, full=version >= 2)
    nb = (_LOG2_HI - _LOG2_LO) * _BINS_PER_OCTAVE
    out = np.zeros((N, nb), np.float64)
    amax = np.zeros(N)

    def one(i):
        amax[i] = max(-float(coef[i].min()), float(coef[i].max()))
        h = np.zeros(nb, np.float64)
        for name, j, rs, cs in subbands(H, W, levels):
            band = coef[i, rs, cs]
            if stride > 1 and name != "LL" and min(band.shape) >= 4 * stride:
                band = band[::stride, ::stride]
                scale = (rs.stop - rs.start) * (cs.stop - cs.start) / band.size
            else:
                scale = 1
            v = np.abs(band).ravel() * np.float32(gains[(name, j)])
            v = v[v > 0]
            if v.size:
                e = np.floor(np.log2(v) * _BINS_PER_OCTAVE).astype(np.int64) - _LOG2_LO * _BINS_PER_OCTAVE
                h = h + scale * np.bincount(np.clip(e, 0, nb - 1), minlength=nb)
        out[i] = h

    map_threads(one, N, workers)
    return out, amax


class RateModel:
    """Proxy rate ``P(log Δ)`` per plane from the coefficient histogram (see the module)."""

    def __init__(self, coef, levels, workers, version: int = 1, stride: int = 1, hist=None):
        """``hist``: ``(counts (N, nbins), max |c| (N,))`` of :func:`_log2_hist` computed
        already (the out-of-core coder's wavelet pass, where each plane is in memory);
        ``coef`` is then not read."""
        hist, self.amax = _log2_hist(coef, levels, workers, version, stride) if hist is None else hist
        nb = hist.shape[1]
        centre = (np.arange(nb) + 0.5) / _BINS_PER_OCTAVE + _LOG2_LO  # log2 of each bin
        z = np.zeros((hist.shape[0], 1))
        # suffix sums: S0[j] = Σ_{b >= j} n_b, S1[j] = Σ_{b >= j} n_b·centre_b
        self.S0 = np.concatenate([np.cumsum(hist[:, ::-1], axis=1)[:, ::-1], z], axis=1)
        self.S1 = np.concatenate([np.cumsum((hist * centre)[:, ::-1], axis=1)[:, ::-1], z], axis=1)
        self.n = hist.shape[0]
        # per plane, log κ = ka + kb·x as the last search measured it (carried to the next)
        self.ka = np.full(self.n, np.log(KAPPA_PRIOR))
        self.kb = np.zeros(self.n)

    def observe(self, i, x, b):
        """Recalibrate κ of planes ``i`` from bytes ``b`` walked at log steps ``x`` (slope kept)."""
        i, x, b = np.asarray(i), np.asarray(x, np.float64), np.asarray(b, np.float64)
        p = self.proxy(i, x[:, None])[:, 0]
        ok = (p > 0) & (b > 1)
        self.ka[i[ok]] = np.log(b[ok] * 8.0 / p[ok]) - self.kb[i[ok]] * x[ok]

    def predict(self, i, x):
        """Modelled bytes of planes ``i (n,)`` at log steps ``x (n,)`` or ``(n, m)``."""
        i, x = np.asarray(i), np.asarray(x, np.float64)
        x2 = x if x.ndim == 2 else x[:, None]
        out = np.exp(np.clip(self.ka[i][:, None] + self.kb[i][:, None] * x2, -60.0, 60.0)) * self.proxy(i, x2) / 8.0
        return out if x.ndim == 2 else out[:, 0]

    def proxy(self, i, x):
        """P (bits) for planes ``i (n,)`` at natural-log steps ``x (n, m)``."""
        l2 = np.asarray(x, np.float64) / np.log(2.0)
        nb = self.S0.shape[1] - 1
        j = np.clip(np.ceil((l2 - _LOG2_LO) * _BINS_PER_OCTAVE - 0.5), 0, nb).astype(np.int64)
        i = np.asarray(i)[:, None]
        return np.maximum(self.S1[i, j] - (l2 - 2.0) * self.S0[i, j], 0.0)


def _solve(model, i, target, a, bslope, lo, hi):
    """Log steps in ``(lo, hi)`` where ``exp(a + bslope·x)·P(x) = target`` per plane
    (P falls with x; on a grid, then linearly between grid points)."""
    m = 97
    grid = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, m)[None, :]
    with np.errstate(divide="ignore"):
        f = np.clip(a[:, None] + bslope[:, None] * grid, -60.0, 60.0) + np.log(model.proxy(i, grid)) - np.log(target)[:, None]
    out = 0.5 * (lo + hi)
    for r in range(len(i)):
        fr = f[r]
        k = np.flatnonzero((fr[:-1] >= 0) & (fr[1:] < 0))
        if fr[0] < 0:
            out[r] = grid[r, 0]
        elif k.size:
            j = k[0]
            t = fr[j] / (fr[j] - fr[j + 1]) if np.isfinite(fr[j + 1]) else 0.5
            out[r] = grid[r, j] + t * (grid[r, j + 1] - grid[r, j])
    return out


def _safeguard(xn, todo, lo, hi, hx, hb, target, walked, widths):
    """The next log steps of the planes (or maps) ``todo``: the model's ``xn``, or from the
    third walk on the secant through the last two real points ``(hx, hb)`` (the local
    slope of log bytes beats the model), kept inside the bracket ``(lo, hi)``; bisection
    when the model points outside, or when both ends are walked and the bracket did not
    halve over the last two walks (a model missing to one side)."""
    xn = np.array(xn, np.float64)
    span = hi[todo] - lo[todo]
    for j, r in enumerate(todo):
        if len(hx[r]) >= 2 and abs(hb[r][-1] - hb[r][-2]) > 1e-12:
            sec = hx[r][-1] + (np.log(target[r]) - hb[r][-1]) * (hx[r][-1] - hx[r][-2]) / (hb[r][-1] - hb[r][-2])
            if lo[r] < sec < hi[r]:
                xn[j] = sec
        stall = walked[r].all() and len(widths[r]) >= 2 and span[j] > 0.5 * widths[r][-2]
        if not (lo[r] < xn[j] < hi[r]) or stall:
            xn[j] = 0.5 * (lo[r] + hi[r])
        widths[r].append(span[j])
    return xn


def search_steps(est, targets, idx=None, model: RateModel | None = None, rtol: float = 0.004, max_walks: int = 12):
    """Base steps for the planes ``idx`` of ``est`` (all when None) whose ideal bytes meet
    ``targets`` within ``rtol`` (see the module).  ``model`` carries each plane's measured
    κ from one search to the next, so a re-search for nearby targets starts close."""
    coef = est.coef
    idx = np.arange(coef.shape[0]) if idx is None else np.asarray(idx, np.int64)
    n = idx.size
    targets = np.asarray(targets, np.float64).reshape(-1)
    model = model or RateModel(coef, est.levels, est.workers)
    mi = idx
    amax = np.maximum(model.amax[mi], 1e-30)
    lo = np.log(amax * 2.0**-22)  # fine end: many bytes
    hi = np.log(amax * 8.0)  # everything rounds to zero
    a, bs = model.ka[mi].copy(), model.kb[mi].copy()
    x = _solve(model, mi, targets * 8.0, a, bs, lo, hi)
    best = np.full(n, np.nan)
    hist_x, hist_k, widths = [[] for _ in range(n)], [[] for _ in range(n)], [[] for _ in range(n)]
    hist_xb, hist_lb = [[] for _ in range(n)], [[] for _ in range(n)]  # walked log steps, log bytes
    walked = np.zeros((n, 2), bool)  # has the (lo, hi) end of the bracket been walked?
    todo = np.arange(n)
    for _ in range(max_walks):
        b = est(np.exp(x[todo]), idx[todo])
        for j, r in enumerate(todo):
            if b[j] > targets[r]:
                lo[r] = max(lo[r], x[r])
                walked[r, 0] = True
            else:
                hi[r] = min(hi[r], x[r])
                walked[r, 1] = True
                best[r] = x[r] if np.isnan(best[r]) or x[r] < best[r] else best[r]
            hist_xb[r].append(x[r])
            hist_lb[r].append(np.log(max(b[j], 1.0)))
        ok = np.abs(b - targets[todo]) <= rtol * targets[todo] + 2
        best[todo[ok]] = x[todo[ok]]
        p = model.proxy(mi[todo], x[todo][:, None])[:, 0]
        for j, r in enumerate(todo):
            if p[j] > 0 and b[j] > 1:
                hist_x[r].append(x[r])
                hist_k[r].append(np.log(b[j] * 8.0 / p[j]))
        todo = todo[~ok]
        if not todo.size:
            break
        for r in todo:
            if len(hist_x[r]) >= 2 and abs(hist_x[r][-1] - hist_x[r][-2]) > 1e-9:
                bs[r] = np.clip((hist_k[r][-1] - hist_k[r][-2]) / (hist_x[r][-1] - hist_x[r][-2]), -KAPPA_SLOPE, KAPPA_SLOPE)
                a[r] = hist_k[r][-1] - bs[r] * hist_x[r][-1]
            elif hist_x[r]:
                a[r] = hist_k[r][-1] - bs[r] * hist_x[r][-1]
        # a bracket narrower than 1e-4 in log step is a jump of the bytes (many coefficients
        # crossing a bin edge together): take its under-target end
        todo = todo[hi[todo] - lo[todo] > 1e-4]
        if not todo.size:
            break
        xn = _solve(model, mi[todo], targets[todo] * 8.0, a[todo], bs[todo], lo[todo], hi[todo])
        x[todo] = _safeguard(xn, todo, lo, hi, hist_xb, hist_lb, targets, walked, widths)
    for r in range(n):  # remember the measured κ model for the next search of these planes
        if len(hist_x[r]) >= 2 and abs(hist_x[r][-1] - hist_x[r][-2]) > 1e-9:
            kb = np.clip((hist_k[r][-1] - hist_k[r][-2]) / (hist_x[r][-1] - hist_x[r][-2]), -KAPPA_SLOPE, KAPPA_SLOPE)
            model.ka[mi[r]], model.kb[mi[r]] = hist_k[r][-1] - kb * hist_x[r][-1], kb
        elif hist_x[r]:
            model.ka[mi[r]], model.kb[mi[r]] = hist_k[r][-1] - model.kb[mi[r]] * hist_x[r][-1], model.kb[mi[r]]
    left = np.isnan(best)
    best[left] = hi[left]  # unconverged: the smallest step known to stay under the target
    return np.exp(best)


def allocation_shares(maps_yuv, split, k, allocation):
    """Fraction of the payload for each (map, component): ``(k, 3)`` summing to 1."""
    sp = np.asarray(split, np.float64)
    sp = sp / sp.sum()
    if allocation == "equal":
        return np.ones((k, 1)) / k * sp[None, :]
    if allocation != "variance":
        raise SrbfError(f"allocation must be 'equal' or 'variance', not {allocation!r}")
    # optimal bit allocation (paper ref. [57]): R_i = R + 1/2 log2(var_i / geomean var), R_i >= 0
    var = np.maximum(maps_yuv.reshape(k, 3, -1).var(axis=2), 1e-30)  # (k, 3)
    out = np.zeros((k, 3))
    for c in range(3):
        lv = 0.5 * np.log2(var[:, c])
        active = np.ones(k, bool)
        for _ in range(k):
            r = lv - lv[active].mean()
            r = np.where(active, r, 0.0)
            # shares relative to an average of 1 "unit" per active map, then clip
            share = np.maximum(1.0 + r / max(np.abs(r[active]).max(), 1e-9) * 0.999, 0.0)
            if np.all(share[active] > 0):
                break
            active &= share > 0
        share = np.where(active, share, 0.0)
        out[:, c] = share / share.sum() * sp[c]
    return out


def chroma_floor_steps(est, targets, steps, model: RateModel | None = None, rtol: float = 0.004, max_walks: int = 10):
    """Keep each map's bytes but never quantize U or V more finely than Y.

    Starting from the 2:1:1 steps Δ*_U, Δ*_V, each map's luma step Δ_Y solves

        bytes_Y(Δ_Y) + Σ_{c=U,V} bytes_c(max(Δ*_c, Δ_Y)) = the map's budget

    (chroma raised to the luma step where finer, the bytes this frees going to luma):
    a root search per map like :func:`search_steps` — model first, then the secant of
    the real totals inside a bracket — walking the luma plane and the raised chroma.
    """
    model = model or RateModel(est.coef, est.levels, est.workers)
    k = est.coef.shape[0] // 3
    t = np.asarray(targets, np.float64).reshape(k, 3)
    s = np.asarray(steps, np.float64).reshape(k, 3).copy()
    uv_star = s[:, 1:].copy()
    budget = t.sum(axis=1)
    yi = np.arange(k) * 3
    uvi = np.stack([yi + 1, yi + 2], axis=1)  # (k, 2)
    amax = np.maximum(model.amax[yi], 1e-30)
    lo, hi = np.log(amax * 2.0**-22), np.log(amax * 8.0)
    lus = np.log(uv_star)

    def predicted(rows, grid):  # modelled map totals (len(rows), m) on log-step grids
        tot = model.predict(yi[rows], grid)
        for c in range(2):
            raised = grid > lus[rows, c][:, None]
            tot = tot + np.where(raised, model.predict(uvi[rows, c], grid), t[rows, c + 1][:, None])
        return tot

    def solve(rows):
        m = 97
        grid = lo[rows, None] + (hi[rows] - lo[rows])[:, None] * np.linspace(0.0, 1.0, m)[None, :]
        with np.errstate(divide="ignore"):
            f = np.log(np.maximum(predicted(rows, grid), 1e-300)) - np.log(budget[rows])[:, None]
        out = 0.5 * (lo[rows] + hi[rows])
        for j in range(len(rows)):
            cross = np.flatnonzero((f[j, :-1] >= 0) & (f[j, 1:] < 0))
            if f[j, 0] < 0:
                out[j] = grid[j, 0]
            elif cross.size:
                q = cross[0]
                w = f[j, q] / (f[j, q] - f[j, q + 1])
                out[j] = grid[j, q] + w * (grid[j, q + 1] - grid[j, q])
        return out

    x = np.log(s[:, 0])
    todo = np.arange(k)
    x[todo] = solve(todo)
    best = np.full(k, np.nan)
    hx, hb = [[] for _ in range(k)], [[] for _ in range(k)]
    walked, widths = np.zeros((k, 2), bool), [[] for _ in range(k)]
    for _ in range(max_walks):
        raised = x[todo][:, None] > lus[todo]  # (n, 2)
        planes = [yi[todo]] + [uvi[todo, c][raised[:, c]] for c in range(2)]
        pl = np.concatenate(planes)
        st = np.concatenate([np.exp(x[todo])] + [np.exp(x[todo][raised[:, c]]) for c in range(2)])
        b = est(st, pl)
        model.observe(pl, np.log(st), b)
        tot = b[: todo.size].copy()
        off = todo.size
        for c in range(2):
            bc = np.array(t[todo, c + 1])
            nr = int(raised[:, c].sum())
            bc[raised[:, c]] = b[off : off + nr]
            off += nr
            tot += bc
        for j, r in enumerate(todo):
            if tot[j] > budget[r]:
                lo[r], walked[r, 0] = max(lo[r], x[r]), True
            else:
                hi[r], walked[r, 1] = min(hi[r], x[r]), True
                best[r] = x[r] if np.isnan(best[r]) or x[r] < best[r] else best[r]
            hx[r].append(x[r])
            hb[r].append(np.log(max(tot[j], 1.0)))
        ok = np.abs(tot - budget[todo]) <= rtol * budget[todo] + 2
        best[todo[ok]] = x[todo[ok]]
        todo = todo[~ok]
        todo = todo[hi[todo] - lo[todo] > 1e-4]
        if not todo.size:
            break
        x[todo] = _safeguard(solve(todo), todo, lo, hi, hx, hb, budget, walked, widths)
    left = np.isnan(best)
    best[left] = hi[left]
    s[:, 0] = np.exp(best)
    s[:, 1:] = np.maximum(uv_star, s[:, :1])
    return s.reshape(-1)


def code_to_rate(coef, levels, share, payload, *, chroma_floor: bool = True, workers: int | None = None, max_rounds: int = 6,
                 tol: float = 0.01, overhead: int = 0, version: int = 1):
    """Chunk payloads for the planes ``coef (3k, H, W)`` (Y, U, V of each map in turn) whose
    total plus ``overhead`` lands within ``tol`` of ``payload + overhead`` bytes.

    ``share (3k,)`` is each plane's fraction of the payload (``version``: the gain table).
    Returns ``(payloads, steps (3k,), rounds, walks)``; the bytes do not depend on ``workers``.
    """
    target_total = payload + overhead
    scale = 1.0
    rounds, tried = [], []  # tried: (log scale, log payload bytes, chunks, steps)
    est = Estimator(coef, levels, workers=workers, version=version)
    model = RateModel(coef, levels, est.workers, version)
    for r in range(max_rounds):
        targets = np.maximum(share * payload * scale, 1.0)
        steps = search_steps(est, targets, model=model)
        if chroma_floor:
            steps = chroma_floor_steps(est, targets, steps, model=model)
        chunks = est.encode(steps)
        total = overhead + sum(len(c) for c in chunks)
        rounds.append({"round": r, "file_bytes": total, "target_bytes": target_total})
        tried.append((np.log(scale), np.log(max(total - overhead, 1.0)), chunks, steps))
        if abs(total - target_total) <= tol * target_total:
            break
        # the next scale: proportional at first, then the secant through the two rounds
        # that bracket the target (real bytes can jump with the scale: decoded maps)
        lt = np.log(max(payload, 1.0))
        under = [t for t in tried if t[1] <= lt]
        over = [t for t in tried if t[1] > lt]
        if under and over:
            a, b = max(under, key=lambda t: t[1]), min(over, key=lambda t: t[1])
            w = (lt - a[1]) / (b[1] - a[1]) if b[1] > a[1] else 0.5
            scale = float(np.exp(a[0] + min(max(w, 0.1), 0.9) * (b[0] - a[0])))
        else:
            scale *= (target_total - overhead) / max(total - overhead, 1.0)
    # the round nearest the target (under it on a tie)
    best = min(tried, key=lambda t: (abs(np.exp(t[1]) - payload), t[1] > np.log(max(payload, 1.0))))
    chunks, steps = best[2], best[3]
    if not chunks:
        raise SrbfError("nothing to code")
    return chunks, steps, rounds, est.walks / max(coef.shape[0], 1)


def code_one_step(coef, levels, payload, *, workers: int | None = None, tol: float = 0.005, max_walks: int = 10,
                  version: int = 2, encode=None, hist=None):
    """Chunk payloads for the planes ``coef (N, H, W)`` all coded with **one** base step Δ,
    the one whose payloads total ``payload`` bytes (within ``tol``): the rate–distortion
    rule of bitstream version 2.

    In version 2 every plane is a coordinate of an orthonormal frame (light frame ×
    orthonormal colour), and each subband's step is Δ/g_s, so a coefficient's squared
    error is, to first order, its share of the relit images' squared error, whichever
    plane it is in.  Equal steps then mean equal slopes dD/dR everywhere — the classical
    optimum of independently coded Laplacian-like planes; a per-plane Lagrangian search
    over 13 steps around Δ gained ≤ 0.02 dB on ding128 (docs/bitstream.md §8).

    The search: the rate model's sum over planes gives the first Δ; each walk then codes
    every plane at Δ for real (``encode`` mode: the bytes are the file's), recalibrates each
    plane's model and takes the model's root inside the bracket walked so far (or the
    secant of the real totals when the model misses to one side).  Returns
    ``(payloads, step, rounds, walks per plane)``; the bytes do not depend on ``workers``.
    ``encode``: the coder (steps → per plane its payload, or a list of payloads: bitstream
    3's tiles), default the whole-plane coder.  ``hist``: the rate model's histograms
    (:func:`_log2_hist` at :data:`HIST_STRIDE`) if computed already.
    """
    N = coef.shape[0]
    est = Estimator(coef, levels, workers=workers, version=version)
    model = RateModel(coef, levels, est.workers, version, stride=HIST_STRIDE, hist=hist)  # a first guess: a quarter of the coefficients will do
    planes = np.arange(N)
    amax = max(float(model.amax.max()) if N else 0.0, 1e-30)
    lo, hi = np.log(amax * 2.0**-22), np.log(amax * 8.0)
    target = max(float(payload), 1.0)

    def modelled(grid):  # modelled total payload bytes at log steps grid (m,)
        return model.predict(planes, np.broadcast_to(grid, (N, grid.size))).sum(axis=0) + 0.0

    def model_root(a, b):
        grid = np.linspace(a, b, 129)
        with np.errstate(divide="ignore"):
            f = np.log(np.maximum(modelled(grid), 1e-300)) - np.log(target)
        cross = np.flatnonzero((f[:-1] >= 0) & (f[1:] < 0))
        if f[0] < 0:
            return grid[0]
        if not cross.size:
            return 0.5 * (a + b)
        j = cross[0]
        return grid[j] + f[j] / (f[j] - f[j + 1]) * (grid[j + 1] - grid[j])

    x = model_root(lo, hi)
    tried, rounds = [], []  # tried: (log step, total bytes, payloads)
    for r in range(max_walks):
        chunks = (encode or est.encode)(np.full(N, np.exp(x)))
        b = np.array([len(c) if isinstance(c, (bytes, bytearray)) else sum(map(len, c)) for c in chunks], np.float64)
        total = float(b.sum())
        tried.append((x, total, chunks))
        rounds.append({"round": r, "step": float(np.exp(x)), "payload_bytes": int(total), "target_payload_bytes": float(payload)})
        if abs(total - target) <= tol * target:
            break
        if total > target:
            lo = max(lo, x)
        else:
            hi = min(hi, x)
        if hi - lo < 1e-7:
            break
        xn = None
        if r == 0:  # the model, recalibrated plane by plane at the first step
            model.observe(planes, np.full(N, x), b)
            xn = model_root(lo, hi)
        else:  # the secant of log bytes against log step through the last two walks
            (x1, b1), (x2, b2) = (tried[-2][0], tried[-2][1]), (tried[-1][0], tried[-1][1])
            if b1 > 0 and b2 > 0 and abs(np.log(b2) - np.log(b1)) > 1e-12 and abs(x2 - x1) > 1e-12:
                xn = x2 + (np.log(target) - np.log(b2)) * (x2 - x1) / (np.log(b2) - np.log(b1))
                if not (np.isfinite(lo) and np.isfinite(hi)):
                    xn = x2 + float(np.clip(xn - x2, -1.0, 1.0))
        if xn is None or not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        x = xn
    # the walk nearest the target, under it on a tie
    x, total, chunks = min(tried, key=lambda t: (abs(t[1] - target), t[1] > target))
    return chunks, float(np.exp(x)), rounds, len(tried)
