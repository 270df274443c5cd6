"""Encode relighting maps into a ``.srbf`` file and decode them (fit → code → container).

:func:`encode_maps` takes maps that are already fitted (numpy in) and writes them either
as raw floats or coded with the wavelet map codec at a target overall bit rate;
:func:`encode` fits a dataset first.  :func:`decode` returns the maps and basis,
reading only the chunks of the maps asked for.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
import time
import warnings

import numpy as np

from .._checks import file_stamp, is_integer, memory_budget, ordinal
from .._errors import FormatError, SrbfError
from ..io.dataset import Dataset
from ..metrics import bits_per_pixel
from ..model.bases import Basis
from ..model.fitting import FitResult, fit
from ..model.neural import train_neural
from ..model.sphere import Frame
from ..registry import spec as basis_spec
from . import wavelet
from .container import file_size, read_chunks, read_header, write_file
from .frame import OPPONENT, basis_values, energy_order, frame_matrices, gram, klt_colour, n_planes, plane_ids
from .header import basis_from_header, build_header, check_header, header_directions, lights_header
from .large import fit_out_of_core, plan_out_of_core
from .outofcore import MapFile
from .results import Decoded, EncodeResult
from .select import DEFAULT_BUDGET_S, choose
from .tiles import region_at_level, tile_grid

__all__ = ["encode", "encode_maps", "fit_representation", "decode", "Decoded", "EncodeResult"]

_RAW = {"float32": ("raw-f32", 0, "<f4"), "float16": ("raw-f16", 1, "<f2")}


def _spread_fields(basis):
    if basis.kind != "srbf":
        return None, None
    return basis.spread, (basis.recipe or {}).get("spread_scale", 1.0)


def encode_maps(maps, basis: Basis, directions=None, path=None, *, bpp: float | None = 0.05, raw: bool = False, raw_dtype: str = "float32",
                sampling: dict | None = None, frame: Frame | None = None, irradiance=math.pi, fit_info: dict | None = None,
                source: str | None = None, allocation: str = "rd", split=(2, 1, 1), levels: int | None = None,
                chroma_floor: bool = True, workers: int | None = None,
                held_out: dict | None = None, chroma: str = "luma-direction", options=None, lights=None,
                values: str = "linear", selection: dict | None = None, tile: int | None = None) -> EncodeResult:
    """Write relighting maps as a ``.srbf`` file (atomically).

    Parameters
    ----------
    maps : ndarray, shape (k, H, W, 3), float32
    basis : SRBFBasis, SHBasis or PCABasis
        The k functions the maps weight.
    directions : ndarray, shape (M, 3)
        Unit light directions of the M reference images (their count sets the bit rate).
        ``lights`` is its old name (deprecated).
    path : output path
    bpp : float
        Target overall bit rate (docs/design.md §2; the real file's bytes, header included).
    raw : bool
        Store the maps as floats (``raw_dtype`` 'float32' or 'float16') instead of coding them.
    sampling : dict, optional
        ``{"grid": {"n_theta", "n_phi", "hemisphere"}}`` or ``{"hammersley": {"n", "hemisphere"}}``:
        stored instead of the directions when it regenerates them (with ``held_out``, when it
        does so without every n-th light).
    frame : Frame, optional
        The lighting frame (default: the basis's).
    irradiance : float or (3,)
        E of the reference images (docs/design.md §2).
    fit_info : dict, optional
        ``method``, ``tol``, ``rho`` of the fit, recorded in the header.
    source : str, optional
        Name of the source dataset, recorded in the header.
    allocation : {'rd', 'equal', 'variance'}
        'rd' (default): bitstream version 2 — the maps in the orthonormal frame of their
        basis over ``lights`` and an orthonormal colour space, all planes with one quantizer
        step (rate–distortion optimal).  'equal' (the paper) or 'variance' (the optimal
        allocation the paper compares against): version 1, bytes per map and Y:U:V split.
    split : (3,) numbers
        Version 1: Y:U:V byte split (the paper's 2:1:1).
    levels : int, optional
        Wavelet decomposition levels (default: the coarsest band 4–8 pixels on its short side, 1..6).
    chroma_floor : bool
        Version 1: never quantize U/V more finely than Y (their unused share goes to Y).
    chroma : {'luma-direction', 'planes'}
        Version 2: predict each pixel's chroma from its luma vector (one base plane per
        chroma channel plus residuals, default) or code every chroma plane as it is.
    options : srbf.codec.V2Options, optional
        Version 2's other encoder choices (colour transform, frame, ridge, order); its
        ``chroma`` gives way to ``chroma`` when that is not the default.
    workers : int, optional
        Threads that code the planes (default: one per core for large maps; the bytes
        do not depend on it).
    held_out : dict, optional
        ``{"every": n, "of": M}``: the lights are the source dataset's without every n-th
        (recorded in the header; ``srbf eval`` then scores the held-out lights).
    values : {'linear', 'display'}
        What the maps reconstruct: linear radiance (default) or display (sRGB-encoded)
        values, as relight/OpenLIME fits do (``srbf import-relight``); outputs then skip
        the sRGB curve (PNG, viewer) or undo it (EXR, ``decode``, ``eval``).
    selection : dict, optional
        ``basis='auto'``'s record (:func:`srbf.codec.select.choose`), kept in the header.
    tile : int, optional
        Write bitstream 3: version 2's planes in tiles of ``tile`` coefficients per band
        side at every resolution level (docs/bitstream.md §4b), so that
        ``decode(region=, level=)`` reads only the tiles it needs (``srbf encode --tiled``).

    Returns
    -------
    EncodeResult
    """
    t0 = time.perf_counter()
    ooc = isinstance(maps, MapFile)  # maps on disk (srbf.codec.outofcore): coded a strip or a plane at a time
    if not ooc:
        maps = np.asarray(maps, np.float32)
    if maps.ndim != 4 or maps.shape[-1] != 3 or maps.shape[0] != basis.k:
        raise SrbfError(f"maps must have shape ({basis.k}, H, W, 3) for this basis, got {maps.shape}")
    if not (np.isfinite(maps.max_abs()) if ooc else all(np.isfinite(maps[i]).all() for i in range(maps.shape[0]))):  # no full-size mask
        raise SrbfError("maps contain NaN or Inf")
    if ooc and (raw or allocation != "rd"):
        raise SrbfError("maps on disk (out of core) are coded by bitstream 2 only (allocation 'rd', not raw)")
    if raw_dtype not in _RAW:
        raise SrbfError(f"raw dtype must be float32 or float16, not {raw_dtype!r}")
    if not raw and (bpp is None or not (np.isfinite(bpp) and 0 < bpp <= 64)):
        raise SrbfError(f"bpp must be in (0, 64], got {bpp}", param="bpp")
    k, H, W, _ = maps.shape
    directions = _renamed(directions, lights, "directions", "lights", "encode_maps")
    if directions is None or path is None:
        raise SrbfError("encode_maps needs the maps' light directions and an output path")
    dirs = np.asarray(directions, np.float64).reshape(-1, 3)
    M = len(dirs)
    frame = frame or basis.frame
    header = build_header(k, H, W, basis, lights_header(dirs, frame, sampling, (held_out or {}).get("every")), frame, irradiance, fit_info=fit_info,
                          source=source, n_lights=M, held_out=held_out, values=values)
    if selection is not None:
        header["selection"] = selection
    if raw:
        name, code, dt = _RAW[raw_dtype]
        if raw_dtype == "float16" and np.abs(maps).max() > np.finfo(np.float16).max:
            raise SrbfError(f"the maps reach {np.abs(maps).max():.3g}, beyond float16 (65504): store them as float32", param="half")
        header["colour"] = {"space": "rgb"}
        header["codec"] = {"name": name}
        chunks = [(i, c, code, np.ascontiguousarray(maps[i, :, :, c], dtype=dt).tobytes()) for i in range(k) for c in range(3)]
        rc = {}
    elif allocation == "rd":
        opt = options or wavelet.V2Options()
        if chroma != "luma-direction":
            opt = dataclasses.replace(opt, chroma=chroma)
        linear = getattr(basis, "linear", True)
        header["codec"] = wavelet.codec_header_v2(H, W, bpp=bpp, levels=levels, chroma=opt.chroma, linear=linear, ridge=opt.ridge,
                                                  frame=opt.frame, tile=tile)
        # the frame exactly as a decoder computes it: from the header's basis and lights
        hb = basis_from_header(header["basis"])
        fr = header["codec"]["frame"]
        A = gram(basis_values(hb, header_directions(header))) if fr["kind"] == "cholesky" else None
        if A is not None and opt.order == "energy":
            fr["order"] = energy_order(A, maps, fr["ridge"])
        R, _, order, crc = frame_matrices(header["codec"], hb, None, A=A)
        C = klt_colour(maps, R, order) if opt.colour == "klt" else OPPONENT
        header["colour"] = {"space": "orthonormal", "matrix": C.tolist()}
        if crc is not None:
            header["codec"]["frame"]["crc32"] = crc
        predict = header["codec"]["chroma"] == "luma-direction"
        grid = tile_grid(H, W, header["codec"]["levels"], tile) if tile is not None else None
        # bitstream 3: a chunk per tile, each with its planes' lengths (about a byte each)
        overhead = file_size(header, [0] * len(grid)) + len(grid) * n_planes(k, predict) if grid else file_size(header, [0] * n_planes(k, predict))
        target = bpp * M * W * H / 8.0
        if target - overhead < n_planes(k, predict) * 8:
            raise SrbfError(f"bpp {bpp} is too low for this file: its header and chunk table alone take {overhead} bytes "
                            f"({bits_per_pixel(overhead, M, W, H):.4f} bpp)", param="bpp")
        if opt.chroma_maps is not None:
            header["codec"]["chroma_maps"] = int(opt.chroma_maps)  # informative: the other chroma planes are zero
        payloads, rc = wavelet.encode_maps_v2(maps, header["codec"], R, C, target_bytes=target, overhead=overhead,
                                              workers=workers, order=order,
                                              chroma_maps=opt.chroma_maps)
        ids = [(t.index, t.j) for t in grid] if grid else plane_ids(k, predict)
        chunks = [(m, c, 2, p) for (m, c), p in zip(ids, payloads)]
        rc["seconds"] = time.perf_counter() - t0
    elif allocation in ("equal", "variance"):
        header["colour"] = {"space": "yuv", "matrix": wavelet.YUV_MATRIX.tolist(), "split": list(split)}
        header["codec"] = wavelet.codec_header(H, W, bpp=bpp, levels=levels, allocation=allocation, split=split, chroma_floor=chroma_floor)
        overhead = file_size(header, [0] * (3 * k))
        target = bpp * M * W * H / 8.0
        if target - overhead < 3 * k * 8:
            raise SrbfError(f"bpp {bpp} is too low for this file: its header and chunk table alone take {overhead} bytes "
                            f"({bits_per_pixel(overhead, M, W, H):.4f} bpp)", param="bpp")
        payloads, rc = wavelet.encode_maps_to_rate(maps, header["codec"], wavelet.YUV_MATRIX, target_bytes=target, overhead=overhead,
                                                   workers=workers)
        chunks = [(i // 3, i % 3, 2, p) for i, p in enumerate(payloads)]
        rc["seconds"] = time.perf_counter() - t0
    else:
        raise SrbfError(f"allocation must be one of {', '.join(wavelet.ALLOCATIONS)}, not {allocation!r}")
    nbytes = write_file(path, header, chunks)
    spread, scale = _spread_fields(basis)
    return EncodeResult(path=str(path), file_bytes=nbytes, bpp=bits_per_pixel(nbytes, M, W, H), k=k, basis=basis.kind,
                        fit_method=(fit_info or {}).get("method"), spread=spread, spread_scale=scale,
                        seconds_code=time.perf_counter() - t0, rate_control=rc)


def _renamed(new, old, new_name: str, old_name: str, where: str):
    """The value of a renamed keyword: ``new``, or ``old`` (with a DeprecationWarning); both is an error."""
    if old is None:
        return new
    if new is not None:
        raise TypeError(f"{where}() got both {new_name}= and its old name {old_name}=")
    warnings.warn(f"{where}({old_name}=...) is now {where}({new_name}=...)", DeprecationWarning, stacklevel=3)
    return old


def fit_representation(data, basis: str = "srbf", k: int | None = None, method: str | None = None, *, spread_scale=1.0,
                       epochs: int | None = None, progress=None, hdr: bool = False) -> FitResult:
    """The first level :func:`encode` codes: :func:`srbf.fit` or, for ``basis='neural'``,
    :func:`srbf.model.neural.train_neural` with a code of ``3·k`` values.  ``k`` (maps) and
    ``method`` default to the registry's (:mod:`srbf.registry`).  Returns a FitResult."""
    sp = basis_spec(basis)
    if basis == "neural":
        if method not in (None, "neural"):
            raise SrbfError(f"a neural representation is trained; method {method!r} does not apply")
        if spread_scale != 1.0:
            raise SrbfError(f"a spread scale applies to basis='srbf' only, not {basis!r}")
        k = sp.check_k(sp.default_k if k is None else k)
        maps, nb, info = train_neural(data, code=3 * k, epochs=epochs, progress=progress, hdr=hdr)
        res = FitResult(maps, nb, np.zeros(0, np.float32), np.zeros(0, np.float32), info, np.asarray(data.directions, np.float64))
        res.info["dataset"] = os.path.realpath(str(data.path))
        return res
    if hdr:
        raise SrbfError(f"hdr training applies to basis='neural' (the linear fits keep every value), not {basis!r}", param="hdr")
    return fit(data, basis=basis, k=k, method=method, progress=progress, spread_scale=spread_scale)


def _check_fitted(fitted: FitResult, data, hold_out) -> None:
    """Refuse a fit that is not of ``data`` (the lights kept by ``hold_out``): its lights,
    size and dataset must be the ones coded."""
    split = f" without every {ordinal(hold_out)} light" if hold_out is not None else ""
    if not isinstance(fitted, FitResult):
        raise SrbfError(f"fitted must be a FitResult (srbf.fit), not {type(fitted).__name__}")
    if fitted.maps.ndim != 4 or fitted.maps.shape[1:] != (data.height, data.width, 3):
        raise SrbfError(f"fitted maps have shape {fitted.maps.shape}, but the dataset's images are {data.width}x{data.height}")
    if fitted.directions is None:
        raise SrbfError("fitted does not record the lights it was fitted to (FitResult.directions): fit it with srbf.fit")
    d = np.asarray(fitted.directions, np.float64)
    if d.shape != data.directions.shape or not np.allclose(d, data.directions, rtol=0, atol=1e-6):
        raise SrbfError(f"fitted was fitted to {len(d)} lights that are not the dataset's {data.n_lights}{split}"
                        + (" (a fit that saw the held-out lights cannot be scored at them)" if hold_out is not None
                           and len(d) > data.n_lights else ""))
    src = fitted.info.get("dataset")
    if src is not None and src != os.path.realpath(str(data.path)):
        raise SrbfError(f"fitted was fitted to the dataset {src}, not {os.path.realpath(str(data.path))}")


def encode(data, path, *, basis: str = "srbf", k: int | None = None, method: str | None = None, bpp: float | None = 0.05,
           raw: bool = False, raw_dtype: str = "float32", allocation: str = "rd", split=(2, 1, 1), levels: int | None = None,
           fitted: FitResult | None = None, progress=None, chroma_floor: bool = True, spread_scale: float = 1.0,
           hold_out: int | None = None, epochs: int | None = None, chroma: str = "luma-direction", options=None,
           fit_method: str | None = None, yuv_split=None, budget: float = DEFAULT_BUDGET_S, hdr: bool = False,
           memory: float | None = None, scratch=None, scheduler: str | None = None, tile: int | None = None) -> EncodeResult:
    """Fit a dataset (:func:`srbf.fit`) and write it as a ``.srbf`` file (:func:`encode_maps`).

    Parameters
    ----------
    data : srbf.Dataset
    path : path of the output file (written atomically)
    basis : {'srbf', 'sh', 'pca', 'ptm', 'hsh', 'neural', 'auto'}
        A name of :mod:`srbf.registry`, or 'auto': the candidate that scores best at a
        further hold-out of the lights at ``bpp``, within ``budget`` seconds of trials
        (:mod:`srbf.codec.select`; its record goes into the header, ``srbf info`` shows it).
    k : int, optional
        Number of maps (default: the registry's — 25; PTM 6; HSH 9; neural 3, a code of
        9 values); the file holds exactly ``k`` maps.
    method : {'constrained', 'unconstrained', 'ridge'}, optional
        The fit's method, as in :func:`srbf.fit` (default: the registry's — 'ridge' for
        PTM and HSH, as RTI tools fit them, else 'constrained').  ``fit_method`` is its old
        name (deprecated).
    bpp, raw, raw_dtype, allocation, split, levels, chroma_floor, chroma, options, tile
        As in :func:`encode_maps` (``yuv_split`` is the old name of ``split``, deprecated).
    fitted : FitResult, optional
        Reuse a fit instead of fitting again.  It must be a fit of this dataset's images
        (of the lights ``hold_out`` keeps): another dataset, size or light set is refused.
    progress : callable, optional
        Called with 1 per image read by the fit (``basis='auto'``: per candidate tried).
    spread_scale : float or 'auto'
        SRBF: the spread as a multiple of the paper's (see :func:`srbf.fit`).
    hold_out : int, optional
        Fit and code the dataset without every ``hold_out``-th light
        (:meth:`Dataset.held_out_split`); the bit rate counts the lights kept.
    hdr : bool
        ``basis='neural'``: train on the linear values, highlights above 1 included
        (:func:`srbf.model.neural.train_neural`); the default clamps to [0, 1].
    epochs : int, optional
        ``basis='neural'``: training epochs (default: about 61,000 steps' worth) (:func:`srbf.model.neural.train_neural`;
        ``progress`` is called once per epoch).
    memory : float, optional
        Bytes the encoder may hold (default: half the machine's memory).  When fitting and
        coding in memory would need more (about ``(2k + 2)·12`` bytes a pixel), a linear
        basis is fitted and coded out of core (:mod:`srbf.codec.outofcore`: strips of the
        images, planes on disk in ``scratch``, default beside ``path``), with the same coder
        and so the same bitstream; the neural and PCA representations, raw files and
        bitstream 1 are refused then, with what they would need.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask scheduler: the out-of-core fit's strips run on its
        workers (which read the dataset at the same path), the coding here; the file is the
        local out-of-core run's, byte for byte, on machines with the same numerics.

    Returns
    -------
    EncodeResult
        With ``fit_result`` set (None when fitted out of core: the maps were on disk).
    """
    t0 = time.perf_counter()
    method = _renamed(method, fit_method, "method", "fit_method", "encode")
    if yuv_split is not None:
        split = _renamed(None, yuv_split, "split", "yuv_split", "encode")
    if not isinstance(data, Dataset):
        raise SrbfError("encode needs a dataset (srbf.read_dataset); use srbf.encode_maps for maps already fitted")
    if not raw and (bpp is None or not (np.isfinite(bpp) and 0 < bpp <= 64)):
        raise SrbfError(f"bpp must be in (0, 64], got {bpp}", param="bpp")
    held = None
    name = os.path.basename(os.path.normpath(str(data.path)))
    sampling = data.sampling  # the full set's: the header then names the kept lights as that set without every n-th
    if hold_out is not None:
        held = {"every": int(hold_out), "of": data.n_lights}
        data = data.subset(data.held_out_split(hold_out)[0])
    if scheduler is not None and (fitted is not None or basis == "auto"):
        raise SrbfError("a Dask scheduler fits the dataset itself: not with fitted= or basis='auto'", param="scheduler")
    selection = None
    if basis == "auto":
        if fitted is not None or k is not None or method is not None or raw:
            raise SrbfError("basis='auto' chooses the representation, its k and its fit, at a rate: do not pass fitted, k, method "
                            "or raw", param="basis")
        selection, fitted = choose(data, bpp, budget_s=budget, neural_ok=importlib.util.find_spec("jax") is not None,
                                   fit=lambda d, b, kk: fit_representation(d, b, kk, epochs=epochs, spread_scale="auto" if b == "srbf" else 1.0,
                                                                           hdr=hdr and b == "neural"),
                                   encode=lambda m, b, dirs, p, r: encode_maps(m, b, dirs, p, bpp=r, frame=data.frame,
                                                                               irradiance=data.irradiance, allocation=allocation,
                                                                               split=split, chroma=chroma),
                                   decode=decode, progress=progress)  # fitted: a neural winner's trial model (select.REUSE)
        basis, k = selection["chosen"]["basis"], selection["chosen"]["k"]
        if basis == "srbf":  # its spread searched again on all the lights, as in each fold
            spread_scale = "auto"
        progress = None  # it counted candidates
    if fitted is not None and selection is None:
        _check_fitted(fitted, data, hold_out)
    ooc = fitted is None and plan_out_of_core(data, basis, k, raw, allocation, memory, force=scheduler is not None)
    if ooc:
        res = fit_out_of_core(data, basis, k, method, spread_scale, ooc, scratch if scratch is not None else os.path.dirname(os.path.abspath(path)),
                              progress, scheduler=scheduler)
    else:
        res = fitted or fit_representation(data, basis, k, method, spread_scale=spread_scale, epochs=epochs, progress=progress, hdr=hdr)
    t1 = time.perf_counter()
    try:
        out = encode_maps(res.maps, res.basis, data.directions, path, bpp=bpp, raw=raw, raw_dtype=raw_dtype, sampling=sampling,
                          frame=data.frame, irradiance=data.irradiance, fit_info=res.info,
                          # the dataset's name, not its path: the same data coded anywhere gives the same bytes
                          source=name, held_out=held, selection=selection, workers=ooc.get("threads") if ooc else None,
                          allocation=allocation, split=split, levels=levels, chroma_floor=chroma_floor, chroma=chroma, options=options,
                          tile=tile)
    finally:
        if ooc:
            res.maps.close()
    out = dataclasses.replace(out, seconds_fit=t1 - t0, spread_search=res.info.get("spread_search"), fit_result=None if ooc else res)
    if ooc:
        out.rate_control["out_of_core"] = {k: v for k, v in ooc.items()}
    return out


_SIZE_CHECKED = {}  # stamps of tiled files whose header size their tiles confirmed (oldest first)


def _check_corner(info, h, i, basis, H, W) -> None:
    """Walk the bottom-right tiles of one map too, at full resolution: a region away from the
    image's edges (or a coarse level) reads only tiles whose size does not depend on the
    header's width and height, so a forged size (checksums recomputed) would decode there;
    the edge tiles' streams end where the walk ends only for the size they were coded at
    (the whole decode's check).  A few small tiles, one per wavelet level."""
    corner = (W - 1, H - 1, 1, 1)
    data = read_chunks(info, wavelet.chunks_needed(h, h["k"], [i], corner, 0))
    wavelet.decode_maps(data, [i], h, info.path, basis=basis, directions=header_directions(h), region=corner, level=0)


def decode(path, indices=None, region=None, level: int = 0) -> Decoded:
    """Read the relighting maps (all, or only those at ``indices``) and the basis from a ``.srbf`` file.

    Parameters
    ----------
    path : path of a ``.srbf`` file
    indices : iterable of int, optional
        Maps to decode (default: all k); only their chunks are read.
    region : (x, y, width, height), optional
        Only these pixels (full-resolution coordinates; bitstreams 2 and 3).
    level : int
        Resolution level: the maps at 1/2^level of the full size (0 … the file's wavelet
        levels; bitstreams 2 and 3) — the region's pixels at that level,
        ``[⌊y/2^l⌋, ⌈(y+h)/2^l⌉)`` by ``[⌊x/2^l⌋, ⌈(x+w)/2^l⌉)``.  A bitstream-3 file
        (``--tiled``) reads only the tiles they need; version 2 decodes its planes whole.

    Returns
    -------
    Decoded
        ``maps`` of shape ``(len(indices), H, W, 3)`` float32 (the region's, at the level).

    Raises
    ------
    FormatError
        Missing, truncated or corrupt file, unknown major version, bad checksum.
    """
    t0 = time.perf_counter()
    info = read_header(path)
    h = info.header
    partial = (region is not None or bool(level)) and isinstance(info.header.get("codec"), dict) and info.header["codec"].get("version") == 3
    k, H, W, basis, codec_name = check_header(info, out_of_core=partial)  # a region's own size is checked below
    if indices is None:
        idx = list(range(k))
    else:
        try:
            idx = list(indices)
        except TypeError:
            raise SrbfError(f"indices must be a list of map numbers, got {indices!r}") from None
        if not all(is_integer(i) for i in idx):  # 1.5 is no map number
            raise SrbfError(f"indices must be integers (map numbers), got {indices!r}")
        idx = [int(i) for i in idx]
    for i in idx:
        if not (0 <= i < k):
            raise SrbfError(f"map index {i} out of range 0..{k - 1}")
    if (region is not None or level) and codec_name != "wavelet-v1":
        raise SrbfError(f"{info.path}: a region or level needs a wavelet file (bitstream 2 or 3), not {codec_name}")
    if partial and codec_name == "wavelet-v1":
        y0, y1, x0, x1 = region_at_level(region, H, W, int(h["codec"]["levels"]), level)
        need = 2 * k * (y1 - y0) * (x1 - x0) * 3 * 4
        if need > memory_budget():
            raise FormatError(f"{info.path}: decoding {k} maps of that region ({x1 - x0}x{y1 - y0} at level {level}) needs about "
                              f"{need / 2**30:.1f} GiB, more than the budget of {memory_budget() / 2**30:.1f} GiB (a smaller region, "
                              f"or set SRBF_MAX_DECODE_BYTES)")
    data = read_chunks(info, wavelet.chunks_needed(h, k, idx, region, level) if codec_name == "wavelet-v1"
                       else [(i, c) for i in idx for c in range(3)])
    if codec_name in ("raw-f32", "raw-f16"):
        dt = "<f4" if codec_name == "raw-f32" else "<f2"
        n = H * W * np.dtype(dt).itemsize
        out = np.empty((len(idx), H, W, 3), np.float32)
        for j, i in enumerate(idx):
            for c in range(3):
                out[j, :, :, c] = np.frombuffer(data[(i, c)], dtype=dt, count=n // np.dtype(dt).itemsize).reshape(H, W)
    else:
        out = wavelet.decode_maps(data, idx, h, info.path, basis=basis, directions=header_directions(h), region=region, level=level)
        stamp = file_stamp(info.path) if h["codec"].get("version") == 3 else None
        if partial and (level or x1 << level < W or y1 << level < H) and stamp not in _SIZE_CHECKED:
            _check_corner(info, h, idx[0], basis, H, W)
        if stamp is not None:  # this file's size is what its tiles were coded at (whole decode, or the corner walked)
            _SIZE_CHECKED[stamp] = True
            while len(_SIZE_CHECKED) > 256:
                _SIZE_CHECKED.pop(next(iter(_SIZE_CHECKED)))
    if not np.all(np.isfinite(out)):
        raise FormatError(f"{info.path}: decoded maps contain NaN or Inf (corrupt file)")
    return Decoded(out, idx, basis, h, info.file_bytes, time.perf_counter() - t0)
