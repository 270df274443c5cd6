"""Bitstream version 3: version 2's planes, whole-image wavelet, cut into tiles of every
resolution level (docs/bitstream.md §4b), so that a region at a resolution level reads and
decodes only its own chunks.

The transform is version 2's, of the whole plane (no seams).  Level j's detail bands
(``LH_j``, ``HL_j``, ``HH_j``) are cut into tiles of ``B × B`` coefficients of each band
(band rows ``[ty·B, ty·B + B)``, columns likewise), so a tile of level j covers
``B·2^j`` image pixels on a side; the tiles of the coarsest level L also carry ``LL_L``.
A tile of one plane is coded by version 2's walk (§6–§7) as a *mini-pyramid*: the
one-level Mallat layout of its four pieces (``LL`` zero below level L), quantized with
the whole image's subband gains.  One chunk of the file per tile holds the N planes'
tile payloads.  Decoding a region at level l inverts levels L … l+1 on windows of the
bands only (the 9/7 synthesis reaches :data:`MARGIN` band samples), bit for bit the
whole-plane inverse cropped.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .._checks import is_integer
from .._errors import FormatError, SrbfError
from .._threads import map_threads, plane_threads
from .coder import decode_plane, tile_payload, tile_tables
from .transform import _analysis, _sizes, _synthesis

__all__ = ["TILE", "MARGIN", "Tile", "tile_grid", "tile_counts", "encode_tiles", "pack_chunk", "unpack_chunk", "scatter_tile", "Windows",
           "level_scale", "region_at_level", "decode_tiles", "decode_plane_v3", "unpack_all"]

#: coefficients per band side of a tile (the default of ``srbf encode --tiled``)
TILE = 256
#: band samples on each side of a window that the 9/7 synthesis of its inside depends on
MARGIN = 3


@dataclass(frozen=True)
class Tile:
    """Tile ``index`` of level ``j``: band rows ``[r0, rlo)`` of the low-row bands
    (``LL_j``/``LH_j``), ``[r0, rhi)`` of the high-row ones (``HL_j``/``HH_j``), columns
    ``[c0, clo)`` / ``[c0, chi)`` likewise — in band coordinates."""

    j: int
    index: int
    r0: int
    rlo: int
    rhi: int
    c0: int
    clo: int
    chi: int

    @property
    def shape(self):
        return (self.rlo - self.r0) + (self.rhi - self.r0), (self.clo - self.c0) + (self.chi - self.c0)


def tile_counts(H: int, W: int, L: int, B: int) -> list:
    """Tiles per level, level L first (no tile objects built: a header's sizes are checked
    with it before anything is allocated)."""
    hs, ws = _sizes(H, L), _sizes(W, L)
    return [-(-hs[j] // B) * -(-ws[j] // B) for j in range(L, 0, -1)]


@lru_cache(maxsize=32)
def tile_grid(H: int, W: int, L: int, B: int) -> tuple:
    """The tiles of every level, coarse first (level L, then L-1, …, 1), each level's in
    raster order: the file's chunk order, chunk ``(index, j)``."""
    hs, ws = _sizes(H, L), _sizes(W, L)
    out = []
    for j in range(L, 0, -1):
        hlo, hhi, wlo, whi = hs[j], hs[j - 1] - hs[j], ws[j], ws[j - 1] - ws[j]
        nx = -(-wlo // B)
        for ty in range(-(-hlo // B)):
            for tx in range(nx):
                r0, c0 = ty * B, tx * B
                out.append(Tile(j, ty * nx + tx, r0, min(r0 + B, hlo), min(r0 + B, hhi), c0, min(c0 + B, wlo), min(c0 + B, whi)))
    return tuple(out)


def _pieces(t: Tile, hs, ws):
    """``[(mini rows, mini cols, plane rows, plane cols)]`` of a tile's LL (level L only),
    LH, HL and HH pieces, as slices into its mini-pyramid and into the Mallat plane."""
    a, b = t.rlo - t.r0, t.clo - t.c0
    h, w = t.shape
    H0, W0 = hs[t.j], ws[t.j]
    lo_r, hi_r = slice(t.r0, t.rlo), slice(H0 + t.r0, H0 + t.rhi)
    lo_c, hi_c = slice(t.c0, t.clo), slice(W0 + t.c0, W0 + t.chi)
    out = [(slice(0, a), slice(b, w), lo_r, hi_c), (slice(a, h), slice(0, b), hi_r, lo_c), (slice(a, h), slice(b, w), hi_r, hi_c)]
    if t.j == len(hs) - 1:
        out.insert(0, (slice(0, a), slice(0, b), lo_r, lo_c))
    return out


def gather_tile(plane, t: Tile, hs, ws) -> np.ndarray:
    """The mini-pyramid ``(h_t, w_t)`` float32 of tile ``t`` of a Mallat ``plane``."""
    mini = np.zeros(t.shape, np.float32)
    for mr, mc, pr, pc in _pieces(t, hs, ws):
        mini[mr, mc] = plane[pr, pc]
    return mini


def scatter_tile(mini, plane, t: Tile, hs, ws) -> None:
    """The inverse of :func:`gather_tile`: the mini-pyramid's pieces into ``plane``."""
    for mr, mc, pr, pc in _pieces(t, hs, ws):
        plane[pr, pc] = mini[mr, mc]


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def pack_chunk(payloads) -> bytes:
    """A tile chunk: the N plane payloads' lengths as LEB128 varints, then the payloads."""
    return b"".join(_varint(len(p)) for p in payloads) + b"".join(payloads)


def unpack_chunk(data: bytes, N: int) -> list:
    """The N plane payloads of a tile chunk (:func:`pack_chunk`)."""
    lengths, p = [], 0
    for _ in range(N):
        n = shift = 0
        while True:
            if p >= len(data) or shift > 28:
                raise FormatError("a tile chunk's length table is cut short")
            b = data[p]
            p += 1
            n |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                break
        lengths.append(n)
    if p + sum(lengths) != len(data):
        raise FormatError("a tile chunk's lengths do not add up to its size")
    out = []
    for n in lengths:
        out.append(data[p : p + n])
        p += n
    return out


def encode_tiles(coef, steps, L: int, B: int, threads: int | None = None) -> list:
    """Per plane of ``coef (N, H, W)`` (Mallat layout) at base steps ``(N,)``, the list of
    its tile payloads in :func:`tile_grid` order."""
    N, H, W = coef.shape
    hs, ws = _sizes(H, L), _sizes(W, L)
    tiles = tile_grid(H, W, L, B)
    steps = np.asarray(steps, np.float64).reshape(-1)

    def one(i):
        return [tile_payload(gather_tile(coef[i], t, hs, ws), float(steps[i]), tile_tables(t.shape, t.j, L, H, W)) for t in tiles]

    return map_threads(one, N, plane_threads(N, coef.size) if threads is None else threads)


def decode_tiles(parts, i: int, tiles, H: int, W: int, L: int, put) -> None:
    """Decode plane ``i``'s payload of each tile in ``tiles`` (``parts[(index, j)]``: a
    chunk's payloads, :func:`unpack_chunk`) and hand each mini-pyramid to ``put(mini, tile)``."""
    for t in tiles:
        mini = np.empty(t.shape, np.float32)
        decode_plane(parts[(t.index, t.j)][i], t.shape[0], t.shape[1], 1, mini, 2, tile_tables(t.shape, t.j, L, H, W))
        put(mini, t)


def decode_plane_v3(parts, i: int, H: int, W: int, L: int, B: int, out) -> None:
    """Plane ``i``'s whole Mallat layout into ``out (H, W)`` from every tile's chunk."""
    hs, ws = _sizes(H, L), _sizes(W, L)
    out[...] = 0.0
    decode_tiles(parts, i, tile_grid(H, W, L, B), H, W, L, lambda mini, t: scatter_tile(mini, out, t, hs, ws))


def unpack_all(data, tiles, N) -> dict:
    """``{(index, j): the N plane payloads}`` of the chunks ``data`` of ``tiles``."""
    out = {}
    for t in tiles:
        if (t.index, t.j) not in data:
            raise FormatError(f"tile {t.index} of level {t.j} was not read")
        out[(t.index, t.j)] = unpack_chunk(data[(t.index, t.j)], N)
    return out


@lru_cache(maxsize=64)
def _dc_gain() -> float:
    x = np.ones((1, 64), np.float32)
    return float(_analysis(x, -1)[0, 16])


def level_scale(level: int) -> np.float32:
    """The factor that makes ``LL_l`` (its values are 2-D averages times the 9/7's DC gain
    per level and axis) a map at 1/2^l resolution."""
    return np.float32(1.0 / _dc_gain() ** (2 * level))


def _window(a: int, b: int, nlo: int, nhi: int):
    """Band ranges ``(s, e_lo, e_hi)`` whose synthesis gives samples ``[a, b)`` of the next
    finer low band exactly: MARGIN more on each side, both to the band's end together."""
    s = max(0, a // 2 - MARGIN)
    e = (b + 1) // 2 + MARGIN
    if e >= min(nlo, nhi):
        return s, nlo, nhi
    return s, e, e


class Windows:
    """For a region ``[y0, y1) × [x0, x1)`` of ``LL_level``, the band windows of every
    level above it: ``rows[j] = (s, e_lo, e_hi)`` (and ``cols[j]``) for j = level+1 … L."""

    def __init__(self, H, W, L, level, y0, y1, x0, x1):
        self.hs, self.ws, self.L, self.level = _sizes(H, L), _sizes(W, L), L, level
        self.rows, self.cols = {}, {}
        self.region = (y0, y1, x0, x1)
        if level == L:  # LL_L itself: the coarsest tiles' LL pieces, no synthesis
            self.rows[L], self.cols[L] = (y0, y1, y0), (x0, x1, x0)
            return
        ra, rb, ca, cb = y0, y1, x0, x1
        for j in range(level + 1, L + 1):
            self.rows[j] = _window(ra, rb, self.hs[j], self.hs[j - 1] - self.hs[j])
            self.cols[j] = _window(ca, cb, self.ws[j], self.ws[j - 1] - self.ws[j])
            ra, rb = self.rows[j][0], self.rows[j][1]
            ca, cb = self.cols[j][0], self.cols[j][1]

    def tiles(self, grid) -> list:
        """The tiles of ``grid`` (:func:`tile_grid`) that these windows touch."""
        out = []
        for t in grid:
            if t.j not in self.rows:
                continue
            s, elo, _ = self.rows[t.j]
            cs, celo, _ = self.cols[t.j]
            if t.r0 < elo and s < t.rlo and t.c0 < celo and cs < t.clo:
                out.append(t)
        return out

    def blocks(self, N):
        """Empty band windows per level: ``{j: (N, rows, cols) float32}`` in a local
        Mallat layout of level j (low rows/cols first), with LL for level L."""
        out = {}
        for j in self.rows:
            s, elo, ehi = self.rows[j]
            cs, celo, cehi = self.cols[j]
            out[j] = np.zeros((N, (elo - s) + (ehi - s), (celo - cs) + (cehi - cs)), np.float32)
        return out

    def put(self, blocks, i, mini, t: Tile) -> None:
        """Tile ``t``'s mini-pyramid of plane ``i`` into the windows (what overlaps)."""
        s, elo, ehi = self.rows[t.j]
        cs, celo, cehi = self.cols[t.j]
        blk = blocks[t.j][i]
        a, b = t.rlo - t.r0, t.clo - t.c0
        nlo, nclo = elo - s, celo - cs
        for lo_r, lo_c in ((True, True), (True, False), (False, True), (False, False)):
            if lo_r and lo_c and t.j != self.L:
                continue
            rend, cend = (elo if lo_r else ehi), (celo if lo_c else cehi)
            r_a, r_b = max(s, t.r0), min(rend, t.rlo if lo_r else t.rhi)
            c_a, c_b = max(cs, t.c0), min(cend, t.clo if lo_c else t.chi)
            if r_a >= r_b or c_a >= c_b:
                continue
            mr0 = (0 if lo_r else a) + r_a - t.r0
            mc0 = (0 if lo_c else b) + c_a - t.c0
            br0 = (0 if lo_r else nlo) + r_a - s
            bc0 = (0 if lo_c else nclo) + c_a - cs
            blk[br0 : br0 + r_b - r_a, bc0 : bc0 + c_b - c_a] = mini[mr0 : mr0 + r_b - r_a, mc0 : mc0 + c_b - c_a]

    def from_plane(self, blocks, i, plane) -> None:
        """The windows of plane ``i`` from a whole Mallat ``plane`` (an untiled file)."""
        for j in blocks:
            s, elo, ehi = self.rows[j]
            cs, celo, cehi = self.cols[j]
            H0, W0 = self.hs[j], self.ws[j]
            blk = blocks[j][i]
            nlo, nclo = elo - s, celo - cs
            rl, rh = slice(s, elo), slice(H0 + s, H0 + ehi)
            cl, ch = slice(cs, celo), slice(W0 + cs, W0 + cehi)
            if j == self.L:
                blk[:nlo, :nclo] = plane[rl, cl]
            blk[:nlo, nclo:] = plane[rl, ch]
            blk[nlo:, :nclo] = plane[rh, cl]
            blk[nlo:, nclo:] = plane[rh, ch]

    def synthesize(self, blocks, threads: int = 1) -> np.ndarray:
        """``LL_level`` over the region, ``(N, y1 - y0, x1 - x0)`` float32: levels L … level+1
        inverted on the windows (columns, then rows, as the whole-plane inverse), one plane
        at a time (``threads`` of them at once), so that the lifting's temporaries are a
        plane's, not all N planes' (a 1920×1080 region of 77 planes held 3.3 GB at once)."""
        y0, y1, x0, x1 = self.region
        if self.level == self.L:
            return np.ascontiguousarray(blocks[self.L])
        N = blocks[self.L].shape[0]
        out = np.empty((N, y1 - y0, x1 - x0), np.float32)

        def one(i):
            ll = None
            for j in range(self.L, self.level, -1):
                s, elo, _ = self.rows[j]
                cs, celo, _ = self.cols[j]
                blk = blocks[j][i]
                if ll is not None:
                    blk[: elo - s, : celo - cs] = ll
                x = _synthesis(_synthesis(blk, -2), -1)
                ra, rb = (self.rows[j - 1][0], self.rows[j - 1][1]) if j - 1 > self.level else (y0, y1)
                ca, cb = (self.cols[j - 1][0], self.cols[j - 1][1]) if j - 1 > self.level else (x0, x1)
                ll = x[ra - 2 * s : rb - 2 * s, ca - 2 * cs : cb - 2 * cs]
            out[i] = ll

        map_threads(one, N, threads)
        return out


def region_at_level(region, H: int, W: int, L: int, level) -> tuple:
    """``(x, y, w, h)`` in full-resolution pixels (None: the whole image) and a level in
    0 … L → ``(y0, y1, x0, x1)`` of ``LL_level`` (the pixels that cover the region)."""
    if not is_integer(level) or not 0 <= int(level) <= L:
        raise SrbfError(f"level must be an integer in 0..{L} (this file's wavelet levels), got {level!r}")
    if region is None:
        x, y, w, h = 0, 0, W, H
    else:
        vals = list(region) if isinstance(region, (list, tuple, np.ndarray)) else None
        if vals is None or len(vals) != 4 or not all(is_integer(v) for v in vals):  # "0011", (1.9, …), inf: not silently truncated
            raise SrbfError(f"region must be (x, y, width, height), four integers, got {region!r}")
        x, y, w, h = (int(v) for v in vals)
        if not (0 <= x and 0 <= y and w >= 1 and h >= 1 and x + w <= W and y + h <= H):
            raise SrbfError(f"region {x},{y} {w}x{h} is not inside the {W}x{H} image")
    f = 1 << int(level)
    return y // f, -(-(y + h) // f), x // f, -(-(x + w) // f)
