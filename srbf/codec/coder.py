"""Planes to chunk payloads and back with the compiled walk (:mod:`.walk`).

Each plane is quantized, walked and coded on its own, in threads (the compiled walk
releases the GIL) that share the caller's coefficient array: nothing is copied per
worker, and a worker holds one plane's integers (int32) at a time.  The payload of a
plane is :data:`PAYLOAD_HEADER` (flags, base step as float32, LL model mean as float16)
and the range coder's words; an all-zero plane is the single byte ``01``.

:mod:`.entropy` is the vectorized reference of the same walk; both write the same bytes.
"""
from __future__ import annotations

import struct
from functools import lru_cache

import numpy as np

from .._errors import FormatError, SrbfError
from .._threads import map_threads, plane_threads
from .models import CLASS_THRESHOLDS, class_priors, geo_cat_probs, model_key
from .transform import subband_gains, subbands
from .walk import COST, DECODE, ENCODE, ERR_CATEGORY, quantize_plane, walk_plane

__all__ = ["PAYLOAD_HEADER", "estimate_bytes", "encode_planes", "decode_plane", "decode_planes"]

PAYLOAD_HEADER = struct.Struct("<Bfe")
_KIND = {"LL": 0, "LH": 1, "HL": 2, "HH": 3}


@lru_cache(maxsize=64)
def _tables(H: int, W: int, levels: int, version: int = 1):
    """Band table, parent and sibling indices, gains per band (see :func:`.walk.walk_plane`);
    ``version`` 2 takes the full gain table (docs/bitstream.md §4)."""
    bands = subbands(H, W, levels)
    gains = subband_gains(H, W, levels, full=version >= 2)
    nb = len(bands)
    tab = np.zeros((nb, 6), np.int64)
    par = np.full(nb, -1, np.int64)
    sib = np.full((nb, 2), -1, np.int64)
    g = np.zeros(nb)
    done = {}
    for b, (name, j, rs, cs) in enumerate(bands):
        tab[b] = (_KIND[name], j, rs.start, rs.stop, cs.start, cs.stop)
        g[b] = gains[(name, j)]
        if name == "LL" or rs.stop <= rs.start or cs.stop <= cs.start:
            continue
        par[b] = done.get((name, j + 1), -1)
        s = [done[(o, j)] for o in ("LH", "HL") if o != name and (o, j) in done]
        sib[b, : len(s)] = s
        done[(name, j)] = b
    for a in (tab, par, sib, g):
        a.setflags(write=False)
    return tab, par, sib, g


def _ll_mean(llsum: int, n: int) -> float:
    # the chunk's float16 field, as the decoder reads it (at least 1e-3)
    m = llsum / n
    return max(float(np.float16(min(m, 60000.0))), 1e-3)


_EMPTY_F32 = np.zeros((1, 1), np.float32)
_EMPTY_U32 = np.zeros(0, np.uint32)


def _class_tables():
    """:data:`CLASS_THRESHOLDS` as per-bucket tables (see :func:`.walk.walk_plane`)."""
    keys = np.arange(2048, dtype=np.int64)
    bottom = (keys << 20).astype(np.uint32).view(np.float32)
    top = ((keys << 20) | 0xFFFFF).astype(np.uint32).view(np.float32)
    lo = (1 + np.searchsorted(CLASS_THRESHOLDS, bottom, side="right")).astype(np.int64)
    hi = 1 + np.searchsorted(CLASS_THRESHOLDS, top, side="right")
    assert np.all(hi - lo <= 1)  # at most one threshold per bucket: they are > 1 octave apart
    inside = np.full(2048, np.inf, np.float32)
    inside[hi > lo] = CLASS_THRESHOLDS[lo[hi > lo] - 1]
    return lo, inside


_CLS_LO, _THR_IN = _class_tables()


@lru_cache(maxsize=256)
def tile_tables(shape, j: int, levels: int, H: int, W: int):
    """Band table, parents, siblings and gains of a bitstream-3 tile's mini-pyramid
    (docs/bitstream.md §4b): the one-level layout of ``shape``, with the gains of the
    whole ``H × W`` image's level-``j`` bands (``LL``: level ``levels``'s; below it the
    tile's LL is zero and its gain 1)."""
    tab, par, sib, _ = _tables(int(shape[0]), int(shape[1]), 1, 2)
    gains = subband_gains(H, W, levels, full=True)
    names = {v: k for k, v in _KIND.items()}
    g = np.array([(gains[("LL", levels)] if j == levels else 1.0) if names[int(b[0])] == "LL" else gains[(names[int(b[0])], j)]
                  for b in tab], np.float64)
    g.setflags(write=False)
    return tab, par, sib, g


def tile_payload(mini, step: float, tables) -> bytes:
    """The §6 payload of one plane's tile (its mini-pyramid ``mini``) at base step ``step``."""
    r = _walk_one(ENCODE, mini, step, 1, True, 2, tables)
    if r is None:
        return bytes([1])
    _, words, llm = r
    return PAYLOAD_HEADER.pack(0, float(step), llm) + words.astype("<u4").tobytes()


def _walk_one(mode, plane, step, levels, contexts=True, version=1, tables=None):
    """Quantize and walk one plane: ``(bits, words, llm)``, or ``None`` for an all-zero plane."""
    H, W = plane.shape
    tab, par, sib, g = _tables(H, W, levels, version) if tables is None else tables
    inv = (g / float(step)).astype(np.float32)
    q = np.empty((H, W), np.int32)
    nnz, llsum, _ = quantize_plane(np.ascontiguousarray(plane, np.float32), q, tab, inv)
    if nnz == 0:
        return None
    ll = tab[0]
    llm = _ll_mean(llsum, int((ll[3] - ll[2]) * (ll[5] - ll[4])))
    ll_p = geo_cat_probs(model_key(llm))
    bits, words, err = walk_plane(mode, q, _EMPTY_F32, _EMPTY_U32, tab, par, sib, ll_p, class_priors(), _CLS_LO, _THR_IN,
                                  np.zeros(len(g), np.float32), bool(contexts), H * W // 16 + 64)
    if err == ERR_CATEGORY:
        raise SrbfError(f"quantizer step {step:.4g} is too fine for the codec (a value needs more than 24 bits)")
    return bits, words, llm


def estimate_bytes(coef, steps, levels, contexts: bool = True, threads: int | None = None, version: int = 1) -> np.ndarray:
    """Ideal code length in bytes per plane (payload header included) at base steps ``(N,)``
    (``version``: the bitstream's gain table, §4).

    ``contexts=False`` codes every coefficient with its phase's single adaptive model
    (no neighbour/parent context): the baseline the context modelling is measured against.
    """
    N, H, W = coef.shape
    steps = np.asarray(steps, np.float64).reshape(-1)

    def one(i):
        try:
            r = _walk_one(COST, coef[i], steps[i], levels, contexts, version)
        except SrbfError:
            return np.inf
        return 1.0 if r is None else PAYLOAD_HEADER.size + np.ceil(r[0] / 32.0) * 4

    t = plane_threads(N, coef.size) if threads is None else threads
    return np.array(map_threads(one, N, t), np.float64)


def encode_planes(coef, steps, levels, threads: int | None = None, version: int = 1) -> list:
    """Chunk payloads (bytes) for coefficient planes ``(N, H, W)`` at base steps ``(N,)``."""
    N, H, W = coef.shape
    steps = np.asarray(steps, np.float64).reshape(-1)

    def one(i):
        r = _walk_one(ENCODE, coef[i], steps[i], levels, True, version)
        if r is None:
            return bytes([1])
        _, words, llm = r
        return PAYLOAD_HEADER.pack(0, float(steps[i]), llm) + words.astype("<u4").tobytes()

    t = plane_threads(N, coef.size) if threads is None else threads
    return map_threads(one, N, t)


def _parse(p):
    if len(p) == 1 and p[0] == 1:
        return None
    if len(p) < PAYLOAD_HEADER.size or (len(p) - PAYLOAD_HEADER.size) % 4:
        raise FormatError("wavelet chunk has a bad length")
    flags, st, m = PAYLOAD_HEADER.unpack_from(p)
    if flags != 0 or not (np.isfinite(st) and st > 0) or not (np.isfinite(m) and m >= 0):
        raise FormatError("wavelet chunk header is invalid")
    return float(st), max(float(m), 1e-3), np.frombuffer(p, "<u4", offset=PAYLOAD_HEADER.size).astype(np.uint32)


def decode_plane(payload, H, W, levels, out, version: int = 1, tables=None) -> None:
    """Decode one chunk payload into ``out (H, W)`` float32 (zeroed first); ``tables``: a
    tile's (:func:`tile_tables`) instead of the plane's."""
    parsed = _parse(payload)
    out[...] = 0.0
    if parsed is None:
        return
    step, llm, words = parsed
    tab, par, sib, g = _tables(H, W, levels, version) if tables is None else tables
    deq = (np.float32(step) / g.astype(np.float32)).astype(np.float32)
    q = np.zeros((H, W), np.int32)
    _, _, err = walk_plane(DECODE, q, out, words, tab, par, sib, geo_cat_probs(model_key(llm)), class_priors(), _CLS_LO, _THR_IN, deq,
                           True, 16)
    # a plane's stream must end where its walk ends: data left over (or missing) means the
    # header's size or levels are not those the plane was coded with
    if err:
        raise FormatError("wavelet data does not match the header's map size or levels (header altered?)")


def decode_planes(payloads, H, W, levels, threads: int | None = None, version: int = 1) -> np.ndarray:
    """Coefficient planes ``(N, H, W)`` float32 back from chunk payloads."""
    N = len(payloads)
    out = np.empty((N, H, W), np.float32)
    for p in payloads:  # header errors first, before any work
        _parse(p)
    t = plane_threads(N, N * H * W) if threads is None else threads
    map_threads(lambda i: decode_plane(payloads[i], H, W, levels, out[i], version), N, t)
    return out
