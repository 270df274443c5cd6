"""The JSON header of a ``.srbf`` file (docs/bitstream.md §3): built from the maps' basis,
lights and codec, and checked field by field before anything is decoded."""
from __future__ import annotations

import base64
import math

import numpy as np

from .._errors import FormatError, SrbfError
from .._version import GENERATOR
from ..bases import basis_from_dict
from ..sphere import Frame, grid_directions, hammersley

__all__ = ["lights_header", "header_directions", "basis_header", "basis_from_header", "build_header", "check_header"]


def _b64(a, dtype="<f4") -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode()


def _unb64(s: str, dtype="<f4") -> np.ndarray:
    return np.frombuffer(base64.b64decode(s), dtype=dtype)


def _frame_dict(frame: Frame) -> dict:
    return {"pole": frame.pole.tolist(), "azimuth_axis": frame.azimuth_axis.tolist()}


def lights_header(directions, frame: Frame, sampling: dict | None = None) -> dict:
    """A compact description of the reference lights ``(M, 3)``.

    ``sampling`` (a dataset manifest's ``{"grid": {...}}`` or ``{"hammersley": {...}}``)
    is stored instead of the directions when it regenerates them exactly; otherwise the
    directions go in as float32.
    """
    dirs = np.asarray(directions, np.float64)
    fr = _frame_dict(frame)
    sampling = sampling or {}
    if sampling.get("grid"):
        g = sampling["grid"]
        d, _, _ = grid_directions(g["n_theta"], g["n_phi"], g.get("hemisphere", "upper"), frame)
        if d.shape == dirs.shape and np.allclose(d, dirs, atol=1e-9):
            return {"n": len(dirs), "grid": dict(g), **fr}
    if sampling.get("hammersley"):
        h = sampling["hammersley"]
        d, _, _ = hammersley(h["n"], h.get("hemisphere", "upper"), frame)
        if d.shape == dirs.shape and np.allclose(d, dirs, atol=1e-9):
            return {"n": len(dirs), "hammersley": dict(h), **fr}
    return {"n": len(dirs), "directions_f32": _b64(dirs), **fr}


def header_directions(h: dict) -> np.ndarray:
    """The reference light directions ``(M, 3)`` float64 a header describes."""
    L = h["lights"]
    frame = Frame(L["pole"], L.get("azimuth_axis"))
    if "grid" in L:
        g = L["grid"]
        return grid_directions(g["n_theta"], g["n_phi"], g.get("hemisphere", "upper"), frame)[0]
    if "hammersley" in L:
        g = L["hammersley"]
        return hammersley(g["n"], g.get("hemisphere", "upper"), frame)[0]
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
    b = basis_from_dict(d)
    if b.k != int(d.get("k", b.k)):
        raise SrbfError("basis size does not match k")
    return b


def build_header(k: int, height: int, width: int, basis, lights: dict, frame: Frame, irradiance, *, fit_info: dict | None = None,
                 source: str | None = None, n_lights: int) -> dict:
    """Every header field but ``colour`` and ``codec`` (the map codec adds those)."""
    fit_info = fit_info or {}
    src = {"n_lights": int(n_lights)} if source is None else {"dataset": source, "n_lights": int(n_lights)}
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
    }


def check_header(h: dict, path: str):
    """Parse what decoding needs from a header: ``(k, H, W, basis, codec name)``; any
    missing, mistyped or impossible field is a :class:`FormatError` naming the file."""
    try:
        k, H, W = int(h["k"]), int(h["height"]), int(h["width"])
        basis = basis_from_header(h["basis"])
        space = h["colour"]["space"]
        codec_name = h["codec"]["name"]
        header_directions(h)
    except (KeyError, TypeError, ValueError, SrbfError) as e:
        raise FormatError(f"{path}: header is incomplete or invalid ({e})") from None
    if not (1 <= k <= 4096 and 1 <= H <= 65536 and 1 <= W <= 65536) or basis.k != k:
        raise FormatError(f"{path}: header has impossible sizes (k={k}, {W}x{H})")
    if space == "yuv" and codec_name != "wavelet-v1":
        raise FormatError(f"{path}: colour space yuv is only defined for the wavelet codec")
    return k, H, W, basis, codec_name


def header_irradiance(h: dict) -> np.ndarray:
    """The reference irradiance ``(3,)`` float32 (π where an old header lacks it)."""
    return np.asarray(h.get("irradiance", [math.pi] * 3), np.float32)
