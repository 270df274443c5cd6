"""Sampling the sphere of light directions.

Directions are unit 3-vectors in world space.  A *lighting frame* is a pole ``p``
(the "up" of the light sphere) and an azimuth reference axis ``a`` orthogonal to it;
θ is the angle from ``p`` in [0, π] and φ the azimuth from ``a`` towards ``p × a`` in
[0, 2π), so ``L = cos θ p + sin θ (cos φ a + sin φ (p × a))`` (the paper's eq. 2
about ``p``).
"""
from __future__ import annotations

import numpy as np

from .._checks import check_unit
from .._errors import SrbfError

__all__ = [
    "Frame",
    "default_azimuth_axis",
    "to_world",
    "to_angles",
    "grid_directions",
    "hammersley",
    "radical_inverse",
    "geodesic",
    "mean_nearest_spread",
    "check_unit",
]


def default_azimuth_axis(pole) -> np.ndarray:
    """A world axis orthogonal to ``pole``: x unless the pole is (nearly) along x, then y."""
    p = np.asarray(pole, dtype=np.float64)
    ref = np.array([1.0, 0.0, 0.0]) if abs(p[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = ref - np.dot(ref, p) * p
    return a / np.linalg.norm(a)


class Frame:
    """Lighting frame: pole ``p``, azimuth axis ``a`` and ``b = p × a``.

    Parameters
    ----------
    pole : array_like, shape (3,)
        Unit vector, the "up" of the light sphere.
    azimuth_axis : array_like, shape (3,), optional
        Reference for φ = 0; made orthogonal to the pole.  Defaults to
        :func:`default_azimuth_axis`.
    """

    def __init__(self, pole=(0.0, 0.0, 1.0), azimuth_axis=None):
        p = np.asarray(pole, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or np.linalg.norm(p) < 1e-9:
            raise SrbfError(f"pole must be a non-zero 3-vector, got {pole!r}")
        p = p / np.linalg.norm(p)
        a = default_azimuth_axis(p) if azimuth_axis is None else np.asarray(azimuth_axis, dtype=np.float64)
        a = a - np.dot(a, p) * p
        if np.linalg.norm(a) < 1e-6:
            raise SrbfError("azimuth_axis must not be parallel to the pole")
        a = a / np.linalg.norm(a)
        self.pole, self.azimuth_axis, self.b = p, a, np.cross(p, a)

    @property
    def matrix(self) -> np.ndarray:
        """``(3, 3)`` matrix whose columns are ``a, b, p`` (local → world)."""
        return np.stack([self.azimuth_axis, self.b, self.pole], axis=1)

    def to_world(self, theta, phi) -> np.ndarray:
        """Directions ``(N, 3)`` float64 from angles θ, φ (radians)."""
        theta, phi = np.broadcast_arrays(np.asarray(theta, float), np.asarray(phi, float))
        st = np.sin(theta)
        local = np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)
        return local @ self.matrix.T

    def to_local(self, dirs) -> np.ndarray:
        """Frame coordinates ``(..., 3)`` (x along a, y along b, z along the pole)."""
        return np.asarray(dirs, dtype=np.float64) @ self.matrix

    def to_angles(self, dirs):
        """θ ∈ [0, π] and φ ∈ [0, 2π) of world directions ``(..., 3)``."""
        loc = self.to_local(dirs)
        theta = np.arccos(np.clip(loc[..., 2], -1.0, 1.0))
        phi = np.mod(np.arctan2(loc[..., 1], loc[..., 0]), 2 * np.pi)
        return theta, phi


def to_world(theta, phi, frame: Frame | None = None) -> np.ndarray:
    """Shorthand for ``(frame or Frame()).to_world(theta, phi)``."""
    return (frame or Frame()).to_world(theta, phi)


def to_angles(dirs, frame: Frame | None = None):
    """Shorthand for ``(frame or Frame()).to_angles(dirs)``."""
    return (frame or Frame()).to_angles(dirs)


def _theta_max(hemisphere: str) -> float:
    if hemisphere == "upper":
        return np.pi / 2
    if hemisphere == "full":
        return np.pi
    raise SrbfError(f"hemisphere must be 'upper' or 'full', not {hemisphere!r}")


def grid_directions(n_theta: int, n_phi: int, hemisphere: str = "upper", frame: Frame | None = None):
    """Regular θ×φ grid of light directions (paper Fig. 1a).

    θ takes the centres of ``n_theta`` equal bands of [0, θmax] (θmax = π/2 for
    ``upper``, π for ``full``), so no sample sits on a pole or on the horizon;
    φ = 2π j / n_phi.  Order: θ-major (all φ of the first θ band first).  ``hemisphere``
    'upper' or 'full'; ``frame`` the lighting frame whose pole θ is measured from
    (default +z).

    Returns
    -------
    dirs : ndarray, shape (n_theta*n_phi, 3), float64
    theta, phi : ndarray, shape (n_theta*n_phi,)
    """
    if int(n_theta) < 1 or int(n_phi) < 1:
        raise SrbfError(f"grid must be at least 1x1, got {n_theta}x{n_phi}")
    tmax = _theta_max(hemisphere)
    th = (np.arange(n_theta) + 0.5) * tmax / n_theta
    ph = np.arange(n_phi) * 2 * np.pi / n_phi
    T, P = np.meshgrid(th, ph, indexing="ij")
    T, P = T.ravel(), P.ravel()
    return (frame or Frame()).to_world(T, P), T, P


def radical_inverse(i, base: int = 2) -> np.ndarray:
    """Van der Corput radical inverse of integers ``i`` in ``base`` (vectorized)."""
    i = np.asarray(i, dtype=np.int64).copy()
    out = np.zeros(i.shape, dtype=np.float64)
    f = 1.0 / base
    while np.any(i > 0):
        out += f * (i % base)
        i //= base
        f /= base
    return out


def hammersley(n: int, hemisphere: str = "upper", frame: Frame | None = None, theta_max: float | None = None):
    """Hammersley points on the hemisphere about the pole, the full sphere, or a cap.

    Point ``k`` has ``φ = 2π (k + ½)/n`` and ``cos θ = 1 − t_k (1 − cos θmax)`` with
    ``t_k`` the base-2 radical inverse of ``k`` shifted by half a cell, and θmax = π/2
    (``upper``), π (``full``) or ``theta_max`` — equal area per point, as in Wong et al.
    (paper ref. [42]).  ``frame``: the lighting frame (default pole +z).

    Returns
    -------
    dirs : ndarray, shape (n, 3), float64
    theta, phi : ndarray, shape (n,)
    """
    n = int(n)
    if n < 1:
        raise SrbfError(f"hammersley needs at least 1 point, got {n}")
    tmax = _theta_max(hemisphere) if theta_max is None else float(theta_max)
    if not (0 < tmax <= np.pi):
        raise SrbfError(f"theta_max must be in (0, pi], got {theta_max}")
    k = np.arange(n)
    t = radical_inverse(k, 2)
    t = (t + 0.5 / n) % 1.0  # shift half a cell so no point sits exactly on the pole
    cos_t = 1.0 - t * (1.0 - np.cos(tmax))
    theta = np.arccos(np.clip(cos_t, -1, 1))
    phi = 2 * np.pi * (k + 0.5) / n
    return (frame or Frame()).to_world(theta, phi), theta, phi


def geodesic(a, b) -> np.ndarray:
    """Great-circle distance ``acos(a·b)`` between unit vectors; broadcasts ``(...,3)``."""
    d = np.sum(np.asarray(a, np.float64) * np.asarray(b, np.float64), axis=-1)
    return np.arccos(np.clip(d, -1.0, 1.0))


def mean_nearest_spread(centres) -> float:
    """The paper's shared spread Δ: mean geodesic distance from each of the unit vectors
    ``centres (k, 3)`` to its nearest other centre."""
    c = np.asarray(centres, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] < 2:
        raise SrbfError("the spread needs at least two centres")
    d = np.arccos(np.clip(c @ c.T, -1.0, 1.0))
    np.fill_diagonal(d, np.inf)
    return float(np.mean(d.min(axis=1)))
