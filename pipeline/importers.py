"""Importers for real multi-light captures into the ``srbf-lightstack`` format.

All three write linear float32 images with the light intensities divided out, the
capture's mask as ``mask.exr``, light directions in the capture's (camera) frame
and ``pole`` = the camera axis ``(0, 0, 1)`` (towards the viewer).  Captures have no
per-pixel geometry, so there is no ``aov.exr``.
"""
from __future__ import annotations

import math
import os
import sys

import numpy as np

from srbf._errors import SrbfError
from srbf._staging import check_replaceable, holds_dataset, staged_dir
from srbf.io.colour import srgb_to_linear
from srbf.io.dataset import DatasetWriter
from srbf.io.exr import StripWriter
from srbf.model.sphere import Frame, check_unit

__all__ = ["import_diligent", "import_uwpsm", "import_lp"]

POLE = (0.0, 0.0, 1.0)
#: lines converted and written at a time (an image's floats are never whole in memory)
STRIP = 256


def _imread(path: str) -> np.ndarray:
    """Read an image keeping its bit depth (16-bit PNG through imagecodecs)."""
    if not os.path.isfile(path):
        raise SrbfError(f"{path}: image file does not exist")
    if os.path.getsize(path) == 0:
        raise SrbfError(f"{path}: the image file is empty")
    try:
        if path.lower().endswith(".png"):
            import imagecodecs

            a = imagecodecs.imread(path)
        else:
            import imageio.v3 as iio

            a = iio.imread(path)
    except Exception as e:
        raise SrbfError(f"{path}: cannot read image ({e})") from None
    a = np.asarray(a)
    if a.ndim == 3 and a.shape[-1] in (1, 2):  # grey, grey + alpha: the alpha is not light
        a = a[..., 0]
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=-1)
    if a.ndim != 3 or a.shape[-1] < 3 or a.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise SrbfError(f"{path}: not a grey, RGB or RGBA image of 8 or 16 bits or floats (shape {a.shape}, {a.dtype})")
    return a[..., :3]


def _png_header(path: str):
    """``(width, height, bit depth)`` from a PNG's IHDR, or None for anything else."""
    if not path.lower().endswith(".png"):
        return None
    try:
        with open(path, "rb") as f:
            b = f.read(26)
    except OSError:
        return None
    if len(b) < 26 or b[:8] != b"\x89PNG\r\n\x1a\n" or b[12:16] != b"IHDR":
        return None
    return int.from_bytes(b[16:20], "big"), int.from_bytes(b[20:24], "big"), b[24]


def _to_float(a: np.ndarray) -> np.ndarray:
    if a.dtype == np.uint16:
        return a.astype(np.float32) / 65535.0
    if a.dtype == np.uint8:
        return a.astype(np.float32) / 255.0
    return a.astype(np.float32)


def _write(out, images, dirs, intens, mask, source, gamma, progress, extra=None):
    dirs = check_unit(np.asarray(dirs, np.float64), "light direction")
    frame = Frame(POLE)
    H, W = mask.shape
    th, ph = frame.to_angles(dirs)
    man = {
        "width": W,
        "height": H,
        "pole": list(POLE),
        "azimuth_axis": frame.azimuth_axis.tolist(),
        "irradiance": math.pi,
        "sampling": "list",
        "list": {"source": source},
        "lights": [
            {"direction": d.tolist(), "theta": float(t), "phi": float(p), "intensity": np.asarray(i, float).tolist()}
            for d, t, p, i in zip(dirs, th, ph, intens)
        ],
        "identity": {"source": os.path.abspath(source), "gamma": gamma},
        "provenance": {"tool": "pipeline import", "source": os.path.abspath(source), "gamma": gamma, **(extra or {})},
    }
    out = os.path.abspath(os.fspath(out))
    check_replaceable(out, lambda d: holds_dataset(d, man), "earlier import of this capture", "pipeline import")
    from tqdm import tqdm

    depth = None
    with staged_dir(out, "pipeline import") as tmp:  # all or nothing: a bad image half-way or Ctrl-C leaves -o as it was
        w = DatasetWriter(tmp, man)
        w.write_mask(mask.astype(np.float32))
        for i in tqdm(range(len(images)), desc="import", unit="img", file=sys.stderr, disable=not progress or None):
            raw = _imread(images[i])
            depth = depth or raw.dtype
            if raw.dtype != depth:  # an 8-bit image among 16-bit ones would be taken with the wrong curve and scale
                raise SrbfError(f"{images[i]}: {raw.dtype} pixels among {depth} images; a capture's images must share one bit depth")
            if raw.shape[:2] != (H, W):
                raise SrbfError(f"{images[i]}: size {raw.shape[1]}x{raw.shape[0]} differs from the mask's {W}x{H}")
            scale = np.asarray(intens[i], np.float32).reshape(1, 1, 3)
            with StripWriter(w.image_path(i), W, H) as sw:  # float32 a strip at a time: memory for the decoded image only
                for y0 in range(0, H, STRIP):
                    a = _to_float(raw[y0 : y0 + STRIP])
                    if gamma == "srgb":
                        a = srgb_to_linear(a)
                    a = a / scale
                    a[~mask[y0 : y0 + STRIP]] = 0.0
                    sw.write(a.astype(np.float32))
            del raw
    return {"path": os.path.abspath(out), "n_lights": len(images), "imported": len(images)}


def _read_matrix(path: str, cols: int = 3, skip_first: bool = False) -> np.ndarray:
    if not os.path.isfile(path):
        raise SrbfError(f"{path}: file does not exist")
    with open(path) as f:
        lines = [l.split() for l in f.read().splitlines() if l.strip()]
    if skip_first:
        lines = lines[1:]
    try:
        a = np.array([[float(x) for x in l[:cols]] for l in lines], dtype=np.float64)
    except ValueError:
        raise SrbfError(f"{path}: expected rows of {cols} numbers") from None
    if a.ndim != 2 or a.shape[1] != cols:
        raise SrbfError(f"{path}: expected rows of {cols} numbers")
    if not np.all(np.isfinite(a)):
        raise SrbfError(f"{path}: row {int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0]) + 1} holds NaN or Inf")
    return a


def _mask_from(path: str) -> np.ndarray:
    m = _imread(path)
    return np.asarray(m).max(axis=-1) > 0


def import_diligent(src, out, progress=True) -> dict:
    """DiLiGenT object folder (e.g. ``ballPNG``): 16-bit PNGs, ``light_directions.txt``,
    ``light_intensities.txt`` (per channel), ``filenames.txt``, ``mask.png``."""
    src = os.fspath(src)
    if not os.path.isdir(src):
        raise SrbfError(f"{src}: not a directory")
    dirs = _read_matrix(os.path.join(src, "light_directions.txt"))
    intens = _read_matrix(os.path.join(src, "light_intensities.txt"))
    fn = os.path.join(src, "filenames.txt")
    if os.path.isfile(fn):
        names = [l.strip() for l in open(fn) if l.strip()]
    else:
        names = [f"{i + 1:03d}.png" for i in range(len(dirs))]
    if not (len(names) == len(dirs) == len(intens)):
        raise SrbfError(f"{src}: {len(names)} images, {len(dirs)} directions and {len(intens)} intensities do not match")
    if not np.all(intens > 0):
        raise SrbfError(f"{src}: light intensities must be positive")
    mask = _mask_from(os.path.join(src, "mask.png"))
    return _write(out, [os.path.join(src, n) for n in names], dirs, intens, mask, src, "linear", progress, {"capture": "diligent"})


def import_uwpsm(src, out, progress=True) -> dict:
    """UW photometric-stereo object: ``SRC`` is the object's list file (``cat.txt``) or its
    folder (``.../cat``, with ``lights.txt`` and ``cat.txt`` beside it).  8-bit images, read
    as linear; no per-light intensities (1)."""
    src = os.fspath(src)
    if os.path.isdir(src):
        base = os.path.dirname(os.path.abspath(src))
        listfile = os.path.join(base, os.path.basename(os.path.abspath(src)) + ".txt")
    else:
        listfile, base = src, os.path.dirname(os.path.abspath(src))
    if not os.path.isfile(listfile):
        raise SrbfError(f"{listfile}: image list file does not exist")
    lights_txt = os.path.join(base, "lights.txt")
    dirs = _read_matrix(lights_txt, skip_first=True)
    entries = [l.strip() for l in open(listfile) if l.strip()]
    try:
        n = int(entries[0])
        entries = entries[1:]
    except (ValueError, IndexError):
        n = len(entries) - 1
    images, mask_name = entries[:n], entries[n] if len(entries) > n else None

    def resolve(name):
        for cand in (os.path.join(base, name), os.path.join(base, *name.split("/")[1:]), os.path.join(base, os.path.basename(os.path.dirname(name)), os.path.basename(name))):
            if os.path.isfile(cand):
                return cand
        raise SrbfError(f"{listfile}: image {name} not found under {base}")

    images = [resolve(x) for x in images]
    if len(images) != len(dirs):
        raise SrbfError(f"{listfile}: {len(images)} images but {lights_txt} has {len(dirs)} directions")
    mask = _mask_from(resolve(mask_name)) if mask_name else np.ones(_imread(images[0]).shape[:2], bool)
    return _write(out, images, dirs, np.ones((len(images), 3)), mask, listfile, "linear", progress, {"capture": "uw-psm"})


def import_lp(src, out, gamma: str = "auto", progress=True) -> dict:
    """An RTI ``.lp`` light file: first line the count, then ``IMAGE X Y Z`` per line.
    8-bit images are taken as sRGB (``gamma='auto'``), 16-bit as linear."""
    src = os.fspath(src)
    if not os.path.isfile(src):
        raise SrbfError(f"{src}: .lp file does not exist")
    if gamma not in ("auto", "srgb", "linear"):
        raise SrbfError(f"--gamma must be auto, srgb or linear, not {gamma!r}")
    base = os.path.dirname(os.path.abspath(src))
    try:
        with open(src, encoding="utf-8") as f:
            text = f.read()
    except UnicodeDecodeError as e:
        raise SrbfError(f"{src}: not UTF-8 text (byte {e.start}); image names must be UTF-8") from None
    if "\0" in text:
        raise SrbfError(f"{src}: contains a NUL byte")
    rows = [l.split() for l in text.splitlines() if l.strip() and not l.startswith("#")]
    try:
        n = int(rows[0][0])
        rows = rows[1 : n + 1]
    except (ValueError, IndexError):
        raise SrbfError(f"{src}: first line must be the number of images") from None
    if n < 1:
        raise SrbfError(f"{src}: the count on its first line must be at least 1, got {n}")
    if len(rows) != n or any(len(r) < 4 for r in rows):
        raise SrbfError(f"{src}: expected {n} lines 'IMAGE X Y Z'")
    images = [r[0] if os.path.isabs(r[0]) else os.path.join(base, r[0]) for r in rows]
    try:
        dirs = np.array([[float(x) for x in r[1:4]] for r in rows])
    except ValueError:
        raise SrbfError(f"{src}: light directions must be numbers") from None
    nrm = np.linalg.norm(dirs, axis=1)
    if np.any(nrm < 1e-9):
        raise SrbfError(f"{src}: a light direction is the zero vector")
    dirs = dirs / nrm[:, None]  # .lp files are often only roughly normalized
    first = _imread(images[0])
    # before anything is written: every image exists and is not empty, and PNGs (their
    # headers, not their pixels) have the first one's size and bit depth
    head0 = _png_header(images[0])
    for p in images[1:]:
        if not os.path.isfile(p) or os.path.getsize(p) == 0:
            _imread(p)  # its own one-line error
        head = _png_header(p)
        if head0 and head and head[:2] != head0[:2]:
            raise SrbfError(f"{p}: size {head[0]}x{head[1]} differs from {images[0]}'s {head0[0]}x{head0[1]}")
        if head0 and head and head[2] != head0[2]:
            raise SrbfError(f"{p}: {head[2]}-bit among {head0[2]}-bit images; a capture's images must share one bit depth")
    if gamma == "auto":
        gamma = "srgb" if first.dtype == np.uint8 else "linear"
    mask = np.ones(first.shape[:2], bool)
    del first
    return _write(out, images, dirs, np.ones((n, 3)), mask, src, gamma, progress, {"capture": "lp"})
