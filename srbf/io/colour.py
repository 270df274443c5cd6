"""The sRGB transfer function both ways, 8-bit conversion and PNG output.

One definition serves the CLI's PNG output (``srbf relight -o OUT.png``), the 8-bit
inputs of the baseline codecs, the importers of 8-bit captures and the web viewer's
tone map: linear ``x`` is scaled by ``2^exposure``, clamped to [0, 1], passed through
the sRGB curve and rounded to 8 bits.  PNG files are written with the standard
library's zlib, so the core needs no image library.
"""
from __future__ import annotations

import struct
import zlib

import numpy as np

from .exr import atomic_path

__all__ = ["linear_to_srgb", "srgb_to_linear", "to_srgb8", "srgb8_to_linear", "png_bytes", "write_png", "write_png_srgb"]


def linear_to_srgb(x) -> np.ndarray:
    """Linear values in [0, 1] → sRGB-encoded values in [0, 1] (float64; input clamped)."""
    x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_to_linear(s) -> np.ndarray:
    """sRGB-encoded values → linear float32 (the curve's power segment continues above 1,
    its linear segment below 0)."""
    s = np.asarray(s, np.float64)
    return np.where(s <= 0.04045, s / 12.92, ((np.maximum(s, 0.04045) + 0.055) / 1.055) ** 2.4).astype(np.float32)


def to_srgb8(img, exposure: float = 0.0, values: str = "linear") -> np.ndarray:
    """Linear ``(H, W, 3)`` → uint8 sRGB: scale by 2^exposure, clamp to [0, 1], sRGB curve, round.

    ``values="display"``: ``img`` is sRGB-encoded already (a file imported from relight/
    OpenLIME): at exposure 0 it is clamped and rounded as it is, otherwise linearized,
    scaled and encoded again."""
    if values == "display":
        if exposure == 0:
            return np.round(np.clip(np.asarray(img, np.float64), 0.0, 1.0) * 255).astype(np.uint8)
        img = srgb_to_linear(img)
    return np.round(linear_to_srgb(np.asarray(img, np.float64) * 2.0**exposure) * 255).astype(np.uint8)


_LUT = srgb_to_linear(np.arange(256) / 255.0)


def srgb8_to_linear(u8) -> np.ndarray:
    """8-bit sRGB → linear float32 (exact table of the 256 codes)."""
    return _LUT[np.asarray(u8, np.uint8)]


def _png_chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))


def png_bytes(rgb8) -> bytes:
    """An 8-bit RGB image ``(H, W, 3)`` uint8 encoded as PNG (no colour-space chunks: the
    values are stored as they are)."""
    a = np.ascontiguousarray(rgb8, np.uint8)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"PNG image must have shape (H, W, 3), got {a.shape}")
    H, W, _ = a.shape
    raw = np.concatenate([np.zeros((H, 1), np.uint8), a.reshape(H, W * 3)], axis=1)  # filter byte 0 per row
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", struct.pack(">IIBBBBB", W, H, 8, 2, 0, 0, 0))
            + _png_chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)) + _png_chunk(b"IEND", b""))


def write_png(path, rgb8) -> None:
    """Write an 8-bit RGB image ``(H, W, 3)`` uint8 as a PNG file (atomically)."""
    data = png_bytes(rgb8)
    with atomic_path(path, ".png") as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def write_png_srgb(path, img, exposure: float = 0.0, values: str = "linear") -> None:
    """Tone-map a linear (or display-valued, see :func:`to_srgb8`) image and write it as PNG."""
    write_png(path, to_srgb8(img, exposure, values))
