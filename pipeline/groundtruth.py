"""Ground-truth renders under point and spot lights (DESIGN §2 units).

A point light of intensity ``I`` (W/sr per channel) at distance ``d`` delivers
irradiance ``I / d²``; the reference images use a directional light of irradiance
``E = π``, so ``I = E·d²`` at distance ``d`` reproduces a reference image locally.
Spot lights are Mitsuba's ``spot`` emitter: full intensity inside ``beam_width``,
falling linearly in angle to 0 at ``cutoff_angle`` (degrees).
"""
from __future__ import annotations

import os
import sys

import numpy as np

from srbf._errors import SrbfError
from srbf.dataset import read_dataset, write_json_atomic
from srbf.exr import write_rgb

from .scene import LoadedScene, SceneSpec

__all__ = ["render_groundtruth"]


def render_groundtruth(scene_path, dataset_path, points=(), spots=(), intensity=1.0, variant=None, progress=True) -> list:
    """Render ``points`` (positions) and ``spots`` (dicts from :func:`parse_spot`) into
    ``DATASET/groundtruth/`` with the dataset's size, spp and seed; returns the new entries.
    """
    ds = read_dataset(dataset_path)
    ident = ds.manifest.get("identity", {})
    spec = SceneSpec(scene_path, size=(ds.width, ds.height), spp=ident.get("spp"), seed=ident.get("seed", 0), variant=variant,
                     defines=ident.get("defines"))
    if ident.get("scene_sha256") and ident["scene_sha256"] != spec.sha256:
        raise SrbfError(f"{scene_path}: not the scene {dataset_path} was rendered from (its contents differ)")
    inten = np.broadcast_to(np.asarray(intensity, dtype=np.float64), (3,))
    if not np.all(np.isfinite(inten)) or np.any(inten < 0):
        raise SrbfError(f"--intensity must be finite and >= 0, got {intensity!r}")
    lights = [{"type": "point", "position": [float(x) for x in p]} for p in points] + [dict(s) for s in spots]
    if not lights:
        raise SrbfError("give at least one --point or --spot")
    gdir = os.path.join(ds.path, "groundtruth")
    os.makedirs(gdir, exist_ok=True)
    jpath = os.path.join(gdir, "groundtruth.json")
    existing = ds.groundtruth()
    from tqdm import tqdm

    new = []
    for light in tqdm(lights, desc="groundtruth", unit="img", file=sys.stderr, disable=not progress or None):
        light["intensity"] = inten.tolist()
        if light["type"] == "point":
            light["falloff"] = "inverse_square"
        same = next((e for e in existing if {k: v for k, v in e.items() if k != "image"} == light), None)
        if same is not None and os.path.isfile(os.path.join(gdir, same["image"])):
            continue
        kw = {k: v for k, v in light.items() if k not in ("type", "falloff")}
        sc = LoadedScene(spec, light=light["type"], **kw)
        img = sc.render()
        light["image"] = f"{len(existing):04d}.exr"
        write_rgb(os.path.join(gdir, light["image"]), img)
        existing.append(light)
        new.append(light)
        write_json_atomic(jpath, {"format": "srbf-groundtruth", "version": 1, "units": "intensity W/sr; irradiance I/d^2", "lights": existing})
    return new
