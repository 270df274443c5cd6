"""Quadrature weights (solid angle per sample) for a set of light directions.

Used for the energy ∫P² and for ρ = ∫G_i² of the constrained fit (paper eqs. 14–16).

* A θ×φ grid: each sample gets the exact solid angle of its cell,
  ``(cos θ_lo − cos θ_hi) · 2π/n_φ``.
* Any other set: the areas of its spherical Voronoi cells (scipy).  When every
  sample lies on one side of the pole's equator, the set is mirrored through that
  plane first, so cells do not run into the empty half; cells larger than three times
  the median (the rim of a cone of lights) are clipped to that.
"""
from __future__ import annotations

import numpy as np

from .._errors import SrbfError

__all__ = ["grid_weights", "voronoi_weights", "dataset_weights"]


def grid_weights(n_theta: int, n_phi: int, hemisphere: str = "upper") -> np.ndarray:
    """Cell solid angles ``(n_theta*n_phi,)`` of :func:`srbf.model.sphere.grid_directions`, θ-major."""
    tmax = np.pi / 2 if hemisphere == "upper" else np.pi
    edges = np.arange(n_theta + 1) * tmax / n_theta
    band = (np.cos(edges[:-1]) - np.cos(edges[1:])) * 2 * np.pi / n_phi
    return np.repeat(band, n_phi)


def voronoi_weights(dirs, pole=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Spherical-Voronoi solid angles ``(M,)`` of unit directions ``(M, 3)``."""
    d = np.asarray(dirs, dtype=np.float64)
    M = len(d)
    if M < 4:
        return np.full(M, 4 * np.pi / max(M, 1))
    from scipy.spatial import SphericalVoronoi

    p = np.asarray(pole, dtype=np.float64)
    p = p / np.linalg.norm(p)
    c = d @ p
    one_side = np.all(c > 1e-9)
    pts = np.concatenate([d, d - 2 * np.outer(c, p)]) if one_side else d
    # SphericalVoronoi needs distinct points
    _, uniq = np.unique(np.round(pts, 9), axis=0, return_index=True)
    if len(uniq) != len(pts):
        raise SrbfError("light directions must be distinct for quadrature")
    try:
        sv = SphericalVoronoi(pts, radius=1.0, center=np.zeros(3))
        areas = sv.calculate_areas()[:M]
    except Exception:  # degenerate (e.g. coplanar) sets: equal weights
        return np.full(M, 2 * np.pi / M)
    med = np.median(areas)
    return np.minimum(areas, 3 * med)


def dataset_weights(dataset) -> np.ndarray:
    """Quadrature weights for a :class:`srbf.Dataset`'s lights (grid or Voronoi)."""
    g = dataset.sampling.get("grid")
    if g:
        return grid_weights(g["n_theta"], g["n_phi"], g.get("hemisphere", "upper"))
    return voronoi_weights(dataset.directions, dataset.frame.pole)
