"""``srbf bench fit``: constrained-fit throughput and memory, and Figure 18 (first-level
PSNR against k for SRBF, SH and PCA)."""
from __future__ import annotations

import os
import time

import numpy as np

from .._checks import parse_wh
from .._errors import SrbfError
from ..evaluation import reconstruct
from ..io.dataset import read_dataset
from ..metrics import PSNRAccumulator
from ..model.fitting import fit
from ..model.quadrature import dataset_weights, grid_weights
from ..model.sphere import grid_directions
from .report import PeakRSS, figure, progress, table

__all__ = ["synthetic_stack", "bench_fit", "figure18", "print_fit"]


def synthetic_stack(width: int, height: int, n_theta: int, n_phi: int, seed: int = 0):
    """A rendered-like light stack: Lambert + Blinn-Phong lobe + a cast-shadow edge per pixel.

    Returns ``images (M, H, W, 3) float32, directions (M, 3), weights (M,)``.
    """
    rng = np.random.default_rng(seed)
    d, _, _ = grid_directions(n_theta, n_phi)
    P = width * height
    n = rng.normal(size=(P, 3)).astype(np.float32)
    n[:, 2] = np.abs(n[:, 2]) + 0.5
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    edge = rng.uniform(-0.6, 0.6, P).astype(np.float32)
    albedo = rng.uniform(0.2, 0.9, (P, 3)).astype(np.float32)
    M = len(d)
    out = np.empty((M, P, 3), np.float32)
    h = d + np.array([0, 0, 1.0])
    h = (h / np.linalg.norm(h, axis=1, keepdims=True)).astype(np.float32)
    d32 = d.astype(np.float32)
    for c0 in range(0, P, 1 << 15):
        c1 = min(P, c0 + (1 << 15))
        cos = np.maximum(d32 @ n[c0:c1].T, 0)
        spec = np.maximum(h @ n[c0:c1].T, 0) ** 32
        f = (cos + spec) * (d32[:, :1] > edge[None, c0:c1])
        out[:, c0:c1, :] = f[:, :, None] * albedo[None, c0:c1, :]
    return out.reshape(M, height, width, 3), d, grid_weights(n_theta, n_phi)


def bench_fit(dataset=None, size="512x512", grid="30x40", k: int = 25, with_figure18: bool = False, plot=None) -> dict:
    """Time the constrained fit: end to end from a dataset's EXRs, or in memory on a
    synthetic stack of ``size`` and ``grid`` with both λ solvers."""
    res = {"k": k}
    if dataset:
        ds = read_dataset(dataset)
        res.update(width=ds.width, height=ds.height, n_lights=ds.n_lights, source=str(ds.path), mode="end-to-end from EXR")
        with PeakRSS() as pk:
            t = time.perf_counter()
            r = fit(ds, k=k, method="constrained")
            dt = time.perf_counter() - t
        res.update(seconds=dt, peak_rss_mb=pk.peak_mb, extra_rss_mb=pk.extra_mb, fraction_constrained=r.info["fraction_constrained"],
                   pixel_channel_fits_per_s=ds.width * ds.height * 3 / dt, solver="newton")
        if with_figure18:
            res["figure18"] = figure18(ds, plot=plot)
        return res
    W, H = parse_wh(size, "--size")
    nt, npf = parse_wh(grid, "--grid", "N_THETAxN_PHI", limit=1000)
    t = time.perf_counter()
    imgs, d, wq = synthetic_stack(W, H, nt, npf)
    gen = time.perf_counter() - t
    res.update(width=W, height=H, n_lights=len(d), mode="in memory (fit only), synthetic data", seconds_generate=gen)
    runs = []
    for solver in ("newton", "bisection"):
        with PeakRSS() as pk:
            t = time.perf_counter()
            r = fit(imgs, d, k=k, method="constrained", weights=wq, solver=solver)
            dt = time.perf_counter() - t
        runs.append({"solver": solver, "seconds": dt, "seconds_project": r.info["seconds_project"], "seconds_solve": r.info["seconds_solve"],
                     "pixel_channel_fits_per_s": W * H * 3 / dt, "peak_rss_mb": pk.peak_mb, "extra_rss_mb": pk.extra_mb,
                     "fraction_constrained": r.info["fraction_constrained"]})
    res.update(runs[0])
    res["solvers"] = runs
    res["stack_mb"] = imgs.nbytes / 2**20
    return res


def figure18(ds, ks=(9, 16, 25, 36, 49), plot=None) -> dict:
    """PSNR of the first level against k for SRBF (constrained/unconstrained), SH and PCA."""
    ks = [k for k in ks if k <= ds.n_lights]  # more maps than lights: PCA has none, the fits are underdetermined
    if not ks:
        raise SrbfError(f"{ds.path}: Figure 18 needs at least 9 lights, the dataset has {ds.n_lights}")
    imgs = ds.load_images()
    weights = dataset_weights(ds)  # the same quadrature for every fit of the figure
    rows = []
    runs = [("srbf", "constrained"), ("srbf", "unconstrained"), ("sh", "unconstrained"), ("sh", "constrained"), ("pca", "pca")]
    bar = progress(len(ks) * len(runs), "figure 18")
    for k in ks:
        row = {"k": k}
        for basis, method in runs:
            r = fit(imgs, ds.directions, basis=basis, k=k, method="constrained" if method == "pca" else method,
                    frame=ds.frame, weights=weights)
            acc = PSNRAccumulator()
            for b0 in range(0, ds.n_lights, 64):
                acc.add(imgs[b0 : b0 + 64], reconstruct(r, ds.directions[b0 : b0 + 64]))
            key = basis if method == "pca" else f"{basis}_{method}"
            row[key] = acc.psnr()
            row[key + "_hdr"] = acc.psnr_hdr()
            row[key + "_mean_w2"] = float(np.mean(r.maps.astype(np.float64) ** 2))
            bar.update(1)
        rows.append(row)
    bar.close()
    title = f"First level: {os.path.basename(str(ds.path))} ({ds.width}x{ds.height}, {ds.n_lights} lights)"
    with figure(plot, title=title, xlabel="k (number of basis functions)", ylabel="PSNR (dB, clamped)") as ax:
        if ax is not None:
            for key, lab, st in (("srbf_constrained", "SRBF constrained", "o-"), ("srbf_unconstrained", "SRBF unconstrained", "s--"),
                                 ("sh_unconstrained", "SH", "^-"), ("pca", "PCA", "d:")):
                ax.plot([r["k"] for r in rows], [r[key] for r in rows], st, label=lab)
    return {"dataset": str(ds.path), "rows": rows}


def print_fit(res) -> None:
    print(f"constrained fit, k={res['k']}, {res['width']}x{res['height']}x3 pixel-channels, {res['n_lights']} lights — {res['mode']}")
    if "solvers" in res:
        print(table(res["solvers"], ["solver", "seconds", "seconds_project", "seconds_solve", "pixel_channel_fits_per_s", "extra_rss_mb", "peak_rss_mb"],
                    {"seconds": "{:.2f}", "seconds_project": "{:.2f}", "seconds_solve": "{:.2f}", "pixel_channel_fits_per_s": "{:,.0f}",
                     "extra_rss_mb": "{:.0f}", "peak_rss_mb": "{:.0f}"}))
        print(f"(the synthetic stack itself holds {res['stack_mb']:.0f} MB; extra_rss_mb is what the fit added on top; "
              f"{100 * res['fraction_constrained']:.1f}% of pixel-channels needed lambda > 0)")
    else:
        print(f"seconds {res['seconds']:.2f}, {res['pixel_channel_fits_per_s']:,.0f} pixel-channel fits/s, peak RSS {res['peak_rss_mb']:.0f} MB "
              f"(+{res['extra_rss_mb']:.0f} MB during the fit); {100 * res['fraction_constrained']:.1f}% constrained")
    if "figure18" in res:
        rows = res["figure18"]["rows"]
        cols = ["srbf_constrained", "srbf_unconstrained", "sh_unconstrained", "sh_constrained", "pca"]
        print("\nFigure 18 (PSNR dB, clamped, of the first level):")
        print(table(rows, ["k"] + cols, {c: "{:.2f}" for c in cols}))
        print("\nFigure 13 (mean squared weight):")
        print(table(rows, ["k", "srbf_constrained_mean_w2", "srbf_unconstrained_mean_w2"],
                    {"srbf_constrained_mean_w2": "{:.4g}", "srbf_unconstrained_mean_w2": "{:.4g}"}))
