"""The SRBF lobe as a polynomial: ``G(c) = exp(−acos(c)²/2Δ²) ≈ p(t)^(2^m)``.

The relighting kernels evaluate each lobe of ``c = L·C_i`` with this instead of
``acos`` and ``exp``: ``p`` is a Chebyshev fit over ``[cos 5Δ, 1]`` (mapped to
``t ∈ [−1, 1]``) of ``G^(2^-m)``, and raising it to ``2^m`` by ``m`` squarings smooths
the lobe so that a low degree suffices.  :func:`fit_lobe_polynomial` picks the pair
``(degree, m)`` with the fewest multiply-adds whose float32 error stays within ``tol``
(below ``cos 5Δ``, ``G < 4e-6``); it needs numpy only, so it is tested without drjit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._errors import SrbfError

__all__ = ["LobePolynomial", "fit_lobe_polynomial"]


@dataclass(frozen=True)
class LobePolynomial:
    """``G(c) ≈ p(t)^(2^power)`` with ``t = (c − c_min)·scale − 1``.

    Attributes
    ----------
    coef : ndarray
        Power-series coefficients of ``p`` in ``t``, lowest first.
    power : int
        ``m``: the number of squarings.
    c_min : float
        ``cos 5Δ``; below it ``t`` is clamped to −1.
    scale : float
        ``2 / (1 − c_min)``.
    error : float
        Largest error against the exact lobe on a fine grid of ``c``.
    """

    coef: np.ndarray
    power: int
    c_min: float
    scale: float
    error: float

    @property
    def degree(self) -> int:
        return len(self.coef) - 1

    @property
    def offset(self) -> float:
        """``t = c·scale + offset``: the change of variable as one multiply-add."""
        return -1.0 - self.c_min * self.scale

    def __call__(self, c) -> np.ndarray:
        """Evaluate at cosines ``c`` in float32, as the kernels do."""
        t = np.maximum(np.asarray(c, np.float32) * np.float32(self.scale) + np.float32(self.offset), np.float32(-1.0))
        p = _horner32(self.coef, t)
        for _ in range(self.power):
            p = p * p
        return p


def _horner32(coef, t):
    p = np.full_like(t, np.float32(coef[-1]))
    for a in coef[-2::-1]:
        p = p * t + np.float32(a)
    return p


def fit_lobe_polynomial(spread: float, tol: float = 4e-6, max_power: int = 3, max_degree: int = 20) -> LobePolynomial:
    """The cheapest ``p(t)^(2^m)`` within ``tol`` of the SRBF lobe of spread ``spread`` (rad)."""
    c_min = float(np.cos(min(np.pi, 5.0 * spread)))
    cc = np.linspace(c_min, 1.0, 8192)
    gg = np.exp(-np.arccos(cc) ** 2 / (2 * spread**2))
    t = np.linspace(-1.0, 1.0, cc.size).astype(np.float32)  # cc in the mapped variable
    best = None
    for m in range(max_power + 1):
        h = gg ** (0.5**m)
        for deg in range(2, max_degree + 1):
            ch = np.polynomial.chebyshev.Chebyshev.fit(cc, h, deg)
            coef = np.polynomial.chebyshev.cheb2poly(ch.coef)  # power series in t
            err = float(np.abs(_horner32(coef, t).astype(np.float64) ** (2**m) - gg).max())  # in float32, as the kernel does
            if err <= tol:
                if best is None or deg + m < best[0] + best[1]:
                    best = (deg, m, coef, err)
                break
    if best is None:
        raise SrbfError(f"no polynomial of degree <= {max_degree} reaches {tol:g} for spread {spread:g}; use mode='table' or 'exact'")
    deg, m, coef, err = best
    return LobePolynomial(np.asarray(coef, np.float64), m, c_min, 2.0 / (1.0 - c_min), err)
