"""``make demo``: the whole pipeline on the bundled ``ding`` scene, ending in a report.

1. render ding (128×128, the Table I 30×40 light grid, 16 spp, direct lighting);
2. render Mitsuba ground truth under a point light moving around the vessel and a spot;
3. choose the representation by hold-out and encode at 0.05 bpp (``srbf encode --basis auto``),
   and, for the first level alone, the paper's SRBF k = 25 uncoded (``--raw``);
4. relight the moving point light and the spot from the file, compare with Mitsuba;
5. the rate–distortion comparison against JPEG, JPEG 2000, MPEG-2, H.264, HEVC, SH, PCA;
6. write ``demo/report.md`` with pictures, tables and the commands that reproduce them.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

import srbf
from srbf._checks import ordinal
from srbf._cliutil import run_cli
from srbf.bench.rd import figure21
from srbf.bench.report import progress, save_figure, table
from srbf.bench.viewer import screenshot
from srbf.codec.container import read_header
from srbf.codec.select import CANDIDATES, describe
from srbf.io.colour import to_srgb8
from srbf.io.exr import atomic_path, write_rgb
from srbf.relight import Relighter, control_image
from srbf.web import build_bundle, export_web_files, serve, u8_round_trip

from .demoverify import ROOT, verify
from .groundtruth import render_groundtruth
from .lights import parse_size
from .render import render_dataset

#: how the report names the representations
_NAMES = {"srbf": "SRBF", "sh": "SH", "hsh": "HSH", "ptm": "PTM", "pca": "PCA", "neural": "neural"}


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
    cmds.append(f"srbf encode {ds_path} -o {f} --basis auto --bpp {args.bpp}")
    cmds.append(f"srbf encode {ds_path} -o {fraw} --k 25 --raw")
    cand = progress(len(CANDIDATES), "auto (candidates)")
    try:
        enc = srbf.encode(ds, f, basis="auto", bpp=args.bpp, progress=cand.update)
    finally:
        cand.close()
    srbf.encode(ds, fraw, k=25, raw=True)
    sel = read_header(f).header["selection"]
    label = _NAMES.get(enc.basis, enc.basis)
    chosen = _label(enc.basis, enc.k)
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
                  ["Mitsuba ground truth", "control (eq. 4)", f"{label} from {os.path.basename(f)}",
                   f"|{label} - truth| x4"])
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
    rows_sel, skipped_sel = _score_rows(sel)
    lines = [
        "# srbf demo report",
        "",
        f"Scene `ding` rendered at {W}x{H}, {ds.n_lights} lights ({args.grid} grid), {args.spp} spp, direct lighting, "
        f"{r['seconds_per_light']:.3f} s per light on this machine. Total demo time {time.perf_counter() - t0:.0f} s.",
        "",
        "## Compression",
        "",
        f"`srbf encode --basis auto` chose **{chosen}**: every candidate fitted {_held(sel)}, coded at "
        f"{args.bpp:g} bpp by the real coder, decoded and scored at the lights it did not see ({sel['seconds']:.0f} s in all; "
        "PSNR dB, clamped):",
        "",
        table(rows_sel, ["candidate", "validation_psnr_db", "seconds"], {"validation_psnr_db": "{:.2f}", "seconds": "{:.1f}"}),
        "",
        " ".join(skipped_sel + ["The first candidate's seconds include reading the images and, on a fresh install, compiling "
                                "the coder (numba caches it for later runs)."]),
        "",
        _test_line(sel),
        "",
        f"The file: {chosen} coded at {ev['bpp']:.4f} bpp ({ev['file_bytes']} bytes, real file, bitstream v2): "
        f"**{ev['psnr_db']:.2f} dB** (HDR {ev['psnr_hdr_db']:.2f} dB) over all {ds.n_lights} images, PSNR as docs/design.md §2 "
        "(clamped to [0, 1]).  The paper's representation, SRBF k = 25 with the constrained fit, uncoded (raw float32 maps, the "
        f"first level alone): **{evraw['psnr_db']:.2f} dB**.",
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
        lines += [f"![ground truth | control | {label} | error]({p})", ""]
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
        "PSNR (dB, clamped) interpolated at matched rates from each codec's sweep (real file sizes; '-' = outside the sweep).  "
        "These code the paper's SRBF, SH and PCA at k = 25 (the figure's own comparison); the demo's file above "
        f"({chosen}, {ev['bpp']:.4f} bpp, {ev['psnr_db']:.2f} dB) is not one of the sweeps.  Held-out lights, where the "
        "representations differ most, are `srbf bench relit`'s (docs/results.md).",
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


def _held(sel) -> str:
    """How ``--basis auto`` held lights out (its record's ``validation``)."""
    v = sel.get("validation", {})
    return f"without every {ordinal(v['every'])} light" if "every" in v else "without each light in turn (leave-one-out)"


def _score_rows(sel) -> tuple:
    """The candidates of ``--basis auto`` (the header's selection record) as table rows,
    and the lines that say why the skipped ones were skipped."""
    rows, why = [], []
    for c in sel["scores"]:
        name = _label(c["basis"], c["k"])
        if "skipped" in c:
            why.append(f"{name} was skipped: {c['skipped']}.")
            name += " (skipped)"
        elif {"basis": c["basis"], "k": c["k"]} == sel["chosen"]:
            name += " (chosen)"
        rows.append({"candidate": name, "validation_psnr_db": c.get("psnr_db"), "seconds": c.get("seconds")})
    return rows, why


def _label(basis, k) -> str:
    return f"{_NAMES.get(basis, basis)} k = {k}"


def _test_line(sel) -> str:
    """What decided the choice (select.describe: the significance test against the best
    SRBF, the trial model's reuse; srbf/codec/select.py says why)."""
    lines = describe(sel, _label)
    if "test" not in sel:
        lines.insert(0, f"{_label(sel['chosen']['basis'], sel['chosen']['k'])} scored best at the validation lights")
    return "; ".join(lines) + "."


def main(argv=None):
    return run_cli(build_parser(), _main, argv)


if __name__ == "__main__":
    sys.exit(main())
