"""``make demo``: the whole pipeline on the bundled ``ding`` scene, ending in a report.

1. render ding (128×128, the Table I 30×40 light grid, 16 spp, direct lighting);
2. render Mitsuba ground truth under a point light moving around the vessel and a spot;
3. fit and encode at 0.05 bpp (``srbf encode``);
4. relight the moving point light and the spot from the file, compare with Mitsuba;
5. the rate–distortion comparison against JPEG, JPEG 2000, MPEG-2, H.264, HEVC, SH, PCA;
6. write ``demo/report.md`` with pictures, tables and the commands that reproduce them.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import time

import numpy as np

import srbf
from srbf._cliutil import run_cli
from srbf._errors import SrbfError
from srbf.bench.rd import figure21
from srbf.bench.report import progress, save_figure, table
from srbf.bench.viewer import screenshot
from srbf.io.colour import to_srgb8
from srbf.io.exr import atomic_path, read_channels, read_rgb, write_rgb
from srbf.relight import Relighter, control_image
from srbf.web import build_bundle, export_web_files, serve, u8_round_trip

from .groundtruth import render_groundtruth
from .lights import parse_size
from .render import render_dataset

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def build_parser():
    p = argparse.ArgumentParser(prog="python -m pipeline.demo", description="Render, compress, relight and compare the ding scene.")
    p.add_argument("-o", "--output", default=os.path.join(ROOT, "demo"))
    p.add_argument("--size", default="128x128")
    p.add_argument("--grid", default="30x40")
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--bpp", type=float, default=0.05)
    p.add_argument("--frames", type=int, default=4, help="positions of the moving point light")
    p.add_argument("--verify", action="store_true",
                   help="rerun the commands listed in OUTPUT/report.json into OUTPUT/rerun and check that every figure matches")
    return p


def _strip(img):
    return to_srgb8(img)


def _save_row(path, images, labels):
    """A labelled strip of images (sRGB PNG) via matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(images)
    fig, ax = plt.subplots(1, n, figsize=(2.6 * n, 2.9))
    for a, im, lab in zip(np.atleast_1d(ax), images, labels):
        a.imshow(im)
        a.set_title(lab, fontsize=9)
        a.axis("off")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def _write_json(path, obj):
    with atomic_path(path, ".json") as tmp:
        with open(tmp, "w") as fh:
            json.dump(obj, fh, default=float)


def _main(args):
    if args.verify:
        return verify(os.path.abspath(args.output))
    out = os.path.abspath(args.output)
    os.makedirs(out, exist_ok=True)
    scene = os.path.join(ROOT, "scenes", "ding.xml")
    ds_path = os.path.join(out, "ding")
    W, H = parse_size(args.size)
    stages = progress(6, "demo", unit="stage")
    cmds = []
    t0 = time.perf_counter()

    # 1. dataset
    stages.set_postfix_str("render")
    cmds.append(f"python -m pipeline render scenes/ding.xml -o {ds_path} --grid {args.grid} --size {W}x{H} --spp {args.spp}")
    r = render_dataset(scene, ds_path, grid=args.grid, size=(W, H), spp=args.spp)
    stages.update(1)

    # 2. ground truth: a point light circling the vessel, and a spot
    stages.set_postfix_str("ground truth")
    centre = np.array([0.0, 0.0, 0.55])
    d = 2.2
    pts = []
    for t in np.linspace(0, 2 * math.pi, args.frames, endpoint=False):  # rounded as the commands print them
        pts.append(np.round(centre + d * np.array([math.cos(t + 0.6) * 0.8, math.sin(t + 0.6) * 0.8 - 0.3, 0.75]), 4))
    I = round(math.pi * d * d, 4)
    spot = {"type": "spot", "position": [0.3, -1.6, 2.4], "target": [0.0, 0.0, 0.5], "cutoff_angle": 22.0, "beam_width": 14.0}
    for p in pts:
        cmds.append(f"python -m pipeline groundtruth scenes/ding.xml {ds_path} --point={p[0]:.4f},{p[1]:.4f},{p[2]:.4f} --intensity {I:.4f}")
    cmds.append(f"python -m pipeline groundtruth scenes/ding.xml {ds_path} --spot 0.3,-1.6,2.4:0,0,0.5:22:14 --intensity {I:.4f}")
    render_groundtruth(scene, ds_path, points=pts, spots=[spot], intensity=I)
    stages.update(1)

    # 3. encode
    stages.set_postfix_str("encode")
    ds = srbf.read_dataset(ds_path)
    f = os.path.join(out, "ding.srbf")
    fraw = os.path.join(out, "ding-raw.srbf")
    cmds.append(f"srbf encode {ds_path} -o {f} --k 25 --bpp {args.bpp}")
    cmds.append(f"srbf encode {ds_path} -o {fraw} --k 25 --raw")
    fitted = srbf.fit(ds, k=25)
    srbf.encode(ds, f, bpp=args.bpp, fitted=fitted)
    srbf.encode(ds, fraw, raw=True, fitted=fitted)
    stages.update(1)

    # 4. evaluate + relight
    stages.set_postfix_str("relight")
    cmds.append(f"srbf eval {f} {ds_path} --json > {os.path.join(out, 'eval.json')}")
    cmds.append(f"srbf eval {fraw} {ds_path} --json > {os.path.join(out, 'eval-raw.json')}")
    ev = srbf.evaluate_file(f, ds)
    evraw = srbf.evaluate_file(fraw, ds)
    _write_json(os.path.join(out, "eval.json"), ev)
    _write_json(os.path.join(out, "eval-raw.json"), evraw)
    dec = srbf.decode(f)
    rl = Relighter.from_decoded(dec, positions=ds.positions(), coverage=ds.coverage())
    imgs = ds.load_images()
    gts = ds.groundtruth()
    pics = []
    i_ref = int(np.argmin(np.linalg.norm(ds.directions - np.array([0.5, -0.5, 0.7]) / np.linalg.norm([0.5, -0.5, 0.7]), axis=1)))
    rec = srbf.reconstruct(dec, ds.directions[i_ref : i_ref + 1])[0]
    _save_row(os.path.join(out, "reference.png"), [_strip(imgs[i_ref]), _strip(rec), _strip(np.abs(rec - imgs[i_ref]) * 4)],
              [f"reference #{i_ref}", f"decoded ({ev['bpp']:.3f} bpp)", "|error| x4"])
    rows = []
    byimg = {r["image"]: r for r in ev.get("groundtruth", [])}

    for j, g in enumerate(gts):
        for _ in range(2):  # the second call is timed: the first records the kernel
            if g["type"] == "point":
                img = rl.point(g["position"], g["intensity"])
            else:
                img = rl.spot(g["position"], g["target"], g["cutoff_angle"], g["beam_width"], g["intensity"])
        ms = rl.last_seconds * 1000
        write_rgb(os.path.join(out, f"relit-{j}.exr"), img)
        ref = ds.load_groundtruth(g)
        ctl = control_image(ds, g, imgs)
        name = f"relit-{j}.png"
        _save_row(os.path.join(out, name), [_strip(ref), _strip(ctl), _strip(img), _strip(np.abs(img - ref) * 4)],
                  ["Mitsuba ground truth", "control (eq. 4)", f"SRBF from {os.path.basename(f)}", "|SRBF - truth| x4"])
        pics.append(name)
        p = g["position"]
        cmds.append(f"srbf relight {f} --{'point' if g['type'] == 'point' else 'spot'}"
                    + (f"={p[0]:.4f},{p[1]:.4f},{p[2]:.4f}" if g["type"] == "point" else " 0.3,-1.6,2.4:0,0,0.5:22:14")
                    + f" --intensity {I:.4f} --positions {ds_path} -o {os.path.join(out, f'relit-{j}.exr')}")
        e = byimg[g["image"]]  # the figures `srbf eval` reports for this light
        rows.append({"light": j, "type": g["type"], "psnr_db": e["psnr_db"], "control_psnr_db": e["control_psnr_db"],
                     "mean_ratio": e["mean_ratio"], "ms": ms})
    stages.update(1)

    # the browser viewer for the coded file, and a screenshot of it in headless Chromium
    viewer = os.path.join(out, "viewer")
    cmds.append(f"srbf export-web {f} -o {viewer} --positions {ds_path}")
    web = build_bundle(dec, ds.positions(), ds.coverage(), title="ding.srbf")
    sizes = {"f16": sum(export_web_files(web, viewer).values()),
             "u8": sum(len(b) for b in build_bundle(dec, ds.positions(), ds.coverage(), maps="u8").values())}
    u8_psnr = srbf.psnr(imgs, srbf.reconstruct(u8_round_trip(dec.maps), ds.directions, dec.basis))
    g0 = next(g for g in gts if g["type"] == "point")
    view_hash = f"#light=point:{','.join(f'{x:.4f}' for x in g0['position'])}&intensity={I:.4f}"
    srv, url = serve(web)
    try:
        screenshot(url + view_hash, os.path.join(out, "viewer.png"), 1100, 640)
    finally:
        srv.shutdown()

    # 5. rate-distortion
    stages.set_postfix_str("rate-distortion")
    cmds.append(f"srbf bench rd {ds_path} --plot {os.path.join(out, 'rd.png')} --json > {os.path.join(out, 'rd.json')}")
    rd = figure21(ds, plot=os.path.join(out, "rd.png"))
    _write_json(os.path.join(out, "rd.json"), rd)
    stages.update(1)

    # 6. report
    stages.set_postfix_str("report")
    methods = list(rd["methods"])
    lines = [
        "# srbf demo report",
        "",
        f"Scene `ding` rendered at {W}x{H}, {ds.n_lights} lights ({args.grid} grid), {args.spp} spp, direct lighting, "
        f"{r['seconds_per_light']:.3f} s per light on this machine. Total demo time {time.perf_counter() - t0:.0f} s.",
        "",
        "## Compression",
        "",
        f"k = 25 SRBF maps, constrained fit: first level alone (raw float32 maps) **{evraw['psnr_db']:.2f} dB**; "
        f"coded at {ev['bpp']:.4f} bpp ({ev['file_bytes']} bytes, real file; bitstream v2, the maps in the orthonormal frame of "
        f"their basis, one quantizer step): **{ev['psnr_db']:.2f} dB** "
        f"(HDR {ev['psnr_hdr_db']:.2f} dB). PSNR as docs/design.md §2: clamped to [0, 1], over all {ds.n_lights} images.",
        "",
        "![reference | decoded | error](reference.png)",
        "",
        "## Relighting against Mitsuba",
        "",
        f"Point light circling the vessel (intensity I = π d², the reference irradiance at the centre) and a spot light; "
        f"each relit from the {args.bpp:g} bpp file with the drjit kernel, next to the paper's control image "
        "(eq. 4: per pixel, the 4 nearest reference images at that pixel's light vector).",
        "",
        "(`psnr_db`, `control_psnr_db`, `mean_ratio`: from `srbf eval`, i.e. eval.json; `ms`: the demo's own timing of a "
        "warm frame, which no rerun reproduces exactly.)",
        "",
        table(rows, ["light", "type", "psnr_db", "control_psnr_db", "mean_ratio", "ms"],
               {"psnr_db": "{:.2f}", "control_psnr_db": "{:.2f}", "mean_ratio": "{:.3f}", "ms": "{:.1f}"}),
        "",
    ]
    for p in pics:
        lines += [f"![ground truth | control | SRBF | error]({p})", ""]
    lines += [
        "## The browser viewer",
        "",
        f"`srbf export-web` wrote `viewer/` ({sizes['f16']} bytes with the maps as float16; {sizes['u8']} bytes with 8-bit "
        f"PNG planes, `--maps u8`; the .srbf file itself is {ev['file_bytes']} bytes).  The u8 planes cost "
        f"{ev['psnr_db'] - u8_psnr:.2f} dB on the reference images ({u8_psnr:.2f} against {ev['psnr_db']:.2f} dB).  Open it with "
        f"`srbf view {os.path.relpath(f, ROOT)} --positions {os.path.relpath(ds_path, ROOT)}`, or serve the folder: "
        f"`python -m http.server -d {os.path.relpath(viewer, ROOT)}` and open http://127.0.0.1:8000/index.html{view_hash}.  "
        "Screenshot from headless Chromium (software WebGL):",
        "",
        "![the viewer](viewer.png)",
        "",
        "## Rate–distortion (paper Figure 21)",
        "",
        "PSNR (dB, clamped) interpolated at matched rates from each codec's sweep (real file sizes; '-' = outside the sweep).",
        "",
        table(rd["matched"], ["bpp"] + methods, {"bpp": "{:g}", **{m: "{:.2f}" for m in methods}}),
        "",
        "![rate-distortion](rd.png)",
        "",
        "## Commands",
        "",
        "Every figure above comes from these commands (run from the repository root; the JSON files they write hold "
        "the figures). `python -m pipeline.demo --verify` reruns them into `rerun/` and compares every figure.",
        "",
        "```",
        *cmds,
        "```",
        "",
    ]
    _write_json(os.path.join(out, "report.json"), {"output": out, "commands": cmds, "lights": len(gts)})
    rep = os.path.join(out, "report.md")

    with atomic_path(rep, ".md") as tmp:
        with open(tmp, "w") as fh:
            fh.write("\n".join(lines))
    stages.update(1)
    stages.close()
    print(f"demo report: {rep}")
    print(f"viewer: srbf view {os.path.relpath(f, ROOT)} --positions {os.path.relpath(ds_path, ROOT)}   "
          f"(or python -m http.server -d {os.path.relpath(viewer, ROOT)})")
    return 0


# -- --verify ------------------------------------------------------------------------------------
def _close(a, b, tol):
    return a is None and b is None or (a is not None and b is not None and abs(a - b) <= tol)


def _compare_eval(name, a, b, checks):
    for key, tol in (("psnr_db", 0.005), ("psnr_hdr_db", 0.005), ("bpp", 5e-5), ("file_bytes", 0)):
        checks.append((f"{name} {key}", a[key], b[key], _close(a[key], b[key], tol)))
    ga = {g["image"]: g for g in a.get("groundtruth", [])}
    for g in b.get("groundtruth", []):
        h = ga.get(g["image"])
        for key, tol in (("psnr_db", 0.005), ("control_psnr_db", 0.005), ("mean_ratio", 5e-4)):
            checks.append((f"{name} {g['image']} {key}", None if h is None else h[key], g[key], h is not None and _close(h[key], g[key], tol)))


def _compare_rd(a, b, checks):
    for m, pts in a["methods"].items():
        qts = b["methods"].get(m, [])
        checks.append((f"rd {m}: points", len(pts), len(qts), len(pts) == len(qts)))
        for p, q in zip(pts, qts):
            for key, tol in (("bpp", 5e-5), ("psnr_db", 0.005), ("file_bytes", 0)):
                if key in p or key in q:
                    checks.append((f"rd {m} @{p.get('param', p.get('bpp'))} {key}", p.get(key), q.get(key), _close(p.get(key), q.get(key), tol)))
    for ra, rb in zip(a["matched"], b["matched"]):
        for m in a["methods"]:
            checks.append((f"rd matched {m} @{ra['bpp']:g}", ra[m], rb.get(m), _close(ra[m], rb.get(m), 0.005)))


def _max_diff_images(da, db):
    """Largest |a − b| over every channel of every EXR below ``da`` and its twin below ``db``;
    the number compared; the twins that are missing."""
    worst, n, missing = 0.0, 0, []
    for dirpath, _, files in os.walk(da):
        for fn in sorted(files):
            if not fn.endswith(".exr"):
                continue
            pa = os.path.join(dirpath, fn)
            pb = os.path.join(db, os.path.relpath(pa, da))
            if not os.path.exists(pb):
                missing.append(pb)
                continue
            x, y = read_channels(pa), read_channels(pb)
            if set(x) != set(y):
                missing.append(pb)
                continue
            for c in x:
                worst = max(worst, float(np.abs(np.asarray(x[c], np.float64) - np.asarray(y[c], np.float64)).max()))
            n += 1
    return worst, n, missing


def verify(out) -> int:
    """Rerun the report's commands into ``out/rerun`` and compare every figure with the report's."""
    rep = os.path.join(out, "report.json")
    if not os.path.exists(rep):
        raise SrbfError(f"{rep} not found: run `make demo` (python -m pipeline.demo) first")
    with open(rep) as fh:
        meta = json.load(fh)
    src = meta["output"]
    rerun = os.path.join(out, "rerun")
    shutil.rmtree(rerun, ignore_errors=True)
    os.makedirs(rerun)
    env = dict(os.environ)
    venv_bin = os.path.dirname(sys.executable)
    env["PATH"] = venv_bin + os.pathsep + env.get("PATH", "")
    bar = progress(len(meta["commands"]), "rerun")
    for c in meta["commands"]:
        cmd = c.replace(src, rerun)
        if cmd.startswith("python "):
            cmd = shlex.quote(sys.executable) + cmd[len("python"):]
        p = subprocess.run(["bash", "-c", "set -o pipefail; " + cmd], cwd=ROOT, env=env, capture_output=True, text=True)
        if p.returncode != 0:
            raise SrbfError(f"rerun failed ({p.returncode}): {cmd}: {p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ''}")
        bar.update(1)
    bar.close()
    checks = []
    load = lambda d, n: json.load(open(os.path.join(d, n)))  # noqa: E731
    _compare_eval("eval", load(src, "eval.json"), load(rerun, "eval.json"), checks)
    _compare_eval("eval-raw", load(src, "eval-raw.json"), load(rerun, "eval-raw.json"), checks)
    _compare_rd(load(src, "rd.json"), load(rerun, "rd.json"), checks)
    for sub in ("ding",):
        worst, n, missing = _max_diff_images(os.path.join(src, sub), os.path.join(rerun, sub))
        checks.append((f"{sub}/ EXRs ({n} files, {len(missing)} missing): max |diff|", 0.0, worst, worst <= 1e-6 and not missing))
    relit = [f"relit-{j}.exr" for j in range(meta["lights"])]
    for r in relit:
        a, b = read_rgb(os.path.join(src, r)), read_rgb(os.path.join(rerun, r))
        rel = float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-30))
        checks.append((f"{r}: max |diff| / max", 0.0, rel, rel <= 1e-5))
    for name in ("ding.srbf", "ding-raw.srbf"):
        same = open(os.path.join(src, name), "rb").read() == open(os.path.join(rerun, name), "rb").read()
        checks.append((f"{name} byte-identical", True, same, same))
    bad = [c for c in checks if not c[3]]
    print(f"{len(checks)} figures compared, {len(checks) - len(bad)} match, {len(bad)} differ (report: {out}, rerun: {rerun})")
    for name, a, b, _ in bad:
        print(f"  DIFFERS {name}: report {a}, rerun {b}")
    with atomic_path(os.path.join(out, "verify.txt"), ".txt") as tmp:
        with open(tmp, "w") as fh:
            for name, a, b, ok in checks:
                fh.write(f"{'ok' if ok else 'DIFFERS'}\t{name}\t{a}\t{b}\n")
    return 0 if not bad else 1


def main(argv=None):
    return run_cli(build_parser(), _main, argv)


if __name__ == "__main__":
    sys.exit(main())
