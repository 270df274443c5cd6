"""``srbf bench relit --per-light``: relit images against a dataset's Mitsuba ground truth
(point, spot, environment-map and area lights), SRBF beside SH and the control estimate,
from raw (first level only) maps, with a picture per light.  Without ``--per-light``,
``srbf bench relit`` is the held-out comparison of :mod:`.heldout`."""
from __future__ import annotations

import os
import tempfile

import numpy as np

from ..codec import decode, encode
from ..evaluation import control_groundtruth, eval_groundtruth, relight_groundtruth
from ..io.colour import to_srgb8
from ..io.dataset import read_dataset
from ..relight import Relighter
from .heldout import bench_heldout, print_heldout
from .report import progress, save_figure, table

__all__ = ["bench_relit", "print_relit", "run_cli"]


def _describe(g) -> str:
    if g["type"] == "envmap":
        return f"envmap {g.get('source')} turned {g.get('rotation', 0):g}°"
    if g["type"] == "area":
        return f"area {np.linalg.norm(g['edge_u']):.2f}x{np.linalg.norm(g['edge_v']):.2f} R={np.max(g['radiance']):g}"
    return g["type"]


def bench_relit(dataset, k: int = 25, plot=None, lights=None) -> dict:
    """PSNR (docs/design.md §2) of every ground-truth light relit from raw k-map SRBF and SH fits,
    and of the control estimate; ``plot``: a PNG of Mitsuba | control | SRBF | SH | error
    for the lights ``lights`` (indices; default every envmap and area light)."""
    ds = read_dataset(dataset)
    gts = ds.groundtruth()
    if not gts:
        raise FileNotFoundError(f"{ds.path}: no ground truth (render some with python -m pipeline groundtruth)")
    sh_k = int(round(k**0.5)) ** 2
    res, imgs, decs = {}, ds.load_images(), {}
    bar = progress(2, "relit")
    with tempfile.TemporaryDirectory() as td:
        for basis, kk in (("srbf", k), ("sh", sh_k)):
            f = os.path.join(td, f"{basis}.srbf")
            encode(ds, f, basis=basis, k=kk, raw=True)
            decs[basis] = decode(f)
            res[basis] = eval_groundtruth(decs[basis], ds, with_control=basis == "srbf")
            bar.update(1)
    bar.close()
    rows = []
    for a, b, g in zip(res["srbf"], res["sh"], gts):
        rows.append({"light": a["light"], "what": _describe(g), "srbf_psnr_db": a["psnr_db"], "sh_psnr_db": b["psnr_db"],
                     "control_psnr_db": a["control_psnr_db"], "srbf_mean_ratio": a["mean_ratio"], "sh_mean_ratio": b["mean_ratio"],
                     "control_mean_ratio": a["control_mean_ratio"], "energy_dropped": g.get("energy_dropped"), "spp": g.get("spp")})
    out = {"dataset": str(ds.path), "k": k, "sh_k": sh_k, "width": ds.width, "height": ds.height, "n_lights": ds.n_lights, "rows": rows}
    if plot:
        sel = [i for i, g in enumerate(gts) if g["type"] in ("envmap", "area")] if lights is None else list(lights)
        _plot(plot, ds, gts, sel, decs, imgs)
    return out


def _plot(path, ds, gts, sel, decs, imgs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rls = {b: Relighter.from_decoded(d, positions=ds.positions(), coverage=ds.coverage()) for b, d in decs.items()}
    aspect = ds.width / ds.height
    if aspect > 2:  # wide images: each light a column of five panels
        fig, axes = plt.subplots(5, len(sel), figsize=(len(sel) * 4.2, 5 * 4.2 / aspect + 1.2), squeeze=False)
        axes = axes.T
    else:
        fig, axes = plt.subplots(len(sel), 5, figsize=(5 * 2.2 * aspect, len(sel) * 2.4), squeeze=False)
    for row, i in zip(axes, sel):
        g = gts[i]
        ref = ds.load_groundtruth(g)
        ctl = control_groundtruth(ds, g, imgs)
        s, h = relight_groundtruth(rls["srbf"], ds, g), relight_groundtruth(rls["sh"], ds, g)
        for ax, im, lab in zip(row, (ref, ctl, s, h, np.abs(s - ref) * 4), ("Mitsuba", "control", "SRBF", "SH", "|SRBF - Mitsuba| x4")):
            ax.imshow(to_srgb8(im))
            ax.set_title(f"{lab}" + (f"  ({_describe(g)})" if lab == "Mitsuba" else ""), fontsize=8)
            ax.axis("off")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def print_relit(res) -> None:
    print(f"relit against Mitsuba: {res['dataset']} ({res['width']}x{res['height']}, {res['n_lights']} lights), raw maps, "
          f"SRBF k={res['k']}, SH k={res['sh_k']}; PSNR dB (clamped, docs/design.md §2) and mean relit / mean Mitsuba")
    cols = ["light", "what", "srbf_psnr_db", "sh_psnr_db", "control_psnr_db", "srbf_mean_ratio", "sh_mean_ratio", "control_mean_ratio",
            "energy_dropped", "spp"]
    print(table(res["rows"], cols, {c: "{:.2f}" for c in cols[2:5]} | {c: "{:.3f}" for c in cols[5:9]}))


def run_cli(a):
    if a.per_light:
        return bench_relit(a.dataset, a.k, a.plot), print_relit
    spreads = tuple("auto" if x == "auto" else float(x) for x in a.spreads)
    return bench_heldout(a.dataset, a.hold_out, a.bpps, a.methods, a.ks, a.epochs, a.plot, a.picture, allocations=a.allocations,
                         spreads=spreads), print_heldout
