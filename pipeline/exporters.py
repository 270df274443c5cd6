"""A dataset written as a dome delivers its capture: 8-bit sRGB JPEGs and an ``.lp`` file.

``python -m pipeline export lp DATASET -o DIR`` turns a rendered (or imported) light stack
into what an RTI dome hands over — one JPEG per light and ``dirs.lp`` (the count, then
``IMAGE X Y Z`` per line, the direction in the camera's frame: x to the image's right, y
up, z towards the viewer) — so that ``python -m pipeline import lp DIR/dirs.lp`` is tried on
data as large as real captures without downloading any.  Images are read in strips and
each JPEG is encoded from one 8-bit image (3 bytes a pixel): memory for that, never the
float stack.
"""
from __future__ import annotations

import os
import sys

import numpy as np

from srbf._errors import SrbfError
from srbf._staging import check_replaceable, staged_dir
from srbf.io.colour import to_srgb8
from srbf.io.dataset import read_dataset
from srbf.io.exr import read_rows

__all__ = ["export_lp", "camera_directions"]

STRIP = 256


def camera_directions(ds) -> np.ndarray:
    """The dataset's light directions in the camera frame of an ``.lp`` file (x right in the
    image, y up, z towards the viewer).  A rendered dataset's camera (Mitsuba: local +x is
    the image's left, +y up, +z the view direction) gives the rotation; an imported
    capture is in that frame already (its pole is the camera axis)."""
    cam = (ds.manifest.get("camera") or {}).get("to_world")
    D = np.asarray(ds.directions, np.float64)
    if cam is None:
        return D
    M = np.asarray(cam, np.float64)[:3, :3]
    M = M / np.linalg.norm(M, axis=0, keepdims=True)
    R = np.stack([-M[:, 0], M[:, 1], -M[:, 2]])  # rows: right, up, towards the viewer
    return D @ R.T


def export_lp(dataset, out, quality: int = 90, progress: bool = True) -> dict:
    """Write ``out/img_NNNN.jpg`` (sRGB, 8 bits, clamped to [0, 1]) and ``out/dirs.lp``;
    all or nothing (a staged directory).  Returns ``{"path", "n_lights", "bytes"}``."""
    if not (1 <= int(quality) <= 100):
        raise SrbfError(f"--quality must be in 1..100, got {quality}")
    from PIL import Image
    from tqdm import tqdm

    ds = read_dataset(dataset)
    D = camera_directions(ds)
    out = os.path.abspath(os.fspath(out))
    check_replaceable(out, lambda d: os.path.isfile(os.path.join(d, "dirs.lp")) and os.path.isfile(os.path.join(d, ".srbf-export-lp")),
                      "earlier export of a dataset", "pipeline export lp")
    H, W = ds.height, ds.width
    buf = np.empty((H, W, 3), np.uint8)
    total = 0
    with staged_dir(out, "pipeline export lp") as tmp:
        os.makedirs(tmp)
        names = []
        for i in tqdm(range(ds.n_lights), desc="export lp", unit="img", file=sys.stderr, disable=not progress or None):
            for y0 in range(0, H, STRIP):
                y1 = min(y0 + STRIP, H)
                buf[y0:y1] = to_srgb8(read_rows(ds.image_path(i), y0, y1))
            name = f"img_{i:04d}.jpg"
            Image.fromarray(buf).save(os.path.join(tmp, name), quality=int(quality))
            total += os.path.getsize(os.path.join(tmp, name))
            names.append(name)
        with open(os.path.join(tmp, "dirs.lp"), "w") as f:
            f.write(f"{len(names)}\n")
            for n, d in zip(names, D):
                f.write(f"{n} {d[0]:.9f} {d[1]:.9f} {d[2]:.9f}\n")
        with open(os.path.join(tmp, ".srbf-export-lp"), "w") as f:  # marks the folder as ours: a rerun may replace it
            f.write(os.path.abspath(ds.path) + "\n")
    return {"path": out, "n_lights": ds.n_lights, "bytes": total}
