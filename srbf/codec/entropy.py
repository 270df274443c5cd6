"""The coding walk of the map codec: one plane's integers to range-coder symbols and back
(docs/bitstream.md §6–7).

Subbands are coded coarse to fine.  Before each band, a flag says whether it holds any
non-zero value.  The LL band is coded by DPCM with one model per plane; every detail
band first codes 8×8 block-significance flags (context: parent region and sibling
block), then the coefficients of the significant blocks in two checkerboard phases.
A coefficient's *context activity* is a weighted mean of already-coded magnitudes
(parent, siblings, and in the second phase its four first-phase neighbours); its
class selects a backward-adaptive model (:mod:`.models`), so no model parameters are
sent.  Within a phase every symbol's model is known before any is decoded, so the
decoder works on whole groups of symbols at once.

One walk (:func:`walk`) serves three *sinks*: the cost sink adds up ideal code lengths
(rate control), the encode sink feeds constriction's range encoders, and the decode
sink reads them back.
"""
from __future__ import annotations

import math
import struct

import numpy as np

from .._errors import FormatError
from .models import NCAT, NCLASS, PRIOR_MASS, categories, class_priors, classes, geo_cat_probs, model_key
from .quantize import RECON, ll_means, ll_residuals, quantize
from .transform import subband_gains, subbands

__all__ = ["walk", "estimate_bytes", "encode_planes", "decode_planes", "PAYLOAD_HEADER"]

_LOW = 16  # mantissa+sign bits sent as one uniform symbol of at most 2^16 values (the rest in a second)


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
        import constriction  # the dev-only reference coder: imported where it is used, not with the package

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
    keys = plane.astype(np.int32) * NCLASS + cls
    order, bounds = _groups(keys, probs.shape[0] * NCLASS)
    cat = np.empty(n, np.int16)
    if not dec:
        cat_in = categories(np.abs(vals))
    for g in np.flatnonzero(bounds[1:] > bounds[:-1]):
        a, b = bounds[g], bounds[g + 1]
        sel = order[a:b]
        pr = probs[g // NCLASS, g % NCLASS]
        cat[sel] = sink.code(g // NCLASS, pr, b - a) if dec else sink.code(g // NCLASS, pr, cat_in[sel])
    # sign and the bits below the leading one: one uniform symbol per value (two above 2^16)
    nz = np.flatnonzero(cat > 0)
    out = np.zeros(n, np.int64)
    if nz.size:
        c = cat[nz].astype(np.int64)
        k2 = plane[nz].astype(np.int32) * NCAT + c
        o2, b2 = _groups(k2, probs.shape[0] * NCAT)
        if not dec:
            v = vals[nz]
            low = ((np.abs(v) - (np.int64(1) << (c - 1))) << 1) | (v < 0)  # mantissa, then the sign in bit 0
        else:
            low = np.zeros(nz.size, np.int64)
        for g in np.flatnonzero(b2[1:] > b2[:-1]):
            a, b = b2[g], b2[g + 1]
            sel = o2[a:b]
            pl, cc = g // NCAT, g % NCAT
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


def walk(q, sink, ll_means, levels, contexts: bool = True, out=None, steps=None, gains=None):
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
    hist = np.zeros((N, 2, NCLASS, NCAT))
    absq = np.zeros((N, H, W), np.float32) if dec else np.abs(q).astype(np.float32)
    pri = class_priors()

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
        probs = np.stack([np.tile(geo_cat_probs(model_key(max(float(ll_means[i]), 1e-3))), (NCLASS, 1)) for i in live])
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
            res = ll_residuals(q[live, rs, cs])
            _code_values(_SubSink(sink, live), plane, cls, probs, res.reshape(-1).astype(np.int64))

    done = {}
    blk_stats = np.zeros((N, 4, 2))  # block-flag counts per plane and context (parent?, sibling?)
    for name, j, rs, cs in bands[1:]:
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
            cls = classes(act)
            h = hist[live, ph]
            probs = (h + PRIOR_MASS * pri[None]) / (h.sum(axis=2, keepdims=True) + PRIOR_MASS)
            probs = np.maximum(probs, 1e-7)
            probs /= probs.sum(axis=2, keepdims=True)
            gy, gx = rs.start + ys, cs.start + xs
            if dec:
                vals, cat = _code_values(sub, pl, cls, probs, None)
                nz = np.flatnonzero(vals)
                v = vals[nz].astype(np.float32)
                absq[gpl[nz], gy[nz], gx[nz]] = np.abs(v)
                out[gpl[nz], gy[nz], gx[nz]] = (v + np.sign(v) * np.float32(RECON)) * (steps[gpl[nz]] / np.float32(gains[(name, j)]))
            else:
                vals = q[gpl, gy, gx].astype(np.int64)
                _, cat = _code_values(sub, pl, cls, probs, vals)
            idx = (pl.astype(np.int64) * NCLASS + cls.astype(np.int64)) * NCAT + cat
            hist[live, ph] += np.bincount(idx, minlength=nL * NCLASS * NCAT).reshape(nL, NCLASS, NCAT)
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



PAYLOAD_HEADER = struct.Struct("<Bfe")


def estimate_bytes(coef, steps, levels, contexts: bool = True) -> np.ndarray:
    """Ideal code length in bytes per plane (payload header included) for base steps ``(N,)``.

    ``contexts=False`` codes every coefficient with its phase's single adaptive model
    (no neighbour/parent context): the baseline the context modelling is measured against.
    """
    N, H, W = coef.shape
    gains = subband_gains(H, W, levels)
    steps = np.asarray(steps, np.float64)
    q = quantize(coef, steps, gains, levels)
    zero = ~np.any(q.reshape(N, -1), axis=1)
    sink = _CostSink(N)
    walk(q, sink, ll_means(q, levels), levels, contexts=contexts)
    b = PAYLOAD_HEADER.size + np.ceil(sink.bits / 32.0) * 4
    return np.where(zero, 1.0, b)


def encode_planes(coef, steps, levels) -> list:
    """Chunk payloads (bytes) for coefficient planes ``(N, H, W)`` at base steps ``(N,)``."""
    N, H, W = coef.shape
    gains = subband_gains(H, W, levels)
    steps = np.asarray(steps, np.float64)
    q = quantize(coef, steps, gains, levels)
    zero = ~np.any(q.reshape(N, -1), axis=1)
    llm = ll_means(q, levels)
    sink = _EncodeSink(N)
    walk(q, sink, llm, levels)
    out = []
    for i in range(N):
        if zero[i]:
            out.append(bytes([1]))
            continue
        words = sink.enc[i].get_compressed()
        out.append(PAYLOAD_HEADER.pack(0, float(steps[i]), float(llm[i])) + np.asarray(words, "<u4").tobytes())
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
        if len(p) < PAYLOAD_HEADER.size or (len(p) - PAYLOAD_HEADER.size) % 4:
            raise FormatError("wavelet chunk has a bad length")
        flags, st, m = PAYLOAD_HEADER.unpack_from(p)
        if flags != 0 or not (np.isfinite(st) and st > 0) or not (np.isfinite(m) and m >= 0):
            raise FormatError("wavelet chunk header is invalid")
        steps[i], llm[i] = st, max(float(m), 1e-3)
        words.append(np.frombuffer(p, "<u4", offset=PAYLOAD_HEADER.size).copy())
    out = np.zeros((N, H, W), np.float32)
    live = np.flatnonzero(~zero)
    if live.size:
        sink = _DecodeSink([words[i] for i in live])
        ol = np.zeros((live.size, H, W), np.float32) if live.size != N else out
        walk(None, sink, llm[live], levels, out=ol, steps=steps[live].astype(np.float32), gains=subband_gains(H, W, levels))
        # a plane's stream must end where its walk ends: data left over means the header's
        # size or levels are not those the plane was coded with
        if not all(d.maybe_exhausted() for d in sink.dec):
            raise FormatError("wavelet data does not match the header's map size or levels (header altered?)")
        if ol is not out:
            out[live] = ol
    return out
