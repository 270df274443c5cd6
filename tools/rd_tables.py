"""Markdown tables from ``srbf bench rd --json`` outputs (docs/results.md's Figure 21 tables).

    python tools/rd_tables.py docs/results/rd_*.json

prints, per dataset, the PSNR of every method at the matched rates (the benchmark's own
``matched`` rows: interpolated in log rate, never extrapolated; '-' outside a method's
sweep), our methods with bitstream v2 and, where the run had ``--allocations rd equal``,
with v1 beside them, and the lowest rate each baseline codec reached.  A run with several
``--k`` also gets a table per k (our methods at each k, interpolated the same way).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from srbf.bench.rd import interp_at  # noqa: E402

LABEL = {"srbf": "SRBF", "sh": "SH", "pca": "PCA", "jpeg": "JPEG", "jpeg2000": "JPEG 2000", "mpeg2": "MPEG-2", "h264": "H.264", "hevc": "HEVC"}


def _label(m):
    base, _, alloc = m.partition(":")
    lab = LABEL.get(base, base)
    return f"{lab} v1" if alloc == "equal" else f"{lab} v1 ({alloc})" if alloc else lab


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json", nargs="+")
    a = ap.parse_args(argv)
    for path in a.json:
        r = json.load(open(path))
        name = os.path.basename(os.path.normpath(r["dataset"]))
        methods = list(r["methods"])
        ours = [m for m in methods if m.split(":")[0] in ("srbf", "sh", "pca")]
        order = [m for m in ours if ":" not in m] + [m for m in ours if ":" in m] + [m for m in methods if m not in ours]
        k = r["k"]
        print(f"\n**{name}** ({r['width']}×{r['height']}, {r['n_lights']} lights; ours k = {k}): PSNR dB (clamped) at matched rates\n")
        print("| bpp | " + " | ".join(_label(m) for m in order) + " |")
        print("|---|" + "---|" * len(order))
        for row in r["matched"]:
            print(f"| {row['bpp']:g} | " + " | ".join("-" if row.get(m) is None else f"{row[m]:.2f}" for m in order) + " |")
        low = []
        for m in methods:
            if m in ours:
                continue
            pts = [p for p in r["methods"][m] if "bpp" in p]
            if pts:
                p = min(pts, key=lambda q: q["bpp"])
                low.append(f"{_label(m)} {p['bpp']:.3f} bpp → {p['psnr_db']:.2f} dB")
        if low:
            print("\nLowest rate reached: " + "; ".join(low) + ".")
        if isinstance(k, list) and len(k) > 1:
            cols = [(m, kk) for m in ours for kk in k]
            print("\nEach k on its own (the matched table takes the best k at each rate):\n")
            print("| bpp | " + " | ".join(f"{_label(m)} k={kk}" for m, kk in cols) + " |")
            print("|---|" + "---|" * len(cols))
            for row in r["matched"]:
                vals = [interp_at([p for p in r["methods"][m] if p.get("k") == kk], row["bpp"]) for m, kk in cols]
                print(f"| {row['bpp']:g} | " + " | ".join("-" if v is None else f"{v:.2f}" for v in vals) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
