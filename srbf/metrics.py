"""Image-quality metrics exactly as docs/design.md §2 defines them.  Arguments in
scikit-image's order: the reference (``image_true``) first, then the image scored."""
from __future__ import annotations

import numpy as np

from ._errors import SrbfError

__all__ = ["psnr", "psnr_hdr", "ssim", "mse", "bits_per_pixel", "PSNRAccumulator"]


def mse(a, b) -> float:
    """Mean squared difference of two arrays of one shape (float64)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise SrbfError(f"cannot compare shapes {a.shape} and {b.shape}")
    return float(np.mean((a - b) ** 2))


def psnr(image_true, image_test) -> float:
    """Headline PSNR (dB) of ``image_test`` against the reference ``image_true`` (arrays of
    one shape; scikit-image's argument order): both clamped to [0, 1], peak 1, MSE over
    every pixel, channel and image."""
    m = mse(np.clip(image_true, 0, 1), np.clip(image_test, 0, 1))
    return float("inf") if m == 0 else float(-10 * np.log10(m))


def psnr_hdr(image_true, image_test, peak: float | None = None) -> float:
    """HDR PSNR (dB) of ``image_test`` against the reference ``image_true``: no clamp, peak
    = the maximum of the reference (or ``peak``)."""
    pk = float(np.max(image_true)) if peak is None else float(peak)
    m = mse(image_true, image_test)
    return float("inf") if m == 0 else float(10 * np.log10(pk * pk / m))


def ssim(image_true, image_test) -> float:
    """SSIM (scikit-image's, Wang et al. 2004: 7×7 windows, the usual constants) of
    ``image_test`` against ``image_true``, both ``(H, W, 3)`` and clamped to [0, 1] like the
    headline PSNR, data range 1, mean over the three channels.  Held-out scores average it
    over the images."""
    from skimage.metrics import structural_similarity

    r = np.clip(np.asarray(image_true, np.float64), 0, 1)
    t = np.clip(np.asarray(image_test, np.float64), 0, 1)
    if t.shape != r.shape or t.ndim != 3 or t.shape[-1] != 3:
        raise SrbfError(f"SSIM compares two (H, W, 3) images, got {t.shape} and {r.shape}")
    if min(t.shape[:2]) < 7:
        raise SrbfError(f"SSIM needs images of at least 7x7 pixels, got {t.shape[1]}x{t.shape[0]}")
    return float(structural_similarity(r, t, data_range=1.0, channel_axis=-1))


class PSNRAccumulator:
    """Streaming clamped and HDR PSNR over many images (sums squared errors)."""

    def __init__(self, with_ssim: bool = False):
        self.se_clamped = 0.0
        self.se = 0.0
        self.n = 0
        self.peak = 0.0
        self.with_ssim = with_ssim
        self.ssims = []

    def add(self, image_true, image_test) -> None:
        """Add ``image_test`` (one image or a stack) scored against ``image_true``."""
        r = np.asarray(image_true, np.float64)
        t = np.asarray(image_test, np.float64)
        if t.shape != r.shape:
            raise SrbfError(f"cannot compare shapes {t.shape} and {r.shape}")
        self.se_clamped += float(np.sum((np.clip(t, 0, 1) - np.clip(r, 0, 1)) ** 2))
        self.se += float(np.sum((t - r) ** 2))
        self.n += t.size
        self.peak = max(self.peak, float(r.max()))
        if self.with_ssim:
            self.ssims.append(ssim(r, t))

    def ssim(self) -> float:
        """Mean SSIM of the images added (``with_ssim=True``)."""
        return float(np.mean(self.ssims)) if self.ssims else float("nan")

    def psnr(self) -> float:
        m = self.se_clamped / max(self.n, 1)
        return float("inf") if m == 0 else float(-10 * np.log10(m))

    def psnr_hdr(self) -> float:
        m = self.se / max(self.n, 1)
        return float("inf") if m == 0 else float(10 * np.log10(self.peak**2 / m))


def bits_per_pixel(file_bytes: int, n_images: int, width: int, height: int) -> float:
    """Paper eq. (23): ``file_bytes`` × 8 / (``n_images`` reference images × ``width`` ×
    ``height`` pixels)."""
    return float(file_bytes) * 8.0 / (int(n_images) * int(width) * int(height))
