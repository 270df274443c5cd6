"""Dead-zone scalar quantization of the wavelet coefficients (docs/bitstream.md §5).

``q = sign(c)·⌊|c|/Δ_s⌋`` with ``Δ_s = Δ / g_s``, ``g_s`` the L2 norm of subband s's
synthesis functions, so one base step Δ gives the same image-domain error per
coefficient in every subband; reconstruction at ``(|q| + RECON)·Δ_s``.  The coarsest
LL band is rounded to the nearest integer (no dead zone) and reconstructed at ``q·Δ_s``.
"""
from __future__ import annotations

import numpy as np

from .transform import subbands

__all__ = ["RECON", "quantize", "dequantize", "ll_residuals", "ll_means"]

RECON = 0.375  # reconstruction offset inside a dead-zone bin


def quantize(coef, steps, gains, levels):
    """Integer planes from coefficients ``(N, H, W)`` with per-plane base steps ``(N,)``."""
    N, H, W = coef.shape
    q = np.zeros((N, H, W), np.int64)
    for name, j, rs, cs in subbands(H, W, levels):
        inv = (gains[(name, j)] / np.asarray(steps, np.float64))[:, None, None].astype(np.float32)
        band = coef[:, rs, cs] * inv
        if name == "LL":
            q[:, rs, cs] = np.rint(band)
        else:
            q[:, rs, cs] = np.trunc(band)  # sign(c) * floor(|c| / step): the dead zone
    return q


def dequantize(q, steps, gains, levels):
    """Coefficients from integer planes; only the non-zero entries are touched."""
    N, H, W = q.shape
    c = np.zeros((N, H, W), np.float32)
    step_map = np.zeros((H, W), np.float32)  # 1/g per position, times the plane's step below
    recon = np.full((H, W), np.float32(RECON))
    for name, j, rs, cs in subbands(H, W, levels):
        step_map[rs, cs] = 1.0 / gains[(name, j)]
        if name == "LL":
            recon[rs, cs] = 0.0
    n, y, x = np.nonzero(q)
    v = q[n, y, x].astype(np.float32)
    c[n, y, x] = (v + np.sign(v) * recon[y, x]) * step_map[y, x] * np.asarray(steps, np.float32)[n]
    return c


def ll_residuals(ll: np.ndarray) -> np.ndarray:
    """DPCM residuals of LL bands ``(N, h, w)``: differences along each row, and down the
    first column (the decoder inverts them by cumulative sums)."""
    res = ll.copy()
    res[:, :, 1:] = ll[:, :, 1:] - ll[:, :, :-1]
    res[:, 1:, 0] = ll[:, 1:, 0] - ll[:, :-1, 0]
    return res


def ll_means(q, levels):
    """Mean |DPCM residual| of each plane's LL band, as the chunk's f16 field holds it
    (at least 1e-3): the parameter of the LL model."""
    N, H, W = q.shape
    _, _, rs, cs = subbands(H, W, levels)[0]
    m = np.abs(ll_residuals(q[:, rs, cs])).reshape(N, -1).mean(axis=1)
    return np.maximum(np.float16(np.minimum(m, 60000)).astype(np.float64), 1e-3)
