"""Encoding and decoding beyond memory: when to go out of core, and how (the API side of
:mod:`srbf.codec.outofcore`).

:func:`plan_out_of_core` compares what an in-memory encode would hold (:func:`in_memory_bytes`)
with the ``memory`` allowed (default :func:`half_the_machine`) and, beyond it, returns the
strip size and coding threads that keep inside it; :func:`fit_out_of_core` fits a linear
basis strip by strip into maps on disk; :func:`decode_out_of_core` decodes a bitstream-2
file plane by plane into maps on disk.
"""
from __future__ import annotations

import os
import time

import numpy as np

from .._errors import FormatError, SrbfError
from .._threads import map_threads, plane_threads
from ..model.fitting import FitResult, _defaults, _resolve_basis
from ..model.projection import STREAM_BATCH_BYTES
from ..registry import linear_names
from ..registry import spec as basis_spec
from . import wavelet
from .coder import decode_planes
from .container import read_chunks, read_header
from .frame import frame_matrices, inverse_maps, plane_ids
from .header import check_header, header_directions
from .outofcore import DEFAULT_STRIP_BYTES, MapFile, PlaneFile, fit_to_file, strip_rows
from .results import Decoded
from .tiles import decode_plane_v3, tile_grid, unpack_all
from .transform import inv97

__all__ = ["in_memory_bytes", "half_the_machine", "plan_out_of_core", "fit_out_of_core", "decode_out_of_core"]


def in_memory_bytes(k: int, H: int, W: int) -> int:
    """About what fitting and coding ``k`` maps of ``H × W`` in memory hold at their peak:
    the maps, the planes, λ and N_o (``(2k + 2)·12`` bytes a pixel) and two batches of images."""
    return (2 * k + 2) * 12 * H * W + 2 * STREAM_BATCH_BYTES


def half_the_machine() -> int:
    """Half the machine's physical memory in bytes: the default ``memory`` of encode and decode."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2)
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return 8 << 30


def plan_out_of_core(data, basis, k, raw, allocation, memory, force: bool = False) -> dict | None:
    """None when the encode fits ``memory`` (default: half the machine's) in memory (and
    ``force`` is off: a Dask fit is out of core whatever the size), else the out-of-core
    plan ``{"memory", "strip_bytes", "threads", "in_memory_bytes"}``; a representation
    that cannot be coded out of core is refused here with the numbers."""
    if memory is not None and not (np.isfinite(memory) and memory >= 64 << 20):
        raise SrbfError(f"memory must be at least 64 MiB (64M), got {memory:g} bytes", param="memory")
    budget = int(memory) if memory is not None else half_the_machine()
    H, W = data.height, data.width
    kk = k if k is not None else basis_spec(basis).default_k if basis in linear_names() or basis in ("pca", "neural") else 25
    need = in_memory_bytes(kk, H, W)
    if need <= budget and not force:
        return None
    gib = lambda b: f"{b / 2**30:.1f} GiB" if b >= 1 << 30 else f"{b / 2**20:.0f} MiB"  # noqa: E731
    if basis not in linear_names() or basis == "pca" or raw or allocation != "rd":
        what = "raw maps" if raw else f"bitstream 1 (--allocation {allocation})" if allocation != "rd" else f"--basis {basis}"
        raise SrbfError(f"{H}x{W} at k = {kk} needs about {gib(need)} in memory, beyond the {gib(budget)} allowed; "
                        f"out of core only the linear bases are coded, with bitstream 2 — not {what}", param="memory") if not force else \
            SrbfError(f"--scheduler fits the linear bases out of core, with bitstream 2 — not {what}", param="scheduler")
    plane = 4 * H * W
    per_thread = 5 * plane  # a plane, its quantized copy and the walk's temporaries
    threads = max(1, min(plane_threads(3 * kk, 3 * kk * H * W), (budget // 2) // per_thread))
    if per_thread > budget:
        raise SrbfError(f"{H}x{W}: coding one plane takes about {gib(per_thread)}, beyond the {gib(budget)} allowed",
                        param="memory")
    return {"memory": budget, "strip_bytes": int(max(8 << 20, min(budget // 8, 512 << 20))), "threads": int(threads), "in_memory_bytes": need}


def fit_out_of_core(data, basis, k, method, spread_scale, plan, scratch, progress, scheduler=None) -> FitResult:
    k, method = _defaults(data, basis, k, method)
    b, search = _resolve_basis(data, basis, k, data.directions, data.frame, method, 1e-3, "newton", spread_scale)
    n, H = data.n_lights, data.height
    maps, info = fit_to_file(data, b, method, scratch=scratch, strip_bytes=plan["strip_bytes"], scheduler=scheduler,
                             progress=(lambda rows: progress(n * rows / H)) if progress else None)
    maps.consumable = True  # only encode_maps reads them: each strip's disk back once it is coded
    info["spread_search"] = search
    info["dataset"] = os.path.realpath(str(data.path))
    return FitResult(maps, b, np.zeros(0, np.float32), np.zeros(0, np.float32), info, np.asarray(data.directions, np.float64))


def decode_out_of_core(path, indices=None, scratch=None, workers=None, strip_bytes: int | None = None):
    """:func:`srbf.decode` into a :class:`MapFile` (the caller closes ``.maps``): each
    plane decoded and inverse-transformed alone into a :class:`PlaneFile`, then the frame
    and colour undone strip by strip — the in-memory decoder's arithmetic, plane for plane
    and pixel for pixel, so the same maps.  Bitstreams 2 and 3 (version 1 decodes a few maps
    at a time already)."""
    t0 = time.perf_counter()
    info = read_header(path)
    h = info.header
    k, H, W, basis, codec_name = check_header(info, out_of_core=True)
    if codec_name != "wavelet-v1" or int(h["codec"].get("version", 1)) not in (2, 3):
        raise SrbfError(f"{info.path}: decoding out of core reads bitstream 2 or 3 (this file is {codec_name} "
                        f"version {h['codec'].get('version', 1)}); decode it in memory")
    idx = list(range(k)) if indices is None else [int(i) for i in indices]
    for i in idx:
        if not (0 <= i < k):
            raise SrbfError(f"map index {i} out of range 0..{k - 1}")
    L, matrix, _ = wavelet._check_params(h, info.path)
    codec = h["codec"]
    predict = codec.get("chroma") == "luma-direction"
    _, T, order, _ = frame_matrices(codec, basis, header_directions(h))
    ids = plane_ids(k, predict)
    N = len(ids)
    tiled = codec.get("version") == 3
    if tiled:
        grid = tile_grid(H, W, L, int(codec["tile"]))
        data = unpack_all(read_chunks(info, [(g.index, g.j) for g in grid]), grid, N)
    else:
        data = read_chunks(info, ids)
    t = plane_threads(N, N * H * W) if workers is None else max(1, int(workers))
    pf = PlaneFile(N, H, W, scratch)
    out = None
    try:
        def one(i):
            if tiled:
                c = np.empty((1, H, W), np.float32)
                decode_plane_v3(data, i, H, W, L, int(codec["tile"]), c[0])
            else:
                c = decode_planes([data[ids[i]]], H, W, L, threads=1, version=2)
            inv97(c, L, inplace=True, threads=1)
            pf.write_plane(i, c[0])

        try:
            map_threads(one, N, t)
        except FormatError as e:
            raise FormatError(f"{info.path}: {e}") from None
        except SrbfError:
            raise
        except Exception as e:  # garbage that passed the checksum: never crash
            raise FormatError(f"{info.path}: wavelet data does not decode ({type(e).__name__})") from None
        data.clear()  # the payloads are no longer needed
        rows = strip_rows(W, (N + 3 * len(idx)) * W * 4, strip_bytes or DEFAULT_STRIP_BYTES)
        out = MapFile(len(idx), H, W, scratch, rows=rows)
        for y0 in range(0, H, rows):
            y1 = min(H, y0 + rows)
            planes = np.stack([pf.read_rows(i, y0, y1) for i in range(N)])
            maps = inverse_maps(planes, T, matrix, predict, idx, threads=t, order=order)
            if not np.all(np.isfinite(maps)):
                raise FormatError(f"{info.path}: decoded maps contain NaN or Inf (corrupt file)")
            out.write_rows(y0, maps)
    except BaseException:
        if out is not None:
            out.close()
        raise
    finally:
        pf.close()
    return Decoded(out, idx, basis, h, info.file_bytes, time.perf_counter() - t0)
