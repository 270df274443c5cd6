"""Tiled viewer bundles (``srbf export-web --tiles``, ``srbf view --tiles``): the maps as a
pyramid of tiles that the page fetches as its viewport needs them, coarse levels first.

Level ``l`` is the image at 1/2^l (``⌈W/2^l⌉ × ⌈H/2^l⌉`` pixels, pixel ``i`` on full-resolution
pixel ``i·2^l``), cut into tiles of ``size × size`` pixels; the levels go up to the first
that fits one tile (or the file's wavelet levels).  A wavelet file's level ``l`` is its
decode at that level (:func:`srbf.decode` ``level=``, the 9/7 low band); bitstream 3
(``--tiled``) decodes each tile from only its own chunks, so a tile costs the same in a 4
and a 150 Mpx file; other files are decoded whole once and point-sampled.

A tile is one file ``t{l}_{x}_{y}.z``: zlib (RFC 1950, what the browser's
``DecompressionStream("deflate")`` reads) of the maps — ``f16``: ``k × h × w × 3`` float16;
``u8``: per (map, channel) offsets then scales (``k × 3`` float32 each) then ``k × h × w × 3``
uint8, value = offset + scale · q/255 — followed, when the bundle has geometry, by
``h × w × 4`` float32 (world position, coverage).  ``bundle.json`` (version 2) says so in
``tiles``.
"""
from __future__ import annotations

import json
import re
import threading
import zlib
from collections import OrderedDict

import numpy as np

from .._checks import file_stamp
from .._errors import SrbfError
from ..codec import decode
from ..codec.container import read_header
from ..codec.header import check_header, header_directions, header_irradiance
from ._meta import basis_meta, geometry_meta, u8_planes

__all__ = ["TILE", "TileSource", "pyramid", "TILE_NAME"]

#: pixels per tile side (the default of ``--tiles``)
TILE = 256
TILED_VERSION = 2
TILE_NAME = re.compile(r"^t(\d{1,2})_(\d{1,5})_(\d{1,5})\.z$")


def pyramid(W: int, H: int, size: int, max_level: int) -> list:
    """``[(w, h, cols, rows)]`` per level 0 … the first that fits one tile (at most ``max_level``)."""
    out = []
    for lv in range(max_level + 1):
        f = 1 << lv
        w, h = -(-W // f), -(-H // f)
        out.append((w, h, -(-w // size), -(-h // size)))
        if max(w, h) <= size:
            break
    return out


class SourceChanged(SrbfError):
    """The file behind a :class:`TileSource` was replaced or rewritten while it served."""


class TileSource:
    """The tiles of a ``.srbf`` file, made on demand and kept in a small cache.

    Parameters
    ----------
    path : a ``.srbf`` file
    positions, coverage : (H, W, 3) and (H, W) arrays, optional
        World positions (point and spot lights) and coverage, full resolution.
    maps : {'f16', 'u8'}
    size : int
        Pixels per tile side (16 … 2048).
    cache : int
        Tiles kept (compressed bytes).
    """

    def __init__(self, path, positions=None, coverage=None, maps: str = "f16", size: int = TILE, title: str = "srbf viewer",
                 cache: int = 96):
        if maps not in ("f16", "u8"):
            raise SrbfError(f"maps must be f16 or u8, not {maps!r}", param="maps")
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not 16 <= int(size) <= 2048:
            raise SrbfError(f"the tile size must be an integer in 16..2048, got {size!r}", param="tiles")
        self.path, self.encoding, self.size = str(path), maps, int(size)
        self._stamp = file_stamp(self.path)  # the file served: a replaced or rewritten one is refused, not mixed in
        info = read_header(self.path)
        h = info.header
        self.k, self.H, self.W, basis, codec = check_header(info, out_of_core=True)
        self.header = h
        version = h["codec"].get("version", 1) if codec == "wavelet-v1" else 0
        self.regions = version == 3  # each tile from its own chunks
        wavelet_levels = int(h["codec"]["levels"]) if version >= 2 else 12
        self.levels = pyramid(self.W, self.H, self.size, wavelet_levels)
        self._whole = {}  # level → maps (files decoded whole)
        self._lock = threading.Lock()
        self._busy = {}  # name → Event (a tile being made)
        self._cache, self._cache_max = OrderedDict(), int(cache)
        self._sem = threading.Semaphore(2)  # tiles decoded at once
        if positions is not None:
            P = np.asarray(positions, np.float32)
            if P.shape != (self.H, self.W, 3) or not np.all(np.isfinite(P)):
                raise SrbfError(f"positions must be finite with shape {(self.H, self.W, 3)}")
        else:
            P = None
        cov = None if coverage is None else np.asarray(coverage, np.float32)
        if cov is not None and cov.shape != (self.H, self.W):
            raise SrbfError(f"coverage must have shape {(self.H, self.W)}")
        self.positions, self.coverage = P, cov
        meta, self.extra = basis_meta(basis, h, self.W, self.H, header_directions(h), header_irradiance(h),
                                      h.get("values", "linear"), title)
        meta["version"] = TILED_VERSION
        meta["maps"] = {"encoding": maps}
        geom = P is not None or cov is not None
        meta["tiles"] = {"size": self.size, "levels": [list(x) for x in self.levels], "geometry": geom,
                         "name": "t{l}_{x}_{y}.z", "source": "regions" if self.regions else "whole"}
        if P is not None:
            s = max(1, max(self.W, self.H) // 1024)  # the UI's centre and radius, from a subsample
            c = np.ones(P.shape[:2], np.float32)[::s, ::s] if cov is None else cov[::s, ::s]
            meta["geometry"] = geometry_meta(P[::s, ::s], c)
        elif cov is not None:
            meta["geometry"] = {"positions": False}
        self.meta = meta

    def names(self):
        """Every tile's file name, coarse levels first."""
        for lv in range(len(self.levels) - 1, -1, -1):
            _, _, cols, rows = self.levels[lv]
            for y in range(rows):
                for x in range(cols):
                    yield f"t{lv}_{x}_{y}.z"

    def rect(self, lv: int, x: int, y: int) -> tuple:
        """``(x0, y0, w, h)`` of a tile in level-``lv`` pixels."""
        w, h, cols, rows = self.levels[lv]
        if not (0 <= x < cols and 0 <= y < rows):
            raise KeyError((lv, x, y))
        T = self.size
        return x * T, y * T, min(T, w - x * T), min(T, h - y * T)

    def _maps(self, lv, x0, y0, w, h) -> np.ndarray:
        f = 1 << lv
        if self.regions:
            reg = (x0 * f, y0 * f, min(w * f, self.W - x0 * f), min(h * f, self.H - y0 * f))
            m = decode(self.path, region=reg, level=lv).maps
            assert m.shape[1:3] == (h, w), (m.shape, h, w)
            return m
        with self._lock:
            whole = self._whole.get(lv)
        if whole is None:
            whole = (decode(self.path, level=lv).maps if "levels" in self.header.get("codec", {}) and
                     self.header["codec"].get("version", 1) >= 2 else self._level0()[:, ::f, ::f])
            with self._lock:
                self._whole[lv] = whole
        return whole[:, y0 : y0 + h, x0 : x0 + w]

    def _level0(self):
        with self._lock:
            m = self._whole.get(0)
        if m is None:
            m = decode(self.path).maps
            with self._lock:
                self._whole[0] = m
        return m

    def make(self, lv: int, x: int, y: int) -> bytes:
        """A tile's file (uncached)."""
        x0, y0, w, h = self.rect(lv, x, y)
        with self._sem:
            m = self._maps(lv, x0, y0, w, h)
        if self.encoding == "f16":
            parts = [np.ascontiguousarray(m, "<f2").tobytes()]
        else:
            q, lo, scale = u8_planes(m.astype(np.float64))
            parts = [lo.astype("<f4").tobytes(), scale.astype("<f4").tobytes(), q.tobytes()]
        if self.meta["tiles"]["geometry"]:
            f = 1 << lv
            ys, xs = np.arange(y0, y0 + h) * f, np.arange(x0, x0 + w) * f
            g = np.zeros((h, w, 4), np.float32)
            if self.positions is not None:
                g[..., :3] = self.positions[np.ix_(ys, xs)]
            g[..., 3] = 1.0 if self.coverage is None else self.coverage[np.ix_(ys, xs)]
            parts.append(np.ascontiguousarray(g, "<f4").tobytes())
        return zlib.compress(b"".join(parts), 6 if self.encoding == "u8" else 1)

    def get(self, name: str):
        """A tile's file by name (cached), ``bundle.json``, or None for any other name.
        Raises :class:`SourceChanged` once the file is not the one this source opened."""
        if file_stamp(self.path) != self._stamp:
            raise SourceChanged(f"{self.path}: the file changed since the viewer opened it (size or modification time); "
                                "restart srbf view to show the new one")
        if name == "bundle.json":
            return json.dumps(self.meta).encode()
        if name in self.extra:
            return self.extra[name]
        m = TILE_NAME.match(name)
        if not m:
            return None
        lv, x, y = map(int, m.groups())
        if lv >= len(self.levels) or x >= self.levels[lv][2] or y >= self.levels[lv][3]:
            return None
        while True:
            with self._lock:
                if name in self._cache:
                    self._cache.move_to_end(name)
                    return self._cache[name]
                ev = self._busy.get(name)
                if ev is None:
                    ev = self._busy[name] = threading.Event()
                    break
            ev.wait()  # another request is making it
        try:
            data = self.make(lv, x, y)
            with self._lock:
                self._cache[name] = data
                while len(self._cache) > self._cache_max:
                    self._cache.popitem(last=False)
            return data
        finally:
            with self._lock:
                self._busy.pop(name).set()
