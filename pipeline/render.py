"""Rendering a light stack: serial, over local processes, or over a Dask cluster.

Every worker loads the scene once (:class:`~pipeline.scene.LoadedScene`) and then
only moves the light.  Workers return images; the main process writes each one
atomically, so an interrupted run keeps every finished image and leaves no partial
file, and a re-run renders only what is missing or unreadable.
"""
from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import platform
import sys
import time

import numpy as np

from srbf._errors import SrbfError
from srbf.io.dataset import DatasetWriter
from srbf.model.sphere import Frame

from .lights import light_set
from .scene import LoadedScene, SceneSpec, scene_defaults

log = logging.getLogger("pipeline")

__all__ = ["render_dataset", "auto_pole"]

DEFAULT_GRID = "30x40"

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
    spec, i, L = args
    return i, _worker_scene(spec).render_direction(L)


def render_one(spec: SceneSpec, i: int, L) -> tuple:
    """Dask task: render light ``i`` with a scene cached per worker process."""
    return i, _worker_scene(spec).render_direction(np.asarray(L))


# -- main side -----------------------------------------------------------------------
def auto_pole(up) -> np.ndarray:
    """The world axis (±x, ±y, ±z) nearest to the camera's up vector."""
    up = np.asarray(up, dtype=np.float64)
    k = int(np.argmax(np.abs(up)))
    p = np.zeros(3)
    p[k] = 1.0 if up[k] >= 0 else -1.0
    return p


def _progress(total, initial, desc):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="img", file=sys.stderr, dynamic_ncols=True, disable=None)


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
    writer = DatasetWriter(out, manifest)

    if not writer.aov_done():
        P, N, A = main_scene.render_aov()
        writer.write_aov(P, N, A)

    todo = [i for i in range(len(dirs)) if not writer.image_done(i)]
    kept = len(dirs) - len(todo)
    if kept:
        log.info("%s: %d of %d images already done, rendering %d", out, kept, len(dirs), len(todo))
    bar = _progress(len(dirs), kept, os.path.basename(os.path.abspath(out))) if progress else None
    t1 = time.perf_counter()

    def done(i, img):
        writer.write_image(i, img, half=half)
        if bar is not None:
            bar.update(1)

    try:
        if scheduler:
            _render_dask(spec, dirs, todo, scheduler, done)
        elif workers > 1 and len(todo) > 1:
            del main_scene
            _render_pool(spec, dirs, todo, workers, done)
        else:
            for i in todo:
                done(i, main_scene.render_direction(dirs[i]))
    finally:
        if bar is not None:
            bar.close()
    t2 = time.perf_counter()
    return {
        "path": os.path.abspath(out),
        "n_lights": len(dirs),
        "rendered": len(todo),
        "kept": kept,
        "seconds": t2 - t0,
        "seconds_per_light": (t2 - t1) / max(1, len(todo)),
    }


def _render_pool(spec, dirs, todo, workers, done):
    ctx = mp.get_context("spawn")
    threads = max(1, (os.cpu_count() or 1) // workers)
    with ctx.Pool(workers, initializer=_pool_init, initargs=(spec, threads)) as pool:
        for i, img in pool.imap_unordered(_pool_render, [(spec, i, dirs[i]) for i in todo]):
            done(i, img)


def _render_dask(spec, dirs, todo, address, done):
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover
        raise SrbfError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from None
    try:
        client = Client(address, timeout=20)
    except Exception as e:
        raise SrbfError(f"--scheduler {address}: cannot connect ({e})") from None
    try:
        futs = [client.submit(render_one, spec, i, dirs[i].tolist(), pure=False) for i in todo]
        for fut in as_completed(futs):
            i, img = fut.result()
            done(i, img)
    finally:
        client.close()
