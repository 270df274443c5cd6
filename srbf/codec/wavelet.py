"""The wavelet map codec ``wavelet-v1`` (paper §6; docs/bitstream.md): relighting maps to
chunk payloads and back, in two bitstream versions.

* **Version 1** (the paper's layout): each map's three channels are turned into YUV (the
  header's colour matrix) and each channel plane is transformed (:mod:`.transform`),
  quantized (:mod:`.quantize`) and entropy coded (:mod:`.entropy`) on its own, so a chunk
  is one (map, channel) and can be decoded alone.  :func:`encode_maps_to_rate` meets a
  target size with equal bytes per map (or by variance) and a Y:U:V split.
* **Version 2**: the planes are the maps in the orthonormal frame of their basis, in an
  orthonormal colour space, chroma optionally predicted from luma (:mod:`.frame`), all
  coded with one quantizer step (:func:`.ratecontrol.code_one_step`);
  :func:`encode_maps_v2` and :func:`decode_maps` (which reads both versions).

Nothing here writes files (that is :mod:`.container`'s job).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .._errors import FormatError, SrbfError
from .._threads import map_threads, plane_threads
from .coder import decode_planes
from .frame import FRAME_RIDGE, check_orthonormal, forward_planes, frame_matrices, inverse_maps, n_planes, plane_ids
from .lifting import planes_to_pixels
from .outofcore import MapFile, encode_planes_v2
from .quantize import RECON
from .ratecontrol import allocation_shares, code_one_step, code_to_rate
from .tiles import Windows, decode_plane_v3, decode_tiles, encode_tiles, level_scale, pack_chunk, region_at_level, tile_counts, tile_grid, unpack_all
from .transform import default_levels, fwd97, inv97

log = logging.getLogger("srbf")

__all__ = ["NAME", "VERSION", "VERSIONS_READ", "YUV_MATRIX", "ALLOCATIONS", "CHROMA", "V2Options", "codec_header", "codec_header_v2",
           "encode_maps_to_rate", "encode_maps_v2", "decode_maps"]

NAME = "wavelet-v1"
#: the bitstream version this encoder writes by default (``codec.version`` in the header);
#: it moves whenever what a payload means changes
VERSION = 2
#: the versions this decoder reads (3: version 2 in tiles of every resolution level)
VERSIONS_READ = (1, 2, 3)
#: rate allocations: 'rd' writes version 2; 'equal' and 'variance' (the paper's rules) version 1
ALLOCATIONS = ("rd", "equal", "variance")
#: version 2's chroma coding: one plane per map and channel, or predicted from luma
CHROMA = ("luma-direction", "planes")
#: the largest coefficient the codec takes: its steps (up to 8x the largest) must stay finite in float32
MAX_COEFFICIENT = 1e30

#: RGB → YUV (BT.601 analogue, exactly invertible): rows Y, U, V.
YUV_MATRIX = np.array(
    [[0.299, 0.587, 0.114], [-0.14713, -0.28886, 0.436], [0.615, -0.51499, -0.10001]], dtype=np.float64
)


def to_yuv(maps, matrix):
    """``(k, H, W, 3)`` RGB maps → ``(k, 3, H, W)`` float32 planes."""
    return np.einsum("ij,khwj->kihw", np.asarray(matrix, np.float32), maps.astype(np.float32, copy=False))


def from_yuv(planes, matrix):
    """``(k, 3, H, W)`` planes → ``(k, H, W, 3)`` RGB maps."""
    inv = np.linalg.inv(np.asarray(matrix, np.float64)).astype(np.float32)
    return np.einsum("ij,kjhw->khwi", inv, planes)


def codec_header(height: int, width: int, *, bpp: float, levels: int | None = None, allocation: str = "equal",
                 split=(2, 1, 1), chroma_floor: bool = True) -> dict:
    """The header's ``codec`` object for these maps and options (levels chosen if None)."""
    L = default_levels(height, width) if levels is None else int(levels)
    if not (1 <= L <= 12):
        raise SrbfError(f"wavelet levels must be in 1..12, got {levels}")
    if allocation not in ("equal", "variance"):
        raise SrbfError(f"allocation must be 'equal' or 'variance' for bitstream version 1, not {allocation!r}")
    return {"name": NAME, "version": 1, "wavelet": "cdf97-lifting-symmetric", "levels": L,
            "quantizer": "deadzone", "recon_offset": RECON, "entropy": "range-coder (constriction), backward-adaptive context classes",
            "allocation": allocation, "target_bpp": bpp, "split": list(split), "chroma_floor": bool(chroma_floor)}


@dataclass(frozen=True)
class V2Options:
    """The encoder's choices for bitstream version 2 (all recorded in the header; the
    defaults are what ``tools/v2_ablation.py`` found best).

    Attributes
    ----------
    chroma : {'luma-direction', 'planes'}
        Predict each pixel's chroma from its luma vector (two base planes + residuals) or
        code every chroma plane.
    colour : {'klt', 'opponent'}
        Per-file KLT of the frame's maps, or the fixed :data:`.frame.OPPONENT` transform.
    frame : {'cholesky', 'identity'}
        The orthonormal light frame of the basis, or none (the maps as they are).
    ridge : float
        λ of the frame, in [1e-9, 1e3] (docs/bitstream.md §4a, §8).
    order : {'energy', 'natural'}
        The frame's order of the functions: greedy by the maps' energy, or the basis's own.
    chroma_maps : int, optional
        Code the chroma (with ``'luma-direction'``: the chroma residuals) of the first
        ``chroma_maps`` planes of the frame only, as RTI tools fix "n luma + m chroma"
        planes (0 with luma-direction: one colour per pixel times the luminance maps, the
        LRGB model).  Default: all, and the one-step rule zeroes what does not pay.
    """

    chroma: str = "luma-direction"
    colour: str = "klt"
    frame: str = "cholesky"
    ridge: float = FRAME_RIDGE
    order: str = "energy"
    chroma_maps: int | None = None

    def __post_init__(self):
        for name, allowed in (("chroma", CHROMA), ("colour", ("klt", "opponent")), ("frame", ("cholesky", "identity")),
                              ("order", ("energy", "natural"))):
            if getattr(self, name) not in allowed:
                raise SrbfError(f"V2Options.{name} must be one of {', '.join(allowed)}, not {getattr(self, name)!r}")
        if not (isinstance(self.ridge, (int, float)) and 1e-9 <= self.ridge <= 1e3):
            raise SrbfError(f"V2Options.ridge must be a number in [1e-9, 1e3], not {self.ridge!r}")
        if self.chroma_maps is not None and not (isinstance(self.chroma_maps, int) and self.chroma_maps >= 0):
            raise SrbfError(f"V2Options.chroma_maps must be an integer >= 0 or None, not {self.chroma_maps!r}")


def codec_header_v2(height: int, width: int, *, bpp: float, levels: int | None = None, chroma: str = "luma-direction",
                    linear: bool = True, ridge: float = FRAME_RIDGE, frame: str = "cholesky", tile: int | None = None) -> dict:
    """The header's ``codec`` object of version 2 (the frame's CRC is added once known),
    or of version 3 with ``tile`` (coefficients per band side of a tile, 8…4096).
    A neural basis (``linear=False``) gets the identity frame and per-channel chroma."""
    if tile is not None and (isinstance(tile, bool) or not isinstance(tile, (int, np.integer)) or not 8 <= tile <= 4096):
        raise SrbfError(f"tile must be an integer in 8..4096 (coefficients per band side), got {tile!r}", param="tile")
    L = default_levels(height, width) if levels is None else int(levels)
    if tile is not None and max(tile_counts(height, width, L, int(tile))) > 0xFFFF:
        raise SrbfError(f"tile {tile} makes more than 65535 tiles of one level at {width}x{height}: take a larger tile", param="tile")
    L = default_levels(height, width) if levels is None else int(levels)
    if not (1 <= L <= 12):
        raise SrbfError(f"wavelet levels must be in 1..12, got {levels}")
    if chroma not in CHROMA:
        raise SrbfError(f"chroma must be one of {', '.join(CHROMA)}, not {chroma!r}")
    frame = {"kind": "cholesky", "ridge": float(ridge)} if linear and frame == "cholesky" else {"kind": "identity"}
    return {"name": NAME, "version": 2, "wavelet": "cdf97-lifting-symmetric", "levels": L, "gains": "all-levels",
            "quantizer": "deadzone", "recon_offset": RECON, "entropy": "range-coder (constriction), backward-adaptive context classes",
            "allocation": "rd", "target_bpp": bpp, "frame": frame, "chroma": chroma if linear else "planes",
            **({"version": 3, "tile": int(tile)} if tile is not None else {})}


def n_tiles(codec: dict, H: int, W: int) -> int:
    """Chunks of a version-3 file: its tiles at every level."""
    return len(tile_grid(H, W, int(codec["levels"]), int(codec["tile"])))


def encode_maps_v2(maps, codec: dict, R, C, *, target_bytes: float, overhead: int, workers: int | None = None, tol: float = 0.01,
                   order=None, chroma_maps: int | None = None):
    """Version 2: the planes of ``maps (k, H, W, 3)`` in the frame ``R`` and orthonormal
    colour ``C`` (:func:`.frame.forward_planes`), transformed, and all coded with the one
    step that brings payloads plus ``overhead`` to ``target_bytes`` (within ``tol``).

    Memory: besides ``maps``, the planes (as many floats as the maps, plus two planes with
    chroma prediction), transformed in place, and per worker one plane of int32.
    Returns ``(payloads in plane order, info)``."""
    k, H, W, _ = maps.shape
    L = int(codec["levels"])
    predict = codec.get("chroma") == "luma-direction"
    N = n_planes(k, predict)
    t = plane_threads(N, N * H * W) if workers is None else max(1, int(workers))
    if isinstance(maps, MapFile):  # out of core: the same planes, a strip or a plane at a time, on disk
        coef, amax, hist = encode_planes_v2(maps, R, C, predict, L, order, chroma_maps, scratch=maps.directory, workers=workers)
    else:
        hist = None
        planes = forward_planes(maps, R, C, predict, threads=t, order=order)
        if chroma_maps is not None:  # chroma (residuals) of the first chroma_maps frame planes only
            for i in range(min(chroma_maps, k), k):
                planes[3 * i + 1] = 0.0
                planes[3 * i + 2] = 0.0
        coef = fwd97(planes, L, inplace=True, threads=t)
        amax = float(max(-coef.min(), coef.max())) if coef.size else 0.0
    try:
        if not (np.isfinite(amax) and amax <= MAX_COEFFICIENT):
            raise SrbfError(f"the maps hold values whose wavelet coefficients reach {amax:.3g}, beyond what {NAME} can code "
                            f"(|c| <= {MAX_COEFFICIENT:g}): rescale the reference images, or store the maps with --raw")
        payload = target_bytes - overhead
        tiled = codec.get("version") == 3
        enc = (lambda st: encode_tiles(coef, st, L, int(codec["tile"]), threads=t)) if tiled else None  # noqa: E731
        chunks, step, rounds, walks = code_one_step(coef, L, payload, workers=workers, tol=tol, version=2, encode=enc, hist=hist)
    finally:
        if isinstance(maps, MapFile):
            coef.close()
    if tiled:  # per plane its tiles' payloads: a chunk per tile holds every plane's
        per_plane = chunks
        chunks = [bytes(pack_chunk([per_plane[i][ti] for i in range(N)])) for ti in range(len(per_plane[0]))]
        sizes = [sum(map(len, p)) for p in per_plane]
        nz = [any(len(c) > 1 for c in p) for p in per_plane]
    else:
        sizes = [len(c) for c in chunks]
        nz = [len(c) > 1 for c in chunks]
    info = {"levels": L, "version": codec.get("version", 2), "allocation": "rd", "step": step, "rounds": rounds, "overhead_bytes": overhead,
            "target_bytes": target_bytes, "walks_per_plane": walks, "planes": N,
            "nonzero_planes": {"luma": int(sum(nz[0 : 3 * k : 3])), "chroma": int(sum(nz[1 : 3 * k : 3]) + sum(nz[2 : 3 * k : 3])),
                               "chroma_bases": int(sum(nz[3 * k :]))},
            "bytes": {"luma": int(sum(sizes[0 : 3 * k : 3])), "chroma": int(sum(sizes[1 : 3 * k : 3]) + sum(sizes[2 : 3 * k : 3])),
                      "chroma_bases": int(sum(sizes[3 * k :]))}}
    if tiled:
        info["tiles"] = len(chunks)
    return chunks, info


def encode_maps_to_rate(maps, codec: dict, matrix, *, target_bytes: float, overhead: int, workers: int | None = None,
                        max_rounds: int = 6, tol: float = 0.01):
    """Code ``maps (k, H, W, 3)`` so that the payloads plus ``overhead`` bytes (header and
    chunk table) come within ``tol`` of ``target_bytes``.

    Bytes are split Y:U:V by ``codec['split']`` (the paper's 2:1:1) and equally between
    maps (or by ``allocation='variance'``).  With ``chroma_floor`` a chroma channel is
    never quantized more finely than its map's luma: on the near-grey maps of most
    scenes a strict 2:1:1 split spends half the bytes on chroma at steps 5–10× finer
    than luma; those bytes go to luma instead.  The planes are coded by ``workers``
    threads (default: one per core for large inputs); the bytes are the same whatever
    the count.  Besides ``maps``, memory holds one float32 copy of them (the
    coefficients) and per worker one plane of int32.

    Returns ``(payloads, info)``: ``3k`` chunk payloads (map-major, Y U V) and the
    rate-control record.
    """
    k, H, W, _ = maps.shape
    L = int(codec["levels"])
    planes = to_yuv(maps, matrix)  # (k, 3, H, W): the one copy, transformed in place below
    share = allocation_shares(planes, codec["split"], k, codec["allocation"]).reshape(-1)
    coef = fwd97(planes.reshape(k * 3, H, W), L, inplace=True, threads=workers)
    del planes
    amax = float(max(-coef.min(), coef.max())) if coef.size else 0.0  # no |coef| temporary
    if not (np.isfinite(amax) and amax <= MAX_COEFFICIENT):
        raise SrbfError(f"the maps hold values whose wavelet coefficients reach {amax:.3g}, beyond what {NAME} can code "
                        f"(|c| <= {MAX_COEFFICIENT:g}): rescale the reference images, or store the maps with --raw")
    payload = target_bytes - overhead
    chunks, steps, rounds, walks = code_to_rate(coef, L, share, payload, chroma_floor=codec["chroma_floor"], workers=workers,
                                                max_rounds=max_rounds, tol=tol, overhead=overhead)
    info = {"levels": L, "version": 1, "allocation": codec["allocation"], "rounds": rounds, "steps": steps.tolist(), "overhead_bytes": overhead, "target_bytes": target_bytes,
            "walks_per_plane": walks}
    return chunks, info


def codec_version(header) -> int:
    """The wavelet bitstream version a header declares (absent means 1)."""
    return header["codec"].get("version", 1)


def _check_params(header, path):
    try:
        codec = header["codec"]
        version = codec.get("version", 1)
        if version not in VERSIONS_READ:
            raise FormatError(f"{path}: wavelet codec version {version!r} is not supported "
                              f"(this decoder reads version {', '.join(map(str, VERSIONS_READ))} of {NAME})")
        L = int(codec["levels"])
        if version == 1:
            matrix = np.asarray(header["colour"]["matrix"], np.float64)
            if matrix.shape != (3, 3) or abs(np.linalg.det(matrix)) < 1e-9:
                raise ValueError("bad colour matrix")
        else:
            matrix = check_orthonormal(header["colour"]["matrix"], path)
        if not (1 <= L <= 12):
            raise ValueError("bad codec parameters")
    except FormatError:
        raise
    except Exception as e:
        raise FormatError(f"{path}: wavelet codec parameters in the header are invalid ({e})") from None
    return L, matrix, version


def chunks_needed(header, k: int, idx, region=None, level: int = 0) -> list:
    """The chunks ``(map, channel)`` that decoding maps ``idx`` reads: their own three in
    version 1; in version 2 every plane (a map mixes the frame's planes, and chroma
    prediction needs all of luma); in version 3 the tiles ``(index, level)`` that the
    region at that resolution level needs."""
    v = header["codec"].get("version", 1)
    if v == 1:
        return [(i, c) for i in idx for c in range(3)]
    if v == 3:
        H, W, L = int(header["height"]), int(header["width"]), int(header["codec"]["levels"])
        win = Windows(H, W, L, level, *region_at_level(region, H, W, L, level))
        return [(t.index, t.j) for t in win.tiles(tile_grid(H, W, L, int(header["codec"]["tile"])))]
    return plane_ids(k, header["codec"].get("chroma") == "luma-direction")


def decode_maps(data: dict, idx, header, path, workers: int | None = None, basis=None, directions=None, region=None,
                level: int = 0) -> np.ndarray:
    """RGB maps ``(len(idx), H, W, 3)`` float32 from wavelet chunks ``{(map, channel): bytes}``.

    Version 1: maps are decoded a few at a time (their planes by threads), so memory holds
    the output and the coefficients of those few maps.  Version 2 needs ``basis`` and the
    reference ``directions`` (the frame) and decodes every plane, then each pixel.
    ``region`` ``(x, y, w, h)`` and ``level`` (versions 2 and 3): the maps of that region at
    1/2^level resolution (docs/bitstream.md §4b); version 3 reads only its tiles.
    """
    H, W = int(header["height"]), int(header["width"])
    L, matrix, version = _check_params(header, path)
    if version == 1 and (region is not None or level):
        raise SrbfError(f"{path}: a region or level needs bitstream 2 or 3 (this file is version 1)")
    if version >= 2:
        return _decode_v2(data, idx, header, path, L, matrix, workers, basis, directions, region, level)
    n = len(idx)
    out = np.empty((n, H, W, 3), np.float32)
    t = plane_threads(3 * n, 3 * n * H * W) if workers is None else workers
    group = max(1, -(-2 * t // 3))  # maps per round: about two planes per thread
    inv = np.linalg.inv(np.asarray(matrix, np.float64)).astype(np.float32)
    try:
        for a in range(0, n, group):
            sel = idx[a : a + group]
            payloads = [data[(i, c)] for i in sel for c in range(3)]
            coef = decode_planes(payloads, H, W, L, threads=t)
            inv97(coef, L, inplace=True, threads=t)
            c4, o4 = coef.reshape(len(sel), 3, H, W), out[a : a + len(sel)]
            map_threads(lambda j, c4=c4, o4=o4: planes_to_pixels(c4[j], inv, o4[j]), len(sel), t)
    except FormatError as e:
        raise FormatError(f"{path}: {e}") from None
    except Exception as e:  # garbage that passed the checksum cannot happen by accident; never crash
        raise FormatError(f"{path}: wavelet data does not decode ({type(e).__name__})") from None
    return out


def _planes_v3(data, header, N, L, t, win, full):
    """Version 3's coefficients: every plane whole (``full``), else the windows ``win`` needs."""
    H, W = int(header["height"]), int(header["width"])
    B = int(header["codec"]["tile"])
    grid = tile_grid(H, W, L, B)
    tiles = list(grid) if full else win.tiles(grid)
    parts = unpack_all(data, tiles, N)
    if full:
        out = np.empty((N, H, W), np.float32)
        map_threads(lambda i: decode_plane_v3(parts, i, H, W, L, B, out[i]), N, t)
        return out
    out = win.blocks(N)
    map_threads(lambda i: decode_tiles(parts, i, tiles, H, W, L, lambda mini, tl: win.put(out, i, mini, tl)), N, t)
    return out


def _decode_v2(data, idx, header, path, L, matrix, workers, basis, directions, region=None, level=0):
    H, W = int(header["height"]), int(header["width"])
    codec = header["codec"]
    k = basis.k
    predict = codec.get("chroma") == "luma-direction"
    R, T, order, crc = frame_matrices(codec, basis, directions)
    want = (codec.get("frame") or {}).get("crc32")
    if crc is not None and want is not None and want != crc:
        log.warning("%s: the frame computed here differs from the encoder's (CRC %08x, the header says %08x): a basis "
                    "function's value fell on the other side of a 2^-20 grid midpoint on this machine, so the decoded maps "
                    "may differ from the encoder's by rounding", path, crc, want)
    ids = plane_ids(k, predict)
    N = len(ids)
    t = plane_threads(N, N * H * W) if workers is None else workers
    box = region_at_level(region, H, W, L, level)
    full = region is None and level == 0
    win = None if full else Windows(H, W, L, level, *box)
    try:
        if codec.get("version") == 3:
            coef = _planes_v3(data, header, N, L, t, win, full)
        else:
            coef = decode_planes([data[i] for i in ids], H, W, L, threads=t, version=2)
            if not full:
                blocks = win.blocks(N)
                for i in range(N):
                    win.from_plane(blocks, i, coef[i])
                coef = blocks
        if full:
            inv97(coef, L, inplace=True, threads=t)
        else:
            coef = win.synthesize(coef, threads=t)
            if level:
                coef *= level_scale(level)
        return inverse_maps(coef, T, matrix, predict, idx, threads=t, order=order)
    except FormatError as e:
        raise FormatError(f"{path}: {e}") from None
    except Exception as e:  # garbage that passed the checksum cannot happen by accident; never crash
        raise FormatError(f"{path}: wavelet data does not decode ({type(e).__name__})") from None
