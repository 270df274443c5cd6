"""Bases for per-pixel spherical functions: SRBF, real spherical harmonics, PCA, and the
RTI family's PTM (Malzbender et al. 2001) and hemispherical harmonics (Gautron et al. 2004).

Every basis follows the :class:`Basis` protocol::

    Basis.kind                   class constant: 'srbf', 'sh', 'pca', 'ptm' or 'hsh'
    basis.k                      number of functions (relighting maps)
    basis.frame                  lighting frame
    basis.evaluate(dirs)         (M, 3) unit directions -> (M, k) float32 values
    basis.to_dict() / cls.from_dict(d)     what the .srbf header stores (srbf.registry.basis_from_dict picks cls)

Directions are world-space unit vectors towards the light; each basis works in its
lighting frame (pole, azimuth axis).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np
from scipy.spatial import cKDTree

from .._errors import SrbfError
from .sphere import Frame, check_unit, hammersley, mean_nearest_spread

__all__ = ["Basis", "SRBFBasis", "SHBasis", "PCABasis", "PTMBasis", "HSHBasis", "sh_index", "interpolate_directions"]


@runtime_checkable
class Basis(Protocol):
    """What the fit, the codec and the relighting kernels need of a basis."""

    kind: ClassVar[str]
    frame: Frame

    @property
    def k(self) -> int: ...

    def evaluate(self, dirs, dtype=np.float32) -> np.ndarray: ...

    def to_dict(self) -> dict: ...


def _frame_of(d: dict) -> Frame:
    return Frame(d["pole"], d.get("azimuth_axis"))


def _frame_dict(f: Frame) -> dict:
    return {"pole": f.pole.tolist(), "azimuth_axis": f.azimuth_axis.tolist()}


@dataclass
class SRBFBasis:
    """The paper's spherical radial basis (eq. 6).

    ``G_i(L) = exp(-acos(L·C_i)² / (2Δ²))`` with shared spread Δ.

    Attributes
    ----------
    centres : ndarray, shape (k, 3), float64
    spread : float
        Δ in radians.
    """

    centres: np.ndarray
    spread: float
    frame: Frame = field(default_factory=Frame)
    recipe: dict | None = None  # how the centres were generated (lets a file store 4 numbers instead of k×3)
    kind: ClassVar[str] = "srbf"

    def __post_init__(self):
        self.centres = check_unit(np.asarray(self.centres, np.float64).reshape(-1, 3), "SRBF centre")
        if not (np.isfinite(self.spread) and self.spread > 0):
            raise SrbfError(f"SRBF spread must be > 0, got {self.spread}")
        self.spread = float(self.spread)

    @classmethod
    def hammersley(cls, k: int, frame: Frame | None = None, hemisphere: str = "upper", theta_max: float | None = None):
        """k Hammersley centres (paper Fig. 11) and Δ = mean distance to the nearest other centre."""
        if int(k) < 2:
            raise SrbfError(f"an SRBF network needs k >= 2 centres, got {k}")
        frame = frame or Frame()
        c, _, _ = hammersley(int(k), hemisphere, frame, theta_max=theta_max)
        return cls(c, mean_nearest_spread(c), frame, recipe={"hammersley": int(k), "hemisphere": hemisphere, "theta_max": theta_max})

    def scaled(self, factor: float) -> SRBFBasis:
        """The same centres with the spread multiplied by ``factor`` (in [0.1, 4]); the
        factor joins the recipe so a file can regenerate this basis."""
        f = float(factor)
        if not (np.isfinite(f) and 0.1 <= f <= 4.0):
            raise SrbfError(f"spread scale must be in [0.1, 4], got {factor}")
        if f == 1.0:
            return self
        recipe = None if self.recipe is None else {**self.recipe, "spread_scale": f * self.recipe.get("spread_scale", 1.0)}
        return SRBFBasis(self.centres, self.spread * f, self.frame, recipe=recipe)

    @property
    def k(self) -> int:
        return len(self.centres)

    def evaluate(self, dirs, dtype=np.float32) -> np.ndarray:
        """Basis values ``(M, k)`` at unit directions ``(M, 3)``: computed in float64, returned
        as ``dtype`` (float32 by default)."""
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        ang = np.arccos(np.clip(d @ self.centres.T, -1.0, 1.0))
        return np.exp(-(ang * ang) / (2 * self.spread**2)).astype(dtype, copy=False)

    def to_dict(self) -> dict:
        return {"kind": "srbf", "k": self.k, "centres": self.centres.tolist(), "spread": self.spread, **_frame_dict(self.frame)}

    @classmethod
    def from_dict(cls, d: dict) -> SRBFBasis:
        frame = _frame_of(d)
        if "centres" not in d and "recipe" in d:
            r = d["recipe"]
            b = cls.hammersley(int(r["hammersley"]), frame, r.get("hemisphere", "upper"), r.get("theta_max"))
            b = b.scaled(r.get("spread_scale", 1.0))
            if abs(b.spread - float(d["spread"])) > 1e-9 * max(1.0, b.spread):
                raise SrbfError("SRBF centres recipe does not reproduce the stored spread")
            return b
        return cls(np.array(d["centres"]), float(d["spread"]), frame)


# -- spherical harmonics ------------------------------------------------------------
def sh_index(l: int, m: int) -> int:
    """Position of (l, m) in the basis order l = 0..L, m = -l..l."""
    return l * l + l + m


def _real_sh(x, y, z, L: int, area: float) -> np.ndarray:
    """Real SH ``(M, (L+1)²)`` float64 at local coordinates (x, y, z = cos θ), normalized
    over a domain of ``area`` (4π: the sphere) and without the Condon–Shortley phase."""
    phi = np.arctan2(y, x)
    out = np.empty((len(z), (L + 1) ** 2), dtype=np.float64)
    s = np.sqrt(np.maximum(0.0, 1 - z * z))
    # associated Legendre P_l^m(z) without the Condon-Shortley phase, by recurrence
    pmm = np.ones_like(z)
    for m in range(L + 1):
        if m > 0:
            pmm = pmm * (2 * m - 1) * s
        plm_prev, plm = None, pmm
        for l in range(m, L + 1):
            if l == m + 1:
                plm_prev, plm = plm, z * (2 * m + 1) * pmm
            elif l > m + 1:
                plm_prev, plm = plm, ((2 * l - 1) * z * plm - (l + m - 1) * plm_prev) / (l - m)
            K = math.sqrt((2 * l + 1) / area * math.exp(math.lgamma(l - m + 1) - math.lgamma(l + m + 1)))
            if m == 0:
                out[:, sh_index(l, 0)] = K * plm
            else:
                out[:, sh_index(l, m)] = math.sqrt(2) * K * np.cos(m * phi) * plm
                out[:, sh_index(l, -m)] = math.sqrt(2) * K * np.sin(m * phi) * plm
    return out


class _Harmonics:
    """What SH and HSH share: an order ``lmax`` and k = (lmax + 1)² functions."""

    kind: ClassVar[str]
    _max_order: ClassVar[int]

    def __post_init__(self):
        if not 0 <= int(self.lmax) <= self._max_order:
            raise SrbfError(f"{self.kind.upper()} order must be in 0..{self._max_order}, got {self.lmax}")
        self.lmax = int(self.lmax)

    @classmethod
    def with_k(cls, k: int, frame: Frame | None = None):
        l = int(round(math.sqrt(max(int(k), 1)))) - 1
        if (l + 1) ** 2 != int(k):
            raise SrbfError(f"{cls.kind.upper()} needs k to be a square (1, 4, 9, 16, 25, ...), got {k}")
        return cls(l, frame or Frame())

    @property
    def k(self) -> int:
        return (self.lmax + 1) ** 2

    @classmethod
    def from_dict(cls, d: dict):
        return cls(int(d["lmax"]), _frame_of(d))


@dataclass
class SHBasis(_Harmonics):
    """Real, orthonormal spherical harmonics up to order ``lmax``: k = (lmax + 1)².

    ``Y_l^m = √2 K_l^m cos(mφ) P_l^m(cos θ)`` (m > 0), ``K_l^0 P_l^0`` (m = 0),
    ``√2 K_l^|m| sin(|m|φ) P_l^|m|(cos θ)`` (m < 0), with θ, φ in the basis frame and
    ``K_l^m = sqrt((2l+1)/(4π) (l−m)!/(l+m)!)``; no Condon–Shortley phase.
    """

    lmax: int
    frame: Frame = field(default_factory=Frame)
    kind: ClassVar[str] = "sh"
    _max_order: ClassVar[int] = 40

    def evaluate(self, dirs, dtype=np.float32) -> np.ndarray:
        """Basis values ``(M, k)`` at unit directions ``(M, 3)``, computed in float64 and returned as ``dtype``."""
        loc = self.frame.to_local(np.asarray(dirs, np.float64).reshape(-1, 3))
        return _real_sh(loc[:, 0], loc[:, 1], np.clip(loc[:, 2], -1, 1), self.lmax, 4 * math.pi).astype(dtype, copy=False)

    def to_dict(self) -> dict:
        return {"kind": "sh", "k": self.k, "lmax": self.lmax, **_frame_dict(self.frame)}


# -- the RTI family ---------------------------------------------------------------------
#: PTM's six biquadratic terms in the projected light (lu, lv), Malzbender et al. 2001
PTM_TERMS = ("lu^2", "lv^2", "lu*lv", "lu", "lv", "1")


@dataclass
class PTMBasis:
    """Polynomial texture maps (Malzbender, Gelb & Wolters 2001): six biquadratic terms
    ``lu², lv², lu·lv, lu, lv, 1`` of the light's projection ``(lu, lv)`` on the basis
    frame's tangent plane (``lu`` along the azimuth axis).  k = 6."""

    frame: Frame = field(default_factory=Frame)
    kind: ClassVar[str] = "ptm"

    @property
    def k(self) -> int:
        return 6

    def evaluate(self, dirs, dtype=np.float32) -> np.ndarray:
        """Basis values ``(M, 6)`` at unit directions ``(M, 3)``, computed in float64 and returned as ``dtype``."""
        loc = self.frame.to_local(np.asarray(dirs, np.float64).reshape(-1, 3))
        u, v = loc[:, 0], loc[:, 1]
        return np.stack([u * u, v * v, u * v, u, v, np.ones_like(u)], axis=1).astype(dtype, copy=False)

    def to_dict(self) -> dict:
        return {"kind": "ptm", "k": 6, **_frame_dict(self.frame)}

    @classmethod
    def from_dict(cls, d: dict) -> PTMBasis:
        return cls(_frame_of(d))


@dataclass
class HSHBasis(_Harmonics):
    """Hemispherical harmonics (Gautron, Křivánek, Pattanaik & Bouatouch 2004) up to order
    ``lmax``: k = (lmax + 1)², orthonormal over the upper hemisphere of the basis frame.

    ``H_l^m(θ, φ) = √2 Y_l^m(θ', φ)`` with ``cos θ' = 2 cos θ − 1`` and ``Y`` the real SH of
    :class:`SHBasis` (so ``K`` carries 2π instead of 4π); directions below the horizon
    count as on it.  RTI tools use orders 1–3 (k = 4, 9, 16)."""

    lmax: int
    frame: Frame = field(default_factory=Frame)
    #: lights lower than this cos θ are evaluated at it (same φ): 0, the horizon, by default;
    #: files imported from OpenLIME take its cos(3.1415/2 − 0.15) (srbf.io.openlime)
    min_cos: float = 0.0
    kind: ClassVar[str] = "hsh"
    _max_order: ClassVar[int] = 12

    def __post_init__(self):
        super().__post_init__()
        c = self.min_cos
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not 0.0 <= c < 1.0:
            raise SrbfError(f"HSH min_cos must be a number in [0, 1), got {c!r}")
        self.min_cos = float(c)

    def evaluate(self, dirs, dtype=np.float32) -> np.ndarray:
        """Basis values ``(M, k)`` at unit directions ``(M, 3)``, computed in float64 and returned as ``dtype``."""
        loc = self.frame.to_local(np.asarray(dirs, np.float64).reshape(-1, 3))
        z = 2.0 * np.clip(loc[:, 2], self.min_cos, 1.0) - 1.0  # cos θ' (φ is unchanged)
        return _real_sh(loc[:, 0], loc[:, 1], z, self.lmax, 2 * math.pi).astype(dtype, copy=False)

    def to_dict(self) -> dict:
        return {"kind": "hsh", "k": self.k, "lmax": self.lmax, **_frame_dict(self.frame)} | (
            {"min_cos": self.min_cos} if self.min_cos else {})

    @classmethod
    def from_dict(cls, d: dict):
        return cls(int(d["lmax"]), _frame_of(d), d.get("min_cos", 0.0))


# -- PCA ------------------------------------------------------------------------------
def interpolate_directions(sample_dirs, query_dirs, n: int = 4):
    """Scattered interpolation weights on the sphere (the paper's eq. 3 / 4).

    For each query direction the ``n`` nearest sample directions, weighted by inverse
    geodesic distance squared (a query on a sample takes that sample alone).

    Returns
    -------
    idx : ndarray, shape (Q, n), int64
    w : ndarray, shape (Q, n), float64, rows summing to 1
    """
    S = np.asarray(sample_dirs, np.float64).reshape(-1, 3)
    Q = np.asarray(query_dirs, np.float64).reshape(-1, 3)
    n = max(1, min(int(n), len(S)))
    # nearest by chord length is nearest by geodesic distance: a k-d tree, not a Q×M table
    chord, idx = cKDTree(S).query(Q, k=n)
    idx = np.asarray(idx, np.int64).reshape(len(Q), n)
    d = 2.0 * np.arcsin(np.clip(np.asarray(chord, np.float64).reshape(len(Q), n) / 2.0, 0.0, 1.0))
    exact = d < 1e-7
    w = 1.0 / np.maximum(d, 1e-7) ** 2
    w = np.where(exact.any(axis=1, keepdims=True), exact.astype(np.float64), w)
    w /= w.sum(axis=1, keepdims=True)
    return idx, w


@dataclass
class PCABasis:
    """Eigen-functions of a light stack (the eigen-image representation).

    ``values[j, i]`` is eigen-function ``i`` at sample direction ``j`` (left singular
    vector × singular value); the relighting maps are the eigen-images.  Values at
    novel directions interpolate the eigen-functions over the samples
    (:func:`interpolate_directions`), so PCA maps relight any direction.
    """

    sample_dirs: np.ndarray
    values: np.ndarray
    frame: Frame = field(default_factory=Frame)
    kind: ClassVar[str] = "pca"

    def __post_init__(self):
        self.sample_dirs = np.asarray(self.sample_dirs, np.float64).reshape(-1, 3)
        self.values = np.asarray(self.values, np.float32)
        if self.values.shape[0] != len(self.sample_dirs):
            raise SrbfError("PCA values must have one row per sample direction")

    @property
    def k(self) -> int:
        return self.values.shape[1]

    def evaluate(self, dirs, dtype=np.float32) -> np.ndarray:
        idx, w = interpolate_directions(self.sample_dirs, dirs)
        return np.einsum("qn,qnk->qk", w, self.values[idx].astype(np.float64)).astype(dtype, copy=False)

    def to_dict(self) -> dict:
        return {"kind": "pca", "k": self.k, "sample_dirs": self.sample_dirs.tolist(), "values": self.values.tolist(), **_frame_dict(self.frame)}

    @classmethod
    def from_dict(cls, d: dict) -> PCABasis:
        return cls(np.array(d["sample_dirs"]), np.array(d["values"]), _frame_of(d))
