"""``srbf bench rd``: rate–distortion, the paper's Figure 20 (constraint × allocation)
and Figure 21 (every codec on one dataset)."""
from __future__ import annotations

import math
import os
import tempfile
import time

import numpy as np

from .._errors import SrbfError
from ..codec import encode
from ..evaluation import score_file
from ..io.dataset import read_dataset
from ..metrics import bits_per_pixel
from ..model.fitting import fit
from .baselines import METHODS, OURS, codec_for
from .report import figure, progress, table

__all__ = ["figure20", "figure21", "run_method", "print_figure20", "print_figure21", "DEFAULT_BPPS", "DEFAULT_BPPS_20"]

DEFAULT_BPPS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3)
DEFAULT_BPPS_20 = (0.01, 0.02, 0.05, 0.1, 0.2)


def figure20(ds, k: int = 25, bpps=DEFAULT_BPPS_20, plot=None, show_progress=True) -> dict:
    """PSNR vs overall bit rate for constrained/unconstrained maps × equal/variance allocation
    (the paper's, bitstream v1) and, beside them, bitstream v2's rate–distortion allocation."""
    imgs = ds.load_images()
    fits = {m: fit(ds, k=k, method=m) for m in ("constrained", "unconstrained")}
    rows = []
    raw = {}
    with tempfile.TemporaryDirectory() as td:
        for m, r in fits.items():
            p = os.path.join(td, f"raw-{m}.srbf")
            encode(ds, p, raw=True, fitted=r)
            raw[m] = score_file(p, ds, images=imgs)[1].psnr()
        bar = progress(len(bpps) * 6, "figure 20", show_progress)
        for bpp in bpps:
            row = {"bpp": bpp}
            for m, r in fits.items():
                for alloc in ("equal", "variance", "rd"):
                    p = os.path.join(td, f"{m}-{alloc}.srbf")
                    try:
                        info = encode(ds, p, bpp=bpp, fitted=r, allocation=alloc)
                        row[f"{m}_{alloc}"] = score_file(p, ds, images=imgs)[1].psnr()
                        row[f"{m}_{alloc}_bpp"] = info.bpp
                    except SrbfError as e:  # a rate below the header's own size
                        row[f"{m}_{alloc}"] = None
                        row[f"{m}_{alloc}_error"] = str(e)
                    bar.update(1)
            rows.append(row)
        bar.close()
    out = {"dataset": str(ds.path), "k": k, "width": ds.width, "height": ds.height, "n_lights": ds.n_lights,
           "raw_psnr_db": raw, "rows": rows}
    with figure(plot, title=f"Figure 20: {os.path.basename(str(ds.path))}, k={k} SRBF", xlabel="overall bit rate (bpp, real file size)",
                ylabel="PSNR (dB, clamped)", logx=True, legend={"fontsize": 8}) as ax:
        if ax is not None:
            for key, lab, st in (("constrained_equal", "constrained, equal rate", "o-"), ("constrained_variance", "constrained, variance alloc.", "o--"),
                                 ("unconstrained_equal", "unconstrained, equal rate", "s-"),
                                 ("unconstrained_variance", "unconstrained, variance alloc.", "s--"),
                                 ("constrained_rd", "constrained, v2 (rd)", "^-"), ("unconstrained_rd", "unconstrained, v2 (rd)", "v-")):
                ok = [r for r in rows if r.get(key) is not None]
                ax.plot([r[key + "_bpp"] for r in ok], [r[key] for r in ok], st, label=lab)
            for m, v in raw.items():
                ax.axhline(v, ls=":", lw=0.8, color="k" if m == "constrained" else "gray")
    return out


def run_method(ds, imgs, method, bpps=DEFAULT_BPPS, fitted=None, show=None, allocation=None) -> list:
    """Points ``[{bpp, psnr_db, psnr_hdr_db, file_bytes, param}]`` of one method (``fitted``:
    the FitResult for srbf/sh/pca; ``allocation``: theirs, default 'rd'; ``show``: called with 1 per point)."""
    M, H, W = imgs.shape[:3]
    codec = codec_for(method, fitted, allocation=allocation or "rd")
    params = codec.params(bpps)
    extra = list(codec.extend)
    rows = []
    with tempfile.TemporaryDirectory() as td:
        i = 0
        while i < len(params):
            q = params[i]
            i += 1
            t = time.perf_counter()
            try:
                size, acc = codec.code(ds, imgs, q, td)
            except SrbfError as e:
                rows.append({"param": q, "error": str(e)})
                continue
            rows.append({"param": q, "bpp": bits_per_pixel(size, M, W, H), "psnr_db": acc.psnr(), "psnr_hdr_db": acc.psnr_hdr(),
                         "file_bytes": int(size), "seconds": time.perf_counter() - t})
            if show:
                show(1)
            if i == len(params) and extra and max(r.get("bpp", 0.0) for r in rows) < max(bpps):
                params.append(extra.pop(0))
    return rows


def interp_at(points, bpp):
    """PSNR at ``bpp`` interpolated in log rate between a method's points (None outside its sweep)."""
    pts = sorted((p["bpp"], p["psnr_db"]) for p in points if "bpp" in p)
    if len(pts) < 1:
        return None
    xs = np.log([p[0] for p in pts])
    ys = np.array([p[1] for p in pts])
    x = math.log(bpp)
    tol = math.log(1.03)  # rate control lands within 3 % of a target: such a point counts as at the target
    if x < xs[0] - tol or x > xs[-1] + tol:
        return None  # never extrapolate further
    x = min(max(x, xs[0]), xs[-1])
    return float(np.interp(x, xs, ys))


def _k_for(basis, k, n_lights):
    return min(k, n_lights) if basis == "pca" else (int(round(k**0.5)) ** 2 if basis == "sh" else k)


def figure21(ds, bpps=None, k=25, plot=None, methods=None, show_progress=True, allocations=("rd",)) -> dict:
    """All methods on one dataset: the rate sweeps and PSNR interpolated at matched rates.

    ``k`` may be a list: SRBF, SH and PCA are then swept at every k (each point carries its
    ``k``), and the matched table takes, at each rate, the best k for that rate (``matched_k``
    says which) — the operating curve of a user who picks k for the rate.
    ``allocations``: ours are coded with each, from the same fit ('rd': bitstream v2, the
    default; 'equal'/'variance': v1, reported as ``srbf:equal`` …)."""
    bpps = tuple(bpps) if bpps else DEFAULT_BPPS
    ks = [int(k)] if np.isscalar(k) else [int(x) for x in k]
    if not ks or min(ks) < 1:
        raise SrbfError("k must be at least 1")
    methods = list(methods) if methods else list(METHODS)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise SrbfError(f"unknown method(s) {', '.join(bad)}; choose from {', '.join(METHODS)}")
    imgs = ds.load_images()
    allocations = tuple(allocations)
    runs = {m: sorted({_k_for(m, kk, ds.n_lights) for kk in ks}) if m in OURS else [None] for m in methods}
    n = sum(len(runs[m]) * len(codec_for(m).params(bpps)) * (len(allocations) if m in OURS else 1) for m in methods)
    bar = progress(n, "figure 21", show_progress)
    res = {"dataset": str(ds.path), "width": ds.width, "height": ds.height, "n_lights": ds.n_lights,
           "k": ks[0] if len(ks) == 1 else ks, "methods": {}}
    keys = []  # (result key, method, allocation)
    for m in methods:
        pts = {a: [] for a in (allocations if m in OURS else (None,))}
        for kb in runs[m]:
            # SH constrained too: unconstrained SH weights blow up on hemisphere data
            fitted = fit(ds, basis=m, k=kb, method="constrained") if m in OURS else None
            for a in pts:
                rows = run_method(ds, imgs, m, bpps, fitted, show=bar.update, allocation=a)
                if m in OURS:
                    for r in rows:
                        r["k"] = kb
                pts[a] += rows
            del fitted
        for a, p in pts.items():
            key = m if a in (None, "rd") else f"{m}:{a}"
            res["methods"][key] = p
            keys.append((key, m, a))
    res["allocations"] = list(allocations)
    bar.close()

    def best(key, m, b):
        if m not in OURS:
            return interp_at(res["methods"][key], b), None
        cand = [(interp_at([p for p in res["methods"][key] if p.get("k") == kb], b), kb) for kb in runs[m]]
        cand = [c for c in cand if c[0] is not None]
        return max(cand) if cand else (None, None)

    res["matched"], res["matched_k"] = [], []
    for b in bpps:
        got = {key: best(key, m, b) for key, m, _ in keys}
        res["matched"].append({"bpp": b, **{key: got[key][0] for key, _, _ in keys}})
        res["matched_k"].append({"bpp": b, **{key: got[key][1] for key, m, _ in keys if m in OURS}})
    title = f"Figure 21: {os.path.basename(str(ds.path))} ({ds.width}x{ds.height}, {ds.n_lights} lights)"
    with figure(plot, size=(7, 4.5), title=title, xlabel="overall bit rate (bpp, real file sizes)", ylabel="PSNR (dB, clamped, linear)",
                logx=True, legend={"fontsize": 8, "ncol": 2}) as ax:
        if ax is not None:
            for key, m, a in keys:
                for kb in runs[m]:
                    pts = sorted((p["bpp"], p["psnr_db"]) for p in res["methods"][key] if "bpp" in p and p.get("k") == kb)
                    if pts:
                        lab = key if kb is None or len(runs[m]) == 1 else f"{key} k={kb}"
                        ax.plot([p[0] for p in pts], [p[1] for p in pts], (".--" if m not in OURS else "o-" if a == "rd" else "x:"), label=lab)
            ax.set_xlim(0.005, 1.0)
    return res


def print_figure20(res) -> None:
    print(f"Figure 20: {res['dataset']} ({res['width']}x{res['height']}, {res['n_lights']} lights), SRBF k={res['k']}; PSNR dB (clamped)")
    print(f"first level alone (raw float32 maps): constrained {res['raw_psnr_db']['constrained']:.2f}, "
          f"unconstrained {res['raw_psnr_db']['unconstrained']:.2f}")
    cols = ["bpp", "constrained_equal", "constrained_variance", "unconstrained_equal", "unconstrained_variance", "constrained_rd",
            "unconstrained_rd"]
    print(table(res["rows"], cols, {c: "{:.2f}" for c in cols[1:]} | {"bpp": "{:g}"}))


def print_figure21(res) -> None:
    methods = list(res["methods"])
    print(f"Figure 21: {res['dataset']} ({res['width']}x{res['height']}, {res['n_lights']} lights), k={res['k']}; "
          "PSNR dB (clamped), interpolated at matched rates ('-': that rate is outside the method's sweep)")
    print(table(res["matched"], ["bpp"] + methods, {"bpp": "{:g}", **{m: "{:.2f}" for m in methods}}))
    if not np.isscalar(res["k"]) and res.get("matched_k"):
        ours = [m for m in methods if m.split(":")[0] in OURS]
        print("the k that gave each of those figures (best of k=" + ", ".join(map(str, res["k"])) + " at that rate):")
        print(table(res["matched_k"], ["bpp"] + ours, {"bpp": "{:g}"}))


def run_cli(a):
    """``srbf bench rd``: ``(result, printer)``."""
    ds = read_dataset(a.dataset)
    if a.figure == 20:
        if len(a.k) != 1:
            raise SrbfError("--figure 20 takes one --k")
        return figure20(ds, k=a.k[0], bpps=tuple(a.bpps) if a.bpps else DEFAULT_BPPS_20, plot=a.plot), print_figure20
    return figure21(ds, bpps=a.bpps, k=a.k[0] if len(a.k) == 1 else a.k, plot=a.plot, methods=a.methods,
                    allocations=a.allocations), print_figure21
