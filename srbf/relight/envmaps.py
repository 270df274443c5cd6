"""Environment maps: Mitsuba's lat-long convention, bilinear lookup, the sampled cone, and
two HDR maps the project makes itself (no downloads).

A map is ``(H, W, 3)`` float32 linear radiance (W/(m² sr) per channel, docs/design.md §2 units).
Texel ``(i, j)`` stands for the direction with local angles ``θ = π i/(H−1)`` (row 0 at
the top, the local Y axis) and ``φ = 2π (j + ½)/W``, local direction
``(sin θ sin φ, cos θ, −sin θ cos φ)``, and radiance between texels is bilinear (wrapping
in φ): exactly what Mitsuba 3's ``envmap`` emitter does with the same bitmap (a test
probes Mitsuba's emitter).  :func:`to_world_matrix` places the map's Y axis on a
lighting frame's pole, turned by ``rotation`` degrees about it; the same matrix is the
emitter's ``to_world`` in the ground-truth renders.
"""
from __future__ import annotations

import math

import numpy as np

from .._checks import MAX_STRENGTH as MAX_RADIANCE
from .._errors import SrbfError
from ..io.exr import read_rgb
from ..model.sphere import Frame

__all__ = ["BUILTIN", "builtin", "load_envmap", "to_world_matrix", "local_directions", "lookup", "world_lookup", "mask_to_cone", "energy_outside"]


def to_world_matrix(frame: Frame, rotation: float = 0.0) -> np.ndarray:
    """``(3, 3)``: map-local → world.  Local Y → the pole, local X → the azimuth axis turned
    by ``rotation`` degrees about the pole (right-handed), local Z = X × Y."""
    p, a, b = frame.pole, frame.azimuth_axis, frame.b
    r = math.radians(float(rotation))
    x = math.cos(r) * a + math.sin(r) * b
    return np.stack([x, p, np.cross(x, p)], axis=1)


def local_directions(theta, phi) -> np.ndarray:
    """Map-local unit directions ``(..., 3)`` of angles θ (from local Y) and φ."""
    theta, phi = np.broadcast_arrays(np.asarray(theta, np.float64), np.asarray(phi, np.float64))
    s = np.sin(theta)
    return np.stack([s * np.sin(phi), np.cos(theta), -s * np.cos(phi)], axis=-1)


def lookup(envmap, u, v) -> np.ndarray:
    """Bilinear radiance ``(..., 3)`` at map coordinates ``u`` (φ/2π, wraps) and ``v`` (θ/π, clamps)."""
    m = np.asarray(envmap, np.float32)
    H, W, _ = m.shape
    x = np.asarray(u, np.float64) * W - 0.5
    y = np.clip(np.asarray(v, np.float64), 0.0, 1.0) * (H - 1)
    x0 = np.floor(x)
    y0 = np.minimum(np.floor(y), H - 2) if H > 1 else np.zeros_like(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    j0 = np.mod(x0, W).astype(np.int64)
    j1 = np.mod(j0 + 1, W)
    i0 = y0.astype(np.int64)
    i1 = np.minimum(i0 + 1, H - 1)
    top = m[i0, j0] * (1 - fx) + m[i0, j1] * fx
    bot = m[i1, j0] * (1 - fx) + m[i1, j1] * fx
    return (top * (1 - fy) + bot * fy).astype(np.float32)


def world_lookup(envmap, dirs, frame: Frame, rotation: float = 0.0) -> np.ndarray:
    """Radiance ``(M, 3)`` arriving from world directions ``dirs (M, 3)`` (towards the environment)."""
    loc = np.asarray(dirs, np.float64).reshape(-1, 3) @ to_world_matrix(frame, rotation)  # inverse of an orthonormal matrix
    theta = np.arccos(np.clip(loc[:, 1], -1.0, 1.0))
    phi = np.mod(np.arctan2(loc[:, 0], -loc[:, 2]), 2 * np.pi)
    return lookup(envmap, phi / (2 * np.pi), theta / np.pi)


def mask_to_cone(envmap, cone: float) -> np.ndarray:
    """The map with every texel further than ``cone`` radians from the pole (local Y) set to
    zero: lighting from outside the directions a dataset was sampled on is not in its model."""
    m = np.array(envmap, np.float32, copy=True)
    H = m.shape[0]
    theta = np.pi * np.arange(H) / max(H - 1, 1)
    m[theta > cone + 1e-9] = 0.0
    return m


def energy_outside(envmap, cone: float) -> float:
    """The fraction of a map's energy (luminance × solid angle, the bilinear map integrated
    over the sphere) that arrives from further than ``cone`` radians from the pole."""
    m = np.asarray(envmap, np.float64)
    H, W, _ = m.shape
    v = (np.arange(4 * (H - 1)) + 0.5) / (4 * (H - 1))
    u = (np.arange(2 * W) + 0.5) / (2 * W)
    L = lookup(m, u[None, :], v[:, None]).astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])  # (rings, N)
    w = np.sin(np.pi * v)[:, None] * L
    total = float(w.sum())
    return 0.0 if total <= 0 else float(w[np.pi * v > cone].sum() / total)


def _check(m, where: str) -> np.ndarray:
    m = np.asarray(m, np.float32)
    if m.ndim != 3 or m.shape[2] != 3 or m.shape[0] < 2 or m.shape[1] < 2:
        raise SrbfError(f"{where}: an environment map must be a lat-long RGB image (H, W, 3) with H, W >= 2, got {m.shape}")
    if not np.all(np.isfinite(m)) or np.any(m < 0) or np.any(m > MAX_RADIANCE):
        raise SrbfError(f"{where}: an environment map's radiance must be finite and in 0..{MAX_RADIANCE:g} (as a light's intensity)")
    if m.shape[0] * m.shape[1] > 4096 * 8192:
        raise SrbfError(f"{where}: {m.shape[1]}x{m.shape[0]} is larger than this reader takes (8192x4096)")
    return m


# -- the two maps the project ships (generated) --------------------------------------------------
def _angles(H, W):
    theta = np.pi * np.arange(H)[:, None] / (H - 1) * np.ones((1, W))
    phi = 2 * np.pi * (np.arange(W)[None, :] + 0.5) / W * np.ones((H, 1))
    return theta, phi


def sky(H: int = 128, W: int = 256) -> np.ndarray:
    """A clear sky: a blue gradient brighter at the horizon, a sun 3° across at 35°
    elevation and φ = 60°, a dark ground below the horizon."""
    theta, phi = _angles(H, W)
    d = local_directions(theta, phi)
    elev = np.pi / 2 - theta
    t = np.clip(1 - elev / (np.pi / 2), 0, 1)[..., None]
    skyc = (np.array([0.20, 0.35, 0.75]) * (1 - t) + np.array([0.75, 0.80, 0.90]) * t) * 0.9
    ground = np.array([0.10, 0.08, 0.06])
    m = np.where((elev > 0)[..., None], skyc, ground)
    sun = local_directions(math.radians(90 - 35), math.radians(60))
    ang = np.arccos(np.clip(d @ sun, -1, 1))
    sun_r = math.radians(1.5)
    m = m + (ang < sun_r)[..., None] * np.array([60.0, 55.0, 45.0])
    m = m + np.exp(-((ang / math.radians(8)) ** 2))[..., None] * np.array([1.2, 1.0, 0.7])  # the glow around it
    return m.astype(np.float32)


def studio(H: int = 128, W: int = 256) -> np.ndarray:
    """A dim room with two bright windows (a tall one at φ = 20°, a wide one at φ = 200°)
    and a warm floor bounce."""
    theta, phi = _angles(H, W)
    elev = np.degrees(np.pi / 2 - theta)
    az = np.degrees(phi)
    m = np.full((H, W, 3), 0.05, np.float64)
    m += (elev < 0)[..., None] * np.array([0.12, 0.09, 0.06])

    def window(az0, az_half, e0, e1, rgb):
        da = (az - az0 + 180) % 360 - 180
        return ((np.abs(da) < az_half) & (elev > e0) & (elev < e1))[..., None] * np.array(rgb)

    m += window(20, 12, 15, 70, [9.0, 9.0, 8.5])
    m += window(200, 30, 20, 45, [5.0, 5.5, 6.5])
    return m.astype(np.float32)


BUILTIN = {"sky": sky, "studio": studio}


def builtin(name: str) -> np.ndarray:
    """One of the project's own maps: ``'sky'`` or ``'studio'``."""
    if name not in BUILTIN:
        raise SrbfError(f"unknown built-in environment map {name!r}; choose from {', '.join(BUILTIN)}")
    return BUILTIN[name]()


def load_envmap(spec) -> np.ndarray:
    """A map from an EXR file, or a built-in by name (``sky``, ``studio``)."""
    spec = str(spec)
    if spec in BUILTIN:
        return builtin(spec)
    return _check(read_rgb(spec), spec)
