"""``srbf bench loo``: leave-one-out prediction PSNR per basis (for captured data)."""
from __future__ import annotations

from ..evaluation import leave_one_out
from ..io.dataset import read_dataset
from .report import progress, table

__all__ = ["bench_loo", "print_loo"]


def bench_loo(dataset, k: int = 25, stride: int = 1) -> dict:
    """Leave-one-out for SRBF, SH (k rounded to a square) and PCA at every ``stride``-th light."""
    ds = read_dataset(dataset)
    rows = []
    n = len(range(0, ds.n_lights, max(1, stride)))
    bar = progress(3 * n, "leave-one-out")
    for b in ("srbf", "sh", "pca"):
        kk = k if b != "sh" else int(round(k**0.5)) ** 2
        rows.append(leave_one_out(ds, b, kk, stride, progress=bar.update))
    bar.close()
    return {"dataset": str(ds.path), "n_lights": ds.n_lights, "stride": stride, "rows": rows}


def print_loo(res) -> None:
    print(f"leave-one-out on {res['dataset']} ({res['n_lights']} lights, every {res['stride']}. held out): PSNR dB of the predicted image")
    print(table(res["rows"], ["basis", "k", "method", "psnr_db", "psnr_hdr_db", "n_held_out"], {"psnr_db": "{:.2f}", "psnr_hdr_db": "{:.2f}"}))
