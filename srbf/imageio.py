"""Display images: linear float → tone-mapped 8-bit sRGB PNG (written atomically)."""
from __future__ import annotations

import numpy as np

from .exr import atomic_path

__all__ = ["to_srgb8", "write_png_srgb"]


def to_srgb8(img, exposure: float = 0.0) -> np.ndarray:
    """Linear ``(H, W, 3)`` → uint8 sRGB: scale by 2^exposure, clamp to [0, 1], sRGB curve."""
    x = np.clip(np.asarray(img, np.float64) * 2.0**exposure, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


def write_png_srgb(path, img, exposure: float = 0.0) -> None:
    from PIL import Image

    with atomic_path(path, ".png") as tmp:
        Image.fromarray(to_srgb8(img, exposure)).save(tmp, format="PNG")
