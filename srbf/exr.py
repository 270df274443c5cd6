"""OpenEXR reading and atomic writing of float images.

Images are ``(H, W, 3)`` float32 RGB; named channel sets (``P.X``, ``N.Y``, ``A``...)
are dicts of ``(H, W)`` float32 arrays.
"""
from __future__ import annotations

import os
import tempfile

import numpy as np

from ._errors import SrbfError

__all__ = ["read_rgb", "write_rgb", "read_channels", "write_channels", "atomic_path"]


class atomic_path:
    """Context manager yielding a temporary path beside ``path``; renamed onto it on success.

    An exception (or a killed process) leaves ``path`` untouched and removes the
    temporary file, so readers never see a half-written file.
    """

    def __init__(self, path, suffix: str | None = None):
        self.path = os.fspath(path)
        self.suffix = suffix if suffix is not None else os.path.splitext(self.path)[1]
        self.tmp = None

    def __enter__(self) -> str:
        d = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(d, exist_ok=True)
        fd, self.tmp = tempfile.mkstemp(prefix=".tmp-" + os.path.basename(self.path) + "-", suffix=self.suffix, dir=d)
        os.close(fd)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(self.tmp, 0o666 & ~mask)
            os.replace(self.tmp, self.path)
        else:
            try:
                os.unlink(self.tmp)
            except OSError:
                pass
        return False


def _openexr():
    import OpenEXR

    return OpenEXR


def write_rgb(path, image, half: bool = False) -> None:
    """Write an ``(H, W, 3)`` image as an RGB EXR, atomically (ZIP compression)."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise SrbfError(f"an RGB image must have shape (H, W, 3), got {img.shape}")
    img = np.ascontiguousarray(img, dtype=np.float16 if half else np.float32)
    OpenEXR = _openexr()
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path, ".exr") as tmp:
        OpenEXR.File(header, {"RGB": img}).write(tmp)


def write_channels(path, channels: dict) -> None:
    """Write named ``(H, W)`` float32 channels to one EXR, atomically."""
    OpenEXR = _openexr()
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    data = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in channels.items()}
    with atomic_path(path, ".exr") as tmp:
        OpenEXR.File(header, data).write(tmp)


def read_channels(path) -> dict:
    """Read every channel of an EXR as ``{name: (H, W) float32}``.

    Raises
    ------
    SrbfError
        If the file is missing or cannot be decoded.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise SrbfError(f"{path}: no such EXR file")
    OpenEXR = _openexr()
    try:
        with OpenEXR.File(path, separate_channels=True) as f:
            return {k: np.asarray(c.pixels, dtype=np.float32) for k, c in f.channels().items()}
    except Exception as e:  # OpenEXR raises a bare RuntimeError/IOError on corrupt data
        raise SrbfError(f"{path}: not a readable EXR file ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None


def read_rgb(path) -> np.ndarray:
    """Read an RGB EXR as ``(H, W, 3)`` float32 (a one-channel file is replicated)."""
    ch = read_channels(path)
    names = list(ch)
    for r, g, b in (("R", "G", "B"),):
        if all(c in ch for c in (r, g, b)):
            return np.stack([ch[r], ch[g], ch[b]], axis=-1)
    if len(names) == 1:
        return np.repeat(ch[names[0]][..., None], 3, axis=-1)
    raise SrbfError(f"{os.fspath(path)}: EXR has no R, G, B channels (has {', '.join(names)})")
