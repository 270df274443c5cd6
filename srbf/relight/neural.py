"""Relighting a neural representation (:class:`srbf.model.neural.NeuralBasis`): the decoder MLP
in numpy (:class:`NeuralRelighter`, the reference), per pixel, at each pixel's own light
vector for point and spot lights; and the pieces of its drjit kernel
(:func:`first_layer_codes`, :func:`decoder_kernel`) that :class:`srbf.relight.Relighter` runs.

:class:`NeuralRelighter` has :class:`~srbf.relight.Relighter`'s interface for the lights
one decoder pass gives (directional, point, spot): it is the reference the drjit kernel is
tested against; the kernel also sums the decoder over area-light samples and over the
cells of an environment map."""
from __future__ import annotations

import math
import time

import numpy as np

from .._checks import unit_vector, vec3
from .._errors import SrbfError
from .reference import attenuation, check_falloff, light_vectors

__all__ = ["NeuralRelighter", "first_layer_codes", "decoder_kernel"]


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
        raise SrbfError("the numpy reference takes directional, point and spot lights: srbf.Relighter relights a neural file "
                        "under environment maps and area lights")

    environment = area = environment_integrals


def first_layer_codes(maps, basis) -> np.ndarray:
    """``(H·W, n₁)`` float32: the code's share of the decoder's first layer plus its bias,
    ``code @ W₀[:code] + b₀`` per pixel — what a kernel keeps resident, so that a frame
    adds only the light's three columns (:meth:`NeuralBasis.render` computes the same)."""
    k, H, W, _ = maps.shape
    codes = np.asarray(maps, np.float32).transpose(1, 2, 0, 3).reshape(H * W, basis.code)
    W0, b0 = basis.layers[0]
    return (codes @ W0[: basis.code] + b0).astype(np.float32)


def decoder_kernel(dr, hc, local, layers, scale):
    """The decoder in drjit for per-pixel (or broadcast) local light vectors ``local``
    (three Float arrays in the basis frame) given the resident first-layer sums ``hc``
    (n₁ Float arrays): ``(r, g, b)`` Float arrays.  Weights enter as constants, so a
    kernel is compiled once per file; the light stays opaque."""
    WL = layers[0][0][-3:]  # the light's rows of the first layer
    h = [dr.fma(local[0], float(WL[0, j]), dr.fma(local[1], float(WL[1, j]), dr.fma(local[2], float(WL[2, j]), hc[j])))
         for j in range(len(hc))]
    for W, b in layers[1:]:
        a = [dr.select(x > 0, x, dr.exp(x) - 1.0) for x in h]  # ELU
        h = []
        for o in range(W.shape[1]):
            acc = a[0] * float(W[0, o]) + float(b[o])
            for j in range(1, W.shape[0]):
                acc = dr.fma(a[j], float(W[j, o]), acc)
            h.append(acc)
    return [x * float(scale) for x in h]
