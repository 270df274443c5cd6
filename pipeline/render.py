"""Rendering a light stack: serial, over local processes, or over a Dask cluster.

Every worker loads the scene once (:class:`~pipeline.scene.LoadedScene`) and then
only moves the light.  Workers return images; the main process writes each one
atomically, so an interrupted run keeps every finished image and leaves no partial
file, and a re-run renders only what is missing or unreadable.

Images above :data:`AUTO_WINDOW_PIXELS` are rendered in crop windows of whole lines
(Mitsuba's film crop, ~:data:`WINDOW_PIXELS` each): a task is one window of one light,
each finished window is kept in ``.windows/<image>/`` until its image is whole, and the
image is then streamed into its EXR strip by strip — memory for one window, never the
whole image, and a re-run renders only the windows still missing.  The position/normal
pass is cast in strips the same way.
"""
from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import platform
import shutil
import sys
import time

import numpy as np

from srbf._errors import SrbfError
from srbf.io.dataset import DatasetWriter
from srbf.io.exr import StripWriter, read_rgb, read_rows, write_rgb
from srbf.model.sphere import Frame

from .lights import light_set
from .scene import LoadedScene, SceneSpec, scene_defaults

log = logging.getLogger("pipeline")

__all__ = ["render_dataset", "auto_pole"]

DEFAULT_GRID = "30x40"
#: images with more pixels than this are rendered in crop windows (2048 x 2048 is not)
AUTO_WINDOW_PIXELS = 1 << 22
#: pixels per crop window when windowed (whole lines: ~2 Mpx)
WINDOW_PIXELS = 1 << 21
#: rays per strip of the position/normal pass (4 x 4 per pixel)
AOV_RAYS = 1 << 22
#: a window's seed: the run's seed + this x the window's index (window 0 keeps the seed)
WINDOW_SEED_STRIDE = 65537


def window_rows(width: int, height: int, rows: int | None = None) -> int:
    """Lines per crop window: ``rows`` if given (0: the whole image), else the whole image
    up to :data:`AUTO_WINDOW_PIXELS` pixels and ~:data:`WINDOW_PIXELS` above (a multiple of 16)."""
    if rows is None:
        rows = 0 if width * height <= AUTO_WINDOW_PIXELS else max(16, WINDOW_PIXELS // width // 16 * 16)
    if rows < 0:
        raise SrbfError(f"--window-rows must be >= 0, got {rows}")
    return height if rows == 0 else min(int(rows), height)


def windows(height: int, rows: int) -> list:
    """``[(y0, y1), ...]`` covering ``height`` lines, ``rows`` at a time."""
    return [(y0, min(y0 + rows, height)) for y0 in range(0, height, rows)]

# -- worker side ---------------------------------------------------------------------
_WORKER_SCENES: dict = {}


def _worker_scene(spec: SceneSpec, threads: int | None = None) -> LoadedScene:
    key = spec.key()
    sc = _WORKER_SCENES.get(key)
    if sc is None:
        if threads:
            import drjit as dr

            dr.set_thread_count(max(1, int(threads)))
        _WORKER_SCENES.clear()
        sc = _WORKER_SCENES[key] = LoadedScene(spec)
    return sc


def _pool_init(spec: SceneSpec, threads: int):
    logging.basicConfig(level=logging.ERROR)
    _worker_scene(spec, threads)


def _pool_render(args):
    spec, i, L, j, rows, seed = args
    return i, j, _worker_scene(spec).render_direction(L, rows, seed)


def render_one(spec: SceneSpec, i: int, L, j: int = 0, rows=None, seed=None) -> tuple:
    """Dask task: render light ``i`` (window ``j``: lines ``rows``) with a scene cached
    per worker process."""
    return i, j, _worker_scene(spec).render_direction(np.asarray(L), rows, seed)


# -- main side -----------------------------------------------------------------------
def auto_pole(up) -> np.ndarray:
    """The world axis (±x, ±y, ±z) nearest to the camera's up vector."""
    up = np.asarray(up, dtype=np.float64)
    k = int(np.argmax(np.abs(up)))
    p = np.zeros(3)
    p[k] = 1.0 if up[k] >= 0 else -1.0
    return p


def _progress(total, initial, desc, unit="img"):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, disable=None)


def render_dataset(
    scene_path,
    out,
    grid: str | None = None,
    lights: str | None = None,
    size=None,
    spp: int | None = None,
    hemisphere: str = "upper",
    workers: int = 1,
    scheduler: str | None = None,
    seed: int = 0,
    variant: str | None = None,
    pole=None,
    half: bool = False,
    progress: bool = True,
    defines: dict | None = None,
    window: int | None = None,
) -> dict:
    """Render the reference images of a scene into a dataset directory (docs/design.md §3).

    Parameters
    ----------
    scene_path : path
        Mitsuba 3 scene XML (its emitters are removed).
    out : path
        Dataset directory; re-running with the same arguments resumes.
    grid, lights : str
        ``'TxP'`` (n_θ × n_φ) or ``'hammersley:N'`` / a light-list file.  Default:
        the scene's ``srbf_grid`` default, else 30x40.
    size : (width, height), optional
        Overrides the scene's film.
    spp : int, optional
        Overrides the scene's sampler.
    workers : int
        Local processes (1: render in this process).
    scheduler : str, optional
        Address of a running Dask distributed scheduler.
    defines : dict, optional
        Values for the scene's ``<default>`` parameters (``-D max_depth=8``).
    window : int, optional
        Lines per crop window (0: whole images); default :func:`window_rows`'s.  A
        windowed dataset records it in its identity (its noise differs from a whole
        render's), so a re-run with other windows refuses the directory.

    Returns
    -------
    dict
        ``{"path", "n_lights", "rendered", "kept", "seconds", "seconds_per_light"}``.
    """
    scene_path = os.fspath(scene_path)
    spec = SceneSpec(scene_path, size=size, spp=spp, seed=seed, variant=variant, defines=defines)
    defaults = scene_defaults(scene_path)
    defaults.update(spec.defines)
    if not grid and not lights:
        grid = defaults.get("srbf_grid", DEFAULT_GRID)
    if workers < 1:
        raise SrbfError(f"--workers must be >= 1, got {workers}")
    if workers > 1 and scheduler:
        raise SrbfError("give either --workers or --scheduler, not both")

    light_set(grid, lights, hemisphere, Frame())  # validate the light options before any work
    t0 = time.perf_counter()
    main_scene = LoadedScene(spec)  # validates the scene; gives camera and AOVs
    if pole is None:
        pole = defaults.get("srbf_pole")
        pole = np.array([float(x) for x in pole.split(",")]) if pole else auto_pole(main_scene.camera_up())
    frame = Frame(pole)
    dirs, sampling = light_set(grid, lights, hemisphere, frame)
    spec.spp = main_scene.spp
    import mitsuba as mi

    manifest = {
        "width": main_scene.width,
        "height": main_scene.height,
        "pole": frame.pole.tolist(),
        "azimuth_axis": frame.azimuth_axis.tolist(),
        "irradiance": math.pi,
        "lights": [],
        **sampling,
        "camera": main_scene.camera(),
        "identity": {"scene_sha256": spec.sha256, "spp": spec.spp, "seed": spec.seed, "half": bool(half), "defines": spec.defines},
        "provenance": {
            "tool": "pipeline render",
            "scene": os.path.abspath(scene_path),
            "spp": spec.spp,
            "seed": spec.seed,
            "mitsuba_variant": mi.variant(),
            "mitsuba_version": mi.__version__,
            "host": platform.node(),
        },
    }
    th, ph = frame.to_angles(dirs)
    for d, t, p in zip(dirs, th, ph):
        manifest["lights"].append({"direction": [float(x) for x in d], "theta": float(t), "phi": float(p)})
    W, H = main_scene.width, main_scene.height
    rows = window_rows(W, H, window)
    wins = windows(H, rows)
    if len(wins) > 1:
        manifest["identity"]["window_rows"] = rows
    writer = DatasetWriter(out, manifest)

    if not writer.aov_done():
        _write_aov(main_scene, writer)

    wdir = os.path.join(writer.path, ".windows")
    todo = []  # (image, window) pairs
    for i in range(len(dirs)):
        if writer.image_done(i):
            continue
        if len(wins) == 1:
            todo.append((i, 0))
        else:
            todo += [(i, j) for j in range(len(wins)) if not _window_done(_window_path(wdir, writer, i, j), W, wins[j])]
    images_left = sorted({i for i, _ in todo} | {i for i in range(len(dirs)) if len(wins) > 1 and not writer.image_done(i)})
    kept = len(dirs) - len(images_left)
    if kept:
        log.info("%s: %d of %d images already done, rendering %d", out, kept, len(dirs), len(images_left))
    unit = "img" if len(wins) == 1 else "window"
    total = len(dirs) * len(wins)
    bar = _progress(total, total - len(todo), os.path.basename(os.path.abspath(out)), unit) if progress else None
    t1 = time.perf_counter()
    left = {i: sum(1 for ii, _ in todo if ii == i) for i in images_left}

    def done(i, j, img):
        if len(wins) == 1:
            writer.write_image(i, img, half=half)
        else:
            write_rgb(_window_path(wdir, writer, i, j), img)
            left[i] -= 1
            if left[i] == 0:
                _assemble(writer, wdir, i, wins, half)
        if bar is not None:
            bar.update(1)

    for i in images_left:  # every window already there (a run stopped while joining them)
        if left[i] == 0:
            _assemble(writer, wdir, i, wins, half)
    seed = lambda j: spec.seed + WINDOW_SEED_STRIDE * j  # noqa: E731
    tasks = [(i, j, None if len(wins) == 1 else wins[j], None if len(wins) == 1 else seed(j)) for i, j in todo]
    try:
        if scheduler:
            _render_dask(spec, dirs, tasks, scheduler, done)
        elif workers > 1 and len(tasks) > 1:
            del main_scene
            _render_pool(spec, dirs, tasks, workers, done)
        else:
            for i, j, r, sd in tasks:
                done(i, j, main_scene.render_direction(dirs[i], r, sd))
    finally:
        if bar is not None:
            bar.close()
    if len(wins) > 1 and os.path.isdir(wdir) and not os.listdir(wdir):
        os.rmdir(wdir)
    t2 = time.perf_counter()
    return {
        "path": os.path.abspath(out),
        "n_lights": len(dirs),
        "rendered": len(images_left),
        "kept": kept,
        "windows": len(wins),
        "window_rows": rows,
        "seconds": t2 - t0,
        "seconds_per_light": (t2 - t1) / max(1, len(images_left)),
    }


AOV_CHANNELS = ("P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "A")


def _write_aov(scene, writer) -> None:
    """The position/normal/coverage pass, cast in strips of at most AOV_RAYS rays and
    streamed into ``aov.exr`` (the same values as one whole pass)."""
    W, H = scene.width, scene.height
    step = max(1, AOV_RAYS // (16 * W))
    with StripWriter(os.path.join(writer.path, "aov.exr"), W, H, AOV_CHANNELS) as w:
        for y0, y1 in windows(H, step):
            P, N, A = scene.render_aov(rows=(y0, y1))
            w.write(np.concatenate([P, N, A[..., None]], axis=-1))


def _window_path(wdir, writer, i, j) -> str:
    stem = os.path.splitext(os.path.basename(writer.image_path(i)))[0]
    return os.path.join(wdir, stem, f"w{j:05d}.exr")


def _window_done(path, width, rows) -> bool:
    if not os.path.isfile(path):
        return False
    try:
        img = read_rgb(path)
    except Exception:
        return False
    return img.shape == (rows[1] - rows[0], width, 3) and bool(np.all(np.isfinite(img)))


def _assemble(writer, wdir, i, wins, half) -> None:
    """Stream image ``i``'s windows, top to bottom, into its EXR; then drop them."""
    W = writer.manifest["width"]
    with StripWriter(writer.image_path(i), W, writer.manifest["height"], half=half) as w:
        for j, (y0, y1) in enumerate(wins):
            p = _window_path(wdir, writer, i, j)
            w.write(read_rows(p, 0, y1 - y0))
    shutil.rmtree(os.path.dirname(_window_path(wdir, writer, i, 0)), ignore_errors=True)


def _render_pool(spec, dirs, tasks, workers, done):
    ctx = mp.get_context("spawn")
    threads = max(1, (os.cpu_count() or 1) // workers)
    with ctx.Pool(workers, initializer=_pool_init, initargs=(spec, threads)) as pool:
        for i, j, img in pool.imap_unordered(_pool_render, [(spec, i, dirs[i], j, r, sd) for i, j, r, sd in tasks]):
            done(i, j, img)


def _render_dask(spec, dirs, tasks, address, done):
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover
        raise SrbfError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from None
    try:
        client = Client(address, timeout=20)
    except Exception as e:
        raise SrbfError(f"--scheduler {address}: cannot connect ({e})") from None
    try:
        futs = [client.submit(render_one, spec, i, dirs[i].tolist(), j, r, sd, pure=False) for i, j, r, sd in tasks]
        for fut in as_completed(futs):
            i, j, img = fut.result()
            done(i, j, img)
    finally:
        client.close()
