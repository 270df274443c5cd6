"""Image-quality metrics exactly as DESIGN §2 defines them."""
from __future__ import annotations

import numpy as np

from ._errors import SrbfError

__all__ = ["psnr", "psnr_hdr", "mse", "bits_per_pixel", "PSNRAccumulator"]


def mse(a, b) -> float:
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise SrbfError(f"cannot compare shapes {a.shape} and {b.shape}")
    return float(np.mean((a - b) ** 2))


def psnr(test, reference) -> float:
    """Headline PSNR (dB): both clamped to [0, 1], peak 1, MSE over every pixel, channel and image."""
    m = mse(np.clip(test, 0, 1), np.clip(reference, 0, 1))
    return float("inf") if m == 0 else float(-10 * np.log10(m))


def psnr_hdr(test, reference, peak: float | None = None) -> float:
    """HDR PSNR (dB): no clamp, peak = maximum of the reference data (or ``peak``)."""
    pk = float(np.max(reference)) if peak is None else float(peak)
    m = mse(test, reference)
    return float("inf") if m == 0 else float(10 * np.log10(pk * pk / m))


class PSNRAccumulator:
    """Streaming clamped and HDR PSNR over many images (sums squared errors)."""

    def __init__(self):
        self.se_clamped = 0.0
        self.se = 0.0
        self.n = 0
        self.peak = 0.0

    def add(self, test, reference) -> None:
        t = np.asarray(test, np.float64)
        r = np.asarray(reference, np.float64)
        if t.shape != r.shape:
            raise SrbfError(f"cannot compare shapes {t.shape} and {r.shape}")
        self.se_clamped += float(np.sum((np.clip(t, 0, 1) - np.clip(r, 0, 1)) ** 2))
        self.se += float(np.sum((t - r) ** 2))
        self.n += t.size
        self.peak = max(self.peak, float(r.max()))

    def psnr(self) -> float:
        m = self.se_clamped / max(self.n, 1)
        return float("inf") if m == 0 else float(-10 * np.log10(m))

    def psnr_hdr(self) -> float:
        m = self.se / max(self.n, 1)
        return float("inf") if m == 0 else float(10 * np.log10(self.peak**2 / m))


def bits_per_pixel(file_bytes: int, n_images: int, width: int, height: int) -> float:
    """Paper eq. (23): compressed bytes × 8 / (number of reference images × pixels)."""
    return float(file_bytes) * 8.0 / (int(n_images) * int(width) * int(height))
