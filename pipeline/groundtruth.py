"""Ground-truth renders under point, spot, environment-map and area lights (docs/design.md §2 units).

A point light of intensity ``I`` (W/sr per channel) at distance ``d`` delivers
irradiance ``I / d²``; the reference images use a directional light of irradiance
``E = π``, so ``I = E·d²`` at distance ``d`` reproduces a reference image locally.
Spot lights are Mitsuba's ``spot`` emitter: full intensity inside ``beam_width``,
falling linearly in angle to 0 at ``cutoff_angle`` (degrees).  An environment map is
Mitsuba's ``envmap`` with the map masked to the cone the dataset's lights sample (so the
comparison is fair: light from elsewhere is not in any model of the data), its Y axis on
the pole and turned by the given degrees; the masked map is kept in ``groundtruth/``.
An area light is a ``rectangle`` with corners ``C ± U/2 ± V/2`` and an ``area`` emitter of
radiance R on the side ``U × V`` points to.
"""
from __future__ import annotations

import hashlib
import itertools
import os
import sys

import numpy as np
from tqdm import tqdm

from srbf._errors import SrbfError
from srbf.io.dataset import read_dataset, write_json_atomic
from srbf.io.exr import write_rgb
from srbf.relight import dataset_cone
from srbf.relight.envmaps import energy_outside, load_envmap, mask_to_cone, to_world_matrix

from .scene import LoadedScene, SceneSpec

__all__ = ["render_groundtruth"]


def render_groundtruth(scene_path, dataset_path, points=(), spots=(), intensity=1.0, variant=None, progress=True, envmaps=(),
                       areas=(), spp=None) -> list:
    """Render ``points`` (positions), ``spots`` (dicts from :func:`srbf._checks.parse_spot`),
    ``envmaps`` (``(map name or EXR path, rotation degrees)``) and ``areas`` (dicts with
    centre, edge_u, edge_v, radiance) into ``DATASET/groundtruth/`` with the dataset's size,
    seed, camera and integrator, and its spp unless ``spp`` is given (an environment map
    with small bright features needs many more samples than a point light to be
    noise-free); returns the new entries.
    """
    ds = read_dataset(dataset_path)
    ident = ds.manifest.get("identity", {})
    spec = SceneSpec(scene_path, size=(ds.width, ds.height), spp=spp or ident.get("spp"), seed=ident.get("seed", 0), variant=variant,
                     defines=ident.get("defines"))
    if ident.get("scene_sha256") and ident["scene_sha256"] != spec.sha256:
        raise SrbfError(f"{scene_path}: not the scene {dataset_path} was rendered from (its contents differ)")
    inten = np.broadcast_to(np.asarray(intensity, dtype=np.float64), (3,))
    if not np.all(np.isfinite(inten)) or np.any(inten < 0):
        raise SrbfError(f"--intensity must be finite and >= 0, got {intensity!r}")
    lights = [{"type": "point", "position": [float(x) for x in p]} for p in points] + [dict(s) for s in spots]
    maps = {}
    for name, rot in envmaps:
        m = load_envmap(name)
        tag = hashlib.sha256(np.ascontiguousarray(m).tobytes()).hexdigest()[:12]
        maps[tag] = m
        lights.append({"type": "envmap", "source": os.path.basename(str(name)), "map_sha256": tag, "rotation": float(rot), "scale": 1.0,
                       "energy_dropped": energy_outside(m, dataset_cone(ds))})
    lights += [{"type": "area", **{k: [float(x) for x in a[k]] for k in ("centre", "edge_u", "edge_v")},
                "radiance": np.broadcast_to(np.asarray(a["radiance"], np.float64), (3,)).tolist()} for a in areas]
    if not lights:
        raise SrbfError("give at least one --point, --spot, --envmap or --area")
    gdir = os.path.join(ds.path, "groundtruth")
    os.makedirs(gdir, exist_ok=True)
    jpath = os.path.join(gdir, "groundtruth.json")
    existing = ds.groundtruth()
    cone = dataset_cone(ds)
    new = []
    for light in tqdm(lights, desc="groundtruth", unit="img", file=sys.stderr, disable=not progress or None):
        if light["type"] in ("point", "spot"):
            light["intensity"] = inten.tolist()
        if light["type"] == "point":
            light["falloff"] = "inverse_square"
        if spp:
            light["spp"] = int(spp)
        if light["type"] == "envmap":
            light["cone_deg"] = float(np.degrees(cone))
            light["envmap"] = f"env-{light['map_sha256']}-{light['cone_deg']:.2f}.exr"
        same = next((e for e in existing if {k: v for k, v in e.items() if k != "image"} == light), None)
        if same is not None and os.path.isfile(os.path.join(gdir, same["image"])):
            continue  # rendered already (a rerun renders only what is missing)
        if light["type"] == "envmap":
            path = os.path.join(gdir, light["envmap"])
            write_rgb(path, mask_to_cone(maps[light["map_sha256"]], cone))
            kw = {"filename": os.path.abspath(path), "to_world": to_world_matrix(ds.frame, light["rotation"]).tolist(), "scale": light["scale"]}
        else:
            kw = {k: v for k, v in light.items() if k not in ("type", "falloff")}
        sc = LoadedScene(spec, light=light["type"], **kw)
        img = sc.render()
        if same is not None:  # its entry stays; its deleted image is rendered again, under its own name
            light = same
        else:  # a name no entry uses and no file has: never another light's image
            used = {e["image"] for e in existing}
            light["image"] = next(n for n in (f"{j:04d}.exr" for j in itertools.count())
                                  if n not in used and not os.path.exists(os.path.join(gdir, n)))
            existing.append(light)
        write_rgb(os.path.join(gdir, light["image"]), img)
        new.append(light)
        write_json_atomic(jpath, {"format": "srbf-groundtruth", "version": 1,
                                  "units": "intensity W/sr (irradiance I/d^2); envmap and area radiance W/(m^2 sr)", "lights": existing})
    return new
