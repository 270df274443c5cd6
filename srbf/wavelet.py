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
_NCLASS = 20
_PRIOR_MASS = 8.0
_CODEC_VERSION = 1


# --------------------------------------------------------------------------------------
# transform
def _fwd1(x: np.ndarray) -> np.ndarray:
    """One 9/7 analysis step along the last axis: returns [low | high]."""
    n = x.shape[-1]
    if n < 2:
        return x.copy()
    s = x[..., 0::2].copy()
    d = x[..., 1::2].copy()
    ns, nd = s.shape[-1], d.shape[-1]

    def pred(c):
        nxt = s[..., 1 : nd + 1] if ns > nd else np.concatenate([s[..., 1:], s[..., -1:]], axis=-1)
        d[...] += c * (s[..., :nd] + nxt)

    def upd(c):
        prev = np.concatenate([d[..., :1], d[..., : ns - 1]], axis=-1) if ns > 1 else d[..., :1]
        cur = d if ns == nd else np.concatenate([d, d[..., -1:]], axis=-1)
        s[...] += c * (prev + cur)

    pred(_A1)
    upd(_A2)
    pred(_A3)
    upd(_A4)
    s *= _K
    d *= 1.0 / _K
    return np.concatenate([s, d], axis=-1)


def _inv1(y: np.ndarray) -> np.ndarray:
    n = y.shape[-1]
    if n < 2:
        return y.copy()
    ns = (n + 1) // 2
    nd = n - ns
    s = y[..., :ns] * (1.0 / _K)
    d = y[..., ns:] * _K

    def pred(c):
        nxt = s[..., 1 : nd + 1] if ns > nd else np.concatenate([s[..., 1:], s[..., -1:]], axis=-1)
        d[...] -= c * (s[..., :nd] + nxt)

    def upd(c):
        prev = np.concatenate([d[..., :1], d[..., : ns - 1]], axis=-1) if ns > 1 else d[..., :1]
        cur = d if ns == nd else np.concatenate([d, d[..., -1:]], axis=-1)
        s[...] -= c * (prev + cur)

    upd(_A4)
    pred(_A3)
    upd(_A2)
    pred(_A1)
    out = np.empty(y.shape, dtype=y.dtype)
    out[..., 0::2] = s
    out[..., 1::2] = d
    return out


def _sizes(n: int, levels: int):
    out = [n]
    for _ in range(levels):
        out.append((out[-1] + 1) // 2)
    return out


def fwd97(x, levels: int) -> np.ndarray:
    """Forward 2-D CDF 9/7 transform of planes ``(..., H, W)`` (Mallat layout, same shape)."""
    c = np.array(x, dtype=np.float32, copy=True)
    H, W = c.shape[-2:]
    hs, ws = _sizes(H, levels), _sizes(W, levels)
    for j in range(levels):
        h, w = hs[j], ws[j]
        blk = c[..., :h, :w]
        blk = _fwd1(blk)
        blk = np.swapaxes(_fwd1(np.swapaxes(blk, -1, -2)), -1, -2)
        c[..., :h, :w] = blk
    return c


def inv97(c, levels: int) -> np.ndarray:
    """Inverse of :func:`fwd97`."""
    x = np.array(c, dtype=np.float32, copy=True)
    H, W = x.shape[-2:]
    hs, ws = _sizes(H, levels), _sizes(W, levels)
    for j in reversed(range(levels)):
        h, w = hs[j], ws[j]
        blk = x[..., :h, :w]
        blk = np.swapaxes(_inv1(np.swapaxes(blk, -1, -2)), -1, -2)
        blk = _inv1(blk)
        x[..., :h, :w] = blk
    return x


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
_NCAT = 32  # magnitude categories: 0 -> 0, c >= 1 -> |q| in [2^(c-1), 2^c - 1] (c-1 raw bits follow)


@lru_cache(maxsize=None)
def _class_edges():
    # activity classes: 0 = exactly zero context, then log-spaced bins
    return np.concatenate([[0.0, 1e-9], np.geomspace(0.06, 3000.0, _NCLASS - 2)])


def _classes(act: np.ndarray) -> np.ndarray:
    return np.clip(np.searchsorted(_class_edges(), act, side="right") - 1, 0, _NCLASS - 1).astype(np.int64)


@lru_cache(maxsize=None)
def _class_centres():
    e = _class_edges()
    c = np.empty(_NCLASS)
    c[0] = 0.0
    for i in range(1, _NCLASS):
        lo = e[i]
        hi = e[i + 1] if i + 1 < len(e) else e[i] * 2
        c[i] = math.sqrt(max(lo, 0.03) * hi)
    return c


def _categories(m: np.ndarray) -> np.ndarray:
    """Magnitude category: 0 for 0, else bit length of |q|."""
    m = np.asarray(m, np.int64)
    out = np.zeros(m.shape, np.int64)
    nz = m > 0
    out[nz] = np.floor(np.log2(m[nz])).astype(np.int64) + 1
    return out


@lru_cache(maxsize=4096)
def _geo_cat_probs(key: int) -> np.ndarray:
    """Category probabilities of a geometric magnitude with mean ``key/4096``."""
    mean = min(max(key / 4096.0, 1e-4), 1e7)
    p = mean / (1.0 + mean)
    lo = np.concatenate([[0], 2 ** np.arange(_NCAT - 1)]).astype(np.float64)  # first |q| of each category
    hi = np.concatenate([[0], 2 ** np.arange(1, _NCAT) - 1]).astype(np.float64)
    # P(lo <= |q| <= hi) = p^lo - p^(hi+1)
    with np.errstate(under="ignore"):
        pr = np.exp(lo * np.log(p)) - np.exp((hi + 1) * np.log(p))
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
class _Sink:
    """Receives (plane, symbols, probabilities) in coding order."""

    def magnitudes(self, i, probs, sym):  # pragma: no cover - interface
        raise NotImplementedError


class _CostSink:
    def __init__(self, n):
        self.bits = np.zeros(n)

    def code(self, i, probs, sym):
        if len(sym):
            self.bits[i] += float(-np.log2(probs[sym]).sum())
        return sym

    def bits_raw(self, i, sym, nbits=1):
        self.bits[i] += len(sym) * nbits
        return sym


class _EncodeSink:
    def __init__(self, n):
        import constriction

        self.c = constriction
        self.enc = [constriction.stream.queue.RangeEncoder() for _ in range(n)]
        self._models = {}

    def _model(self, probs):
        key = probs.tobytes()
        m = self._models.get(key)
        if m is None:
            m = self._models[key] = self.c.stream.model.Categorical(probs.astype(np.float64), perfect=False)
        return m

    def code(self, i, probs, sym):
        if len(sym):
            self.enc[i].encode(np.ascontiguousarray(sym, dtype=np.int32), self._model(probs))
        return sym

    def bits_raw(self, i, sym, nbits=1):
        if len(sym):
            self.enc[i].encode(np.ascontiguousarray(sym, dtype=np.int32), self.c.stream.model.Uniform(1 << nbits))
        return sym


class _DecodeSink:
    def __init__(self, words):
        import constriction

        self.c = constriction
        self.dec = [constriction.stream.queue.RangeDecoder(w) for w in words]
        self._models = {}

    def _model(self, probs):
        key = probs.tobytes()
        m = self._models.get(key)
        if m is None:
            m = self._models[key] = self.c.stream.model.Categorical(probs.astype(np.float64), perfect=False)
        return m

    def code(self, i, probs, n):
        if n == 0:
            return np.zeros(0, np.int64)
        return np.asarray(self.dec[i].decode(self._model(probs), int(n)), dtype=np.int64)

    def bits_raw(self, i, n, nbits=1):
        if n == 0:
            return np.zeros(0, np.int64)
        return np.asarray(self.dec[i].decode(self.c.stream.model.Uniform(1 << nbits), int(n)), dtype=np.int64)


def _neighbour_mean(absq: np.ndarray, phase_mask: np.ndarray) -> np.ndarray:
    """Mean |q| over the 4-neighbourhood, counting only positions in ``phase_mask``."""
    p = np.pad(absq * phase_mask, ((0, 0), (1, 1), (1, 1)))
    c = np.pad(phase_mask.astype(np.float32), ((1, 1), (1, 1)))
    s = p[:, :-2, 1:-1] + p[:, 2:, 1:-1] + p[:, 1:-1, :-2] + p[:, 1:-1, 2:]
    n = c[:-2, 1:-1] + c[2:, 1:-1] + c[1:-1, :-2] + c[1:-1, 2:]
    return s / np.maximum(n, 1.0)[None]


class _Stats:
    """Backward-adaptive category histograms, one per plane, phase type and context class."""

    def __init__(self, n):
        self.hist = np.zeros((n, 2, _NCLASS, _NCAT))

    def probs(self, i, ph):
        h = self.hist[i, ph]
        pr = (h + _PRIOR_MASS * _class_priors()) / (h.sum(axis=1, keepdims=True) + _PRIOR_MASS)
        return np.maximum(pr, 1e-7)

    def update(self, i, ph, cls, cat):
        np.add.at(self.hist[i, ph], (cls, cat), 1.0)


def _code_magnitudes(sink, i, cls, mags, probs, decode):
    """Code magnitudes grouped by context class: categories with the class model, then raw bits."""
    n = len(cls)
    order = np.argsort(cls, kind="stable")
    cs = cls[order]
    bounds = np.searchsorted(cs, np.arange(_NCLASS + 1))
    cat = np.empty(n, np.int64)
    if not decode:
        m_sorted = np.asarray(mags, np.int64)[order]
        cat_in = _categories(m_sorted)
    for c in range(_NCLASS):
        a, b = bounds[c], bounds[c + 1]
        if b <= a:
            continue
        pr = probs[c] / probs[c].sum()
        cat[a:b] = sink.code(i, pr, b - a) if decode else sink.code(i, pr, cat_in[a:b])
    # mantissas: category c >= 2 carries c-1 raw bits below its leading one
    nbits = np.maximum(cat - 1, 0)
    if decode:
        val = np.where(cat > 0, np.int64(1) << np.maximum(cat - 1, 0), 0)
        top = int(nbits.max()) if n else 0
        for bit in range(top - 1, -1, -1):
            sel = np.flatnonzero(nbits > bit)
            val[sel] |= sink.bits_raw(i, sel.size) << bit
    else:
        val = m_sorted
        top = int(nbits.max()) if n else 0
        for bit in range(top - 1, -1, -1):
            sel = np.flatnonzero(nbits > bit)
            sink.bits_raw(i, (val[sel] >> bit) & 1)
    out = np.empty(n, np.int64)
    out[order] = val
    return out, _categories(out)


def _walk(q, sink, ll_means, levels, decode: bool, contexts: bool = True):
    """Code (or decode into) integer planes ``q (N, H, W)`` in the fixed order."""
    N, H, W = q.shape
    bands = subbands(H, W, levels)
    stats = _Stats(N)
    absq = np.abs(q).astype(np.float32) if not decode else np.zeros(q.shape, np.float32)
    # LL band: DPCM (row differences, first column vertical differences)
    _, _, rs, cs = bands[0]
    ll = q[:, rs, cs]
    hh, ww = ll.shape[1:]
    if not decode:
        res = ll.copy()
        res[:, :, 1:] = ll[:, :, 1:] - ll[:, :, :-1]
        res[:, 1:, 0] = ll[:, 1:, 0] - ll[:, :-1, 0]
    else:
        res = np.zeros((N, hh, ww), np.int64)
    for i in range(N):
        flat = res[i].reshape(-1)
        mags = np.abs(flat)
        cls = np.zeros(flat.size, np.int64)
        probs = np.tile(_geo_cat_probs(_model_key(max(float(ll_means[i]), 1e-3))), (_NCLASS, 1))
        m, _ = _code_magnitudes(sink, i, cls, None if decode else mags, probs, decode)
        nz = np.flatnonzero(m)
        if decode:
            sg = sink.bits_raw(i, nz.size)
        else:
            sg = sink.bits_raw(i, (flat[nz] < 0).astype(np.int64))
        if decode:
            v = m.copy()
            v[nz] = np.where(sg == 1, -m[nz], m[nz])
            res[i] = v.reshape(hh, ww)
    if decode:
        ll = res.copy()
        ll[:, :, 0] = np.cumsum(res[:, :, 0], axis=1)
        ll = np.cumsum(ll, axis=2)
        q[:, rs, cs] = ll
    # detail bands, coarse to fine
    done = {}
    for name, j, rs, cs in bands[1:]:
        bh, bw = rs.stop - rs.start, cs.stop - cs.start
        if bh == 0 or bw == 0:
            continue
        yy, xx = np.mgrid[0:bh, 0:bw]
        chk = ((yy + xx) % 2).astype(np.int8)
        # parent: same orientation, next coarser level
        par = np.zeros((N, bh, bw), np.float32)
        if (name, j + 1) in done:
            prs, pcs = done[(name, j + 1)]
            pa = absq[:, prs, pcs]
            iy = np.minimum(yy // 2, pa.shape[1] - 1)
            ix = np.minimum(xx // 2, pa.shape[2] - 1)
            par = pa[:, iy, ix]
        sib = np.zeros((N, bh, bw), np.float32)
        nsib = 0
        for sname in ("LH", "HL"):
            if sname == name:
                break
            if (sname, j) in done:
                srs, scs = done[(sname, j)]
                sa = absq[:, srs, scs]
                hh2, ww2 = min(bh, sa.shape[1]), min(bw, sa.shape[2])
                sib[:, :hh2, :ww2] += sa[:, :hh2, :ww2]
                nsib += 1
        for ph in (0, 1):
            sel = chk == ph
            ys, xs = np.nonzero(sel)
            act = 2.0 * par[:, ys, xs] if (name, j + 1) in done else np.zeros((N, ys.size), np.float32)
            wsum = 2.0 if (name, j + 1) in done else 0.0
            if nsib:
                act = act + sib[:, ys, xs] / nsib
                wsum += 1.0
            if ph == 1:
                nb = _neighbour_mean(absq[:, rs, cs], chk == 0)[:, ys, xs]
                act = act + 2.0 * nb
                wsum += 2.0
            act = act / max(wsum, 1.0)
            if not contexts:
                act = np.zeros_like(act)
            cls_all = _classes(act)
            for i in range(N):
                cls = cls_all[i]
                probs = stats.probs(i, ph)
                if decode:
                    m, cat = _code_magnitudes(sink, i, cls, None, probs, True)
                    nz = np.flatnonzero(m)
                    sg = sink.bits_raw(i, nz.size)
                    v = m.copy()
                    v[nz] = np.where(sg == 1, -m[nz], m[nz])
                    q[i, rs.start + ys, cs.start + xs] = v
                    absq[i, rs.start + ys, cs.start + xs] = m
                else:
                    vals = q[i, rs.start + ys, cs.start + xs].astype(np.int64)
                    m = np.abs(vals)
                    _, cat = _code_magnitudes(sink, i, cls, m, probs, False)
                    nz = np.flatnonzero(m)
                    sink.bits_raw(i, (vals[nz] < 0).astype(np.int64))
                stats.update(i, ph, cls, cat)
        done[(name, j)] = (rs, cs)
    return q


# --------------------------------------------------------------------------------------
# quantization
def _quantize(coef, steps, gains, levels):
    """Integer planes from coefficients ``(N, H, W)`` with per-plane base steps ``(N,)``."""
    N, H, W = coef.shape
    q = np.zeros((N, H, W), np.int64)
    for name, j, rs, cs in subbands(H, W, levels):
        d = (steps / gains[(name, j)])[:, None, None]
        band = coef[:, rs, cs]
        if name == "LL":
            q[:, rs, cs] = np.rint(band / d)
        else:
            q[:, rs, cs] = np.sign(band) * np.floor(np.abs(band) / d)
    return q


def _dequantize(q, steps, gains, levels):
    N, H, W = q.shape
    c = np.zeros((N, H, W), np.float32)
    for name, j, rs, cs in subbands(H, W, levels):
        d = (steps / gains[(name, j)])[:, None, None].astype(np.float32)
        band = q[:, rs, cs].astype(np.float32)
        if name == "LL":
            c[:, rs, cs] = band * d
        else:
            c[:, rs, cs] = np.sign(band) * (np.abs(band) + _RECON) * d * (band != 0)
    return c


def _ll_means(q, levels):
    N, H, W = q.shape
    _, _, rs, cs = subbands(H, W, levels)[0]
    ll = q[:, rs, cs]
    res = ll.copy()
    res[:, :, 1:] = ll[:, :, 1:] - ll[:, :, :-1]
    res[:, 1:, 0] = ll[:, 1:, 0] - ll[:, :-1, 0]
    m = np.abs(res).reshape(N, -1).mean(axis=1)
    # what the f16 header field will hold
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
    _walk(q, sink, _ll_means(q, levels), levels, decode=False, contexts=contexts)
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
    _walk(q, sink, llm, levels, decode=False)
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
    q = np.zeros((N, H, W), np.int64)
    live = np.flatnonzero(~zero)
    if live.size:
        sink = _DecodeSink([words[i] for i in live])
        ql = np.zeros((live.size, H, W), np.int64)
        _walk(ql, sink, llm[live], levels, decode=True)
        q[live] = ql
    gains = subband_gains(H, W, levels)
    return _dequantize(q, np.where(zero, 1.0, steps), gains, levels)


# --------------------------------------------------------------------------------------
# maps <-> file
def _to_yuv(maps, matrix):
    return np.einsum("ij,khwj->kihw", np.asarray(matrix, np.float32), maps.astype(np.float32))


def _from_yuv(planes, matrix):
    inv = np.linalg.inv(np.asarray(matrix, np.float64)).astype(np.float32)
    return np.einsum("ij,kjhw->khwi", inv, planes)


def _search_steps(coef, targets, levels, iters: int = 18, rtol: float = 0.004):
    """Base steps per plane so that the estimated bytes meet ``targets`` (bisection/secant in log Δ)."""
    N = coef.shape[0]
    amax = np.maximum(np.abs(coef).reshape(N, -1).max(axis=1), 1e-20)
    lo = np.log(amax * 2.0**-22)  # fine step: many bytes
    hi = np.log(amax * 8.0)  # everything rounds to zero
    b_lo = estimate_bytes(coef, np.exp(lo), levels)
    b_hi = estimate_bytes(coef, np.exp(hi), levels)
    x = 0.5 * (lo + hi)
    best = np.exp(hi)
    for _ in range(iters):
        b = estimate_bytes(coef, np.exp(x), levels)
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


def encode_maps_to_rate(maps, header, path, *, bpp, n_images, allocation="equal", split=(2, 1, 1), levels=None, max_rounds=4, tol=0.01):
    """Code ``maps (k, H, W, 3)`` so the whole file is ``bpp`` (±``tol``); writes ``path``.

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
                       "allocation": allocation, "target_bpp": bpp}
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
    for r in range(max_rounds):
        targets = np.maximum(share * payload * scale, 1.0)
        steps = _search_steps(coef, targets, L)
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
    payloads = [data[(i, c)] for i in idx for c in range(3)]
    try:
        coef = decode_planes(payloads, H, W, L)
    except FormatError as e:
        raise FormatError(f"{path}: {e}") from None
    except Exception as e:  # garbage that passed the checksum cannot happen by accident; never crash
        raise FormatError(f"{path}: wavelet data does not decode ({type(e).__name__})") from None
    planes = inv97(coef, L).reshape(len(idx), 3, H, W)
    return _from_yuv(planes, matrix).astype(np.float32)
