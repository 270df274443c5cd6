"""The wavelet map codec ``wavelet-v1`` (paper §6; docs/bitstream.md): relighting maps to
chunk payloads and back.

Each map's three channels are turned into YUV (the header's colour matrix) and each
channel plane is transformed (:mod:`.transform`), quantized (:mod:`.quantize`) and
entropy coded (:mod:`.entropy`) on its own, so a chunk of the file is one (map,
channel) and can be decoded alone.  :func:`encode_maps_to_rate` meets a target size
with :mod:`.ratecontrol`; nothing here writes files (that is :mod:`.container`'s job).
"""
from __future__ import annotations

import numpy as np

from .._errors import FormatError, SrbfError
from .._threads import map_threads, plane_threads
from .coder import decode_planes
from .lifting import planes_to_pixels
from .quantize import RECON
from .ratecontrol import allocation_shares, code_to_rate
from .transform import default_levels, fwd97, inv97

__all__ = ["NAME", "VERSION", "VERSIONS_READ", "YUV_MATRIX", "codec_header", "encode_maps_to_rate", "decode_maps"]

NAME = "wavelet-v1"
#: the bitstream version this encoder writes (``codec.version`` in the header); it moves
#: whenever the coded bytes change
VERSION = 1
#: the versions this decoder reads
VERSIONS_READ = (1,)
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
        raise SrbfError(f"allocation must be 'equal' or 'variance', not {allocation!r}")
    return {"name": NAME, "version": VERSION, "wavelet": "cdf97-lifting-symmetric", "levels": L,
            "quantizer": "deadzone", "recon_offset": RECON, "entropy": "range-coder (constriction), backward-adaptive context classes",
            "allocation": allocation, "target_bpp": bpp, "split": list(split), "chroma_floor": bool(chroma_floor)}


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
    info = {"levels": L, "rounds": rounds, "steps": steps.tolist(), "overhead_bytes": overhead, "target_bytes": target_bytes,
            "walks_per_plane": walks}
    return chunks, info


def _check_params(header, path):
    try:
        codec = header["codec"]
        version = codec.get("version", 1)
        if version not in VERSIONS_READ:
            raise FormatError(f"{path}: wavelet codec version {version!r} is not supported "
                              f"(this decoder reads version {', '.join(map(str, VERSIONS_READ))} of {NAME})")
        L = int(codec["levels"])
        matrix = np.asarray(header["colour"]["matrix"], np.float64)
        if not (1 <= L <= 12) or matrix.shape != (3, 3) or abs(np.linalg.det(matrix)) < 1e-9:
            raise ValueError("bad codec parameters")
    except FormatError:
        raise
    except Exception as e:
        raise FormatError(f"{path}: wavelet codec parameters in the header are invalid ({e})") from None
    return L, matrix


def decode_maps(data: dict, idx, header, path, workers: int | None = None) -> np.ndarray:
    """RGB maps ``(len(idx), H, W, 3)`` float32 from wavelet chunks ``{(map, channel): bytes}``.

    Maps are decoded a few at a time (their planes by threads), so memory holds the
    output and the coefficients of those few maps.
    """
    H, W = int(header["height"]), int(header["width"])
    L, matrix = _check_params(header, path)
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
