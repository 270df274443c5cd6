"""The JSON header of a ``.srbf`` file (docs/bitstream.md §3): built from the maps' basis,
lights and codec, and checked field by field before anything is decoded."""
from __future__ import annotations

import base64
import math

import numpy as np

from .. import registry
from .._checks import get_int, get_irradiance, get_number, get_vec3, memory_budget, ordinal
from .._errors import FormatError, SrbfError
from .._version import GENERATOR
from ..model.sphere import Frame, grid_directions, hammersley
from .tiles import tile_counts, tile_grid

__all__ = ["lights_header", "header_directions", "basis_header", "basis_from_header", "build_header", "check_header"]


def _b64(a, dtype="<f4") -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode()


def _unb64(s: str, dtype="<f4") -> np.ndarray:
    return np.frombuffer(base64.b64decode(s), dtype=dtype)


def _frame_dict(frame: Frame) -> dict:
    return {"pole": frame.pole.tolist(), "azimuth_axis": frame.azimuth_axis.tolist()}


def _without_every(d: np.ndarray, every) -> np.ndarray:
    """``d`` without its rows 0, every, 2·every, … (the lights ``--hold-out every`` keeps)."""
    if not every:
        return d
    return d[np.arange(len(d)) % int(every) != 0]


def lights_header(directions, frame: Frame, sampling: dict | None = None, without_every: int | None = None) -> dict:
    """A compact description of the reference lights ``(M, 3)``.

    ``sampling`` (a dataset manifest's ``{"grid": {...}}`` or ``{"hammersley": {...}}``)
    is stored instead of the directions when it regenerates them exactly — with
    ``without_every`` n, when it does so once every n-th light is dropped (a held-out
    split); otherwise the directions go in as float32.
    """
    dirs = np.asarray(directions, np.float64)
    fr = _frame_dict(frame)
    sampling = sampling or {}
    for kind in ("grid", "hammersley"):
        g = sampling.get(kind)
        if not g:
            continue
        if kind == "grid":
            d = grid_directions(g["n_theta"], g["n_phi"], g.get("hemisphere", "upper"), frame)[0]
        else:
            d = hammersley(g["n"], g.get("hemisphere", "upper"), frame)[0]
        for every in ([without_every] if without_every else []) + [None]:
            dd = _without_every(d, every)
            if dd.shape == dirs.shape and np.allclose(dd, dirs, atol=1e-9):
                return {"n": len(dirs), kind: dict(g), **({"without_every": int(every)} if every else {}), **fr}
    return {"n": len(dirs), "directions_f32": _b64(dirs), **fr}


def header_directions(h: dict) -> np.ndarray:
    """The reference light directions ``(M, 3)`` float64 a header describes."""
    L = h["lights"]
    frame = Frame(L["pole"], L.get("azimuth_axis"))
    if "grid" in L:
        g = L["grid"]
        return _without_every(grid_directions(g["n_theta"], g["n_phi"], g.get("hemisphere", "upper"), frame)[0], L.get("without_every"))
    if "hammersley" in L:
        g = L["hammersley"]
        return _without_every(hammersley(g["n"], g.get("hemisphere", "upper"), frame)[0], L.get("without_every"))
    d = _unb64(L["directions_f32"]).astype(np.float64).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def basis_header(basis) -> dict:
    """What the header stores of a basis: SRBF centres by their recipe where they have
    one (else as float32), PCA eigen-functions as float32."""
    d = basis.to_dict()
    if d["kind"] == "srbf":
        c = np.asarray(d.pop("centres"))
        if getattr(basis, "recipe", None):
            d["recipe"] = basis.recipe  # the decoder regenerates the centres (and checks the spread)
        else:
            d["centres_f32"] = _b64(c)
    elif d["kind"] == "pca":
        d["sample_dirs_f32"] = _b64(np.asarray(d.pop("sample_dirs")))
        d["values_f32"] = _b64(np.asarray(d.pop("values")))
    return d


def basis_from_header(d: dict):
    """The basis object a header's ``basis`` field describes."""
    d = dict(d)
    if "centres_f32" in d:
        d["centres"] = _unb64(d.pop("centres_f32")).astype(np.float64).reshape(-1, 3)
    if "sample_dirs_f32" in d:
        d["sample_dirs"] = _unb64(d.pop("sample_dirs_f32")).astype(np.float64).reshape(-1, 3)
        d["values"] = _unb64(d.pop("values_f32")).reshape(len(d["sample_dirs"]), -1)
    b = registry.basis_from_dict(d)
    if b.k != int(d.get("k", b.k)):
        raise SrbfError("basis size does not match k")
    return b


def build_header(k: int, height: int, width: int, basis, lights: dict, frame: Frame, irradiance, *, fit_info: dict | None = None,
                 source: str | None = None, n_lights: int, held_out: dict | None = None, values: str = "linear") -> dict:
    """Every header field but ``colour`` and ``codec`` (the map codec adds those).
    ``held_out``: ``{"every": n, "of": M}`` when the file was fitted without every n-th
    of the source dataset's M lights (``srbf encode --hold-out``).  ``values``: "linear"
    (radiance, the default; not written) or "display" (the maps reconstruct sRGB-encoded
    values, as files imported from relight/OpenLIME do)."""
    if values not in VALUES:
        raise SrbfError(f"values must be one of {', '.join(VALUES)}, not {values!r}")
    fit_info = fit_info or {}
    src = {"n_lights": int(n_lights)} if source is None else {"dataset": source, "n_lights": int(n_lights)}
    if held_out:
        src["held_out"] = {"every": int(held_out["every"]), "of": int(held_out["of"])}
    return {
        "format": "srbf",
        "generator": GENERATOR,
        "k": int(k),
        "width": int(width),
        "height": int(height),
        "basis": basis_header(basis),
        "frame": _frame_dict(frame),
        "lights": lights,
        "irradiance": np.broadcast_to(np.asarray(irradiance, np.float64), (3,)).tolist(),
        "fit": {"method": fit_info.get("method"), "tol": fit_info.get("tol"), "rho": fit_info.get("rho")},
        "source": src,
    } | ({"values": values} if values != "linear" else {})


_RAW_ITEM = {"raw-f32": (0, 4), "raw-f16": (1, 2)}
_CODEC_IDS = {"raw-f32": 0, "raw-f16": 1, "wavelet-v1": 2}
#: the versions of the wavelet bitstream this reader decodes (docs/bitstream.md)
WAVELET_VERSIONS = (1, 2, 3)
#: what the maps reconstruct: linear radiance, or display (sRGB-encoded) values
VALUES = ("linear", "display")
MAX_K = 4096
MAX_SIDE = 65536
MAX_LIGHTS = 1 << 20
#: the most multiply-adds of a version-2 frame's Gram matrix a reader takes on (M·k²; ~30 s)
MAX_FRAME_WORK = 1 << 35


def _obj(h: dict, key: str, where: str) -> dict:
    v = h.get(key)
    if not isinstance(v, dict):
        raise FormatError(f"{where}: field {key!r} must be an object, got {type(v).__name__}")
    return v


def _b64_floats(d: dict, key: str, count: int, where: str) -> np.ndarray:
    v = d.get(key)
    if not isinstance(v, str) or len(v) > 4 * (4 * count + 2) // 3 + 4:
        raise FormatError(f"{where}: field {key!r} must be base64 of {count} float32 values")
    try:
        a = _unb64(v)
    except ValueError:
        raise FormatError(f"{where}: field {key!r} is not valid base64") from None
    if a.size != count or not np.all(np.isfinite(a)):
        raise FormatError(f"{where}: field {key!r} must hold {count} finite float32 values, holds {a.size}")
    return a


def _check_unit_rows(a: np.ndarray, where: str, what: str) -> None:
    n = np.linalg.norm(a.reshape(-1, 3).astype(np.float64), axis=1)
    if np.any(np.abs(n - 1.0) > 1e-3):
        raise FormatError(f"{where}: {what} #{int(np.flatnonzero(np.abs(n - 1.0) > 1e-3)[0])} is not a unit vector")


def _check_frame(d: dict, where: str) -> None:
    get_vec3(d, "pole", where, FormatError)
    if d.get("azimuth_axis") is not None:
        get_vec3(d, "azimuth_axis", where, FormatError)


def _check_lights(h: dict, where: str) -> int:
    L = _obj(h, "lights", where)
    w = f"{where} 'lights'"
    n = get_int(L, "n", 1, MAX_LIGHTS, w, FormatError)
    _check_frame(L, w)
    kinds = [x for x in ("grid", "hammersley", "directions_f32") if x in L]
    if len(kinds) != 1:
        raise FormatError(f"{w}: needs exactly one of grid, hammersley, directions_f32")
    every = None
    if "without_every" in L:
        if "directions_f32" in L:
            raise FormatError(f"{w}: 'without_every' goes with a grid or Hammersley set, not with listed directions")
        every = get_int(L, "without_every", 2, MAX_LIGHTS, w, FormatError)

    def kept(N):  # the lights a set of N keeps without every every-th
        return N - (-(-N // every)) if every else N

    if "grid" in L:
        g = _obj(L, "grid", w)
        nt, npf = get_int(g, "n_theta", 1, MAX_LIGHTS, w, FormatError), get_int(g, "n_phi", 1, MAX_LIGHTS, w, FormatError)
        if nt * npf > MAX_LIGHTS or kept(nt * npf) != n or g.get("hemisphere", "upper") not in ("upper", "full"):
            raise FormatError(f"{w}: a {nt}x{npf} grid ({g.get('hemisphere')})" + (f" without every {ordinal(every)}" if every else "")
                              + f" does not give its n = {n} lights")
    elif "hammersley" in L:
        g = _obj(L, "hammersley", w)
        if kept(get_int(g, "n", 1, MAX_LIGHTS, w, FormatError)) != n or g.get("hemisphere", "upper") not in ("upper", "full"):
            raise FormatError(f"{w}: the Hammersley set does not give its n = {n} lights")
    else:
        d = _b64_floats(L, "directions_f32", 3 * n, w)
        _check_unit_rows(d, w, "light direction")
    return n


def _check_basis(h: dict, k: int, where: str) -> None:
    b = _obj(h, "basis", where)
    w = f"{where} 'basis'"
    _check_frame(b, w)
    kind = b.get("kind")
    if kind == "srbf":
        get_number(b, "spread", 0.0, math.pi, w, FormatError, open_lo=True)
        if "recipe" in b:
            r = _obj(b, "recipe", w)
            if get_int(r, "hammersley", 2, MAX_K, f"{w} recipe", FormatError) != k or r.get("hemisphere", "upper") not in ("upper", "full"):
                raise FormatError(f"{w}: the centres' recipe does not give k = {k} centres")
            if r.get("theta_max") is not None:
                get_number(r, "theta_max", 0.0, math.pi, f"{w} recipe", FormatError, open_lo=True)
            get_number(r, "spread_scale", 0.1, 4.0, f"{w} recipe", FormatError, default=1.0)
        else:
            _check_unit_rows(_b64_floats(b, "centres_f32", 3 * k, w), w, "SRBF centre")
    elif kind == "sh":
        lmax = get_int(b, "lmax", 0, 63, w, FormatError)
        if (lmax + 1) ** 2 != k:
            raise FormatError(f"{w}: SH order {lmax} gives {(lmax + 1) ** 2} functions, not k = {k}")
    elif kind == "hsh":
        lmax = get_int(b, "lmax", 0, 12, w, FormatError)
        if (lmax + 1) ** 2 != k:
            raise FormatError(f"{w}: HSH order {lmax} gives {(lmax + 1) ** 2} functions, not k = {k}")
    elif kind == "neural":
        code = get_int(b, "code", 3, 96, w, FormatError)
        if code != 3 * k:
            raise FormatError(f"{w}: a neural code of {code} values needs {code // 3} maps, not k = {k}")
        try:
            registry.basis_from_dict(b)
        except SrbfError as e:
            raise FormatError(f"{w}: {e}") from None
    elif kind == "ptm":
        if k != 6:
            raise FormatError(f"{w}: PTM has 6 terms, not k = {k}")
    elif kind == "pca":
        s = b.get("sample_dirs_f32")
        m = (len(s) * 3 // 4) // 12 if isinstance(s, str) else 0
        if not 1 <= m <= MAX_LIGHTS:
            raise FormatError(f"{w}: field 'sample_dirs_f32' must hold the PCA sample directions")
        _check_unit_rows(_b64_floats(b, "sample_dirs_f32", 3 * m, w), w, "PCA sample direction")
        _b64_floats(b, "values_f32", m * k, w)
    else:
        raise FormatError(f"{w}: unknown basis kind {kind!r} (this reader knows {', '.join(registry.names())})")


def check_header(info, out_of_core: bool = False) -> tuple:
    """Validate a parsed file (:class:`~.container.SrbfFile`) before anything is allocated:
    every field's type and range, the sizes' product against the memory budget
    (:func:`srbf._checks.memory_budget`), and the chunk table against the header.

    Returns ``(k, H, W, basis, codec name)``; any fault is a :class:`FormatError` naming
    the file and the field."""
    h, path = info.header, info.path
    where = f"{path}: header"
    k = get_int(h, "k", 1, MAX_K, where, FormatError)
    W = get_int(h, "width", 1, MAX_SIDE, where, FormatError)
    H = get_int(h, "height", 1, MAX_SIDE, where, FormatError)
    budget = memory_budget()
    # the maps, and as much again while decoding; out of core (srbf.codec.outofcore) a few planes
    need = 5 * H * W * 4 if out_of_core else 2 * k * H * W * 3 * 4
    if need > budget:
        raise FormatError(f"{path}: decoding {k} maps of {W}x{H} needs about {need / 2**30:.1f} GiB, more than the budget of "
                          f"{budget / 2**30:.1f} GiB (set SRBF_MAX_DECODE_BYTES to change it)")
    colour, codec = _obj(h, "colour", where), _obj(h, "codec", where)
    space, name = colour.get("space"), codec.get("name")
    if not isinstance(name, str) or name not in _CODEC_IDS:
        raise FormatError(f"{path}: unknown map codec {name!r} (this decoder reads {', '.join(_CODEC_IDS)})")
    version = codec.get("version", 1) if name == "wavelet-v1" else None
    if name == "wavelet-v1" and (isinstance(version, bool) or version not in WAVELET_VERSIONS):
        raise FormatError(f"{path}: wavelet codec version {version!r} is not supported "
                          f"(this decoder reads version {', '.join(map(str, WAVELET_VERSIONS))} of wavelet-v1)")
    want_space = {None: "rgb", 1: "yuv", 2: "orthonormal", 3: "orthonormal"}[version]
    if not isinstance(space, str) or space != want_space:
        raise FormatError(f"{where}: colour space {space!r} does not go with the codec {name!r}"
                          + (f" version {version}" if version else ""))
    predict = False
    if version == 3:
        tile, levels = codec.get("tile"), codec.get("levels")
        if isinstance(tile, bool) or not isinstance(tile, int) or not 8 <= tile <= 4096:
            raise FormatError(f"{where}: codec version 3 needs 'tile', an integer in 8..4096, got {tile!r}")
        if isinstance(levels, bool) or not isinstance(levels, int) or not 1 <= levels <= 12:
            raise FormatError(f"{where}: codec levels must be an integer in 1..12, got {levels!r}")
    if version in (2, 3):
        chroma = codec.get("chroma")
        if chroma not in ("luma-direction", "planes"):
            raise FormatError(f"{where}: codec chroma must be 'luma-direction' or 'planes', got {chroma!r}")
        predict = chroma == "luma-direction"
        if not isinstance(codec.get("frame"), dict):
            raise FormatError(f"{where}: codec version 2 needs a 'frame' object")
    n = _check_lights(h, where)
    if n * k * 8 > budget:
        raise FormatError(f"{path}: {n} reference lights x {k} maps exceed the memory budget")
    if "irradiance" in h:
        get_irradiance(h, where, FormatError)
    if h.get("values", "linear") not in VALUES:
        raise FormatError(f"{where}: 'values' must be one of {', '.join(map(repr, VALUES))}, not {h.get('values')!r}")
    _check_basis(h, k, where)
    try:
        basis = basis_from_header(h["basis"])
    except SrbfError as e:
        raise FormatError(f"{where}: {e}") from None
    if basis.k != k:
        raise FormatError(f"{where}: the basis has {basis.k} functions, not k = {k}")
    ids = sorted((c.map, c.channel) for c in info.chunks)
    if version == 3:
        if max(tile_counts(H, W, codec["levels"], codec["tile"])) > 0xFFFF or len(ids) > sum(tile_counts(H, W, codec["levels"], codec["tile"])):
            raise FormatError(f"{path}: the chunk table does not hold the tiles of {W}x{H} in tiles of {codec['tile']} (header altered?)")
        want = sorted((t.index, t.j) for t in tile_grid(H, W, codec["levels"], codec["tile"]))
        if ids != want:
            raise FormatError(f"{path}: the chunk table does not hold exactly the {len(want)} tiles of {W}x{H} in tiles of "
                              f"{codec['tile']} (header altered?)")
    else:
        want = [(m, c) for m in range(k) for c in range(3)] + ([(k, 1), (k, 2)] if predict else [])
        if ids != want:
            raise FormatError(f"{path}: the chunk table does not hold exactly the {len(want)} chunks of {k} maps (header altered?)")
    if version in (2, 3) and not getattr(basis, "linear", True) and codec["frame"].get("kind") != "identity":
        raise FormatError(f"{where}: a neural basis needs the identity frame")
    if version in (2, 3) and codec["frame"].get("kind") == "cholesky" and n * k * k > MAX_FRAME_WORK:
        raise FormatError(f"{path}: the frame of {k} maps over {n} reference lights is too costly to compute ({n}x{k}^2 > 2^35)")
    for c in info.chunks:
        if c.codec != _CODEC_IDS[name]:
            raise FormatError(f"{path}: chunk ({c.map}, {c.channel}) uses codec {c.codec}, the header says {name}")
        if name in _RAW_ITEM and c.length != H * W * _RAW_ITEM[name][1]:
            raise FormatError(f"{path}: map {c.map} channel {c.channel} has {c.length} bytes, expected {H * W * _RAW_ITEM[name][1]} "
                              f"for {W}x{H} (header altered?)")
    return k, H, W, basis, name


def header_irradiance(h: dict) -> np.ndarray:
    """The reference irradiance ``(3,)`` float32 (π where an old header lacks it)."""
    return np.asarray(h.get("irradiance", [math.pi] * 3), np.float32)
