"""Second level: wavelet coding of the relighting maps (paper §6).

Each relighting map is a float image; its three channels are turned into YUV
(:data:`srbf.codec.YUV_MATRIX`) and each channel plane is coded on its own, so a
chunk of the file is one (map, channel) and can be decoded alone.

Transform
    A multi-level 2-D CDF 9/7 wavelet by lifting (the JPEG 2000 irreversible filter)
    with whole-sample symmetric extension at the borders: critically sampled like
    pywt's ``periodization`` mode, but without its wrap-around at the edges (and,
    unlike pywt's other modes, without extra coefficients).  Coefficients sit in the
    usual Mallat layout, so a plane of H×W gives H×W coefficients.

Quantization
    Dead-zone scalar quantization ``q = sign(c)·⌊|c|/Δ_s⌋`` with ``Δ_s = Δ / g_s``,
    ``g_s`` the L2 norm of subband s's synthesis functions, so one Δ gives the same
    image-domain error per coefficient in every subband.  Reconstruction at
    ``(|q| + 0.375)·Δ_s``.  The coarsest LL band is quantized uniformly and coded by
    DPCM (differences along rows, then down the first column).

Entropy coding (range coder from ``constriction``; the stored bytes are its output)
    Subbands are coded coarse to fine; each in two checkerboard phases.  A
    coefficient's *context activity* is a weighted mean of already-coded magnitudes:
    its parent (same orientation, next coarser level), the sibling subbands of its
    level coded before it, and — in the second phase — its four neighbours from the
    first.  As in EPWIC, a coefficient's magnitude is then coded with a model chosen
    by that context: activities are binned into classes, and each class's model is a
    geometric distribution (what a Laplacian becomes under dead-zone quantization)
    whose mean is *learned backwards* from the magnitudes already coded in that class
    — so no model parameters are sent.  Magnitudes ≥ 15 escape to an Exp-Golomb
    code; signs are sent as raw bits.  Within a phase, every symbol's model is known
    before any of them is decoded, so decoding is vectorized: the coefficients of a
    phase are grouped by class and each group is decoded with one call.

Chunk payload: ``u8 flags, f32 Δ, f16 LL mean |residual|`` then the range coder's
32-bit words.  ``flags & 1``: the plane is all zero (nothing else follows).
"""
from __future__ import annotations

import math
import struct
import time
from functools import lru_cache

import numpy as np

from ._errors import FormatError, SrbfError

__all__ = [
    "fwd97",
    "inv97",
    "subbands",
    "subband_gains",
    "default_levels",
    "encode_planes",
    "decode_planes",
    "estimate_bytes",
    "encode_maps_to_rate",
    "decode_maps",
]

# CDF 9/7 lifting constants (JPEG 2000 irreversible transform)
_A1 = -1.586134342059924
_A2 = -0.052980118572961
_A3 = 0.882911075530934
_A4 = 0.443506852043971
_K = 1.149604398860241

_RECON = 0.375  # reconstruction offset inside a dead-zone bin
_NCLASS = 14
_PRIOR_MASS = 8.0
_CODEC_VERSION = 1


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


def fwd97(x, levels: int) -> np.ndarray:
    """Forward 2-D CDF 9/7 transform of planes ``(..., H, W)`` (Mallat layout, same shape)."""

    def one(c):
        H, W = c.shape[-2:]
        hs, ws = _sizes(H, levels), _sizes(W, levels)
        for j in range(levels):
            h, w = hs[j], ws[j]
            c[..., :h, :w] = _analysis(_analysis(c[..., :h, :w], -1), -2)

    return _planes_apply(one, x)


def inv97(c, levels: int) -> np.ndarray:
    """Inverse of :func:`fwd97`."""

    def one(x):
        H, W = x.shape[-2:]
        hs, ws = _sizes(H, levels), _sizes(W, levels)
        for j in reversed(range(levels)):
            h, w = hs[j], ws[j]
            x[..., :h, :w] = _synthesis(_synthesis(x[..., :h, :w], -2), -1)

    return _planes_apply(one, c)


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
def _gains1d(n: int, levels: int):
    """Synthesis L2 gains along one axis: ``{(level, 'L'|'H'): gain}``."""
    ns = _sizes(n, levels)
    out = {}
    for j in range(1, levels + 1):
        for band in ("L", "H"):
            if band == "L" and j != levels:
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
def subband_gains(h: int, w: int, levels: int):
    """``{(name, level): g}``: L2 norm of one synthesis function of each subband."""
    gr, gc = _gains1d(h, levels), _gains1d(w, levels)
    out = {}
    for name, j, _, _ in subbands(h, w, levels):
        rb = "L" if name in ("LL", "LH") else "H"
        cb = "L" if name in ("LL", "HL") else "H"
        out[(name, j)] = gr.get((j, rb), 1.0) * gc.get((j, cb), 1.0)
    return out


# --------------------------------------------------------------------------------------
# models
_NCAT = 25  # magnitude categories: 0 -> 0, c >= 1 -> |q| in [2^(c-1), 2^c - 1]
_LOW = 16  # mantissa+sign bits sent as one uniform symbol of at most 2^16 values (the rest in a second)
_CLS_LO, _CLS_HI = 0.06, 3000.0


def _classes(act: np.ndarray) -> np.ndarray:
    """Context class of activities: 0 for exactly zero, 1 below 0.06, then log-spaced bins."""
    a = np.asarray(act, np.float32)
    step = (_NCLASS - 2) / math.log(_CLS_HI / _CLS_LO)
    c = np.floor(np.log(np.maximum(a, 1e-30) * (1.0 / _CLS_LO)) * step).astype(np.int16) + 2
    c = np.clip(c, 1, _NCLASS - 1)
    c[a <= 0] = 0
    return c


@lru_cache(maxsize=None)
def _class_centres():
    ratio = (_CLS_HI / _CLS_LO) ** (1.0 / (_NCLASS - 2))
    c = np.empty(_NCLASS)
    c[0], c[1] = 0.0, 0.03
    c[2:] = _CLS_LO * ratio ** (np.arange(_NCLASS - 2) + 0.5)
    return c


def _categories(m: np.ndarray) -> np.ndarray:
    """Magnitude category: 0 for 0, else the bit length of |q|."""
    m = np.asarray(m, np.int64)
    out = np.zeros(m.shape, np.int16)
    nz = m > 0
    out[nz] = (np.floor(np.log2(m[nz].astype(np.float64))) + 1).astype(np.int16)
    return out


@lru_cache(maxsize=4096)
def _geo_cat_probs(key: int) -> np.ndarray:
    """Category probabilities of a geometric magnitude with mean ``key/4096``."""
    mean = min(max(key / 4096.0, 1e-4), 1e7)
    p = mean / (1.0 + mean)
    lo = np.concatenate([[0], 2 ** np.arange(_NCAT - 1)]).astype(np.float64)  # first |q| of each category
    hi = np.concatenate([[0], 2 ** np.arange(1, _NCAT) - 1]).astype(np.float64)
    with np.errstate(under="ignore"):
        pr = np.exp(lo * np.log(p)) - np.exp((hi + 1) * np.log(p))  # P(lo <= |q| <= hi)
    pr = np.maximum(pr, 1e-9)
    return pr / pr.sum()


def _model_key(mean: float) -> int:
    # quantize a mean on a log scale so prior tables can be cached
    m = min(max(float(mean), 1e-4), 1e7)
    return int(round(4096.0 * float(np.exp(np.round(np.log(m) * 8) / 8))))


def _prior_mean(a):
    # a-priori E|q| given the context activity (used until a class has statistics)
    return 0.02 + 0.8 * np.asarray(a)


@lru_cache(maxsize=None)
def _class_priors():
    return np.stack([_geo_cat_probs(_model_key(_prior_mean(c))) for c in _class_centres()])


# --------------------------------------------------------------------------------------
# the coding walk, shared by encoder, decoder and rate estimation
class _CostSink:
    """Adds up ideal code lengths (bits) per plane."""

    decoding = False

    def __init__(self, n):
        self.bits = np.zeros(n)

    def code(self, i, probs, sym):
        self.bits[i] += float(-np.log2(probs[sym]).sum())
        return sym

    def uniform(self, i, size, sym):
        self.bits[i] += len(sym) * math.log2(size)
        return sym


class _EncodeSink:
    decoding = False

    def __init__(self, n):
        import constriction

        self.m = constriction.stream.model
        self.enc = [constriction.stream.queue.RangeEncoder() for _ in range(n)]

    def code(self, i, probs, sym):
        self.enc[i].encode(np.ascontiguousarray(sym, dtype=np.int32), self.m.Categorical(probs, perfect=False))
        return sym

    def uniform(self, i, size, sym):
        self.enc[i].encode(np.ascontiguousarray(sym, dtype=np.int32), self.m.Uniform(int(size)))
        return sym


class _DecodeSink:
    decoding = True

    def __init__(self, words):
        import constriction

        self.m = constriction.stream.model
        self.dec = [constriction.stream.queue.RangeDecoder(w) for w in words]

    def code(self, i, probs, n):
        return np.asarray(self.dec[i].decode(self.m.Categorical(probs, perfect=False), int(n)), dtype=np.int64)

    def uniform(self, i, size, n):
        return np.asarray(self.dec[i].decode(self.m.Uniform(int(size)), int(n)), dtype=np.int64)


def _groups(keys: np.ndarray, nkeys: int):
    """Stable grouping of int keys: (order, bounds) with group g at order[bounds[g]:bounds[g+1]]."""
    if nkeys < 32767:
        keys = keys.astype(np.int16)  # numpy radix-sorts 16-bit keys
    order = np.argsort(keys, kind="stable")
    bounds = np.searchsorted(keys[order], np.arange(nkeys + 1))
    return order, bounds


def _code_values(sink, plane, cls, probs, vals):
    """Code signed integers: category with the (plane, class) model, then sign+mantissa bits.

    plane, cls : (n,) int — stream and context class of each value (in coding order)
    probs : (N, NCLASS, NCAT) category probabilities per stream and class
    vals : (n,) int64 values (encoding) or None (decoding)
    Returns (values (n,) int64, categories (n,) int16).
    """
    n = plane.size
    dec = sink.decoding
    keys = plane.astype(np.int32) * _NCLASS + cls
    order, bounds = _groups(keys, probs.shape[0] * _NCLASS)
    cat = np.empty(n, np.int16)
    if not dec:
        cat_in = _categories(np.abs(vals))
    for g in np.flatnonzero(bounds[1:] > bounds[:-1]):
        a, b = bounds[g], bounds[g + 1]
        sel = order[a:b]
        pr = probs[g // _NCLASS, g % _NCLASS]
        cat[sel] = sink.code(g // _NCLASS, pr, b - a) if dec else sink.code(g // _NCLASS, pr, cat_in[sel])
    # sign and the bits below the leading one: one uniform symbol per value (two above 2^16)
    nz = np.flatnonzero(cat > 0)
    out = np.zeros(n, np.int64)
    if nz.size:
        c = cat[nz].astype(np.int64)
        k2 = plane[nz].astype(np.int32) * _NCAT + c
        o2, b2 = _groups(k2, probs.shape[0] * _NCAT)
        if not dec:
            v = vals[nz]
            low = ((np.abs(v) - (np.int64(1) << (c - 1))) << 1) | (v < 0)  # mantissa, then the sign in bit 0
        else:
            low = np.zeros(nz.size, np.int64)
        for g in np.flatnonzero(b2[1:] > b2[:-1]):
            a, b = b2[g], b2[g + 1]
            sel = o2[a:b]
            pl, cc = g // _NCAT, g % _NCAT
            nb = int(cc)  # cc-1 mantissa bits + 1 sign bit
            nlo = min(nb, _LOW)
            if dec:
                x = sink.uniform(pl, 1 << nlo, b - a)
                if nb > nlo:
                    x = x | (sink.uniform(pl, 1 << (nb - nlo), b - a) << nlo)
                low[sel] = x
            else:
                x = low[sel]
                sink.uniform(pl, 1 << nlo, x & ((1 << nlo) - 1))
                if nb > nlo:
                    sink.uniform(pl, 1 << (nb - nlo), x >> nlo)
        if dec:
            mag = (np.int64(1) << (c - 1)) + (low >> 1)
            out[nz] = np.where(low & 1, -mag, mag)
        else:
            out[nz] = vals[nz]
    return out, cat


def _walk(q, sink, ll_means, levels, contexts: bool = True, out=None, steps=None, gains=None):
    """Code (or, with a decoding sink, decode into) integer planes ``q (N, H, W)``.

    Order: per plane a 'band is non-zero' flag before each band; the LL band (DPCM);
    then detail bands coarse to fine (LH, HL, HH), each in two checkerboard phases.
    Class statistics adapt after every phase from what has been coded.
    Decoding writes dequantized coefficients into ``out`` (steps per plane, subband
    gains) instead of integers into ``q``.
    """
    dec = sink.decoding
    N, H, W = q.shape if q is not None else out.shape
    bands = subbands(H, W, levels)
    hist = np.zeros((N, 2, _NCLASS, _NCAT))
    absq = np.zeros((N, H, W), np.float32) if dec else np.abs(q).astype(np.float32)
    pri = _class_priors()

    def band_flags(rs, cs):
        if dec:
            return np.array([sink.uniform(i, 2, 1)[0] for i in range(N)], bool)
        f = np.any(q[:, rs, cs].reshape(N, -1) != 0, axis=1)
        for i in range(N):
            sink.uniform(i, 2, np.array([int(f[i])]))
        return f

    # LL band: DPCM residuals (rows, then the first column), one model per plane
    _, _, rs, cs = bands[0]
    live = np.flatnonzero(band_flags(rs, cs))
    if live.size:
        hh, ww = rs.stop - rs.start, cs.stop - cs.start
        probs = np.stack([np.tile(_geo_cat_probs(_model_key(max(float(ll_means[i]), 1e-3))), (_NCLASS, 1)) for i in live])
        plane = np.repeat(np.arange(live.size), hh * ww)
        cls = np.zeros(plane.size, np.int16)
        if dec:
            res, _ = _code_values(_SubSink(sink, live), plane, cls, probs, None)
            res = res.reshape(live.size, hh, ww)
            ll = res.copy()
            ll[:, :, 0] = np.cumsum(res[:, :, 0], axis=1)
            ll = np.cumsum(ll, axis=2)
            out[live, rs, cs] = ll.astype(np.float32) * (steps[live] / gains[("LL", levels)]).astype(np.float32)[:, None, None]
        else:
            ll = q[live, rs, cs]
            res = ll.copy()
            res[:, :, 1:] = ll[:, :, 1:] - ll[:, :, :-1]
            res[:, 1:, 0] = ll[:, 1:, 0] - ll[:, :-1, 0]
            _code_values(_SubSink(sink, live), plane, cls, probs, res.reshape(-1).astype(np.int64))

    done = {}
    blk_stats = np.zeros((N, 4, 2))  # block-flag counts per plane and context (parent?, sibling?)
    for bi, (name, j, rs, cs) in enumerate(bands[1:]):
        bh, bw = rs.stop - rs.start, cs.stop - cs.start
        if bh == 0 or bw == 0:
            continue
        live = np.flatnonzero(band_flags(rs, cs))
        done_prev = dict(done)
        done[(name, j)] = (rs, cs)
        if not live.size:
            continue
        sub = _SubSink(sink, live)
        nL = live.size
        par_band = done_prev.get((name, j + 1))
        sib_bands = [done_prev[(o, j)] for o in ("LH", "HL") if o != name and (o, j) in done_prev]
        # 1. block significance flags (8x8), context: parent region and sibling block non-zero
        nby, nbx = -(-bh // _B), -(-bw // _B)
        ctx = np.zeros((nL, nby, nbx), np.int64)
        if par_band is not None:
            prs, pcs = par_band
            pa = _block_any(absq[live, prs, pcs], _B // 2, nby, nbx)
            ctx += pa
        if sib_bands:
            srs, scs = sib_bands[-1]
            sa = _block_any(absq[live, srs, scs], _B, nby, nbx)
            ctx += 2 * sa
        plane_b = np.repeat(np.arange(nL), nby * nbx)
        ctx_f = ctx.reshape(-1)
        st = blk_stats[live]  # (nL, 4, 2)
        fprobs = (st + 0.5) / (st.sum(axis=2, keepdims=True) + 1.0)
        if dec:
            flags = _code_flags(sub, plane_b, ctx_f, fprobs, None)
        else:
            flags = _block_any(absq[live, rs, cs], _B, nby, nbx).reshape(-1)
            _code_flags(sub, plane_b, ctx_f, fprobs, flags)
        np.add.at(blk_stats, (live[plane_b], ctx_f, flags.astype(np.int64)), 1.0)
        sig = np.flatnonzero(flags)  # significant blocks, in (plane, by, bx) order
        spl, rem = np.divmod(sig, nby * nbx)
        sby, sbx = np.divmod(rem, nbx)
        # 2. coefficients inside significant blocks, in two checkerboard phases
        for ph in (0, 1):
            oy, ox = _PHASE_OFFSETS[ph]
            ys = (sby[:, None] * _B + oy[None, :]).reshape(-1)
            xs = (sbx[:, None] * _B + ox[None, :]).reshape(-1)
            pl = np.repeat(spl, oy.size)
            inside = (ys < bh) & (xs < bw)
            if not inside.all():
                ys, xs, pl = ys[inside], xs[inside], pl[inside]
            if pl.size == 0:
                continue
            gpl = live[pl]
            act = np.zeros(pl.size, np.float32)
            wsum = 0.0
            if par_band is not None:
                prs, pcs = par_band
                ph_, pw_ = prs.stop - prs.start, pcs.stop - pcs.start
                act += 2.0 * absq[gpl, prs.start + np.minimum(ys // 2, ph_ - 1), pcs.start + np.minimum(xs // 2, pw_ - 1)]
                wsum += 2.0
            if sib_bands:
                for srs, scs in sib_bands:
                    sh_, sw_ = srs.stop - srs.start, scs.stop - scs.start
                    act += absq[gpl, srs.start + np.minimum(ys, sh_ - 1), scs.start + np.minimum(xs, sw_ - 1)] / len(sib_bands)
                wsum += 1.0
            if ph == 1:
                nsum = np.zeros(pl.size, np.float32)
                ncnt = np.zeros(pl.size, np.float32)
                for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    y2, x2 = ys + dy, xs + dx
                    ok = (y2 >= 0) & (y2 < bh) & (x2 >= 0) & (x2 < bw)
                    nsum += np.where(ok, absq[gpl, rs.start + np.clip(y2, 0, bh - 1), cs.start + np.clip(x2, 0, bw - 1)], 0.0)
                    ncnt += ok
                act += 2.0 * nsum / np.maximum(ncnt, 1.0)
                wsum += 2.0
            if wsum:
                act *= 1.0 / wsum
            if not contexts:
                act[:] = 0.0
            cls = _classes(act)
            h = hist[live, ph]
            probs = (h + _PRIOR_MASS * pri[None]) / (h.sum(axis=2, keepdims=True) + _PRIOR_MASS)
            probs = np.maximum(probs, 1e-7)
            probs /= probs.sum(axis=2, keepdims=True)
            gy, gx = rs.start + ys, cs.start + xs
            if dec:
                vals, cat = _code_values(sub, pl, cls, probs, None)
                nz = np.flatnonzero(vals)
                v = vals[nz].astype(np.float32)
                absq[gpl[nz], gy[nz], gx[nz]] = np.abs(v)
                out[gpl[nz], gy[nz], gx[nz]] = (v + np.sign(v) * np.float32(_RECON)) * (steps[gpl[nz]] / np.float32(gains[(name, j)]))
            else:
                vals = q[gpl, gy, gx].astype(np.int64)
                _, cat = _code_values(sub, pl, cls, probs, vals)
            idx = (pl.astype(np.int64) * _NCLASS + cls.astype(np.int64)) * _NCAT + cat
            hist[live, ph] += np.bincount(idx, minlength=nL * _NCLASS * _NCAT).reshape(nL, _NCLASS, _NCAT)
    return q


_B = 8  # block size of the significance flags
_PHASE_OFFSETS = [tuple(a.ravel() for a in np.nonzero((np.add.outer(np.arange(_B), np.arange(_B)) % 2) == ph)) for ph in (0, 1)]


def _block_any(a: np.ndarray, b: int, nby: int, nbx: int) -> np.ndarray:
    """(n, nby, nbx) int: does each b×b block of ``a (n, h, w)`` hold a non-zero (cropped/padded)?"""
    n, h, w = a.shape
    out = np.zeros((n, nby * b, nbx * b), bool)
    hh, ww = min(h, nby * b), min(w, nbx * b)
    out[:, :hh, :ww] = a[:, :hh, :ww] != 0
    return out.reshape(n, nby, b, nbx, b).any(axis=(2, 4)).astype(np.int64)


def _code_flags(sink, plane, ctx, probs, flags):
    """Binary flags grouped by (plane, context) with probabilities ``probs (N, 4, 2)``."""
    keys = plane.astype(np.int32) * 4 + ctx
    order, bounds = _groups(keys, probs.shape[0] * 4)
    out = np.zeros(plane.size, np.int64) if flags is None else flags
    for g in np.flatnonzero(bounds[1:] > bounds[:-1]):
        a, b = bounds[g], bounds[g + 1]
        sel = order[a:b]
        pr = probs[g // 4, g % 4]
        pr = np.maximum(pr, 1e-6) / np.maximum(pr, 1e-6).sum()
        if sink.decoding:
            out[sel] = sink.code(g // 4, pr, b - a)
        else:
            sink.code(g // 4, pr, flags[sel])
    return out


class _SubSink:
    """A view of a sink restricted to the planes ``live`` (indices renumbered 0..len-1)."""

    def __init__(self, sink, live):
        self.s = sink
        self.live = live
        self.decoding = sink.decoding

    def code(self, i, probs, x):
        return self.s.code(int(self.live[i]), probs, x)

    def uniform(self, i, size, x):
        return self.s.uniform(int(self.live[i]), size, x)


# --------------------------------------------------------------------------------------
# quantization
def _quantize(coef, steps, gains, levels):
    """Integer planes from coefficients ``(N, H, W)`` with per-plane base steps ``(N,)``."""
    N, H, W = coef.shape
    q = np.zeros((N, H, W), np.int64)
    for name, j, rs, cs in subbands(H, W, levels):
        inv = (gains[(name, j)] / np.asarray(steps, np.float64))[:, None, None].astype(np.float32)
        band = coef[:, rs, cs] * inv
        if name == "LL":
            q[:, rs, cs] = np.rint(band)
        else:
            q[:, rs, cs] = np.trunc(band)  # sign(c) * floor(|c| / step): the dead zone
    return q


def _dequantize(q, steps, gains, levels):
    """Coefficients from integer planes; only the non-zero entries are touched."""
    N, H, W = q.shape
    c = np.zeros((N, H, W), np.float32)
    step_map = np.zeros((H, W), np.float32)  # 1/g per position, times the plane's step below
    recon = np.full((H, W), np.float32(_RECON))
    for name, j, rs, cs in subbands(H, W, levels):
        step_map[rs, cs] = 1.0 / gains[(name, j)]
        if name == "LL":
            recon[rs, cs] = 0.0
    n, y, x = np.nonzero(q)
    v = q[n, y, x].astype(np.float32)
    c[n, y, x] = (v + np.sign(v) * recon[y, x]) * step_map[y, x] * np.asarray(steps, np.float32)[n]
    return c


def _ll_means(q, levels):
    N, H, W = q.shape
    _, _, rs, cs = subbands(H, W, levels)[0]
    ll = q[:, rs, cs]
    res = ll.copy()
    res[:, :, 1:] = ll[:, :, 1:] - ll[:, :, :-1]
    res[:, 1:, 0] = ll[:, 1:, 0] - ll[:, :-1, 0]
    m = np.abs(res).reshape(N, -1).mean(axis=1)
    # what the f16 payload field will hold
    return np.maximum(np.float16(np.minimum(m, 60000)).astype(np.float64), 1e-3)


_PAY = struct.Struct("<Bfe")


def estimate_bytes(coef, steps, levels, contexts: bool = True) -> np.ndarray:
    """Ideal code length in bytes per plane (payload header included) for base steps ``(N,)``.

    ``contexts=False`` codes every coefficient with its phase's single adaptive model
    (no neighbour/parent context): the baseline the context modelling is measured against.
    """
    N, H, W = coef.shape
    gains = subband_gains(H, W, levels)
    steps = np.asarray(steps, np.float64)
    q = _quantize(coef, steps, gains, levels)
    zero = ~np.any(q.reshape(N, -1), axis=1)
    sink = _CostSink(N)
    _walk(q, sink, _ll_means(q, levels), levels, contexts=contexts)
    b = _PAY.size + np.ceil(sink.bits / 32.0) * 4
    return np.where(zero, 1.0, b)


def encode_planes(coef, steps, levels) -> list:
    """Chunk payloads (bytes) for coefficient planes ``(N, H, W)`` at base steps ``(N,)``."""
    N, H, W = coef.shape
    gains = subband_gains(H, W, levels)
    steps = np.asarray(steps, np.float64)
    q = _quantize(coef, steps, gains, levels)
    zero = ~np.any(q.reshape(N, -1), axis=1)
    llm = _ll_means(q, levels)
    sink = _EncodeSink(N)
    _walk(q, sink, llm, levels)
    out = []
    for i in range(N):
        if zero[i]:
            out.append(bytes([1]))
            continue
        words = sink.enc[i].get_compressed()
        out.append(_PAY.pack(0, float(steps[i]), float(llm[i])) + np.asarray(words, "<u4").tobytes())
    return out


def decode_planes(payloads, H, W, levels) -> np.ndarray:
    """Coefficient planes ``(N, H, W)`` float32 back from chunk payloads (vectorized decode)."""
    N = len(payloads)
    steps = np.zeros(N)
    llm = np.ones(N)
    words = []
    zero = np.zeros(N, bool)
    for i, p in enumerate(payloads):
        if len(p) >= 1 and p[0] == 1 and len(p) == 1:
            zero[i] = True
            words.append(np.zeros(0, np.uint32))
            continue
        if len(p) < _PAY.size or (len(p) - _PAY.size) % 4:
            raise FormatError("wavelet chunk has a bad length")
        flags, st, m = _PAY.unpack_from(p)
        if flags != 0 or not (np.isfinite(st) and st > 0) or not (np.isfinite(m) and m >= 0):
            raise FormatError("wavelet chunk header is invalid")
        steps[i], llm[i] = st, max(float(m), 1e-3)
        words.append(np.frombuffer(p, "<u4", offset=_PAY.size).copy())
    out = np.zeros((N, H, W), np.float32)
    live = np.flatnonzero(~zero)
    if live.size:
        sink = _DecodeSink([words[i] for i in live])
        ol = np.zeros((live.size, H, W), np.float32) if live.size != N else out
        _walk(None, sink, llm[live], levels, out=ol, steps=steps[live].astype(np.float32), gains=subband_gains(H, W, levels))
        if ol is not out:
            out[live] = ol
    return out


# --------------------------------------------------------------------------------------
# maps <-> file
def _to_yuv(maps, matrix):
    return np.einsum("ij,khwj->kihw", np.asarray(matrix, np.float32), maps.astype(np.float32))


def _from_yuv(planes, matrix):
    inv = np.linalg.inv(np.asarray(matrix, np.float64)).astype(np.float32)
    return np.einsum("ij,kjhw->khwi", inv, planes)


class _Estimator:
    """``estimate_bytes`` of (a subset of) the planes ``coef (N, H, W)``, shared out over
    forked worker processes when the planes are large enough to pay for it.

    Each plane's code length depends on that plane alone (its models adapt per plane),
    so splitting the planes between processes gives exactly the serial figures; the
    cost walk is Python-bound, which is why threads would not help.  Use as a context
    manager (the pool lives until ``__exit__``); ``est(steps, idx)`` returns bytes per
    plane of ``coef[idx]`` (all planes when ``idx`` is None).
    """

    def __init__(self, coef, levels, processes: int | None = None):
        self.coef, self.levels = coef, int(levels)
        N = coef.shape[0]
        self.nproc = max(1, min(int(rate_processes(*coef.shape) if processes is None else processes), 8, N))
        self.pool = None

    def __enter__(self):
        if self.nproc > 1:
            import multiprocessing as mp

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


_EST_COEF = None


def _worker_count(n_jobs: int, pixels: int) -> int:
    """Processes for ``n_jobs`` independent jobs over ``pixels`` in all: one per core (at
    most 8 and ``n_jobs``), or 1 when the work is too small to pay for forking."""
    import os as _os

    if pixels < _PROCESS_MIN_PIXELS or n_jobs < 4 or not _fork_ok():
        return 1
    return max(1, min(_os.cpu_count() or 1, 8, n_jobs))


def rate_processes(n_planes: int, height: int, width: int) -> int:
    """How many processes the rate search uses by default for these planes."""
    return _worker_count(n_planes, n_planes * height * width)


def _est_job(args):
    idx, steps = args
    coef, levels = _EST_COEF
    return estimate_bytes(coef[idx], steps, levels)


def _search_steps(est, targets, idx=None, iters: int = 18, rtol: float = 0.004):
    """Base steps for the planes ``idx`` of ``est`` (an ``_Estimator``; all planes when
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


def _allocation(maps_yuv, split, k, allocation):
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


def _chroma_floor_steps(est, targets, steps, iters: int = 3):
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
        s[:, 0] = _search_steps(est, ty, yi)
        s[:, 1:] = np.maximum(uv_star, s[:, :1])
    return s.reshape(-1)


def encode_maps_to_rate(maps, header, path, *, bpp, n_images, allocation="equal", split=(2, 1, 1), levels=None, max_rounds=4, tol=0.01,
                        chroma_floor: bool = True, processes: int | None = None):
    """Code ``maps (k, H, W, 3)`` so the whole file is ``bpp`` (±``tol``); writes ``path``.

    Bytes are split Y:U:V by ``split`` (the paper's 2:1:1) and equally between maps
    (or by ``allocation='variance'``).  With ``chroma_floor`` (default) a chroma
    channel is never quantized more finely than its map's luma: on the near-grey maps of
    most scenes a strict 2:1:1 split spends half the bytes on chroma at steps 5–10×
    finer than luma; those bytes go to luma instead.  The rate search's cost walks run
    in ``processes`` forked workers (default: one per core for large inputs, 1 below
    that); the file is the same byte for byte whatever the count.

    Returns ``(file_bytes, info)``.
    """
    from .container import write_file

    t0 = time.perf_counter()
    k, H, W, _ = maps.shape
    L = default_levels(H, W) if levels is None else int(levels)
    if not (1 <= L <= 12):
        raise SrbfError(f"wavelet levels must be in 1..12, got {levels}")
    header = dict(header)
    header["codec"] = {"name": "wavelet-v1", "version": _CODEC_VERSION, "wavelet": "cdf97-lifting-symmetric", "levels": L,
                       "quantizer": "deadzone", "recon_offset": _RECON, "entropy": "range-coder (constriction), backward-adaptive context classes",
                       "allocation": allocation, "target_bpp": bpp, "split": list(split), "chroma_floor": bool(chroma_floor)}
    planes = _to_yuv(maps, header["colour"]["matrix"])  # (k, 3, H, W)
    coef = fwd97(planes.reshape(k * 3, H, W), L)
    target_total = bpp * n_images * W * H / 8.0
    # the header and table are fixed: measure them with empty chunks of the right count
    import tempfile, os as _os

    fd, tmp = tempfile.mkstemp(suffix=".srbf")
    _os.close(fd)
    try:
        overhead = write_file(tmp, header, [(i, c, 2, b"") for i in range(k) for c in range(3)])
    finally:
        _os.unlink(tmp)
    payload = target_total - overhead
    if payload < 3 * k * 8:
        raise SrbfError(f"--bpp {bpp} is too low for this file: its header and chunk table alone take {overhead} bytes "
                        f"({overhead * 8.0 / (n_images * W * H):.4f} bpp)")
    share = _allocation(planes, split, k, allocation).reshape(-1)
    scale = 1.0
    rounds = []
    with _Estimator(coef, L, processes=processes) as est:
        for r in range(max_rounds):
            targets = np.maximum(share * payload * scale, 1.0)
            steps = _search_steps(est, targets)
            if chroma_floor:
                steps = _chroma_floor_steps(est, targets, steps)
            chunks = encode_planes(coef, steps, L)
            total = overhead + sum(len(c) for c in chunks)
            rounds.append({"round": r, "file_bytes": total, "target_bytes": target_total})
            if abs(total - target_total) <= tol * target_total:
                break
            scale *= (target_total - overhead) / max(total - overhead, 1.0)
    nbytes = write_file(path, header, [(i // 3, i % 3, 2, c) for i, c in enumerate(chunks)])
    info = {"levels": L, "rounds": rounds, "steps": steps.tolist(), "overhead_bytes": overhead, "target_bytes": target_total,
            "seconds": time.perf_counter() - t0}
    return nbytes, info


def decode_maps(data: dict, idx, header, path) -> np.ndarray:
    """RGB maps ``(len(idx), H, W, 3)`` from wavelet chunks ``{(map, channel): bytes}``."""
    H, W = int(header["height"]), int(header["width"])
    try:
        L = int(header["codec"]["levels"])
        matrix = np.asarray(header["colour"]["matrix"], np.float64)
        if header["codec"].get("version", 1) != _CODEC_VERSION:
            raise FormatError(f"{path}: wavelet codec version {header['codec'].get('version')} is not supported")
        if not (1 <= L <= 12) or matrix.shape != (3, 3) or abs(np.linalg.det(matrix)) < 1e-9:
            raise ValueError("bad codec parameters")
    except FormatError:
        raise
    except Exception as e:
        raise FormatError(f"{path}: wavelet codec parameters in the header are invalid ({e})") from None
    n = len(idx)
    out = np.empty((n, H, W, 3), np.float32)
    payloads = [[data[(i, c)] for c in range(3)] for i in idx]
    nproc = _worker_count(n, H * W * n)
    try:
        if nproc > 1:
            _decode_in_processes(payloads, H, W, L, matrix, out, nproc)
        else:
            for j in range(n):
                out[j] = _decode_one_map(payloads[j], H, W, L, matrix)
    except FormatError as e:
        raise FormatError(f"{path}: {e}") from None
    except Exception as e:  # garbage that passed the checksum cannot happen by accident; never crash
        raise FormatError(f"{path}: wavelet data does not decode ({type(e).__name__})") from None
    return out


_PROCESS_MIN_PIXELS = 1 << 21  # below this many map pixels, forking workers costs more than it saves


def _decode_one_map(pl3, H, W, L, matrix) -> np.ndarray:
    coef = decode_planes(pl3, H, W, L)
    return _from_yuv(inv97(coef, L).reshape(1, 3, H, W), matrix)[0].astype(np.float32)


def _fork_ok() -> bool:
    import multiprocessing as mp

    return "fork" in mp.get_all_start_methods()


def _proc_job(args):
    name, shape, rows, payloads, H, W, L, matrix = args
    from multiprocessing import shared_memory

    shm = shared_memory.SharedMemory(name=name)
    try:
        arr = np.ndarray(shape, np.float32, buffer=shm.buf)
        for r, pl3 in zip(rows, payloads):
            arr[r] = _decode_one_map(pl3, H, W, L, matrix)
    finally:
        del arr
        shm.close()
    return True


def _decode_in_processes(payloads, H, W, L, matrix, out, nproc):
    """Decode maps in forked worker processes (the walk is Python-bound: threads contend
    for the GIL), writing straight into shared memory."""
    import multiprocessing as mp
    from multiprocessing import shared_memory

    shm = shared_memory.SharedMemory(create=True, size=out.nbytes)
    try:
        n = len(payloads)
        parts = [list(range(t, n, nproc)) for t in range(nproc)]
        jobs = [(shm.name, out.shape, rows, [payloads[r] for r in rows], H, W, L, matrix) for rows in parts if rows]
        ctx = mp.get_context("fork")
        with ctx.Pool(len(jobs)) as pool:
            pool.map(_proc_job, jobs)
        out[...] = np.ndarray(out.shape, np.float32, buffer=shm.buf)
    finally:
        shm.close()
        shm.unlink()

