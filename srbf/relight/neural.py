"""Relighting a neural representation (:class:`srbf.model.neural.NeuralBasis`): the decoder MLP
in numpy, per pixel, at each pixel's own light vector for point and spot lights.

The same interface as :class:`~srbf.relight.Relighter` for the lights a non-linear
representation can take in one evaluation (directional, point, spot); environment maps
and area lights integrate a basis over many directions and need a linear basis."""
from __future__ import annotations

import math
import time

import numpy as np

from .._checks import unit_vector, vec3
from .._errors import SrbfError
from .reference import attenuation, check_falloff, light_vectors

__all__ = ["NeuralRelighter"]


class NeuralRelighter:
    """``NeuralRelighter(maps (k, H, W, 3), basis, positions=None, coverage=None, irradiance=None)``."""

    backend = "numpy"

    def __init__(self, maps, basis, positions=None, coverage=None, irradiance=None, **_options):
        maps = np.asarray(maps, np.float32)
        if maps.ndim != 4 or maps.shape[-1] != 3 or maps.shape[0] != basis.k:
            raise SrbfError(f"maps must have shape ({basis.k}, H, W, 3) for this neural decoder, got {maps.shape}")
        self.maps, self.basis, self.kind = maps, basis, "neural"
        self.k, self.H, self.W = maps.shape[:3]
        cov = np.ones((self.H, self.W), np.float32) if coverage is None else np.asarray(coverage, np.float32)
        if cov.shape != (self.H, self.W):
            raise SrbfError(f"coverage must have shape {(self.H, self.W)}, got {cov.shape}")
        self._mask = cov > 0
        self._pos = None
        if positions is not None:
            P = np.asarray(positions, np.float32)
            if P.shape != (self.H, self.W, 3) or not np.all(np.isfinite(P)):
                raise SrbfError(f"positions must be finite with shape {(self.H, self.W, 3)}")
            self._pos = P
        self.E = np.broadcast_to(np.asarray(math.pi if irradiance is None else irradiance, np.float64), (3,)).astype(np.float64)
        self.cone = math.pi / 2
        self.last_seconds = 0.0

    def _done(self, img, t):
        self.last_seconds = time.perf_counter() - t
        return np.where(self._mask[..., None], img, 0.0).astype(np.float32)

    def directional(self, direction, to_numpy=True):
        """Relit image ``(H, W, 3)`` float32 under a directional light of irradiance E from ``direction``."""
        t = time.perf_counter()
        return self._done(self.basis.render(self.maps, unit_vector(direction, "direction")), t)

    def _lit(self, src, intensity, falloff, spot=None):
        if self._pos is None:
            raise SrbfError("point and spot lights need per-pixel positions (a dataset with aov.exr)", param="positions")
        t = time.perf_counter()
        L, d = light_vectors(self._pos, vec3(src, "light position"))
        img = self.basis.render(self.maps, L) * attenuation(L, d, intensity, self.E, check_falloff(falloff), spot)
        return self._done(img, t)

    def point(self, position, intensity=1.0, falloff="inverse_square", to_numpy=True):
        """Relit image ``(H, W, 3)`` under a point light of intensity I (W/sr) at ``position``."""
        return self._lit(position, intensity, falloff)

    def spot(self, position, target, cutoff_angle=20.0, beam_width=None, intensity=1.0, falloff="inverse_square", to_numpy=True):
        """Relit image ``(H, W, 3)`` under a Mitsuba spot light."""
        beam = cutoff_angle * 0.75 if beam_width is None else beam_width
        if not (0 < beam <= cutoff_angle <= 90):
            raise SrbfError(f"spot needs 0 < beam_width <= cutoff_angle <= 90 degrees, got {cutoff_angle}, {beam}")
        spot = {"position": position, "target": target, "cutoff_angle": cutoff_angle, "beam_width": beam}
        return self._lit(position, intensity, falloff, spot)

    def environment_integrals(self, *a, **k):
        raise SrbfError("environment maps need a linear basis (srbf, sh, pca, ptm, hsh): a neural representation is not one")

    environment = area = environment_integrals
