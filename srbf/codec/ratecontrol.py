"""Rate control of the map codec: base quantizer steps per plane so that the whole file
meets a target size (docs/bitstream.md §8 says what the decoder needs of it: nothing).

Bytes are split between maps (equally, as in the paper, or by variance) and within a
map Y:U:V by a split (the paper's 2:1:1).  Each plane's step is found by a safeguarded
bisection/secant in log Δ on the *ideal* code length of the real coding walk
(:func:`~.entropy.estimate_bytes`), then the real coder runs and the targets are
rescaled until the file lands within ``tol`` of the target.
"""
from __future__ import annotations

import multiprocessing as mp

import numpy as np

from .._errors import SrbfError
from .entropy import encode_planes, estimate_bytes
from .parallel import worker_count

__all__ = ["Estimator", "rate_processes", "search_steps", "allocation_shares", "chroma_floor_steps", "code_to_rate"]


class Estimator:
    """``estimate_bytes`` of (a subset of) the planes ``coef (N, H, W)``, shared out over
    forked worker processes when the planes are large enough to pay for it.

    Each plane's code length depends on that plane alone (its models adapt per plane),
    so splitting the planes between processes gives exactly the serial figures.  Use as
    a context manager (the pool lives until ``__exit__``); ``est(steps, idx)`` returns
    bytes per plane of ``coef[idx]`` (all planes when ``idx`` is None).
    """

    def __init__(self, coef, levels, processes: int | None = None):
        self.coef, self.levels = coef, int(levels)
        N = coef.shape[0]
        self.nproc = max(1, min(int(rate_processes(*coef.shape) if processes is None else processes), 8, N))
        self.pool = None

    def __enter__(self):
        if self.nproc > 1:
            global _EST_COEF
            _EST_COEF = (self.coef, self.levels)  # inherited by the forked workers
            try:
                self.pool = mp.get_context("fork").Pool(self.nproc)
            finally:
                _EST_COEF = None
        return self

    def __exit__(self, *exc):
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
            self.pool = None
        return False

    def __call__(self, steps, idx=None):
        idx = np.arange(self.coef.shape[0]) if idx is None else np.asarray(idx, np.int64)
        steps = np.asarray(steps, np.float64).reshape(-1)
        if self.pool is None or idx.size < 2:
            return estimate_bytes(self.coef[idx], steps, self.levels)
        parts = [p for p in np.array_split(np.arange(idx.size), min(self.nproc, idx.size)) if p.size]
        res = self.pool.map(_est_job, [(idx[p], steps[p]) for p in parts])
        return np.concatenate(res)


    def encode(self, steps) -> list:
        """The chunk payloads of all planes at ``steps`` (the real coder), shared out like the
        estimates: each plane's bytes depend on that plane alone."""
        steps = np.asarray(steps, np.float64).reshape(-1)
        N = self.coef.shape[0]
        if self.pool is None or N < 2:
            return encode_planes(self.coef, steps, self.levels)
        parts = [p for p in np.array_split(np.arange(N), min(self.nproc, N)) if p.size]
        return [b for part in self.pool.map(_enc_job, [(p, steps[p]) for p in parts]) for b in part]


_EST_COEF = None


def _est_job(args):
    idx, steps = args
    coef, levels = _EST_COEF
    return estimate_bytes(coef[idx], steps, levels)


def _enc_job(args):
    idx, steps = args
    coef, levels = _EST_COEF
    return encode_planes(coef[idx], steps, levels)


def rate_processes(n_planes: int, height: int, width: int) -> int:
    """How many processes the rate search uses by default for these planes."""
    return worker_count(n_planes, n_planes * height * width)


def search_steps(est, targets, idx=None, iters: int = 18, rtol: float = 0.004):
    """Base steps for the planes ``idx`` of ``est`` (an :class:`Estimator`; all planes when
    None) so that their estimated bytes meet ``targets`` (bisection/secant in log Δ)."""
    coef = est.coef if idx is None else est.coef[idx]
    N = coef.shape[0]
    amax = np.maximum(np.abs(coef).reshape(N, -1).max(axis=1), 1e-20)
    lo = np.log(amax * 2.0**-22)  # fine step: many bytes
    hi = np.log(amax * 8.0)  # everything rounds to zero
    b_lo = est(np.exp(lo), idx)
    b_hi = est(np.exp(hi), idx)
    x = 0.5 * (lo + hi)
    best = np.exp(hi)
    for _ in range(iters):
        b = est(np.exp(x), idx)
        over = b > targets
        lo = np.where(over, x, lo)
        b_lo = np.where(over, b, b_lo)
        hi = np.where(over, hi, x)
        b_hi = np.where(over, b_hi, b)
        best = np.exp(hi)
        if np.all(np.abs(b - targets) <= rtol * targets + 2):
            best = np.exp(x)
            break
        # secant in (log step, log bytes), safeguarded by the bracket
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (np.log(targets) - np.log(b_lo)) / (np.log(b_hi) - np.log(b_lo))
        t = np.where(np.isfinite(t), np.clip(t, 0.1, 0.9), 0.5)
        x = lo + t * (hi - lo)
    return best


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


def chroma_floor_steps(est, targets, steps, iters: int = 3):
    """Keep each map's bytes but never quantize U or V more finely than Y.

    Starting from the 2:1:1 steps, chroma steps are raised to the luma step where they
    are finer, and the bytes this frees go to that map's luma (re-searched).
    """
    k = est.coef.shape[0] // 3
    t = np.asarray(targets).reshape(k, 3)
    s = np.asarray(steps, np.float64).reshape(k, 3).copy()
    uv_star = s[:, 1:].copy()
    budget = t.sum(axis=1)
    yi = np.arange(k) * 3
    uvi = np.stack([yi + 1, yi + 2], axis=1).reshape(-1)
    for _ in range(iters):
        uv = np.maximum(uv_star, s[:, :1])
        est_uv = est(uv.reshape(-1), uvi).reshape(k, 2).sum(axis=1)
        ty = np.maximum(budget - est_uv, 1.0)
        s[:, 0] = search_steps(est, ty, yi)
        s[:, 1:] = np.maximum(uv_star, s[:, :1])
    return s.reshape(-1)


def code_to_rate(coef, levels, share, payload, *, chroma_floor: bool = True, processes: int | None = None, max_rounds: int = 4,
                 tol: float = 0.01, overhead: int = 0):
    """Chunk payloads for the planes ``coef (3k, H, W)`` (Y, U, V of each map in turn) whose
    total plus ``overhead`` lands within ``tol`` of ``payload + overhead`` bytes.

    ``share (3k,)`` is each plane's fraction of the payload.  Returns
    ``(payloads, steps (3k,), rounds)``; the bytes do not depend on ``processes``.
    """
    target_total = payload + overhead
    scale = 1.0
    rounds = []
    with Estimator(coef, levels, processes=processes) as est:
        for r in range(max_rounds):
            targets = np.maximum(share * payload * scale, 1.0)
            steps = search_steps(est, targets)
            if chroma_floor:
                steps = chroma_floor_steps(est, targets, steps)
            chunks = est.encode(steps)
            total = overhead + sum(len(c) for c in chunks)
            rounds.append({"round": r, "file_bytes": total, "target_bytes": target_total})
            if abs(total - target_total) <= tol * target_total:
                break
            scale *= (target_total - overhead) / max(total - overhead, 1.0)
    return chunks, steps, rounds
