"""The ``srbf-lightstack`` dataset directory (docs/design.md §3): reader and writer.

::

    DATASET/
      manifest.json        format, version, size, pole, lights, irradiance, camera, provenance
      images/0000.exr ...  one RGB EXR per light, in manifest order
      aov.exr              P.X P.Y P.Z (world position), N.X N.Y N.Z (shading normal), A (coverage)
      mask.exr             A only: imported captures without geometry
      groundtruth/         optional renders under point/spot lights + groundtruth.json
"""
from __future__ import annotations

import json
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .._checks import get_int, get_irradiance, get_number, get_vec3, memory_budget
from .._errors import DatasetError, SrbfError
from .._frozen import freeze
from .._threads import read_ahead as _read_ahead
from ..model.sphere import Frame, check_unit, grid_directions, hammersley
from .exr import LARGE_PIXELS, atomic_path, exr_is_finite, read_channels, read_planar_into, read_rgb, read_rgb_into, remove_stale_temporaries, write_channels, write_rgb
from .geometry import Geometry

__all__ = ["FORMAT", "VERSION", "Dataset", "read_dataset", "DatasetWriter", "write_json_atomic", "image_name"]

FORMAT = "srbf-lightstack"
VERSION = 1
MAX_SIDE = 65536  # pixels per side a dataset may have
MAX_LIGHTS = 1 << 20
MAX_MANIFEST = 512 << 20  # bytes


def image_name(i: int) -> str:
    """Manifest-relative file name of light ``i``'s image."""
    return f"images/{i:04d}.exr"


def write_json_atomic(path, obj) -> None:
    """Write ``obj`` as indented JSON through a temp file + rename."""
    with atomic_path(path, ".json") as tmp:
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=1)
            f.write("\n")


def _check_inside(name: str, where: str) -> None:
    """A file a manifest names is an input: it must lie inside the dataset directory (a
    relative path that does not climb out of it), so that no command reads — or, taking
    it for an output elsewhere, overwrites — a file outside."""
    norm = os.path.normpath(name) if name else ""
    if not name or "\0" in name or os.path.isabs(name) or norm == ".." or norm.startswith(".." + os.sep) or norm == ".":
        raise DatasetError(f"{where}: file {name!r} is not inside the dataset directory (manifest names must be relative paths within it)")


def _load_manifest(path: str) -> dict:
    mpath = os.path.join(path, "manifest.json")
    if not os.path.isdir(path):
        raise DatasetError(f"{path}: dataset directory does not exist")
    if not os.path.isfile(mpath):
        raise DatasetError(f"{path}: not a dataset (no manifest.json)")
    if os.path.getsize(mpath) > MAX_MANIFEST:
        raise DatasetError(f"{mpath}: manifest of {os.path.getsize(mpath)} bytes is larger than this reader takes ({MAX_MANIFEST})")
    try:
        with open(mpath) as f:
            m = json.load(f)
    except (OSError, ValueError, RecursionError) as e:
        raise DatasetError(f"{mpath}: unreadable manifest ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise DatasetError(f"{mpath}: format is {m.get('format') if isinstance(m, dict) else None!r}, expected {FORMAT!r}")
    v = m.get("version")
    if isinstance(v, bool) or v != VERSION:
        raise DatasetError(f"{mpath}: dataset version {v!r} is not supported (this reader knows version {VERSION})")
    for key in ("width", "height", "lights", "pole"):
        if key not in m:
            raise DatasetError(f"{mpath}: manifest lacks {key!r}")
    return m


@dataclass
class Dataset(Geometry):
    """A light-stack dataset on disk; images are read on demand.

    Attributes
    ----------
    path : str
    manifest : dict
        The parsed ``manifest.json``, read-only (``dict(ds.manifest)`` or a deep copy to change it).
    width, height : int
    directions : ndarray, shape (M, 3), float64
        Unit light directions (towards the light), world space.
    frame : Frame
        The lighting frame (pole, azimuth axis).
    irradiance : ndarray, shape (3,), float32
        Irradiance of the directional light each reference image was made with.
    sampling : dict
        ``{"grid": {...}}`` or ``{"hammersley": {...}}`` when the lights are that set exactly, else ``{}``.
    """

    path: str
    manifest: dict
    width: int = field(init=False)
    height: int = field(init=False)
    directions: np.ndarray = field(init=False)
    frame: Frame = field(init=False)
    irradiance: np.ndarray = field(init=False)
    sampling: dict = field(init=False)
    _geometry: dict | None = field(init=False, default=None, repr=False, compare=False)

    def __post_init__(self):
        m = self.manifest = freeze(self.manifest)  # read-only: the values below are derived from it
        where = os.path.join(self.path, "manifest.json")
        self.width = get_int(m, "width", 1, MAX_SIDE, where, DatasetError)
        self.height = get_int(m, "height", 1, MAX_SIDE, where, DatasetError)
        if self.width * self.height * 12 > memory_budget():
            raise DatasetError(f"{where}: images of {self.width}x{self.height} exceed the memory budget (SRBF_MAX_DECODE_BYTES)")
        lights = m["lights"]
        if not isinstance(lights, list) or not lights:
            raise DatasetError(f"{where}: field 'lights' must be a non-empty list")
        if len(lights) > MAX_LIGHTS:
            raise DatasetError(f"{where}: {len(lights)} lights is more than this reader takes ({MAX_LIGHTS})")
        if not all(isinstance(x, dict) for x in lights):
            raise DatasetError(f"{where}: every entry of 'lights' must be an object with a 'direction'")
        dirs = np.stack([get_vec3(x, "direction", f"{where}: light #{i}", DatasetError, nonzero=False) for i, x in enumerate(lights)])
        for i, x in enumerate(lights):
            if not isinstance(x.get("image", ""), str):
                raise DatasetError(f"{where}: light #{i}: field 'image' must be a file name")
            _check_inside(x.get("image", image_name(i)), f"{where}: light #{i}")
        try:
            self.directions = check_unit(dirs, "light direction")
        except SrbfError as e:
            raise DatasetError(f"{self.path}: {e}") from None
        pole = get_vec3(m, "pole", where, DatasetError)
        az = get_vec3(m, "azimuth_axis", where, DatasetError) if m.get("azimuth_axis") is not None else None
        try:
            self.frame = Frame(pole, az)
        except SrbfError as e:
            raise DatasetError(f"{where}: {e}") from None
        self.irradiance = get_irradiance(m, where, DatasetError).astype(np.float32)
        self.sampling = self._sampling(where)

    def _sampling(self, where) -> dict:
        """``{"grid": {...}}`` or ``{"hammersley": {...}}`` when the manifest names its sampling
        and that regenerates its directions exactly, else ``{}`` (a list of directions)."""
        m = self.manifest
        key = m.get("sampling")
        if key not in ("grid", "hammersley") or m.get(key) is None:
            return {}
        spec = m[key]
        w = f"{where}: field {key!r}"
        if not isinstance(spec, dict) or spec.get("hemisphere", "upper") not in ("upper", "full"):
            raise DatasetError(f"{w} must be an object with a hemisphere of 'upper' or 'full'")
        if key == "grid":
            nt, npf = get_int(spec, "n_theta", 1, MAX_LIGHTS, w, DatasetError), get_int(spec, "n_phi", 1, MAX_LIGHTS, w, DatasetError)
            if nt * npf != self.n_lights:
                return {}
            d = grid_directions(nt, npf, spec.get("hemisphere", "upper"), self.frame)[0]
        else:
            n = get_int(spec, "n", 1, MAX_LIGHTS, w, DatasetError)
            if n != self.n_lights:
                return {}
            d = hammersley(n, spec.get("hemisphere", "upper"), self.frame)[0]
        return {key: dict(spec)} if np.allclose(d, self.directions, atol=1e-9) else {}

    # -- reference images -------------------------------------------------------------
    @property
    def n_lights(self) -> int:
        return len(self.manifest["lights"])

    def image_path(self, i: int) -> str:
        return os.path.join(self.path, self.manifest["lights"][i].get("image", image_name(i)))

    def load_image(self, i: int) -> np.ndarray:
        """Reference image ``i`` as ``(H, W, 3)`` float32 (validated: shape and finiteness)."""
        out = np.empty((self.height, self.width, 3), np.float32)
        self.read_image_into(i, out)
        return out

    def read_image_into(self, i: int, out: np.ndarray, planar: bool = False) -> float:
        """Decode reference image ``i`` into ``out`` (``(H, W, 3)`` float32, C-contiguous; with
        ``planar``, ``(H, 3, W)`` in the files' scanline layout, :func:`~srbf.io.exr.read_planar_into`),
        validated like :meth:`load_image`; returns its largest |value| (the check's by-product)."""
        path = self.image_path(i)
        amax = (read_planar_into if planar else read_rgb_into)(path, out, "the manifest's")
        if not math.isfinite(amax):
            raise DatasetError(f"{path}: contains NaN or Inf")
        return amax

    def _workers(self, workers) -> int:
        # one per core, at most 4: the decoding (libdeflate, compiled filter, or OpenEXR) runs without the GIL
        return max(1, min(int(workers or min(4, os.cpu_count() or 1)), 16))

    def iter_images(self, indices=None, workers: int | None = None, ahead: int | None = None):
        """Yield ``(i, image (H, W, 3) float32)`` in order, read by ``workers`` threads (default:
        one per core, at most 4) at most ``ahead`` images ahead (default ``2 × workers``), so
        memory stays bounded whatever the dataset's size."""
        idx = list(range(self.n_lights) if indices is None else indices)
        n = self._workers(workers)
        depth = max(n, int(ahead)) if ahead else 2 * n
        if n == 1 or len(idx) < 2:
            for i in idx:
                yield i, self.load_image(i)
            return
        with ThreadPoolExecutor(n) as pool:
            jobs = ((lambda i=i: [pool.submit(self.load_image, i)]) for i in idx)
            for i, (img,) in zip(idx, _read_ahead(jobs, depth)):
                yield i, img

    def iter_batches(self, batch: int, indices=None, workers: int | None = None, lines: bool = False):
        """Yield ``(start, images, max |value|)`` for consecutive batches of ``batch`` images,
        in order, validated like :meth:`load_image`: ``images`` is ``(nb, H, W, 3)`` float32,
        or with ``lines`` ``(H, nb, 3, W)``: line-major, each image's lines in the files' own
        scanline layout (B, G, R; :func:`~srbf.io.exr.read_planar_into`), so that one line of
        all the batch's images is one contiguous block and nothing is reordered (the fit's
        projections work line by line).

        ``workers`` threads decode the images straight into two alternating buffers: the
        next batch is read while the consumer works on this one, and nothing is copied.
        The yielded array is overwritten two batches later, so a consumer must be done
        with it when it asks for the next (memory: two batches)."""
        idx = list(range(self.n_lights) if indices is None else indices)
        batch = max(1, min(int(batch), len(idx) or 1))
        starts = list(range(0, len(idx), batch))
        if not starts:
            return
        nbuf = min(batch, len(idx))
        shape = (self.height, nbuf, 3, self.width) if lines else (nbuf, self.height, self.width, 3)
        bufs = [np.empty(shape, np.float32) for _ in range(min(2, len(starts)))]
        n = self._workers(workers)

        def read(j, buf, s):
            return self.read_image_into(idx[j], buf[:, s] if lines else buf[s], lines)

        with ThreadPoolExecutor(n) as pool:
            def submit(b):
                b0 = starts[b]
                buf = bufs[b % len(bufs)]
                return [pool.submit(read, b0 + j, buf, j) for j in range(min(batch, len(idx) - b0))]

            # a batch's buffer is read into again two batches later: start it only once the
            # consumer is done with the batch before (start_next="after")
            jobs = ((lambda b=b: submit(b)) for b in range(len(starts)))
            for b, amaxes in enumerate(_read_ahead(jobs, len(bufs), start_next="after")):
                buf = bufs[b % len(bufs)]
                yield starts[b], (buf[:, : len(amaxes)] if lines else buf[: len(amaxes)]), max(amaxes, default=0.0)

    def load_images(self, indices=None, progress=None, workers: int | None = None) -> np.ndarray:
        """Stack of reference images ``(M, H, W, 3)`` float32, in manifest order.

        Parameters
        ----------
        indices : sequence of int, optional
            Subset of lights (default all).
        progress : callable, optional
            Called with 1 after each image (e.g. ``tqdm.update``).
        workers : int, optional
            Reading threads (:meth:`iter_images`).
        """
        idx = list(range(self.n_lights) if indices is None else indices)
        out = np.empty((len(idx), self.height, self.width, 3), dtype=np.float32)
        n = self._workers(workers)
        if n == 1 or len(idx) < 2:
            for j, i in enumerate(idx):
                self.read_image_into(i, out[j])
                if progress:
                    progress(1)
            return out
        with ThreadPoolExecutor(n) as pool:  # decoded straight into the stack
            jobs = ((lambda j=j, i=i: [pool.submit(self.read_image_into, i, out[j])]) for j, i in enumerate(idx))
            for _ in _read_ahead(jobs, len(idx)):
                if progress:
                    progress(1)
        return out

    # -- held-out splits ----------------------------------------------------------------
    def subset(self, indices) -> Dataset:
        """The same dataset restricted to the lights ``indices`` (in that order): its images,
        geometry and ground truth stay where they are; the sampling becomes a list."""
        idx = [int(i) for i in indices]
        if not idx or any(not 0 <= i < self.n_lights for i in idx):
            raise SrbfError(f"a subset needs light indices in 0..{self.n_lights - 1}")
        m = dict(self.manifest)
        m["lights"] = [{**self.manifest["lights"][i], "image": os.path.relpath(self.image_path(i), self.path)} for i in idx]
        m.pop("sampling", None)
        return Dataset(self.path, m)

    def held_out_split(self, every: int) -> tuple[list, list]:
        """``(kept, held)`` light indices: every ``every``-th light (0, every, 2·every, …) is
        held out (the split of ``srbf encode --hold-out`` and ``srbf bench relit``)."""
        n = int(every)
        if self.n_lights < 3:
            raise SrbfError(f"hold_out: a dataset of {self.n_lights} light(s) has none to spare for holding out", param="hold_out")
        if not 2 <= n <= self.n_lights:
            raise SrbfError(f"hold_out must be in 2..{self.n_lights} (every n-th light held out), got {every}", param="hold_out")
        held = list(range(0, self.n_lights, n))
        return [i for i in range(self.n_lights) if i % n], held

    def mask(self) -> np.ndarray:
        """``(H, W)`` bool: pixels with any geometry / inside the capture's mask."""
        return self.coverage() > 0

    # -- ground truth ------------------------------------------------------------------
    def groundtruth(self) -> list:
        """Entries of ``groundtruth/groundtruth.json`` (empty list when absent)."""
        p = os.path.join(self.path, "groundtruth", "groundtruth.json")
        if not os.path.isfile(p):
            return []
        try:
            with open(p) as f:
                g = json.load(f)
        except (OSError, ValueError, RecursionError) as e:
            raise DatasetError(f"{p}: unreadable ({e})") from None
        lights = g.get("lights", []) if isinstance(g, dict) else None
        if not isinstance(lights, list):
            raise DatasetError(f"{p}: field 'lights' must be a list")
        for i, e in enumerate(lights):
            where = f"{p}: light #{i}"
            if not isinstance(e, dict) or e.get("type") not in ("point", "spot", "envmap", "area") or not isinstance(e.get("image"), str):
                raise DatasetError(f"{where}: needs 'type' (point, spot, envmap or area) and 'image'")
            _check_inside(e["image"], where)
            if e["type"] == "envmap":
                if not isinstance(e.get("envmap"), str) or "/" in e["envmap"] or ".." in e["envmap"]:
                    raise DatasetError(f"{where}: field 'envmap' must name the map's file in groundtruth/")
                get_number(e, "rotation", -1e6, 1e6, where, DatasetError, default=0.0)
                get_number(e, "scale", 0.0, 1e30, where, DatasetError, default=1.0)
                continue
            if e["type"] == "area":
                for key in ("centre", "edge_u", "edge_v"):
                    get_vec3(e, key, where, DatasetError, nonzero=key != "centre")
            else:
                get_vec3(e, "position", where, DatasetError, nonzero=False)
            inten = e.get("radiance" if e["type"] == "area" else "intensity", 1.0)
            vals = inten if isinstance(inten, list) else [inten]
            if len(vals) not in (1, 3) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x >= 0 for x in vals):
                raise DatasetError(f"{where}: its intensity or radiance must be one or three finite numbers >= 0, got {inten!r}")
            if e["type"] == "spot":
                get_vec3(e, "target", where, DatasetError, nonzero=False)
                cut = get_number(e, "cutoff_angle", 0.0, 90.0, where, DatasetError, open_lo=True)
                get_number(e, "beam_width", 0.0, cut, where, DatasetError, open_lo=True)
        return list(lights)

    def load_groundtruth(self, entry: dict) -> np.ndarray:
        img = read_rgb(os.path.join(self.path, "groundtruth", entry["image"]))
        if img.shape != (self.height, self.width, 3):
            raise DatasetError(f"groundtruth {entry['image']}: shape differs from the dataset")
        return img


def read_dataset(path) -> Dataset:
    """Open the dataset directory ``path`` (validates the manifest; images are read lazily).

    Raises
    ------
    DatasetError
        Missing directory or manifest, wrong format, unknown major version.
    """
    path = os.fspath(path)
    return Dataset(path, _load_manifest(path))


class DatasetWriter:
    """Writes a dataset directory: the manifest first, then images atomically.

    If ``path`` already holds a manifest whose ``identity`` (the parameters that
    determine the images) differs, :class:`DatasetError` is raised and nothing is
    touched; with the same identity, finished images are kept (resume).
    """

    IDENTITY_KEYS = ("width", "height", "lights", "pole", "azimuth_axis", "irradiance", "identity")

    def __init__(self, path, manifest: dict):
        self.path = os.fspath(path)
        m = dict(manifest)
        m.setdefault("format", FORMAT)
        m.setdefault("version", VERSION)
        # each light its own dict: ``[{...}] * n`` would otherwise give every light the
        # first image's name (and every write_image the same file), and the caller's
        # manifest is not ours to modify
        m["lights"] = [dict(l) if isinstance(l, dict) else l for l in m["lights"]]
        for i, l in enumerate(m["lights"]):
            l.setdefault("image", image_name(i))
        self.manifest = m
        mpath = os.path.join(self.path, "manifest.json")
        if os.path.exists(self.path) and not os.path.isdir(self.path):
            raise DatasetError(f"{self.path}: exists and is not a directory")
        if os.path.isfile(mpath):
            try:
                with open(mpath) as f:
                    old = json.load(f)
            except (OSError, ValueError):
                raise DatasetError(f"{self.path}: holds an unreadable manifest.json; refusing to overwrite it") from None
            if not self.same_dataset(old, m):
                raise DatasetError(f"{self.path}: already holds a different dataset (other scene, size, lights or settings); choose another -o")
            # keep the provenance of the first run but record that we resumed
        elif os.path.isdir(self.path) and os.listdir(self.path):
            raise DatasetError(f"{self.path}: directory is not empty and holds no dataset; choose another -o")
        os.makedirs(os.path.join(self.path, "images"), exist_ok=True)
        self._remove_stale_temporaries()
        write_json_atomic(mpath, m)

    def _remove_stale_temporaries(self) -> None:
        """Delete the temporaries a killed run left behind (never those of a live writer)."""
        for d in (self.path, os.path.join(self.path, "images"), os.path.join(self.path, "groundtruth")):
            remove_stale_temporaries(d)

    @classmethod
    def same_dataset(cls, a: dict, b: dict) -> bool:
        def norm(x):
            return json.loads(json.dumps(x))

        return all(norm(a.get(k)) == norm(b.get(k)) for k in cls.IDENTITY_KEYS)

    def image_path(self, i: int) -> str:
        return os.path.join(self.path, self.manifest["lights"][i]["image"])

    def image_done(self, i: int) -> bool:
        """True when image ``i`` exists, decodes, and has the right shape and finite values."""
        p = self.image_path(i)
        if not os.path.isfile(p):
            return False
        H, W = self.manifest["height"], self.manifest["width"]
        if H * W > LARGE_PIXELS:  # strip by strip: a large image is never whole in memory
            return exr_is_finite(p, H, W)
        try:
            img = read_rgb(p)
        except Exception:
            return False
        return img.shape == (H, W, 3) and bool(np.all(np.isfinite(img)))

    def write_image(self, i: int, image, half: bool = False) -> None:
        write_rgb(self.image_path(i), image, half=half)

    def write_aov(self, positions, normals, coverage) -> None:
        P, N, A = (np.asarray(x, np.float32) for x in (positions, normals, coverage))
        write_channels(
            os.path.join(self.path, "aov.exr"),
            {"P.X": P[..., 0], "P.Y": P[..., 1], "P.Z": P[..., 2], "N.X": N[..., 0], "N.Y": N[..., 1], "N.Z": N[..., 2], "A": A},
        )

    def write_mask(self, mask) -> None:
        write_channels(os.path.join(self.path, "mask.exr"), {"A": np.asarray(mask, np.float32)})

    def aov_done(self) -> bool:
        p, H, W = os.path.join(self.path, "aov.exr"), self.manifest["height"], self.manifest["width"]
        if H * W > LARGE_PIXELS:
            return exr_is_finite(p, H, W, ("A",))
        try:
            ch = read_channels(p)
        except Exception:
            return False
        return "A" in ch and ch["A"].shape == (H, W)
