"""The coding walk of one plane, compiled with numba (docs/bitstream.md §6–7).

The same walk as :func:`srbf.codec.entropy.walk` — the readable, vectorized reference —
symbol for symbol: band flags, the DPCM-coded LL band, then per detail band the 8×8
block flags grouped by context and the coefficients of the significant blocks in two
checkerboard phases, each phase's categories grouped by context class and their
mantissas by category.  One function serves the three modes (cost in bits, encode,
decode), one plane per call; it releases the GIL, so planes are coded by threads that
share the coefficients.  ``tests/test_native.py`` checks that it writes the bytes of
the reference walk and reads its maps.

Floating-point steps are those of the reference: model probabilities in float64 with
numpy's pairwise sum for the 25-category normalization, context activities in float32,
context classes by the thresholds of :data:`~.models.CLASS_THRESHOLDS`.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from . import rangecoder as rc
from .models import NCAT, NCLASS, PRIOR_MASS
from .quantize import RECON

__all__ = ["COST", "ENCODE", "DECODE", "quantize_plane", "walk_plane"]

COST, ENCODE, DECODE = 0, 1, 2
_B = 8
_LOW = 16
_RECON = np.float32(RECON)
ERR_CATEGORY = 1  # a magnitude beyond the last category (|q| >= 2^24)
ERR_DATA = 2  # the range decoder met data no encoder writes


@njit(cache=True, inline="always")
def _pairwise_sum(a):
    """numpy's pairwise sum of a short contiguous float64 row (n <= 128), bit for bit."""
    n = a.size
    if n < 8:
        s = 0.0
        for i in range(n):
            s += a[i]
        return s
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    i = 8
    m = n - n % 8
    while i < m:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        s += a[i]
        i += 1
    return s


@njit(cache=True, inline="always")
def _dpcm(q, y, x, r0, c0):
    """The LL band's DPCM residual at (y, x): from the left neighbour, down the first
    column from the one above, the first value as it is."""
    if x > c0:
        return np.int64(q[y, x]) - q[y, x - 1]
    if y > r0:
        return np.int64(q[y, x]) - q[y - 1, x]
    return np.int64(q[y, x])


@njit(cache=True, nogil=True)
def quantize_plane(coef, q, bands, inv):
    """Dead-zone quantization of one plane into ``q`` (int32); LL rounded to nearest.

    Returns ``(non-zero count, Σ|LL DPCM residual|, largest |q|)``.
    """
    nnz = 0
    qmax = 0
    for b in range(bands.shape[0]):
        r0, r1, c0, c1 = bands[b, 2], bands[b, 3], bands[b, 4], bands[b, 5]
        f = inv[b]
        ll = bands[b, 0] == 0
        for y in range(r0, r1):
            row = coef[y]
            qr = q[y]
            for x in range(c0, c1):
                v = row[x] * f
                if not (abs(v) < np.float32(2.0e9)):  # beyond int32 (or NaN): flagged by qmax
                    v = np.float32(2.0e9)
                iv = np.int64(np.rint(v)) if ll else np.int64(v)  # int64(v) truncates: the dead zone
                qr[x] = iv
                if iv:
                    nnz += 1
                    a = iv if iv > 0 else -iv
                    if a > qmax:
                        qmax = a
    r0, r1, c0, c1 = bands[0, 2], bands[0, 3], bands[0, 4], bands[0, 5]
    s = 0
    for y in range(r0, r1):
        for x in range(c0, c1):
            s += abs(_dpcm(q, y, x, r0, c0))
    return nnz, s, qmax


@njit(cache=True, inline="always")
def _bitlen(a):
    c = 0
    while a:
        a >>= 1
        c += 1
    return c


@njit(cache=True)
def _class_probs(h, pri, p):
    """Category probabilities of every class from its histogram ``h (NCLASS, NCAT)``."""
    for c in range(NCLASS):
        hs = 0.0
        for s in range(NCAT):
            hs += h[c, s]
        den = hs + PRIOR_MASS
        for s in range(NCAT):
            v = (h[c, s] + PRIOR_MASS * pri[c, s]) / den
            p[c, s] = v if v > 1e-7 else 1e-7
        t = _pairwise_sum(p[c])
        for s in range(NCAT):
            p[c, s] = p[c, s] / t


@njit(cache=True)
def _code_values(mode, vals, cls, cat, n, p, cdf, E, buf, D, words, order, cnt):
    """Code (or decode into ``vals``) ``n`` values of classes ``cls``: categories grouped by
    class, then mantissa and sign grouped by category, each group in coding order."""
    bits = 0.0
    if mode == 0:  # cost: the order does not matter, only how many of each (class, category)
        tally = np.zeros((NCLASS, NCAT), np.int64)
        for i in range(n):
            tally[cls[i], cat[i]] += 1
        for c in range(NCLASS):
            for s in range(NCAT):
                if tally[c, s]:
                    bits += tally[c, s] * (s - np.log2(p[c, s]))
        return bits, buf, E, D
    # counting sort by class (stable)
    cnt[:] = 0
    for i in range(n):
        cnt[cls[i] + 1] += 1
    for c in range(NCLASS):
        cnt[c + 1] += cnt[c]
    for i in range(n):
        c = cls[i]
        order[cnt[c]] = i
        cnt[c] += 1
    if mode == 1:
        buf = rc.reserve(E, buf, 3 * n)  # a category and up to two mantissa symbols each
    lastc = -1
    for j in range(n):
        i = order[j]
        c = cls[i]
        if c != lastc:
            rc.categorical_cdf(p[c], cdf)
            lastc = c
        if mode == 1:
            s = cat[i]
            E = rc.enc_symbol(E, buf, cdf[s], cdf[s + 1] - cdf[s])
        else:
            cat[i], D = rc.dec_categorical(D, words, cdf, NCAT)
    # mantissas: counting sort of the non-zero values by category
    cnt[:] = 0
    for i in range(n):
        cnt[cat[i] + 1] += 1
    for c in range(NCAT):
        cnt[c + 1] += cnt[c]
    start = cnt[1]  # category 0 carries no bits
    for i in range(n):
        c = cat[i]
        order[cnt[c]] = i
        cnt[c] += 1
    j = start
    while j < n:
        c = cat[order[j]]
        e = j
        while e < n and cat[order[e]] == c:
            e += 1
        nlo = c if c < _LOW else _LOW
        if mode == 1:
            for t in range(j, e):
                v = vals[order[t]]
                a = v if v > 0 else -v
                low = ((a - (np.int64(1) << (c - 1))) << 1) | (1 if v < 0 else 0)
                E = rc.enc_uniform(E, buf, low & ((np.int64(1) << nlo) - 1), nlo)
            if c > nlo:
                for t in range(j, e):
                    v = vals[order[t]]
                    a = v if v > 0 else -v
                    low = ((a - (np.int64(1) << (c - 1))) << 1) | (1 if v < 0 else 0)
                    E = rc.enc_uniform(E, buf, low >> nlo, c - nlo)
        else:
            for t in range(j, e):
                vals[order[t]], D = rc.dec_uniform(D, words, nlo)
            if c > nlo:
                for t in range(j, e):
                    hi, D = rc.dec_uniform(D, words, c - nlo)
                    vals[order[t]] |= hi << nlo
            for t in range(j, e):
                low = vals[order[t]]
                mag = (np.int64(1) << (c - 1)) + (low >> 1)
                vals[order[t]] = -mag if low & 1 else mag
        j = e
    if mode == 2:
        for i in range(n):
            if cat[i] == 0:
                vals[i] = 0
    return bits, buf, E, D


@njit(cache=True, nogil=True)
def walk_plane(mode, q, out, words, bands, par, sib, ll_p, pri, cls_lo, thr_in, deq, contexts, capacity):
    """Walk one plane: ``mode`` COST (returns bits), ENCODE (returns the sealed words) or
    DECODE (fills ``q`` with integers and ``out`` with dequantized coefficients).

    bands : (nb, 6) int64 — kind (0 LL, 1 LH, 2 HL, 3 HH), level, r0, r1, c0, c1 (coarse to fine)
    par : (nb,) int64 — the parent band (same orientation, next coarser level) or -1
    sib : (nb, 2) int64 — the sibling bands already coded at this level, -1 padded
    ll_p : (NCAT,) float64 — the LL model;  pri : (NCLASS, NCAT) — the class priors
    cls_lo, thr_in : (2048,) int64, float32 — per 1/8-octave bucket of a positive float32
    (its bits >> 20), the class of the bucket's bottom and the class threshold inside it
    (+inf if none): :data:`~.models.CLASS_THRESHOLDS` as a table
    deq : (nb,) float32 — step / gain per band
    Returns ``(bits, words, error)``.
    """
    H, W = q.shape
    E, buf = rc.new_encoder(capacity if mode == 1 else 16)
    D = rc.new_decoder(words)
    bits = 0.0
    err = 0
    hist = np.zeros((2, NCLASS, NCAT))
    blk = np.zeros((4, 2))
    p = np.empty((NCLASS, NCAT))
    cdf = np.empty(NCAT + 1, np.uint64)
    cdf2 = np.empty(3, np.uint64)
    p2 = np.empty(2)
    fbits = np.empty(1, np.float32)
    ibits = fbits.view(np.int32)  # a float32's bits
    cnt = np.zeros(NCAT + 2, np.int64)
    # per-phase scratch, as large as the largest band's phase
    mx = 1
    for b in range(bands.shape[0]):
        sz = (bands[b, 3] - bands[b, 2]) * (bands[b, 5] - bands[b, 4])
        if sz > mx:
            mx = sz
    mx = mx // 2 + _B * _B
    ys = np.empty(mx, np.int32)
    xs = np.empty(mx, np.int32)
    cls = np.empty(mx, np.int8)
    cat = np.empty(mx, np.int8)
    vals = np.empty(mx, np.int64)
    order = np.empty(mx, np.int32)
    for b in range(bands.shape[0]):
        kind = bands[b, 0]
        r0, r1, c0, c1 = bands[b, 2], bands[b, 3], bands[b, 4], bands[b, 5]
        bh, bw = r1 - r0, c1 - c0
        if bh == 0 or bw == 0:
            continue
        # 'band is non-zero' flag
        if mode == 2:
            live, D = rc.dec_uniform(D, words, 1)
        else:
            live = 0
            for y in range(r0, r1):
                for x in range(c0, c1):
                    if q[y, x] != 0:
                        live = 1
                        break
                if live:
                    break
            if mode == 0:
                bits += 1.0
            else:
                buf = rc.reserve(E, buf, 1)
                E = rc.enc_uniform(E, buf, live, 1)
        if not live:
            continue
        if kind == 0:
            # LL: DPCM residuals in raster order, one model
            n = bh * bw
            if n > mx:
                vals = np.empty(n, np.int64)
                cat = np.empty(n, np.int8)
                cls = np.empty(n, np.int8)
                order = np.empty(n, np.int32)
            for c in range(NCLASS):
                for s in range(NCAT):
                    p[c, s] = ll_p[s]
            i = 0
            for y in range(r0, r1):
                for x in range(c0, c1):
                    cls[i] = 0
                    if mode != 2:
                        d = _dpcm(q, y, x, r0, c0)
                        vals[i] = d
                        c = _bitlen(d if d > 0 else -d)
                        if c >= NCAT:
                            return np.inf, buf[:0].copy(), ERR_CATEGORY
                        cat[i] = c
                    i += 1
            bb, buf, E, D = _code_values(mode, vals, cls, cat, n, p, cdf, E, buf, D, words, order, cnt)
            bits += bb
            if mode == 2:
                f = deq[b]
                i = 0
                for y in range(r0, r1):
                    for x in range(c0, c1):
                        if x > c0:
                            v = np.int64(q[y, x - 1]) + vals[i]
                        elif y > r0:
                            v = np.int64(q[y - 1, x]) + vals[i]
                        else:
                            v = vals[i]
                        if v > 2**31 - 1 or v < -(2**31):
                            v = 0
                            err = ERR_DATA
                        q[y, x] = v
                        out[y, x] = np.float32(v) * f
                        i += 1
            continue
        # 1. block significance flags, context: parent region and the last sibling's block
        nby, nbx = (bh + _B - 1) // _B, (bw + _B - 1) // _B
        pb = par[b]
        sb = sib[b, 1] if sib[b, 1] >= 0 else sib[b, 0]
        nsib = (1 if sib[b, 0] >= 0 else 0) + (1 if sib[b, 1] >= 0 else 0)
        nblk = nby * nbx
        bctx = np.zeros(nblk, np.int8)
        bflag = np.zeros(nblk, np.int8)
        for by in range(nby):
            for bx in range(nbx):
                k = by * nbx + bx
                cx = 0
                if pb >= 0:
                    pr0, pr1, pc0, pc1 = bands[pb, 2], bands[pb, 3], bands[pb, 4], bands[pb, 5]
                    ya, yb = pr0 + by * (_B // 2), min(pr0 + by * (_B // 2) + _B // 2, pr1)
                    xa, xb = pc0 + bx * (_B // 2), min(pc0 + bx * (_B // 2) + _B // 2, pc1)
                    hit = 0
                    for y in range(ya, yb):
                        for x in range(xa, xb):
                            if q[y, x] != 0:
                                hit = 1
                    cx += hit
                if sb >= 0:
                    sr0, sr1, sc0, sc1 = bands[sb, 2], bands[sb, 3], bands[sb, 4], bands[sb, 5]
                    ya, yb = sr0 + by * _B, min(sr0 + by * _B + _B, sr1)
                    xa, xb = sc0 + bx * _B, min(sc0 + bx * _B + _B, sc1)
                    hit = 0
                    for y in range(ya, yb):
                        for x in range(xa, xb):
                            if q[y, x] != 0:
                                hit = 1
                    cx += 2 * hit
                bctx[k] = cx
                if mode != 2:
                    hit = 0
                    for y in range(r0 + by * _B, min(r0 + by * _B + _B, r1)):
                        for x in range(c0 + bx * _B, min(c0 + bx * _B + _B, c1)):
                            if q[y, x] != 0:
                                hit = 1
                    bflag[k] = hit
        for cx in range(4):
            a0 = blk[cx, 0] + 0.5
            a1 = blk[cx, 1] + 0.5
            den = blk[cx, 0] + blk[cx, 1] + 1.0
            p2[0] = a0 / den
            p2[1] = a1 / den
            p2[0] = p2[0] if p2[0] > 1e-6 else 1e-6
            p2[1] = p2[1] if p2[1] > 1e-6 else 1e-6
            t = p2[0] + p2[1]
            p2[0] = p2[0] / t
            p2[1] = p2[1] / t
            if mode == 0:
                for k in range(nblk):
                    if bctx[k] == cx:
                        bits += -np.log2(p2[bflag[k]])
                continue
            rc.categorical_cdf(p2, cdf2)
            if mode == 1:
                buf = rc.reserve(E, buf, nblk)
            for k in range(nblk):
                if bctx[k] == cx:
                    if mode == 1:
                        f = bflag[k]
                        E = rc.enc_symbol(E, buf, cdf2[f], cdf2[f + 1] - cdf2[f])
                    else:
                        bflag[k], D = rc.dec_categorical(D, words, cdf2, 2)
        for k in range(nblk):
            blk[bctx[k], bflag[k]] += 1.0
        # 2. coefficients of the significant blocks, two checkerboard phases
        for ph in range(2):
            n = 0
            for k in range(nblk):
                if not bflag[k]:
                    continue
                by, bx = k // nbx, k % nbx
                for oy in range(_B):
                    y = by * _B + oy
                    if y >= bh:
                        break
                    for ox in range((oy + ph) % 2, _B, 2):
                        x = bx * _B + ox
                        if x >= bw:
                            break
                        ys[n] = y
                        xs[n] = x
                        n += 1
            if n == 0:
                continue
            wsum = 0.0
            if pb >= 0:
                wsum += 2.0
            if nsib:
                wsum += 1.0
            if ph == 1:
                wsum += 2.0
            wscale = np.float32(1.0 / wsum) if wsum else np.float32(0.0)
            fsib = np.float32(nsib)
            for i in range(n):
                y, x = ys[i], xs[i]
                act = np.float32(0.0)
                if pb >= 0:
                    pr0, pr1, pc0, pc1 = bands[pb, 2], bands[pb, 3], bands[pb, 4], bands[pb, 5]
                    yy = pr0 + min(y // 2, pr1 - pr0 - 1)
                    xx = pc0 + min(x // 2, pc1 - pc0 - 1)
                    act += np.float32(2.0) * np.float32(abs(q[yy, xx]))
                for t in range(2):
                    s2 = sib[b, t]
                    if s2 >= 0:
                        sr0, sr1, sc0, sc1 = bands[s2, 2], bands[s2, 3], bands[s2, 4], bands[s2, 5]
                        yy = sr0 + min(y, sr1 - sr0 - 1)
                        xx = sc0 + min(x, sc1 - sc0 - 1)
                        act += np.float32(abs(q[yy, xx])) / fsib
                if ph == 1:
                    ns = np.float32(0.0)
                    nc = np.float32(0.0)
                    if y > 0:
                        ns += np.float32(abs(q[r0 + y - 1, c0 + x]))
                        nc += np.float32(1.0)
                    if y + 1 < bh:
                        ns += np.float32(abs(q[r0 + y + 1, c0 + x]))
                        nc += np.float32(1.0)
                    if x > 0:
                        ns += np.float32(abs(q[r0 + y, c0 + x - 1]))
                        nc += np.float32(1.0)
                    if x + 1 < bw:
                        ns += np.float32(abs(q[r0 + y, c0 + x + 1]))
                        nc += np.float32(1.0)
                    act += np.float32(2.0) * ns / (nc if nc > np.float32(1.0) else np.float32(1.0))
                if wsum:
                    act = act * wscale
                if not contexts or act <= np.float32(0.0):
                    c = 0
                else:  # the class below the act's 1/8-octave bucket, plus the threshold inside it
                    fbits[0] = act
                    key = np.int64(ibits[0]) >> 20
                    c = cls_lo[key] + (1 if act >= thr_in[key] else 0)
                cls[i] = c
                if mode != 2:
                    v = np.int64(q[r0 + y, c0 + x])
                    vals[i] = v
                    cc = _bitlen(v if v > 0 else -v)
                    if cc >= NCAT:
                        return np.inf, buf[:0].copy(), ERR_CATEGORY
                    cat[i] = cc
            _class_probs(hist[ph], pri, p)
            bb, buf, E, D = _code_values(mode, vals, cls, cat, n, p, cdf, E, buf, D, words, order, cnt)
            bits += bb
            if mode == 2:
                f = deq[b]
                for i in range(n):
                    v = vals[i]
                    if v != 0:
                        q[r0 + ys[i], c0 + xs[i]] = v
                        fv = np.float32(v)
                        sg = np.float32(1.0) if v > 0 else np.float32(-1.0)
                        out[r0 + ys[i], c0 + xs[i]] = (fv + sg * _RECON) * f
            for i in range(n):
                hist[ph, cls[i], cat[i]] += 1.0
    if mode == 1:
        buf, nw = rc.seal(E, buf)
        return bits, buf[:nw].copy(), err
    if mode == 2:
        if D[4] != 0 or not rc.dec_exhausted(D, words):
            err = ERR_DATA
    return bits, buf[:0].copy(), err
