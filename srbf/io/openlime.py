"""Folders of CNR-ISTI's ``relight`` fitter and the OpenLIME viewer, in and out.

A relight folder is an ``info.json`` plus 8-bit coefficient planes, each a plain image
(``plane_J.jpg``) or a DeepZoom pyramid (``plane_J.dzi`` + ``plane_J_files/LEVEL/COL_ROW.jpg``).
Plane ``J``'s channel ``c`` is coefficient ``3J + c`` of the model, dequantized as
OpenLIME's shader does: ``(texel/255 − bias[3J+c]) · scale[3J+c]`` with ``scale`` and
``bias`` from ``materials[0]``.  The models read here (``src/ShaderRTI.js``):

* ``ptm``: terms ``1, lx, ly, lx², lx·ly, ly²`` of the light ``(lx, ly, lz)``;
* ``hsh``: the 9 hemispherical harmonics of order 2 with OpenLIME's constants
  (π written as 3.1415) and the light's polar angle clamped to π/2 − 0.15;
* colour spaces ``rgb`` (plane J holds term J of R, G and B) and ``lrgb`` (plane 0 a base
  colour, the next planes the terms of one luminance; the value is luminance × colour).

They become srbf's :class:`PTMBasis` / :class:`HSHBasis` maps by a fixed linear change of
basis (``rgb``: exact; ``lrgb``: the product base colour × luminance coefficients is itself
an ``rgb`` model), in the default frame (pole +z, azimuth +x: the ``.lp`` and
``info.json`` convention).  relight fits the photographs' values as they are, so the
maps reconstruct display (sRGB-encoded) values: the file says so (``values: "display"``)
and every output of srbf honours it.  OpenLIME evaluates HSH at lights below 0.15 rad
of elevation (8.6°) as at that elevation; the imported HSH basis does the same
(``HSHBasis.min_cos``), where srbf's own HSH fits go down to the horizon.

``rbf``, ``bilinear`` (``mrgb``/``mycc``) keep their basis in ``materials.bin``, which
relight does not document: they are refused with a message saying so.
"""
from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass

import numpy as np

from .._checks import memory_budget
from .._errors import SrbfError
from .._staging import check_replaceable, staged_dir
from ..codec.api import encode_maps
from ..model.bases import HSHBasis, PTMBasis
from ..model.sphere import Frame

__all__ = ["RelightFolder", "read_relight", "relight_maps", "import_relight", "export_relight", "openlime_weights", "TYPES"]

#: what this reader and writer take: type -> number of model terms
TYPES = {"ptm": 6, "hsh": 9}
#: OpenLIME's constants (src/ShaderRTI.js, class HSH)
OL_PI = 3.1415
HSH_MIN_ELEVATION = 0.15
#: at most this many pixels per plane (a 2^28 = 268 Mpx capture)
MAX_PIXELS = 1 << 28
_FRAME = Frame((0.0, 0.0, 1.0), (1.0, 0.0, 0.0))


def openlime_weights(kind: str, dirs) -> np.ndarray:
    """OpenLIME's ``lightWeights`` for ``ptm`` or ``hsh`` at unit directions ``(M, 3)``:
    ``(M, terms)`` float64, term order as in its planes."""
    v = np.asarray(dirs, np.float64).reshape(-1, 3)
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    if kind == "ptm":
        return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=1)
    phi = np.arctan2(y, x)
    phi = np.where(phi < 0, 2 * OL_PI + phi, phi)
    theta = np.minimum(np.arccos(np.clip(z, -1.0, 1.0)), OL_PI / 2 - HSH_MIN_ELEVATION)
    cp, sp, ct = np.cos(phi), np.sin(phi), np.cos(theta)
    ct2 = ct * ct
    r = np.sqrt(np.maximum(ct - ct2, 0.0))
    P = OL_PI
    return np.stack([
        np.full_like(x, 1.0 / math.sqrt(2 * P)),
        math.sqrt(6 / P) * cp * r,
        math.sqrt(3 / (2 * P)) * (-1 + 2 * ct),
        math.sqrt(6 / P) * r * sp,
        math.sqrt(30 / P) * np.cos(2 * phi) * (-ct + ct2),
        math.sqrt(30 / P) * cp * (-1 + 2 * ct) * r,
        math.sqrt(5 / (2 * P)) * (1 - 6 * ct + 6 * ct2),
        math.sqrt(30 / P) * (-1 + 2 * ct) * r * sp,
        math.sqrt(30 / P) * (-ct + ct2) * np.sin(2 * phi)], axis=1)


#: OpenLIME evaluates HSH at θ ≤ 3.1415/2 − 0.15: srbf's HSHBasis ``min_cos``
OL_HSH_MIN_COS = math.cos(OL_PI / 2 - HSH_MIN_ELEVATION)


def _basis(kind: str):
    return PTMBasis(_FRAME) if kind == "ptm" else HSHBasis(2, _FRAME, OL_HSH_MIN_COS)


def _to_srbf(kind: str) -> np.ndarray:
    """``X`` (srbf terms × OpenLIME terms) with ``srbf_maps = X @ openlime_coefficients``:
    OpenLIME's functions are ``b(L) = h(L) X`` in srbf's ``h``.  Solved on 2,000 fixed
    directions above OpenLIME's HSH clamp with y ≥ 0 (the two span the same space there;
    for y < 0 OpenLIME's φ is off by 2(π − 3.1415) ≈ 2·10⁻⁴ rad, an error of that order in
    its own weights); the entries are a signed permutation (× √(π/3.1415) for HSH), checked."""
    n = 2000
    i = np.arange(n) + 0.5
    z = np.sin(HSH_MIN_ELEVATION + 0.01) + (1 - np.sin(HSH_MIN_ELEVATION + 0.01)) * i / n
    phi = i * math.pi * (3 - math.sqrt(5))
    s = np.sqrt(1 - z * z)
    d = np.stack([s * np.cos(phi), s * np.abs(np.sin(phi)), z], axis=1)  # y >= 0: OpenLIME's φ is exact there
    h, b = _basis(kind).evaluate(d, dtype=np.float64), openlime_weights(kind, d)
    X = np.linalg.lstsq(h, b, rcond=None)[0]
    X[np.abs(X) < 1e-9] = 0.0
    if np.abs(h @ X - b).max() > 1e-9 or np.count_nonzero(X) != X.shape[0]:  # pragma: no cover - a change of either basis
        raise AssertionError(f"OpenLIME's {kind} is not a signed permutation of srbf's")
    return X


@dataclass
class RelightFolder:
    """What ``info.json`` says, checked.  ``scale``/``bias``: one value per plane channel."""

    path: str
    type: str
    colorspace: str
    width: int
    height: int
    lights: np.ndarray  # (M, 3) unit
    scale: np.ndarray
    bias: np.ndarray
    layout: str  # "image" | "deepzoom"
    ext: str
    values: str = "display"  # "linear" where srbf's export wrote srbf_values (OpenLIME ignores the key)
    min_cos: float | None = None  # an HSH basis's own clamp, where srbf's export wrote srbf_min_cos

    @property
    def terms(self) -> int:
        return TYPES[self.type]

    @property
    def njpegs(self) -> int:
        return len(self.scale) // 3


def _num_list(info, key, n, where):
    v = info.get(key)
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise SrbfError(f"{where}: '{key}' must be a list of {n} numbers")
    a = np.asarray(v, np.float64)
    if not np.all(np.isfinite(a)):
        raise SrbfError(f"{where}: '{key}' holds a value that is not finite")
    return a


def read_info(src) -> RelightFolder:
    """Read and check ``src/info.json`` and find its planes (one-line errors, nothing read yet)."""
    src = os.fspath(src)
    where = os.path.join(src, "info.json")
    if not os.path.isdir(src):
        raise SrbfError(f"{src}: not a directory (a relight/OpenLIME folder holds info.json and plane_N images)")
    if not os.path.isfile(where):
        raise SrbfError(f"{where}: does not exist")
    try:
        with open(where, encoding="utf-8") as f:
            info = json.load(f)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SrbfError(f"{where}: not valid JSON ({e})") from None
    if not isinstance(info, dict):
        raise SrbfError(f"{where}: not a JSON object")
    typ = info.get("type")
    if not isinstance(typ, str):
        raise SrbfError(f"{where}: 'type' must be a string (ptm, hsh, …), got {typ!r}")
    if typ in ("rbf", "bilinear", "bln", "neural"):
        raise SrbfError(f"{where}: type {typ!r} is not supported (its basis is in materials.bin or a network, which relight "
                        "does not document); srbf reads ptm and hsh")
    if typ not in TYPES:
        raise SrbfError(f"{where}: unknown type {typ!r} (srbf reads ptm and hsh)")
    cs = info.get("colorspace", "rgb")
    if not isinstance(cs, str) or cs not in ("rgb", "lrgb"):
        raise SrbfError(f"{where}: colorspace {cs!r} is not supported for {typ} (srbf reads rgb and lrgb)")
    W, H = info.get("width"), info.get("height")
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in (W, H)) or W * H > MAX_PIXELS:
        raise SrbfError(f"{where}: 'width' and 'height' must be positive integers (at most {MAX_PIXELS} pixels)")
    terms = TYPES[typ]
    nplanes = 3 * terms if cs == "rgb" else 3 + 3 * math.ceil(terms / 3)
    if info.get("nplanes", nplanes) != nplanes:
        raise SrbfError(f"{where}: 'nplanes' is {info.get('nplanes')!r}, a {typ} {cs} folder has {nplanes}")
    lights = info.get("lights")
    if not isinstance(lights, list) or len(lights) < 3 or len(lights) % 3:
        raise SrbfError(f"{where}: 'lights' must be a flat list of x, y, z values")
    L = _num_list(info, "lights", len(lights), where).reshape(-1, 3)
    big = np.abs(L).max(axis=1)  # directions: their scale does not matter, and 1e308 must not overflow the norm
    if np.any(big < 1e-300):
        raise SrbfError(f"{where}: a light direction is the zero vector")
    L = L / big[:, None]
    nrm = np.linalg.norm(L, axis=1)
    if np.any(nrm < 1e-9):
        raise SrbfError(f"{where}: a light direction is the zero vector")
    mats = info.get("materials")
    if not isinstance(mats, list) or not mats or not isinstance(mats[0], dict):
        raise SrbfError(f"{where}: 'materials' must be a list holding one object with 'scale' and 'bias'")
    scale = _num_list(mats[0], "scale", nplanes, where + " materials[0]")
    bias = _num_list(mats[0], "bias", nplanes, where + " materials[0]")
    fmt = info.get("format", "jpg")
    if not isinstance(fmt, str) or fmt not in ("jpg", "png"):
        raise SrbfError(f"{where}: format {fmt!r} is not supported (jpg or png)")
    if os.path.isfile(os.path.join(src, f"plane_0.{fmt}")):
        layout = "image"
    elif os.path.isfile(os.path.join(src, "plane_0.dzi")):
        layout = "deepzoom"
    elif any(os.path.isfile(os.path.join(src, f"plane_0.{e}")) for e in ("tzi", "tzb", "json")):
        raise SrbfError(f"{src}: tarzoom/IIIF planes are not supported; export the planes as images or DeepZoom")
    else:
        raise SrbfError(f"{src}: plane_0.{fmt} (or plane_0.dzi) does not exist")
    values = info.get("srbf_values", "display")
    if not isinstance(values, str) or values not in ("linear", "display"):
        raise SrbfError(f"{where}: 'srbf_values' must be 'linear' or 'display', not {values!r}")
    mc = info.get("srbf_min_cos")
    if mc is not None and (isinstance(mc, bool) or not isinstance(mc, (int, float)) or not 0 <= mc < 1):
        raise SrbfError(f"{where}: 'srbf_min_cos' must be a number in [0, 1), not {mc!r}")
    return RelightFolder(src, typ, cs, W, H, L / nrm[:, None], scale, bias, layout, fmt, values, mc)


def _read_image(path: str, size) -> np.ndarray:
    """A plane ``(H, W, 3)`` float32 in [0, 1] at its full depth: 8 bits / 255, 16 bits
    (PNG) / 65535 — a 16-bit grey plane read through an 8-bit conversion kept 2 levels."""
    from PIL import Image

    if not os.path.isfile(path):
        raise SrbfError(f"{path}: does not exist")
    try:
        with Image.open(path) as im:
            mode, (w, h) = im.mode, im.size
            if size is not None and (h, w) != size:  # before the pixels are decoded
                raise SrbfError(f"{path}: {w}x{h} pixels, expected {size[1]}x{size[0]}")
            if mode.startswith("I;16") or mode == "I" or (im.format == "PNG" and im.info.get("bitdepth", 8) == 16):
                a = _read_png16(path) if im.format == "PNG" else np.asarray(im, np.float64)
                a = (a.astype(np.float32) / np.float32(65535.0))
            else:
                a = np.asarray(im.convert("RGB")).astype(np.float32) / np.float32(255.0)
    except (OSError, ValueError, Image.DecompressionBombError) as e:
        raise SrbfError(f"{path}: cannot read image ({e})") from None
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    elif a.shape[2] in (2, 4):  # with alpha
        a = a[:, :, :1].repeat(3, axis=2) if a.shape[2] == 2 else a[:, :, :3]
    if size is not None and a.shape[:2] != size:
        raise SrbfError(f"{path}: {a.shape[1]}x{a.shape[0]} pixels, expected {size[1]}x{size[0]}")
    return np.ascontiguousarray(a, np.float32)


def _read_png16(path: str) -> np.ndarray:
    """A 16-bit PNG's samples (``H, W[, C]`` uint16): imagecodecs where installed (any
    channel count), else Pillow's greyscale 16-bit mode."""
    try:
        import imagecodecs
    except ImportError:
        from PIL import Image

        with Image.open(path) as im:
            if im.mode not in ("I", "I;16", "I;16B", "I;16L"):
                raise SrbfError(f"{path}: a 16-bit colour PNG needs imagecodecs (pip install 'srbf[pipeline]')") from None
            return np.asarray(im, np.int64).astype(np.uint16)
    try:
        return imagecodecs.png_decode(open(path, "rb").read())
    except Exception as e:  # imagecodecs raises its own error types
        raise SrbfError(f"{path}: cannot read image ({e})") from None


def _read_deepzoom(f: RelightFolder, j: int) -> np.ndarray:
    dzi = os.path.join(f.path, f"plane_{j}.dzi")
    if not os.path.isfile(dzi):
        raise SrbfError(f"{dzi}: does not exist")
    text = open(dzi, encoding="utf-8", errors="replace").read()

    def attr(name):
        m = re.search(rf'\b{name}\s*=\s*"([^"]*)"', text)
        if not m or not m.group(1).isdigit():
            raise SrbfError(f"{dzi}: no integer {name} attribute")
        return int(m.group(1))

    T, O, W, H = attr("TileSize"), attr("Overlap"), attr("Width"), attr("Height")
    fm = re.search(r'\bFormat\s*=\s*"([a-z]+)"', text)
    ext = fm.group(1) if fm else f.ext
    if (W, H) != (f.width, f.height):
        raise SrbfError(f"{dzi}: {W}x{H} pixels, info.json says {f.width}x{f.height}")
    if T < 1 or O >= T:
        raise SrbfError(f"{dzi}: TileSize {T} and Overlap {O} are not a tiling")
    # the full-size level is the highest: ⌈log2 max(W, H)⌉ in Deep Zoom's own numbering
    # (OpenLIME's "deepzoom1px"), ⌈log2(max(W, H)/TileSize)⌉ where the root is one tile
    # (OpenLIME's "deepzoom", what relight writes)
    root = os.path.join(f.path, f"plane_{j}_files")
    levels = [int(n) for n in os.listdir(root) if n.isdigit()] if os.path.isdir(root) else []
    if not levels:
        raise SrbfError(f"{root}: no pyramid levels (numbered directories)")
    level = max(levels)
    if level not in (math.ceil(math.log2(max(W, H) / T)) if max(W, H) > T else 0, math.ceil(math.log2(max(W, H))) if max(W, H) > 1 else 0):
        raise SrbfError(f"{root}: its highest level {level} is not a full-size level of a {W}x{H} pyramid of {T}-pixel tiles")
    out = np.empty((H, W, 3), np.float32)
    for row in range(math.ceil(H / T)):
        for col in range(math.ceil(W / T)):
            x0, y0 = col * T, row * T
            w, h = min(T, W - x0), min(T, H - y0)
            ox, oy = (O if col else 0), (O if row else 0)
            p = os.path.join(f.path, f"plane_{j}_files", str(level), f"{col}_{row}.{ext}")
            t = _read_image(p, None)
            if t.shape[0] < oy + h or t.shape[1] < ox + w:
                raise SrbfError(f"{p}: {t.shape[1]}x{t.shape[0]} pixels, too small for tile ({col}, {row}) of level {level}")
            out[y0 : y0 + h, x0 : x0 + w] = t[oy : oy + h, ox : ox + w]
    return out


def read_relight(src) -> tuple[RelightFolder, np.ndarray]:
    """The folder's description and its dequantized coefficients ``(terms, H, W, 3)``
    float32 in OpenLIME's term order (for ``lrgb``: already multiplied by the base colour)."""
    f = read_info(src)
    size = (f.height, f.width)
    need = 4 * 3 * f.njpegs * f.height * f.width
    if need > memory_budget():
        raise SrbfError(f"{f.path}: {f.width}x{f.height} pixels in {f.njpegs} planes need {need / 2**30:.1f} GiB, more than this "
                        f"machine's budget (SRBF_MAX_DECODE_BYTES)")
    read = (lambda j: _read_image(os.path.join(f.path, f"plane_{j}.{f.ext}"), size)) if f.layout == "image" else (lambda j: _read_deepzoom(f, j))
    first = read(0)  # its size checked against info.json before the planes' memory is taken
    q = np.empty((f.njpegs, f.height, f.width, 3), np.float32)
    for j in range(f.njpegs):
        t = first if j == 0 else read(j)
        q[j] = (t - f.bias[3 * j : 3 * j + 3].astype(np.float32)) * f.scale[3 * j : 3 * j + 3].astype(np.float32)
    if f.colorspace == "rgb":
        return f, q
    lum = q[1:].transpose(0, 3, 1, 2).reshape(-1, f.height, f.width)[: f.terms]  # plane j channel c: term 3(j-1)+c
    return f, lum[:, :, :, None] * q[0][None]


def relight_maps(src):
    """``(folder, basis, maps (k, H, W, 3) float32)``: a relight folder as srbf maps (an HSH
    folder that :func:`export_relight` wrote keeps its basis's ``min_cos``)."""
    f, coef = read_relight(src)
    X = _to_srbf(f.type).astype(np.float32)
    maps = np.einsum("ij,jhwc->ihwc", X, coef, optimize=True).astype(np.float32)
    if not np.all(np.isfinite(maps)):
        raise SrbfError(f"{f.path}: the dequantized coefficients are not finite (scale/bias out of range)")
    basis = HSHBasis(2, _FRAME, f.min_cos) if f.type == "hsh" and f.min_cos is not None else _basis(f.type)
    return f, basis, maps


def _tiles(rgb8: np.ndarray, out_dir: str, j: int, tile: int = 256) -> None:
    """Deep Zoom pyramid of one plane as relight writes it (OpenLIME's layout "deepzoom"):
    levels 0 (one tile) … ⌈log2(max(W, H)/tile)⌉ (full size), halving by box filter."""
    from PIL import Image

    H, W = rgb8.shape[:2]
    top = math.ceil(math.log2(max(W, H) / tile)) if max(W, H) > tile else 0
    with open(os.path.join(out_dir, f"plane_{j}.dzi"), "w") as fh:
        fh.write(f'<?xml version="1.0" encoding="UTF-8"?>\n<Image xmlns="http://schemas.microsoft.com/deepzoom/2008"\n'
                 f'  Format="jpg"\n  Overlap="0"\n  TileSize="{tile}"\n  >\n  <Size \n    Height="{H}"\n    Width="{W}"\n  />\n</Image>\n')
    im = Image.fromarray(rgb8)
    for level in range(top, -1, -1):
        s = 2 ** (top - level)
        lw, lh = max(1, math.ceil(W / s)), max(1, math.ceil(H / s))
        li = im if s == 1 else im.resize((lw, lh), Image.Resampling.BOX)
        d = os.path.join(out_dir, f"plane_{j}_files", str(level))
        os.makedirs(d)
        for row in range(math.ceil(lh / tile)):
            for col in range(math.ceil(lw / tile)):
                box = (col * tile, row * tile, min(lw, (col + 1) * tile), min(lh, (row + 1) * tile))
                li.crop(box).save(os.path.join(d, f"{col}_{row}.jpg"), quality=95, subsampling=0)


def _previous_export(path: str) -> bool:
    try:
        with open(os.path.join(path, "info.json")) as fh:
            return json.load(fh).get("generator", "").startswith("srbf")
    except (OSError, ValueError, AttributeError):
        return False


def export_relight(basis, maps, directions, out_dir, tiles: str | None = None, quality: int = 95, generator: str = "srbf",
                   values: str = "display") -> dict:
    """Write srbf PTM or HSH (order 2) maps as a relight/OpenLIME ``rgb`` folder: per plane
    channel ``scale = max − min`` and ``bias = −min/scale`` of the coefficients, JPEG
    (4:4:4, ``quality``) planes, ``tiles="deepzoom"`` for DeepZoom pyramids.  All or
    nothing.  ``values="linear"`` (maps fitted to linear radiance) is recorded as
    ``srbf_values`` in ``info.json`` for :func:`import_relight`, an HSH basis's own
    ``min_cos`` as ``srbf_min_cos``; OpenLIME shows the values as display values and
    clamps HSH lights at 8.6° either way.  Returns the ``info.json`` written."""
    kind = getattr(basis, "kind", None)
    if kind == "neural":  # OpenLIME's ShaderNeural: inputs code + (lx, ly), three layers
        raise SrbfError("a neural file does not fit NeuralRTI's layout: OpenLIME's neural shader feeds its network the 2-D "
                        "light (lx, ly), srbf's decoder takes the 3-D light; export a ptm or hsh file")
    if kind not in TYPES or (kind == "hsh" and basis.lmax != 2):
        raise SrbfError(f"relight/OpenLIME folders hold ptm or order-2 hsh maps, not {kind}"
                        + (f" of order {basis.lmax}" if kind == "hsh" else ""))
    fr = basis.frame
    if not (np.allclose(fr.pole, _FRAME.pole, atol=1e-9) and np.allclose(fr.azimuth_axis, _FRAME.azimuth_axis, atol=1e-9)):
        raise SrbfError("the maps' basis frame is not the default (pole +z, azimuth +x) that OpenLIME assumes")
    if not 1 <= int(quality) <= 100:
        raise SrbfError(f"--quality must be in 1..100, got {quality}")
    if tiles not in (None, "deepzoom"):
        raise SrbfError(f"--tiles must be deepzoom, not {tiles!r}")
    maps = np.asarray(maps, np.float64)
    k, H, W, _ = maps.shape
    coef = np.einsum("ij,jhwc->ihwc", np.linalg.inv(_to_srbf(kind)), maps, optimize=True)  # OpenLIME's term order
    lo = coef.min(axis=(1, 2))  # (k, 3)
    scale = np.maximum(coef.max(axis=(1, 2)) - lo, 1e-12)
    bias = -lo / scale
    q = np.clip(np.rint((coef / scale[:, None, None, :] + bias[:, None, None, :]) * 255.0), 0, 255).astype(np.uint8)
    info = {"width": W, "height": H, "format": "jpg", "type": kind, "colorspace": "rgb", "nplanes": 3 * k, "quality": quality,
            "lights": [round(float(x), 6) for x in np.asarray(directions, np.float64).reshape(-1)],
            "materials": [{"scale": [float(x) for x in scale.reshape(-1)], "bias": [float(x) for x in bias.reshape(-1)]}],
            "generator": generator} | ({"srbf_values": "linear"} if values == "linear" else {})
    if kind == "hsh" and basis.min_cos != OL_HSH_MIN_COS:
        info["srbf_min_cos"] = basis.min_cos  # OpenLIME clamps at its own; a re-import keeps this one
    out_dir = os.path.abspath(os.fspath(out_dir))
    check_replaceable(out_dir, _previous_export, "earlier export-relight", "srbf export-relight")
    from PIL import Image

    with staged_dir(out_dir, "srbf export-relight") as tmp:
        os.makedirs(tmp)
        for j in range(k):
            if tiles == "deepzoom":
                _tiles(q[j], tmp, j)
            else:
                Image.fromarray(q[j]).save(os.path.join(tmp, f"plane_{j}.jpg"), quality=quality, subsampling=0)
        with open(os.path.join(tmp, "info.json"), "w") as fh:
            json.dump(info, fh)
    return info


def import_relight(src, path, bpp: float | None = None, raw_dtype: str = "float16"):
    """``srbf import-relight``: a relight/OpenLIME folder as a ``.srbf`` file of PTM/HSH
    maps over the folder's lights, display-valued (``values: "display"``, unless the
    folder was written by :func:`export_relight` from linear maps).  ``bpp``: code the
    maps with bitstream v2 at that rate; without it they are stored as ``raw_dtype``
    floats (float16 holds the 8-bit planes' values to 2⁻¹¹ relative).  Returns the
    :class:`~srbf.EncodeResult`."""
    f, basis, maps = relight_maps(src)
    return encode_maps(maps, basis, f.lights, path, bpp=bpp, raw=bpp is None, raw_dtype=raw_dtype,
                       source=os.path.basename(os.path.abspath(f.path)), values=f.values,
                       fit_info={"method": f"relight {f.type} {f.colorspace}"})

