"""``python -m pipeline`` command line (docs/design.md §4)."""
from __future__ import annotations

import argparse
import os
import sys

from srbf._checks import check_output, parse_area, parse_envmap, parse_intensity, parse_spot, parse_vec3
from srbf._cliutil import int_in, print_json, run_cli
from srbf._errors import SrbfError

from . import importers
from .exporters import export_lp
from .groundtruth import render_groundtruth
from .lights import parse_size
from .render import render_dataset


def _defines(items):
    out = {}
    for it in items:
        if "=" not in it or not it.split("=", 1)[0].strip():
            raise SrbfError(f"-D expects NAME=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m pipeline", description="Render or import srbf light-stack datasets.")
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("render", help="render reference images of a scene under many directional lights")
    r.add_argument("scene")
    r.add_argument("-o", "--output", required=True, help="dataset directory (re-running resumes)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--grid", help="n_theta x n_phi, e.g. 30x40 (default: the scene's srbf_grid, else 30x40)")
    g.add_argument("--lights", help="hammersley:N or a file of unit directions")
    r.add_argument("--size", help="WIDTHxHEIGHT (overrides the scene's film)")
    r.add_argument("--spp", type=int_in("--spp", 1, 1 << 20), help="samples per pixel (overrides the scene's sampler)")
    r.add_argument("--hemisphere", default="upper", choices=["upper", "full"])
    w = r.add_mutually_exclusive_group()
    w.add_argument("--workers", type=int_in("--workers", 1, 256), default=1, help="local worker processes")
    w.add_argument("--scheduler", help="address of a Dask distributed scheduler, e.g. tcp://127.0.0.1:8786")
    r.add_argument("--seed", type=int_in("--seed", 0, 2**31 - 1), default=0, help="sampler seed (0..2^31-1)")
    r.add_argument("--pole", help="X,Y,Z up axis of the light sphere (default: the scene's srbf_pole, else the world axis nearest the camera's up)")
    r.add_argument("--variant", help="Mitsuba variant (default llvm_ad_rgb; SRBF_VARIANT overrides)")
    r.add_argument("--half", action="store_true", help="store images as half floats")
    r.add_argument("--window-rows", type=int_in("--window-rows", 0, 1 << 20), default=None, metavar="N",
                   help="render in crop windows of N whole lines, each kept until its image is whole (resumable per window; "
                        "memory for one window).  Default: whole images up to 4 Mpx, ~2 Mpx windows above; 0: whole images")
    r.add_argument("-D", dest="defines", action="append", default=[], metavar="NAME=VALUE",
                   help="set one of the scene's <default> parameters (e.g. -D max_depth=8); repeatable")
    r.add_argument("--json", action="store_true", help="print a JSON summary on stdout")

    t = sub.add_parser("groundtruth", help="render ground truth under point and spot lights")
    t.add_argument("scene")
    t.add_argument("dataset")
    t.add_argument("--point", action="append", default=[], help="X,Y,Z (repeatable)")
    t.add_argument("--spot", action="append", default=[], help="PX,PY,PZ:TX,TY,TZ:CUTOFF_DEG[:BEAM_DEG] (repeatable)")
    t.add_argument("--envmap", action="append", default=[], help="SKY.exr[:ROTATE_DEG] or a built-in map (sky, studio), masked to the "
                   "dataset's sampled cone (repeatable)")
    t.add_argument("--area", action="append", default=[], help="CENTRE:EDGE_U:EDGE_V:RADIANCE (X,Y,Z each; radiance R or R,G,B) (repeatable)")
    t.add_argument("--intensity", default="1", help="radiant intensity I (W/sr) or R,G,B; irradiance at distance d is I/d^2")
    t.add_argument("--spp", type=int_in("--spp", 1, 1 << 20), help="samples per pixel (default: the dataset's)")
    t.add_argument("--variant")
    t.add_argument("--json", action="store_true")

    i = sub.add_parser("import", help="import a real capture")
    i.add_argument("kind", choices=["diligent", "uwpsm", "lp"])
    i.add_argument("src")
    i.add_argument("-o", "--output", required=True)
    i.add_argument("--gamma", default="auto", choices=["auto", "srgb", "linear"], help="lp only: how 8/16-bit images are encoded")
    i.add_argument("--json", action="store_true")

    e = sub.add_parser("export", help="write a dataset as a dome delivers a capture (8-bit JPEGs + .lp)")
    e.add_argument("kind", choices=["lp"])
    e.add_argument("dataset")
    e.add_argument("-o", "--output", required=True, help="folder for img_NNNN.jpg and dirs.lp")
    e.add_argument("--quality", type=int_in("--quality", 1, 100), default=90, help="JPEG quality (default 90)")
    e.add_argument("--json", action="store_true")
    return p


def _main(args) -> int:
    if args.cmd == "render":
        pole = parse_vec3(args.pole, "--pole") if args.pole else None
        check_output(args.output, [args.scene])
        res = render_dataset(
            args.scene, args.output, grid=args.grid, lights=args.lights,
            size=parse_size(args.size) if args.size else None, spp=args.spp, hemisphere=args.hemisphere,
            workers=args.workers, scheduler=args.scheduler, seed=args.seed, variant=args.variant, pole=pole, half=args.half,
            defines=_defines(args.defines), window=args.window_rows,
        )
        win = f", {res['windows']} windows of {res['window_rows']} lines each" if res["windows"] > 1 else ""
        print(f"dataset: {res['path']} ({res['n_lights']} lights; rendered {res['rendered']}, kept {res['kept']}; "
              f"{res['seconds_per_light']:.3f} s per light{win})", file=sys.stderr)
    elif args.cmd == "groundtruth":
        pts = [parse_vec3(p, "--point") for p in args.point]
        spots = [parse_spot(s) for s in args.spot]
        envs = [parse_envmap(e) for e in args.envmap]
        areas = [parse_area(a, with_radiance=True) for a in args.area]
        new = render_groundtruth(args.scene, args.dataset, pts, spots, intensity=parse_intensity(args.intensity), variant=args.variant,
                                 envmaps=envs, areas=areas, spp=args.spp)
        res = {"dataset": args.dataset, "rendered": new}
        print(f"groundtruth: {len(new)} new image(s) in {args.dataset}/groundtruth", file=sys.stderr)
    elif args.cmd == "export":
        check_output(args.output, [args.dataset])
        res = export_lp(args.dataset, args.output, quality=args.quality)
        print(f"capture: {res['path']} ({res['n_lights']} JPEGs, {res['bytes']} bytes; import with "
              f"python -m pipeline import lp {os.path.join(res['path'], 'dirs.lp')})", file=sys.stderr)
    else:
        check_output(args.output, [args.src])
        if args.kind == "diligent":
            res = importers.import_diligent(args.src, args.output)
        elif args.kind == "uwpsm":
            res = importers.import_uwpsm(args.src, args.output)
        else:
            res = importers.import_lp(args.src, args.output, gamma=args.gamma)
        print(f"dataset: {res['path']} ({res['n_lights']} lights)", file=sys.stderr)
    if getattr(args, "json", False):
        print_json(res)
    return 0


def main(argv=None) -> int:
    return run_cli(build_parser(), _main, argv)
