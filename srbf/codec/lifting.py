"""The CDF 9/7 lifting steps of :mod:`.transform`, compiled with numba, in place, one
plane per call (the calls release the GIL, so planes are transformed by threads).

The arithmetic is :mod:`.transform`'s numpy code, operation for operation in float32
(``t = s[n] + s[n+1]; t *= c; d[n] += t`` …), so the coefficients are bit-identical;
``tests/test_native.py`` checks it.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["analysis_plane", "synthesis_plane"]


@njit(cache=True, inline="always")
def _predict(s, d, ns, nd, c):
    m = min(nd, ns - 1)
    for i in range(m):
        t = s[i] + s[i + 1]
        t = t * c
        d[i] = d[i] + t
    c2 = np.float32(2.0) * c
    for i in range(m, nd):
        d[i] = d[i] + c2 * s[i]


@njit(cache=True, inline="always")
def _update(s, d, ns, nd, c):
    m = min(ns - 1, nd - 1)
    for i in range(m):
        t = d[i] + d[i + 1]
        t = t * c
        s[i + 1] = s[i + 1] + t
    c2 = np.float32(2.0) * c
    s[0] = s[0] + c2 * d[0]
    if ns > nd:
        s[nd] = s[nd] + c2 * d[nd - 1]


@njit(cache=True, inline="always")
def _predict_rows(s, d, ns, nd, c, w):
    m = min(nd, ns - 1)
    c2 = np.float32(2.0) * c
    for i in range(nd):
        if i < m:
            for x in range(w):
                t = s[i, x] + s[i + 1, x]
                t = t * c
                d[i, x] = d[i, x] + t
        else:
            for x in range(w):
                d[i, x] = d[i, x] + c2 * s[i, x]


@njit(cache=True, inline="always")
def _update_rows(s, d, ns, nd, c, w):
    m = min(ns - 1, nd - 1)
    for i in range(m):
        for x in range(w):
            t = d[i, x] + d[i + 1, x]
            t = t * c
            s[i + 1, x] = s[i + 1, x] + t
    c2 = np.float32(2.0) * c
    for x in range(w):
        s[0, x] = s[0, x] + c2 * d[0, x]
    if ns > nd:
        for x in range(w):
            s[nd, x] = s[nd, x] + c2 * d[nd - 1, x]


@njit(cache=True, inline="always")
def _scratch(x):
    """Even/odd halves of one row and of all columns of a plane ``x (H, W)``."""
    H, W = x.shape
    return (np.empty(max(H, W), np.float32), np.empty(max(H, W), np.float32), np.empty(((H + 1) // 2, W), np.float32),
            np.empty((H // 2, W), np.float32))


@njit(cache=True, nogil=True)
def analysis_plane(x, hs, ws, a, k):
    """Forward transform of ``x (H, W)`` float32 in place: level j works on the top-left
    ``hs[j] × ws[j]`` block, rows then columns; ``a`` the four lifting constants, ``k`` K."""
    sbuf, dbuf, srow, drow = _scratch(x)
    kk, ik = np.float32(k), np.float32(1.0 / k)
    for j in range(hs.size - 1):
        h, w = hs[j], ws[j]
        if w >= 2:  # along each row
            ns, nd = (w + 1) // 2, w // 2
            for y in range(h):
                r = x[y]
                for i in range(ns):
                    sbuf[i] = r[2 * i]
                for i in range(nd):
                    dbuf[i] = r[2 * i + 1]
                _predict(sbuf, dbuf, ns, nd, a[0])
                _update(sbuf, dbuf, ns, nd, a[1])
                _predict(sbuf, dbuf, ns, nd, a[2])
                _update(sbuf, dbuf, ns, nd, a[3])
                for i in range(ns):
                    r[i] = sbuf[i] * kk
                for i in range(nd):
                    r[ns + i] = dbuf[i] * ik
        if h >= 2:  # along each column, whole rows at a time
            ns, nd = (h + 1) // 2, h // 2
            for i in range(ns):
                srow[i, :w] = x[2 * i, :w]
            for i in range(nd):
                drow[i, :w] = x[2 * i + 1, :w]
            _predict_rows(srow, drow, ns, nd, a[0], w)
            _update_rows(srow, drow, ns, nd, a[1], w)
            _predict_rows(srow, drow, ns, nd, a[2], w)
            _update_rows(srow, drow, ns, nd, a[3], w)
            for i in range(ns):
                for c in range(w):
                    x[i, c] = srow[i, c] * kk
            for i in range(nd):
                for c in range(w):
                    x[ns + i, c] = drow[i, c] * ik


@njit(cache=True, nogil=True)
def synthesis_plane(x, hs, ws, a, k):
    """Inverse of :func:`analysis_plane` in place (columns, then rows, coarse to fine)."""
    sbuf, dbuf, srow, drow = _scratch(x)
    kk, ik = np.float32(k), np.float32(1.0 / k)
    for j in range(hs.size - 2, -1, -1):
        h, w = hs[j], ws[j]
        if h >= 2:
            ns, nd = (h + 1) // 2, h // 2
            for i in range(ns):
                for c in range(w):
                    srow[i, c] = x[i, c] * ik
            for i in range(nd):
                for c in range(w):
                    drow[i, c] = x[ns + i, c] * kk
            _update_rows(srow, drow, ns, nd, -a[3], w)
            _predict_rows(srow, drow, ns, nd, -a[2], w)
            _update_rows(srow, drow, ns, nd, -a[1], w)
            _predict_rows(srow, drow, ns, nd, -a[0], w)
            for i in range(ns):
                x[2 * i, :w] = srow[i, :w]
            for i in range(nd):
                x[2 * i + 1, :w] = drow[i, :w]
        if w >= 2:
            ns, nd = (w + 1) // 2, w // 2
            for y in range(h):
                r = x[y]
                for i in range(ns):
                    sbuf[i] = r[i] * ik
                for i in range(nd):
                    dbuf[i] = r[ns + i] * kk
                _update(sbuf, dbuf, ns, nd, -a[3])
                _predict(sbuf, dbuf, ns, nd, -a[2])
                _update(sbuf, dbuf, ns, nd, -a[1])
                _predict(sbuf, dbuf, ns, nd, -a[0])
                for i in range(ns):
                    r[2 * i] = sbuf[i]
                for i in range(nd):
                    r[2 * i + 1] = dbuf[i]


@njit(cache=True, nogil=True)
def planes_to_pixels(planes, m, out):
    """``out[h, w, i] = Σ_j m[i, j] · planes[j, h, w]`` in float32, j in order (as
    ``np.einsum('ij,jhw->hwi')`` sums): one map's three planes to interleaved pixels."""
    _, H, W = planes.shape
    m00, m01, m02 = m[0, 0], m[0, 1], m[0, 2]
    m10, m11, m12 = m[1, 0], m[1, 1], m[1, 2]
    m20, m21, m22 = m[2, 0], m[2, 1], m[2, 2]
    for y in range(H):
        for x in range(W):
            a, b, c = planes[0, y, x], planes[1, y, x], planes[2, y, x]
            out[y, x, 0] = m00 * a + m01 * b + m02 * c
            out[y, x, 1] = m10 * a + m11 * b + m12 * c
            out[y, x, 2] = m20 * a + m21 * b + m22 * c
