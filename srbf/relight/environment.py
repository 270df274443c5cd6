"""Environment-map and area lighting from the relighting maps.

**Environment map.**  With the reference images made under a directional light of
irradiance E, the image under distant radiance ``L_env`` is ``Σ_i W_i(x) e_i`` per
channel with ``e_i = (1/E) ∫ L_env(ω) G_i(ω) dω`` over the sampled cone (light from
outside it is not in the model: it is dropped, and :attr:`EnvironmentIntegrals.dropped`
says what fraction of the map's energy that was).  The integral is a quadrature in the
map's (u, v) space, ``oversample``² points per texel of Mitsuba's bilinear map, with
``dω = 2π² sin θ du dv``.  Rotating the map about the pole is a shift in φ, so the
integrals are precomputed once per map as a Fourier series in the rotation angle
(:meth:`EnvironmentIntegrals.coefficients` then costs k·3·N multiply-adds; the lobes are
trigonometric-interpolated in φ, exact to rounding for these smooth functions), which
is what makes rotating the map interactive.

**Area light.**  A rectangle with corners ``C ± U/2 ± V/2`` emitting radiance R on the
side ``U × V`` points to (Mitsuba's ``rectangle`` + ``area``): per pixel, a sum over
stratified points ``S_s`` of point lights of intensity ``R · max(0, n · (x − S_s)/d) · A/N``.
"""
from __future__ import annotations

import math

import numpy as np

from .._checks import vec3
from .._errors import SrbfError
from ..model.quadrature import dataset_weights
from ..model.sphere import Frame
from .envmaps import energy_outside, local_directions, lookup, mask_to_cone, to_world_matrix, world_lookup

__all__ = ["EnvironmentIntegrals", "NeuralEnvironment", "sampled_cone", "dataset_cone", "area_samples", "control_environment"]


def sampled_cone(lights_header: dict, directions, frame: Frame) -> float:
    """The cone (radians from the pole) a file's reference lights sample: the hemisphere or
    sphere of a grid / Hammersley set, else the largest light angle (a capture's cone)."""
    for key in ("grid", "hammersley"):
        if key in lights_header:
            return math.pi if lights_header[key].get("hemisphere", "upper") == "full" else math.pi / 2
    th, _ = frame.to_angles(np.asarray(directions, np.float64))
    return float(min(math.pi, th.max()))


def map_quadrature(envmap, cone: float, oversample: int):
    """The quadrature of a lat-long map both environment models use: ``oversample``² points
    per texel of Mitsuba's bilinear map, ``dω = 2π² sin θ du dv``.  Returns ``(theta (R,),
    u (N,) = φ/2π, dw (R,) solid angle of one point of each ring, radiance (R, N, 3)
    float64 masked to the cone, dropped)`` after checking the map and ``oversample``."""
    m = np.asarray(envmap, np.float32)
    if m.ndim != 3 or m.shape[2] != 3 or min(m.shape[:2]) < 2:
        raise SrbfError(f"an environment map must have shape (H, W, 3), got {m.shape}")
    if not np.all(np.isfinite(m)) or np.any(m < 0):
        raise SrbfError("an environment map's radiance must be finite and >= 0")
    if not 1 <= int(oversample) <= 16:
        raise SrbfError(f"oversample must be in 1..16, got {oversample}")
    H, W, _ = m.shape
    s = int(oversample)
    R, N = s * (H - 1), s * W
    v = (np.arange(R) + 0.5) / R  # ring centres in v = θ/π
    u = (np.arange(N) + 0.5) / N
    theta = np.pi * v
    dw = 2 * np.pi**2 * np.sin(theta) / (R * N)
    Lm = lookup(mask_to_cone(m, cone), u[None, :], v[:, None]).astype(np.float64)
    return theta, u, dw, Lm, energy_outside(m, cone)


class EnvironmentIntegrals:
    """``e_i,c(rotation)`` of a map for a basis (SRBF, SH, or any with ``evaluate``).

    Parameters
    ----------
    envmap : ndarray (H, W, 3) float32
        Lat-long radiance (Mitsuba's convention, :mod:`srbf.relight.envmaps`).
    basis, frame
        The maps' basis and lighting frame (the map's Y axis goes on the pole).
    irradiance : (3,)
        E of the reference images.
    cone : float
        Radians from the pole that the reference lights sample; the map is masked to it.
    oversample : int
        Quadrature points per texel along each axis.
    """

    def __init__(self, envmap, basis, frame: Frame, irradiance, cone: float = math.pi / 2, oversample: int = 2):
        theta, u, dw, Lm, self.dropped = map_quadrature(envmap, cone, oversample)
        R, N = Lm.shape[:2]
        self.E = np.broadcast_to(np.asarray(irradiance, np.float64), (3,))
        self.k = basis.k
        self.cone = float(cone)
        # the basis at every quadrature point of the unrotated map, and which way a rotation turns φ
        M0 = to_world_matrix(frame, 0.0)
        loc = local_directions(theta[:, None], 2 * np.pi * u[None, :])  # (R, N, 3)
        G = basis.evaluate((loc @ M0.T).reshape(-1, 3)).astype(np.float64).reshape(R, N, self.k)
        probe = local_directions(1.0, 0.3) @ to_world_matrix(frame, 10.0).T
        ahead = local_directions(1.0, 0.3 + math.radians(10.0)) @ M0.T
        self._sign = 1.0 if np.allclose(probe, ahead, atol=1e-9) else -1.0
        # e(ρ) = Σ_j dw_j Σ_n L_j(n) G_j(φ_n + σρ) = Re Σ_m A(m) exp(i m σρ)  (trigonometric interpolation of G in φ)
        Gh = np.fft.fft(G, axis=1)  # (R, N, k)
        Lh = np.fft.fft(Lm, axis=1)  # (R, N, 3)
        self._A = np.einsum("j,jmk,jmc->kcm", dw / N, Gh, np.conj(Lh))  # (k, 3, N)
        self._m = np.fft.fftfreq(N, 1.0 / N)  # signed integer frequencies
        self.samples = R * N

    def coefficients(self, rotation: float = 0.0, scale: float = 1.0) -> np.ndarray:
        """``(k, 3)`` float64: ``e_i,c = (scale/E_c) ∫ L_env(R⁻¹ω) G_i(ω) dω`` for the map turned
        by ``rotation`` degrees about the pole."""
        ph = np.exp(1j * self._m * self._sign * math.radians(float(rotation)))
        return np.real(self._A @ ph) * (float(scale) / self.E)[None, :]


def area_samples(centre, edge_u, edge_v, samples: int = 64):
    """Stratified points on the rectangle (the centres of a √N × √N grid of cells), its
    unit normal (the side ``edge_u × edge_v`` points to) and the area per point."""
    C, U, V = vec3(centre, "area centre"), vec3(edge_u, "area edge_u"), vec3(edge_v, "area edge_v")
    n = np.cross(U, V)
    area = float(np.linalg.norm(n))
    if area < 1e-12:
        raise SrbfError("the area light's edges must span a rectangle (EDGE_U x EDGE_V is zero)")
    s = int(round(math.sqrt(int(samples))))
    if s * s != int(samples) or not 1 <= s <= 64:
        raise SrbfError(f"samples must be a square in 1..4096 (4, 16, 64, ...), got {samples}", param="samples")
    t = (np.arange(s) + 0.5) / s - 0.5
    a, b = np.meshgrid(t, t, indexing="ij")
    pts = C[None, :] + a.reshape(-1, 1) * U[None, :] + b.reshape(-1, 1) * V[None, :]
    return pts, n / area, area / (s * s)


def dataset_cone(ds) -> float:
    """:func:`sampled_cone` of a dataset (its manifest's sampling)."""
    return sampled_cone(ds.sampling, ds.directions, ds.frame)


def control_environment(ds, envmap, rotation: float = 0.0, scale: float = 1.0, images=None) -> np.ndarray:
    """The control estimate under an environment map: the quadrature of the reference
    images themselves, ``Σ_j I_j L_env(L_j) ω_j / E`` (ω_j the dataset's quadrature
    weights), the map masked to the dataset's cone."""
    imgs = ds.load_images() if images is None else images
    m = mask_to_cone(envmap, dataset_cone(ds))
    Lj = world_lookup(m, ds.directions, ds.frame, rotation).astype(np.float64) * float(scale)  # (M, 3)
    w = dataset_weights(ds)[:, None] * Lj / np.asarray(ds.irradiance, np.float64)[None, :]  # (M, 3)
    out = np.einsum("mc,mhwc->hwc", w, imgs.astype(np.float64))
    return np.where(ds.coverage()[..., None] > 0, out, 0.0).astype(np.float32)


class NeuralEnvironment:
    """A lat-long map for a representation that is not a weighted sum (the neural decoder):
    the map's quadrature points (as :class:`EnvironmentIntegrals`) binned into ``cells``
    cells of equal extent in θ (over the sampled cone) and φ in the map's own frame, each
    cell one directional light at its radiance-weighted mean direction carrying the cell's
    ``∫ L_env dω / E``.  The image is the sum of the decoder at those ≤ ``cells``
    directions (a frame costs that many decoder passes); turning the map turns the
    directions (:meth:`lights`), at no cost.  The error of this quadrature is measured in
    ``tests/test_neural.py`` and docs/results.md."""

    def __init__(self, envmap, frame: Frame, irradiance, cone: float = math.pi / 2, cells: int = 128, oversample: int = 2):
        if not 4 <= int(cells) <= 65536:
            raise SrbfError(f"cells must be in 4..65536, got {cells}")
        theta, u, dw, Lm, self.dropped = map_quadrature(envmap, cone, oversample)
        phi = 2 * np.pi * u
        self.E = np.broadcast_to(np.asarray(irradiance, np.float64), (3,))
        self.frame, self.cone = frame, float(cone)
        nt = max(1, int(round(math.sqrt(int(cells) / 2))))
        nphi = max(2, int(cells) // nt)
        ti = np.minimum((theta / min(self.cone, math.pi) * nt).astype(int), nt - 1)  # rings beyond the cone carry no radiance
        pj = np.minimum((phi / (2 * np.pi) * nphi).astype(int), nphi - 1)
        cell = (ti[:, None] * nphi + pj[None, :]).reshape(-1)
        w = (Lm * dw[:, None, None]).reshape(-1, 3)  # radiance × solid angle of each point
        loc = local_directions(theta[:, None], phi[None, :]).reshape(-1, 3)
        n = nt * nphi
        r = np.stack([np.bincount(cell, w[:, c], minlength=n) for c in range(3)], 1)
        lum = w.sum(1)
        cen = np.stack([np.bincount(cell, lum * loc[:, c], minlength=n) for c in range(3)], 1)
        keep = (r.sum(1) > 0) & (np.linalg.norm(cen, axis=1) > 0)
        self._local = cen[keep] / np.linalg.norm(cen[keep], axis=1, keepdims=True)
        self._radiance = r[keep] / self.E[None, :]  # (n, 3): each cell's ∫ L dω / E
        self.cells = int(keep.sum())

    def lights(self, rotation: float = 0.0, scale: float = 1.0):
        """``(directions (n, 3) world, weights (n, 3))`` for the map turned by ``rotation`` degrees."""
        return self._local @ to_world_matrix(self.frame, rotation).T, self._radiance * float(scale)
