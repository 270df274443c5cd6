"""What encoding writes and decoding reads back: :class:`EncodeResult` and :class:`Decoded`."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..model.bases import Basis
from ..model.fitting import FitResult
from .header import header_directions, header_irradiance

__all__ = ["EncodeResult", "Decoded"]


@dataclass(frozen=True)
class EncodeResult:
    """What :func:`encode` / :func:`encode_maps` wrote.

    Attributes
    ----------
    path : str
    file_bytes : int
        Size of the file written.
    bpp : float
        Bit rate (docs/design.md §2): ``file_bytes × 8 / (n_lights × width × height)``.
    k : int
    basis : str
        ``'srbf'``, ``'sh'`` or ``'pca'``.
    fit_method : str or None
    spread, spread_scale : float or None
        SRBF only: Δ in radians and its multiple of the paper's spread.
    spread_search : dict or None
        ``spread_scale='auto'``: the hold-out scores.
    seconds_fit, seconds_code : float
    rate_control : dict
        Rounds, steps and overhead of the wavelet rate control (empty for raw files).
    fit_result : FitResult or None
        The fit, from :func:`encode` (not part of :meth:`to_dict`).
    """

    path: str
    file_bytes: int
    bpp: float
    k: int
    basis: str
    fit_method: str | None = None
    spread: float | None = None
    spread_scale: float | None = None
    spread_search: dict | None = None
    seconds_fit: float = 0.0
    seconds_code: float = 0.0
    rate_control: dict = field(default_factory=dict)
    fit_result: FitResult | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        """JSON-ready fields (what ``srbf encode --json`` prints)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "fit_result"}
        d["fit"] = d.pop("fit_method")
        return d


@dataclass
class Decoded:
    """Maps and metadata read back from a ``.srbf`` file.

    Attributes
    ----------
    maps : ndarray, shape (len(indices), H, W, 3), float32
        RGB relighting maps, in the order of ``indices``.
    indices : list of int
        Which of the file's k maps ``maps`` holds.
    basis : basis object (all k functions)
    header : dict
    file_bytes : int
    seconds : float
        Time to decode.
    """

    maps: np.ndarray
    indices: list
    basis: Basis
    header: dict
    file_bytes: int
    seconds: float = 0.0

    @property
    def k(self) -> int:
        return self.basis.k

    @property
    def values(self) -> str:
        """"linear" (radiance) or "display" (sRGB-encoded values: files from relight/OpenLIME)."""
        return self.header.get("values", "linear")

    @property
    def complete(self) -> bool:
        """Whether all k maps were decoded, in order."""
        return list(self.indices) == list(range(self.k))

    @property
    def directions(self) -> np.ndarray:
        """The reference light directions ``(M, 3)`` of the encoded dataset."""
        return header_directions(self.header)

    @property
    def irradiance(self) -> np.ndarray:
        return header_irradiance(self.header)
