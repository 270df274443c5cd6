"""Encode a light stack into a ``.srbf`` file and decode it (fit → code → container).

``encode`` runs the first level (:func:`srbf.fit`), then either stores the maps as
raw floats (``raw=True``: first level only) or codes them with the wavelet map codec
(:mod:`srbf.wavelet`) at a target overall bit rate; ``decode`` returns the maps and
basis, reading only the chunks of the maps asked for.
"""
from __future__ import annotations

import base64
import logging
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from ._errors import FormatError, SrbfError
from .bases import basis_from_dict
from .container import read_chunks, read_header, write_file
from .fit import FitResult, evaluate, fit
from .sphere import Frame, grid_directions, hammersley

log = logging.getLogger("srbf")

__all__ = ["encode", "decode", "Decoded", "header_directions", "lights_header", "YUV_MATRIX"]

#: RGB → YUV (BT.601 analogue, orthogonal-ish and exactly invertible): rows Y, U, V.
YUV_MATRIX = np.array(
    [[0.299, 0.587, 0.114], [-0.14713, -0.28886, 0.436], [0.615, -0.51499, -0.10001]], dtype=np.float64
)


def _b64(a, dtype="<f4") -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode()


def _unb64(s: str, dtype="<f4") -> np.ndarray:
    return np.frombuffer(base64.b64decode(s), dtype=dtype)


def lights_header(dataset_or_dirs, frame: Frame | None = None) -> dict:
    """A compact description of the reference lights: grid / hammersley spec or the list."""
    m = getattr(dataset_or_dirs, "manifest", None)
    dirs = dataset_or_dirs.directions if m is not None else np.asarray(dataset_or_dirs)
    frame = frame or (dataset_or_dirs.frame if m is not None else Frame())
    fr = {"pole": frame.pole.tolist(), "azimuth_axis": frame.azimuth_axis.tolist()}
    if m is not None and m.get("sampling") == "grid" and m.get("grid"):
        g = m["grid"]
        d, _, _ = grid_directions(g["n_theta"], g["n_phi"], g.get("hemisphere", "upper"), frame)
        if d.shape == dirs.shape and np.allclose(d, dirs, atol=1e-9):
            return {"n": len(dirs), "grid": dict(g), **fr}
    if m is not None and m.get("sampling") == "hammersley" and m.get("hammersley"):
        h = m["hammersley"]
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


def _basis_header(basis) -> dict:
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


def _basis_from_header(d: dict):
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


@dataclass
class Decoded:
    """Maps and metadata read back from a ``.srbf`` file.

    Attributes
    ----------
    maps : ndarray, shape (len(indices), H, W, 3), float32
        RGB relighting maps, in the order of ``indices``.
    indices : list of int
    basis : basis object (all k functions)
    header : dict
    file_bytes : int
    seconds : float
    """

    maps: np.ndarray
    indices: list
    basis: object
    header: dict
    file_bytes: int
    seconds: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def k(self) -> int:
        return self.basis.k

    @property
    def directions(self) -> np.ndarray:
        return header_directions(self.header)

    @property
    def irradiance(self) -> np.ndarray:
        return np.asarray(self.header.get("irradiance", [math.pi] * 3), np.float32)


def encode(
    data,
    path,
    *,
    basis: str = "srbf",
    k: int = 25,
    fit_method: str = "constrained",
    bpp: float | None = 0.05,
    raw: bool = False,
    raw_dtype: str = "float32",
    allocation: str = "equal",
    yuv_split=(2, 1, 1),
    levels: int | None = None,
    fitted: FitResult | None = None,
    progress=None,
    chroma_floor: bool = True,
    spread_scale: float = 1.0,
) -> dict:
    """Fit a dataset and write it as a ``.srbf`` file.

    Parameters
    ----------
    data : srbf.Dataset
    path : path of the output file (written atomically)
    basis : {'srbf', 'sh', 'pca'}
    k : int
    fit_method : {'constrained', 'unconstrained', 'ridge'}
    bpp : float
        Target overall bit rate (DESIGN §2; the real file's bytes, header included).
    raw : bool
        Store float maps (first level only) instead of coding them.
    allocation : {'equal', 'variance'}
        Rate per map: equal (paper) or the variance-based optimal allocation.
    chroma_floor : bool
        Never quantize U/V more finely than Y (their unused share of the 2:1:1 split
        goes to Y); ``False`` keeps the split strictly.
    fitted : FitResult, optional
        Reuse a fit instead of fitting again.
    spread_scale : float
        SRBF: the spread as a multiple of the paper's (see :func:`srbf.fit`).

    Returns
    -------
    dict
        ``file_bytes``, ``bpp``, timings and the rate-control result.
    """
    t0 = time.perf_counter()
    if not hasattr(data, "manifest"):
        raise SrbfError("encode needs a dataset (srbf.read_dataset)")
    if not raw:
        if bpp is None or not (np.isfinite(bpp) and 0 < bpp <= 64):
            raise SrbfError(f"--bpp must be in (0, 64], got {bpp}")
    if raw_dtype not in ("float32", "float16"):
        raise SrbfError(f"raw dtype must be float32 or float16, not {raw_dtype!r}")
    res = fitted or fit(data, basis=basis, k=k, method=fit_method, progress=progress, spread_scale=spread_scale)
    t1 = time.perf_counter()
    k = res.k
    H, W = res.maps.shape[1:3]
    M = data.n_lights
    header = {
        "format": "srbf",
        "generator": "srbf 0.1.0",
        "k": k,
        "width": W,
        "height": H,
        "basis": _basis_header(res.basis),
        "frame": {"pole": data.frame.pole.tolist(), "azimuth_axis": data.frame.azimuth_axis.tolist()},
        "lights": lights_header(data),
        "irradiance": np.asarray(data.irradiance, float).tolist(),
        "fit": {"method": res.info.get("method"), "tol": res.info.get("tol"), "rho": res.info.get("rho")},
        # the dataset's name, not its path: the same data coded anywhere gives the same bytes
        "source": {"dataset": os.path.basename(os.path.normpath(str(data.path))), "n_lights": M},
    }
    if raw:
        header["colour"] = {"space": "rgb"}
        header["codec"] = {"name": "raw-" + ("f32" if raw_dtype == "float32" else "f16")}
        code = 0 if raw_dtype == "float32" else 1
        dt = "<f4" if raw_dtype == "float32" else "<f2"
        chunks = [(i, c, code, np.ascontiguousarray(res.maps[i, :, :, c], dtype=dt).tobytes()) for i in range(k) for c in range(3)]
        nbytes = write_file(path, header, chunks)
        rc = {}
    else:
        from .wavelet import encode_maps_to_rate

        header["colour"] = {"space": "yuv", "matrix": YUV_MATRIX.tolist(), "split": list(yuv_split)}
        nbytes, rc = encode_maps_to_rate(res.maps, header, path, bpp=bpp, n_images=M, allocation=allocation, split=yuv_split, levels=levels,
                                         chroma_floor=chroma_floor)
    t2 = time.perf_counter()
    return {
        "path": str(path),
        "file_bytes": nbytes,
        "bpp": nbytes * 8.0 / (M * W * H),
        "k": k,
        "basis": res.basis.kind,
        "fit": res.info.get("method"),
        "spread": getattr(res.basis, "spread", None),
        "spread_scale": (getattr(res.basis, "recipe", None) or {}).get("spread_scale", 1.0) if res.basis.kind == "srbf" else None,
        "spread_search": res.info.get("spread_search"),
        "seconds_fit": t1 - t0,
        "seconds_code": t2 - t1,
        "rate_control": rc,
        "fit_result": res,
    }


def decode(path, maps=None) -> Decoded:
    """Read the relighting maps (all, or only ``maps``) and the basis from a ``.srbf`` file.

    Raises
    ------
    FormatError
        Missing, truncated or corrupt file, unknown major version, bad checksum.
    """
    t0 = time.perf_counter()
    info = read_header(path)
    h = info.header
    try:
        k, H, W = int(h["k"]), int(h["height"]), int(h["width"])
        basis = _basis_from_header(h["basis"])
        space = h["colour"]["space"]
        codec_name = h["codec"]["name"]
        header_directions(h)
    except (KeyError, TypeError, ValueError, SrbfError) as e:
        raise FormatError(f"{info.path}: header is incomplete or invalid ({e})") from None
    if not (1 <= k <= 4096 and 1 <= H <= 65536 and 1 <= W <= 65536) or basis.k != k:
        raise FormatError(f"{info.path}: header has impossible sizes (k={k}, {W}x{H})")
    idx = list(range(k)) if maps is None else [int(i) for i in maps]
    for i in idx:
        if not (0 <= i < k):
            raise SrbfError(f"map index {i} out of range 0..{k - 1}")
    data = read_chunks(info, [(i, c) for i in idx for c in range(3)])
    out = np.empty((len(idx), H, W, 3), np.float32)
    if codec_name in ("raw-f32", "raw-f16"):
        dt = "<f4" if codec_name == "raw-f32" else "<f2"
        n = H * W * np.dtype(dt).itemsize
        for j, i in enumerate(idx):
            for c in range(3):
                b = data[(i, c)]
                if len(b) != n:
                    raise FormatError(f"{info.path}: map {i} channel {c} has {len(b)} bytes, expected {n}")
                out[j, :, :, c] = np.frombuffer(b, dtype=dt).reshape(H, W)
    elif codec_name == "wavelet-v1":
        from .wavelet import decode_maps

        out = decode_maps(data, idx, h, info.path)
    else:
        raise FormatError(f"{info.path}: unknown map codec {codec_name!r}")
    if space == "yuv" and codec_name != "wavelet-v1":
        raise FormatError(f"{info.path}: colour space yuv is only defined for the wavelet codec")
    if not np.all(np.isfinite(out)):
        raise FormatError(f"{info.path}: decoded maps contain NaN or Inf (corrupt file)")
    return Decoded(out, idx, basis, h, info.file_bytes, time.perf_counter() - t0)
