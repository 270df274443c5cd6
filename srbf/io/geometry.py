"""The per-pixel geometry of a dataset (``aov.exr``, or ``mask.exr`` for captures without
geometry): :class:`Geometry`, a part of :class:`srbf.io.dataset.Dataset`, kept here so that
a region's lines can be read alone."""
from __future__ import annotations

import os

import numpy as np

from .._errors import DatasetError
from .exr import exr_shape, read_channels, read_rows

__all__ = ["Geometry"]


class Geometry:
    """Positions, normals and coverage of a dataset; needs ``path``, ``width``, ``height``
    and a ``_geometry`` cache (None until aov.exr is read whole)."""

    @property
    def has_geometry(self) -> bool:
        return os.path.isfile(os.path.join(self.path, "aov.exr"))

    def _aov(self) -> dict:
        """The channels of ``aov.exr``, read and checked once per Dataset (callers copy)."""
        if self._geometry is None:
            self._geometry = self._read_aov()
        return self._geometry

    def _read_aov(self) -> dict:
        p = os.path.join(self.path, "aov.exr")
        if not os.path.isfile(p):
            raise DatasetError(f"{self.path}: dataset has no aov.exr (per-pixel positions); it was imported without geometry")
        ch = read_channels(p)
        need = ["P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "A"]
        miss = [c for c in need if c not in ch]
        if miss:
            raise DatasetError(f"{p}: missing channels {', '.join(miss)}")
        for c in need:
            if ch[c].shape != (self.height, self.width):
                raise DatasetError(f"{p}: channel {c} has shape {ch[c].shape}, expected {(self.height, self.width)}")
        return ch

    def _channels(self, names, rows=None) -> np.ndarray:
        """Channels ``names`` of aov.exr stacked ``(y1 - y0, W, len(names))``; lines ``rows =
        (y0, y1)`` (default all) are read alone unless the whole file is loaded already."""
        y0, y1 = rows or (0, self.height)
        if rows is None or self._geometry is not None:
            ch = self._aov()
            return np.stack([ch[c][y0:y1] for c in names], axis=-1)
        p = os.path.join(self.path, "aov.exr")
        h, w, have = exr_shape(p) if os.path.isfile(p) else (0, 0, ())
        if (h, w) != (self.height, self.width) or any(c not in have for c in names):
            self._read_aov()  # raises, naming what is wrong: the missing file, a channel, the shape
        return read_rows(p, y0, y1, names)

    def positions(self, rows=None) -> np.ndarray:
        """World positions ``(H, W, 3)`` float32 (0 where coverage is 0); ``rows = (y0,
        y1)``: those lines only, read alone (a region of a 50 Mpx capture, not 1.4 GB)."""
        return self._channels(["P.X", "P.Y", "P.Z"], rows)

    def normals(self) -> np.ndarray:
        """Shading normals ``(H, W, 3)`` float32 (0 where coverage is 0)."""
        return self._channels(["N.X", "N.Y", "N.Z"])

    def coverage(self, rows=None) -> np.ndarray:
        """Fraction of each pixel covered by geometry, ``(H, W)`` float32 in [0, 1]; ``rows``
        as :meth:`positions`'."""
        if self.has_geometry:
            return self._channels(["A"], rows)[..., 0]
        y0, y1 = rows or (0, self.height)
        p = os.path.join(self.path, "mask.exr")
        if os.path.isfile(p):
            return read_rows(p, y0, y1, exr_shape(p)[2][:1])[..., 0] if rows else next(iter(read_channels(p).values()))
        return np.ones((y1 - y0, self.width), np.float32)
