"""Relighting in plain numpy: the reference the drjit kernels are tested against, the
light models they share (point-light falloff, Mitsuba's spot profile), and the paper's
control image (eq. 4).

* directional light (eq. 24): ``Im = Σ_i G_i(L) W_i``;
* point light (eqs. 25–29): per pixel ``L = (S − V)/‖S − V‖`` from its world position V,
  ``Im = A · Σ_i G_i(L) W_i`` with ``A = I/(d² E)`` (``falloff='inverse_square'``, physical
  units of docs/design.md §2) or ``A = I/(d E)`` (``'inverse'``, the paper's ``A_o/d``);
* spot light: a point light times Mitsuba's ``spot`` profile — 1 inside ``beam_width``,
  falling linearly in angle to 0 at ``cutoff_angle``.
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from .._checks import unit_vector, vec3
from .._errors import SrbfError
from ..model.bases import interpolate_directions
from .environment import area_samples

__all__ = ["FALLOFFS", "check_intensity", "check_falloff", "spot_profile", "spot_axis", "light_vectors", "attenuation",
           "relight_reference", "control_image"]

FALLOFFS = ("inverse_square", "inverse")


def check_intensity(I) -> np.ndarray:
    """A radiant intensity (scalar or RGB) as ``(3,)`` float64, finite and >= 0."""
    try:
        a = np.broadcast_to(np.asarray(I, dtype=np.float64), (3,)).astype(np.float64)
    except (TypeError, ValueError):
        raise SrbfError(f"intensity must be one number or three (R,G,B), got {I!r}") from None
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise SrbfError(f"intensity must be finite and >= 0, got {I!r}")
    return a


def check_falloff(falloff: str) -> str:
    if falloff not in FALLOFFS:
        raise SrbfError(f"falloff must be one of {', '.join(FALLOFFS)}, not {falloff!r}")
    return falloff


def spot_profile(cos_theta, cutoff_angle: float, beam_width: float):
    """Mitsuba's spot falloff of the angle from the spot axis (degrees in, numpy)."""
    cut, beam = math.radians(cutoff_angle), math.radians(beam_width)
    ang = np.arccos(np.clip(cos_theta, -1, 1))
    inner = np.where(ang <= beam, 1.0, (cut - ang) / max(cut - beam, 1e-9))
    return np.where(ang < cut, inner, 0.0)


def light_vectors(positions, source):
    """Per-pixel unit light vectors and distances ``(H, W, 3), (H, W)`` towards a point ``source``."""
    v = np.asarray(source, np.float64)[None, None, :] - np.asarray(positions, np.float64)
    d = np.linalg.norm(v, axis=-1)
    return v / np.maximum(d, 1e-12)[..., None], d


def spot_axis(position, target) -> np.ndarray:
    """Unit vector from a spot light's position towards its target."""
    z = vec3(target, "spot target") - vec3(position, "spot position")
    n = np.linalg.norm(z)
    if n < 1e-12:
        raise SrbfError("spot target must differ from its position")
    return z / n


def attenuation(L, d, intensity, irradiance, falloff="inverse_square", spot=None) -> np.ndarray:
    """``(H, W, 3)``: the factor a point (or spot) light puts on the fitted function per
    pixel — ``I / (d^p E)`` times the spot profile, for light vectors ``L`` and distances ``d``."""
    p = 2 if check_falloff(falloff) == "inverse_square" else 1
    E = np.broadcast_to(np.asarray(irradiance, np.float64), (3,))
    att = (1.0 / np.maximum(d, 1e-12) ** p)[..., None] * (check_intensity(intensity) / E)[None, None, :]
    if spot is not None:
        ax = spot_axis(spot["position"], spot["target"])
        att = att * spot_profile(np.sum(-L * ax, axis=-1), spot["cutoff_angle"], spot["beam_width"])[..., None]
    return att


def relight_reference(maps, basis, positions=None, coverage=None, *, direction=None, position=None, spot=None,
                      intensity=1.0, falloff="inverse_square", irradiance=math.pi, cull=None, tile: int = 1 << 14,
                      point=None) -> np.ndarray:
    """Plain numpy relighting (the tests' reference).

    ``maps`` ``(k, H, W, 3)`` and their ``basis``; ``positions`` ``(H, W, 3)`` for point
    and spot lights; ``coverage`` an optional ``(H, W)`` mask.  Exactly one of
    ``direction`` (unit vector), ``position`` (a point light there) or ``spot`` (dict:
    position, target, cutoff_angle, beam_width) is given (``point`` is the old name of
    ``position``, deprecated), with ``intensity``, ``falloff`` and the dataset's
    ``irradiance`` for the local lights.  ``cull`` (SRBF only): lobes whose centre is more
    than ``cull`` spreads from a pixel's L count as 0, as in
    :class:`~srbf.relight.Relighter`.  ``tile``: pixels per batch.

    Returns
    -------
    ndarray, shape (H, W, 3), float32
    """
    if point is not None:
        if position is not None:
            raise TypeError("relight_reference() got both position= and its old name point=")
        warnings.warn("relight_reference(point=...) is now relight_reference(position=...)", DeprecationWarning, stacklevel=2)
        position = point
    maps = np.asarray(maps, np.float32)
    k, H, W, _ = maps.shape
    cov = np.ones((H, W), np.float32) if coverage is None else np.asarray(coverage, np.float32)
    flat = maps.reshape(k, -1, 3).astype(np.float64)
    if direction is not None:
        B = basis.evaluate(unit_vector(direction, "direction")[None])[0].astype(np.float64)
        out = np.einsum("k,kpc->pc", B, flat).reshape(H, W, 3)
        return np.where(cov[..., None] > 0, out, 0.0).astype(np.float32)
    src = vec3(position if position is not None else spot["position"], "light position")
    L, d = light_vectors(positions, src)
    att = attenuation(L, d, intensity, irradiance, falloff, spot)
    Lf = L.reshape(-1, 3)
    out = np.empty((H * W, 3))
    for a in range(0, H * W, tile):
        B = basis.evaluate(Lf[a : a + tile]).astype(np.float64)
        if cull is not None and basis.kind == "srbf":
            B[Lf[a : a + tile] @ basis.centres.T <= np.cos(min(np.pi, cull * basis.spread))] = 0.0
        out[a : a + tile] = np.einsum("pk,kpc->pc", B, flat[:, a : a + tile])
    out = out.reshape(H, W, 3) * att
    return np.where(cov[..., None] > 0, out, 0.0).astype(np.float32)


def _interpolated(ds, imgs, L) -> np.ndarray:
    """``(H, W, 3)``: per pixel, the reference images at that pixel's light vector ``L (H, W, 3)``
    (the 4 nearest lights, inverse squared geodesic distance weights: eq. 4)."""
    idx, w = interpolate_directions(ds.directions, L.reshape(-1, 3), n=4)
    M, H, W, _ = imgs.shape
    flat = imgs.reshape(M, H * W, 3)
    pix = np.arange(H * W)[:, None]
    return np.einsum("pn,pnc->pc", w, flat[idx, pix]).reshape(H, W, 3)


def control_image(ds, light: dict, images=None, area_samples_n: int = 16) -> np.ndarray:
    """The paper's control image (eq. 4): per pixel, the nearest reference images at that
    pixel's own light vector, interpolated, times the light's attenuation.  ``light`` is a
    ground-truth entry: point, spot, or area (then a sum over ``area_samples_n``
    stratified points of the rectangle, with the cosine at the emitter).  Returns
    ``(H, W, 3)`` float32."""
    imgs = ds.load_images() if images is None else images
    P = ds.positions()
    if light["type"] == "area":
        pts, nrm, dA = area_samples(light["centre"], light["edge_u"], light["edge_v"], area_samples_n)
        R = check_intensity(light.get("radiance", 1.0))
        out = np.zeros(P.shape, np.float64)
        for S in pts:
            L, d = light_vectors(P, S)
            cos_l = np.maximum(-(L @ nrm), 0.0)
            out += _interpolated(ds, imgs, L) * ((R * dA / ds.irradiance)[None, None, :] * (cos_l / np.maximum(d, 1e-12) ** 2)[..., None])
    else:
        L, d = light_vectors(P, light["position"])
        att = attenuation(L, d, light.get("intensity", 1.0), ds.irradiance, "inverse_square", light if light["type"] == "spot" else None)
        out = _interpolated(ds, imgs, L) * att
    return np.where(ds.coverage()[..., None] > 0, out, 0.0).astype(np.float32)
