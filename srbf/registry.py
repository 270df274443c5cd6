"""The representations srbf fits, codes and relights, in one table.

Every part of the project that names a basis — :func:`srbf.fit`, :func:`srbf.encode`,
the command line's ``--basis`` choices, defaults and help, the ``.srbf`` header reader
and the benchmarks — reads :data:`BASES`; adding a representation means adding a row
here (and its class).

``k`` is the number of maps everywhere: the relighting maps a file holds, each an RGB
image (for ``neural``, the code has ``3·k`` values per pixel).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ._errors import SrbfError
from .model import bases
from .model.neural import NeuralBasis

__all__ = ["BasisSpec", "BASES", "LIGHTS", "spec", "names", "linear_names", "default_k", "default_method", "check_k", "basis_from_dict"]

#: light kinds a relighter can take
LIGHTS = ("directional", "point", "spot", "environment", "area")


@dataclass(frozen=True)
class BasisSpec:
    """One representation.

    Attributes
    ----------
    name : str
        The name in the API, on the command line and in the header (``basis.kind``).
    title : str
        What it is, in a few words (the command line's help).
    default_k : int
        Maps when the caller names none.
    methods : tuple of str
        First-level methods it can be fitted with; the first is the default.
        ``'pca'`` and ``'neural'`` (trained) are the methods of PCA and the neural representation.
    linear : bool
        The relit image is a weighted sum of the maps (what bitstream v2's light frame,
        environment maps and area lights need).
    lights : tuple of str
        Light kinds it relights (of :data:`LIGHTS`).
    ks : str
        Which k are valid, in words (error messages).
    needs : str or None
        The pip extra it needs, if any.
    """

    name: str
    title: str
    default_k: int
    methods: tuple
    linear: bool
    lights: tuple
    ks: str
    needs: str | None = None

    @property
    def default_method(self) -> str:
        return self.methods[0]

    def check_k(self, k, n_lights: int | None = None) -> int:
        """``k`` as an int if this representation can have that many maps, else an error."""
        if isinstance(k, bool) or not hasattr(k, "__index__"):
            if not (isinstance(k, float) and k.is_integer()):
                raise SrbfError(f"k must be an integer, got {k!r}")
        k = int(k)
        ok = {
            "srbf": 1 <= k <= 1024,
            "sh": 1 <= k <= 41 * 41 and math.isqrt(k) ** 2 == k,
            "hsh": 1 <= k <= 13 * 13 and math.isqrt(k) ** 2 == k,
            "ptm": k == 6,
            "pca": 1 <= k <= (n_lights if n_lights is not None else 4096),
            "neural": 1 <= k <= 32,
        }[self.name]
        if not ok:
            raise SrbfError(f"basis {self.name!r} cannot have k = {k} maps ({self.ks})")
        return k

    def basis_class(self):
        """The class of its basis objects."""
        return {"srbf": bases.SRBFBasis, "sh": bases.SHBasis, "hsh": bases.HSHBasis, "ptm": bases.PTMBasis,
                "pca": bases.PCABasis, "neural": NeuralBasis}[self.name]


_FITS = ("constrained", "unconstrained", "ridge")
_RTI_FITS = ("ridge", "constrained", "unconstrained")

BASES: dict = {s.name: s for s in (
    BasisSpec("srbf", "spherical radial basis functions at Hammersley centres (the paper)", 25, _FITS, True, LIGHTS,
              "any k from 1 to 1024"),
    BasisSpec("sh", "real spherical harmonics", 25, _FITS, True, LIGHTS, "a square up to 1681: 1, 4, 9, 16, 25, ..."),
    BasisSpec("pca", "eigen-functions of the light stack", 25, ("pca",), True, ("directional", "point", "spot", "environment"),
              "1 to the number of lights"),
    BasisSpec("ptm", "polynomial texture map (6 biquadratic terms)", 6, _RTI_FITS, True, LIGHTS, "k = 6"),
    BasisSpec("hsh", "hemispherical harmonics", 9, _RTI_FITS, True, LIGHTS, "a square up to 169: 4, 9, 16, ..."),
    BasisSpec("neural", "a NeuralRTI-style code of 3k values per pixel and a decoder MLP", 3, ("neural",), False,
              LIGHTS, "1 to 32 code maps", needs="neural"),
)}


def names() -> tuple:
    """Every registered representation, in the table's order."""
    return tuple(BASES)


def linear_names() -> tuple:
    """The linear bases (:func:`srbf.fit` fits these; ``neural`` is trained)."""
    return tuple(n for n, s in BASES.items() if s.linear)


def spec(name) -> BasisSpec:
    """The row of ``name``; an error naming the choices if there is none."""
    try:
        return BASES[name]
    except (KeyError, TypeError):
        raise SrbfError(f"basis must be one of {', '.join(BASES)}, not {name!r}") from None


def default_k(name) -> int:
    return spec(name).default_k


def default_method(name) -> str:
    return spec(name).default_method


def check_k(name, k, n_lights: int | None = None) -> int:
    return spec(name).check_k(k, n_lights)


def basis_from_dict(d: dict):
    """Rebuild a basis from its ``to_dict`` output (the .srbf header): the ``from_dict`` of
    the class this table names for ``d['kind']``."""
    kind = d.get("kind") if isinstance(d, dict) else None
    if not isinstance(kind, str) or kind not in BASES:
        raise SrbfError(f"unknown basis kind {kind!r} (known: {', '.join(BASES)})")
    try:
        return BASES[kind].basis_class().from_dict(d)
    except (KeyError, TypeError, ValueError) as e:
        raise SrbfError(f"bad basis description ({e})") from None
