"""The 2-D CDF 9/7 wavelet transform of the map codec (docs/bitstream.md §4).

A multi-level 2-D CDF 9/7 wavelet by lifting (the JPEG 2000 irreversible filter) with
whole-sample symmetric extension at the borders: critically sampled like pywt's
``periodization`` mode, but without its wrap-around at the edges (and, unlike pywt's
other modes, without extra coefficients).  Coefficients sit in the usual Mallat
layout, so a plane of H×W gives H×W coefficients.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .._threads import map_threads, plane_threads
from .lifting import analysis_plane, synthesis_plane

__all__ = ["fwd97", "inv97", "fwd97_reference", "inv97_reference", "subbands", "subband_gains", "default_levels"]

# CDF 9/7 lifting constants (JPEG 2000 irreversible transform)
_A1 = -1.586134342059924
_A2 = -0.052980118572961
_A3 = 0.882911075530934
_A4 = 0.443506852043971
_K = 1.149604398860241



# --------------------------------------------------------------------------------------
# transform
def _sl(axis: int, start, stop):
    return (Ellipsis, slice(start, stop)) if axis == -1 else (Ellipsis, slice(start, stop), slice(None))


def _lift(s, d, c, predict: bool, tmp, axis: int):
    """One lifting step in place along ``axis`` (-1 or -2).

    predict: ``d[n] += c (s[n] + s[n+1])``; update: ``s[n] += c (d[n-1] + d[n])``, with
    whole-sample symmetric extension at both ends (x[-1] = x[1], x[N] = x[N-2]).
    """
    ns, nd = s.shape[axis], d.shape[axis]
    c = np.float32(c)
    S = lambda a, b: _sl(axis, a, b)  # noqa: E731
    if predict:
        m = min(nd, ns - 1)
        if m > 0:
            t = tmp[S(0, m)]
            np.add(s[S(0, m)], s[S(1, m + 1)], out=t)
            t *= c
            d[S(0, m)] += t
        if nd > m:  # even length: the last odd sample's right neighbour mirrors onto s[-1]
            d[S(m, None)] += (2 * c) * s[S(m, None)]
    else:
        m = min(ns - 1, nd - 1)
        if m > 0:
            t = tmp[S(0, m)]
            np.add(d[S(0, m)], d[S(1, m + 1)], out=t)
            t *= c
            s[S(1, m + 1)] += t
        s[S(0, 1)] += (2 * c) * d[S(0, 1)]
        if ns > nd:  # odd length: the last even sample's right neighbour mirrors onto d[-1]
            s[S(nd, nd + 1)] += (2 * c) * d[S(nd - 1, nd)]


def _analysis(x: np.ndarray, axis: int) -> np.ndarray:
    """9/7 analysis along ``axis`` (-1 or -2): [low, high] halves."""
    n = x.shape[axis]
    if n < 2:
        return x.copy()
    ev = (Ellipsis, slice(0, None, 2)) if axis == -1 else (Ellipsis, slice(0, None, 2), slice(None))
    od = (Ellipsis, slice(1, None, 2)) if axis == -1 else (Ellipsis, slice(1, None, 2), slice(None))
    s = np.ascontiguousarray(x[ev])
    d = np.ascontiguousarray(x[od])
    tmp = np.empty(s.shape, np.float32)
    _lift(s, d, _A1, True, tmp, axis)
    _lift(s, d, _A2, False, tmp, axis)
    _lift(s, d, _A3, True, tmp, axis)
    _lift(s, d, _A4, False, tmp, axis)
    s *= np.float32(_K)
    d *= np.float32(1.0 / _K)
    return np.concatenate([s, d], axis=axis)


def _synthesis(y: np.ndarray, axis: int) -> np.ndarray:
    n = y.shape[axis]
    if n < 2:
        return y.copy()
    ns = (n + 1) // 2
    s = y[_sl(axis, 0, ns)] * np.float32(1.0 / _K)
    d = y[_sl(axis, ns, None)] * np.float32(_K)
    tmp = np.empty(s.shape, np.float32)
    _lift(s, d, -_A4, False, tmp, axis)
    _lift(s, d, -_A3, True, tmp, axis)
    _lift(s, d, -_A2, False, tmp, axis)
    _lift(s, d, -_A1, True, tmp, axis)
    out = np.empty(y.shape, dtype=np.float32)
    ev = (Ellipsis, slice(0, None, 2)) if axis == -1 else (Ellipsis, slice(0, None, 2), slice(None))
    od = (Ellipsis, slice(1, None, 2)) if axis == -1 else (Ellipsis, slice(1, None, 2), slice(None))
    out[ev] = s
    out[od] = d
    return out


def _inv1(y: np.ndarray) -> np.ndarray:
    return _synthesis(np.asarray(y, np.float32), -1)


def _sizes(n: int, levels: int):
    out = [n]
    for _ in range(levels):
        out.append((out[-1] + 1) // 2)
    return out


def _planes_apply(fn, x, group: int = 2):
    """Apply ``fn`` to ``x (..., H, W)`` a few planes at a time, so each pass stays in cache."""
    a = np.array(x, dtype=np.float32, copy=True)
    flat = a.reshape(-1, *a.shape[-2:])
    for i in range(0, flat.shape[0], group):
        fn(flat[i : i + group])
    return a


def fwd97_reference(x, levels: int) -> np.ndarray:
    """:func:`fwd97` in numpy (the readable definition the compiled lifting reproduces)."""

    def one(c):
        H, W = c.shape[-2:]
        hs, ws = _sizes(H, levels), _sizes(W, levels)
        for j in range(levels):
            h, w = hs[j], ws[j]
            c[..., :h, :w] = _analysis(_analysis(c[..., :h, :w], -1), -2)

    return _planes_apply(one, x)


def inv97_reference(c, levels: int) -> np.ndarray:
    """:func:`inv97` in numpy."""

    def one(x):
        H, W = x.shape[-2:]
        hs, ws = _sizes(H, levels), _sizes(W, levels)
        for j in reversed(range(levels)):
            h, w = hs[j], ws[j]
            x[..., :h, :w] = _synthesis(_synthesis(x[..., :h, :w], -2), -1)

    return _planes_apply(one, c)


_LIFT = np.array([_A1, _A2, _A3, _A4], np.float32)


def _apply_native(fn, x, levels, inplace, threads):
    a = x if inplace else np.array(x, dtype=np.float32, copy=True)
    if a.dtype != np.float32 or not a.flags.c_contiguous:
        raise ValueError("the in-place transform needs a C-contiguous float32 array")
    H, W = a.shape[-2:]
    flat = a.reshape(-1, H, W)
    hs, ws = np.array(_sizes(H, levels), np.int64), np.array(_sizes(W, levels), np.int64)
    n = flat.shape[0]
    t = plane_threads(n, flat.size) if threads is None else threads
    map_threads(lambda i: fn(flat[i], hs, ws, _LIFT, _K), n, t)
    return a


def fwd97(x, levels: int, *, inplace: bool = False, threads: int | None = None) -> np.ndarray:
    """Forward 2-D CDF 9/7 transform of planes ``(..., H, W)`` (Mallat layout, same shape):
    a new float32 array, or ``x`` itself transformed with ``inplace=True``."""
    return _apply_native(analysis_plane, x, levels, inplace, threads)


def inv97(c, levels: int, *, inplace: bool = False, threads: int | None = None) -> np.ndarray:
    """Inverse of :func:`fwd97`."""
    return _apply_native(synthesis_plane, c, levels, inplace, threads)


def default_levels(h: int, w: int) -> int:
    """Decomposition depth: coarsest band about 4–8 pixels on its short side (1..6)."""
    return int(max(1, min(6, math.floor(math.log2(max(2, min(h, w)))) - 2)))


def subbands(h: int, w: int, levels: int):
    """Subbands coarse to fine: ``[("LL", L, rows, cols), ("LH", L, ...), ..., ("HH", 1, ...)]``.

    ``rows``/``cols`` are slices into the Mallat layout; level 1 is the finest.
    """
    hs, ws = _sizes(h, levels), _sizes(w, levels)
    out = [("LL", levels, slice(0, hs[levels]), slice(0, ws[levels]))]
    for j in range(levels, 0, -1):
        h0, h1, w0, w1 = hs[j], hs[j - 1], ws[j], ws[j - 1]
        out.append(("LH", j, slice(0, h0), slice(w0, w1)))  # low rows, high columns
        out.append(("HL", j, slice(h0, h1), slice(0, w0)))
        out.append(("HH", j, slice(h0, h1), slice(w0, w1)))
    return out


@lru_cache(maxsize=64)
def _gains1d(n: int, levels: int, full: bool = False):
    """Synthesis L2 gains along one axis: ``{(level, 'L'|'H'): gain}``.

    Version 1 of the bitstream (``full=False``) has the low-pass ('L') entry of the
    coarsest level only; version 2 (``full=True``) has it at every level."""
    ns = _sizes(n, levels)
    out = {}
    for j in range(1, levels + 1):
        for band in ("L", "H"):
            if band == "L" and j != levels and not full:
                continue
            lo, hi = (0, ns[j]) if band == "L" else (ns[j], ns[j - 1])
            if hi <= lo:
                out[(j, band)] = 1.0
                continue
            y = np.zeros((1, n), np.float64)
            y[0, (lo + hi) // 2] = 1.0
            # invert levels j..1 along this axis only
            x = y
            for jj in reversed(range(j)):
                m = ns[jj]
                x[:, :m] = _inv1(x[:, :m])
            out[(j, band)] = float(np.sqrt(np.sum(x * x)))
    return out


@lru_cache(maxsize=64)
def subband_gains(h: int, w: int, levels: int, full: bool = False):
    """``{(name, level): g}``: L2 norm of one synthesis function of each subband.

    ``full=False`` is bitstream version 1, where an 'L' factor below the coarsest level
    counts as 1 (docs/bitstream.md §9); ``full=True`` (version 2) takes every factor."""
    gr, gc = _gains1d(h, levels, full), _gains1d(w, levels, full)
    out = {}
    for name, j, _, _ in subbands(h, w, levels):
        rb = "L" if name in ("LL", "LH") else "H"
        cb = "L" if name in ("LL", "HL") else "H"
        out[(name, j)] = gr.get((j, rb), 1.0) * gc.get((j, cb), 1.0)
    return out
