"""``srbf bench {fit,rd,relight}``: the measurements behind the README's tables.

Every figure printed is measured in the run that prints it.  Tables go to stdout
(or JSON with ``--json``); progress and logs to stderr.
"""
from __future__ import annotations

import json
import os
import sys
import threading
import time

import numpy as np

from ._errors import SrbfError

__all__ = ["main", "PeakRSS", "synthetic_stack"]


class PeakRSS:
    """Samples this process's resident set size in a thread; ``peak_mb`` after ``with``."""

    def __init__(self, interval: float = 0.005):
        self.interval = interval
        self.peak = 0
        self._stop = threading.Event()

    def _rss(self) -> int:
        try:
            import psutil

            return psutil.Process().memory_info().rss
        except Exception:  # pragma: no cover
            import resource

            return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024

    def __enter__(self):
        self.base = self._rss()
        self.peak = self.base
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, self._rss())
            time.sleep(self.interval)

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        self.peak = max(self.peak, self._rss())
        return False

    @property
    def peak_mb(self) -> float:
        return self.peak / 2**20

    @property
    def extra_mb(self) -> float:
        return (self.peak - self.base) / 2**20


def _table(rows, cols, fmt=None) -> str:
    fmt = fmt or {}
    cells = [[(fmt.get(c, "{}").format(r[c]) if r.get(c) is not None else "-") for c in cols] for r in rows]
    w = [max(len(c), *(len(x[i]) for x in cells)) if cells else len(c) for i, c in enumerate(cols)]
    out = ["| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(cols)) + " |", "|" + "|".join("-" * (x + 2) for x in w) + "|"]
    out += ["| " + " | ".join(x[i].ljust(w[i]) for i in range(len(cols))) + " |" for x in cells]
    return "\n".join(out)


def synthetic_stack(width: int, height: int, n_theta: int, n_phi: int, seed: int = 0):
    """A rendered-like light stack: Lambert + Blinn-Phong lobe + a cast-shadow edge per pixel.

    Returns ``images (M, H, W, 3) float32, directions (M, 3), weights (M,)``.
    """
    from .quadrature import grid_weights
    from .sphere import grid_directions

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


def bench_fit(a) -> dict:
    from .fit import fit

    res = {"k": a.k}
    if a.dataset:
        from .dataset import read_dataset

        ds = read_dataset(a.dataset)
        res.update(width=ds.width, height=ds.height, n_lights=ds.n_lights, source=str(ds.path), mode="end-to-end from EXR")
        with PeakRSS() as pk:
            t = time.perf_counter()
            r = fit(ds, k=a.k, method="constrained")
            dt = time.perf_counter() - t
        res.update(seconds=dt, peak_rss_mb=pk.peak_mb, extra_rss_mb=pk.extra_mb, fraction_constrained=r.info["fraction_constrained"],
                   pixel_channel_fits_per_s=ds.width * ds.height * 3 / dt, solver="newton")
        if a.figure18:
            res["figure18"] = figure18(ds, plot=a.plot)
        return res
    from ._cliutil import parse_wh

    W, H = parse_wh(a.size, "--size")
    from ._cliutil import parse_grid

    nt, npf = parse_grid(a.grid)
    t = time.perf_counter()
    imgs, d, wq = synthetic_stack(W, H, nt, npf)
    gen = time.perf_counter() - t
    res.update(width=W, height=H, n_lights=len(d), mode="in memory (fit only), synthetic data", seconds_generate=gen)
    runs = []
    for solver in ("newton", "bisection"):
        with PeakRSS() as pk:
            t = time.perf_counter()
            r = fit(imgs, d, k=a.k, method="constrained", weights=wq, solver=solver)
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
    from .fit import evaluate, fit
    from .metrics import PSNRAccumulator

    from tqdm import tqdm

    from .quadrature import dataset_weights

    imgs = ds.load_images()
    weights = dataset_weights(ds)  # the same quadrature for every fit of the figure
    rows = []
    runs = [("srbf", "constrained"), ("srbf", "unconstrained"), ("sh", "unconstrained"), ("sh", "constrained"), ("pca", "pca")]
    bar = tqdm(total=len(ks) * len(runs), desc="figure 18", file=sys.stderr, disable=None)
    for k in ks:
        row = {"k": k}
        for basis, method in runs:
            r = fit(imgs, ds.directions, basis=basis, k=k, method="constrained" if method == "pca" else method,
                    frame=ds.frame, weights=weights)
            acc = PSNRAccumulator()
            for b0 in range(0, ds.n_lights, 64):
                acc.add(evaluate(r.maps, r.basis, ds.directions[b0 : b0 + 64]), imgs[b0 : b0 + 64])
            key = basis if method == "pca" else f"{basis}_{method}"
            row[key] = acc.psnr()
            row[key + "_hdr"] = acc.psnr_hdr()
            row[key + "_mean_w2"] = float(np.mean(r.maps.astype(np.float64) ** 2))
            bar.update(1)
        rows.append(row)
    bar.close()
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for key, lab, st in (("srbf_constrained", "SRBF constrained", "o-"), ("srbf_unconstrained", "SRBF unconstrained", "s--"),
                             ("sh_unconstrained", "SH", "^-"), ("pca", "PCA", "d:")):
            ax.plot([r["k"] for r in rows], [r[key] for r in rows], st, label=lab)
        ax.set_xlabel("k (number of basis functions)")
        ax.set_ylabel("PSNR (dB, clamped)")
        ax.set_title(f"First level: {os.path.basename(str(ds.path))} ({ds.width}x{ds.height}, {ds.n_lights} lights)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(plot, dpi=110)
    return {"dataset": str(ds.path), "rows": rows}


def _print_fit(res):
    print(f"constrained fit, k={res['k']}, {res['width']}x{res['height']}x3 pixel-channels, {res['n_lights']} lights — {res['mode']}")
    if "solvers" in res:
        print(_table(res["solvers"], ["solver", "seconds", "seconds_project", "seconds_solve", "pixel_channel_fits_per_s", "extra_rss_mb", "peak_rss_mb"],
                     {"seconds": "{:.2f}", "seconds_project": "{:.2f}", "seconds_solve": "{:.2f}", "pixel_channel_fits_per_s": "{:,.0f}",
                      "extra_rss_mb": "{:.0f}", "peak_rss_mb": "{:.0f}"}))
        print(f"(the synthetic stack itself holds {res['stack_mb']:.0f} MB; extra_rss_mb is what the fit added on top; "
              f"{100 * res['fraction_constrained']:.1f}% of pixel-channels needed lambda > 0)")
    else:
        print(f"seconds {res['seconds']:.2f}, {res['pixel_channel_fits_per_s']:,.0f} pixel-channel fits/s, peak RSS {res['peak_rss_mb']:.0f} MB "
              f"(+{res['extra_rss_mb']:.0f} MB during the fit); {100 * res['fraction_constrained']:.1f}% constrained")
    if "figure18" in res:
        rows = res["figure18"]["rows"]
        print("\nFigure 18 (PSNR dB, clamped, of the first level):")
        print(_table(rows, ["k", "srbf_constrained", "srbf_unconstrained", "sh_unconstrained", "sh_constrained", "pca"], {c: "{:.2f}" for c in
                     ["srbf_constrained", "srbf_unconstrained", "sh_unconstrained", "sh_constrained", "pca"]}))
        print("\nFigure 13 (mean squared weight):")
        print(_table(rows, ["k", "srbf_constrained_mean_w2", "srbf_unconstrained_mean_w2"], {"srbf_constrained_mean_w2": "{:.4g}", "srbf_unconstrained_mean_w2": "{:.4g}"}))


def main(a) -> int:
    if a.bench == "fit":
        res = bench_fit(a)
        if a.json:
            print(json.dumps(res))
        else:
            _print_fit(res)
        return 0
    if a.bench == "rd":
        from .bench_rd import main as rd

        return rd(a)
    if a.bench == "relight":
        from .bench_relight import main as rl

        return rl(a)
    if a.bench == "loo":
        from tqdm import tqdm

        from .dataset import read_dataset
        from .evaluation import leave_one_out

        ds = read_dataset(a.dataset)
        rows = []
        n = len(range(0, ds.n_lights, max(1, a.stride)))
        bar = tqdm(total=3 * n, desc="leave-one-out", file=sys.stderr, disable=None)
        for b in ("srbf", "sh", "pca"):
            kk = a.k if b != "sh" else int(round(a.k**0.5)) ** 2
            rows.append(leave_one_out(ds, b, kk, a.stride, progress=bar.update))
        bar.close()
        res = {"dataset": str(ds.path), "n_lights": ds.n_lights, "rows": rows}
        if a.json:
            print(json.dumps(res))
        else:
            print(f"leave-one-out on {ds.path} ({ds.n_lights} lights, every {a.stride}. held out): PSNR dB of the predicted image")
            print(_table(rows, ["basis", "k", "method", "psnr_db", "psnr_hdr_db", "n_held_out"], {"psnr_db": "{:.2f}", "psnr_hdr_db": "{:.2f}"}))
        return 0
    if a.bench == "decode":
        from .bench_rd import bench_decode

        return bench_decode(a)
    raise SrbfError(f"unknown benchmark {a.bench!r}")
