"""Markdown tables from ``srbf bench relit --json`` outputs (docs/results.md's held-out tables).

    python tools/relit_tables.py docs/results/relit_*.json

prints, for the rate ``--bpp`` (default 0.05), one table of held-out PSNR / SSIM with a
column per dataset, one of ground-truth PSNR where datasets have it, and then each
dataset's full table (every method at every target rate).  Figures are interpolated in
log rate between each method's measured points (never extrapolated), as the benchmark's
own ``matched`` rows are.  *Italics*: the method's files stop short of that rate (their
coder has nothing left to spend it on); the cell gives its largest measured point.
"""
from __future__ import annotations

import argparse
import json
import os

LABEL = {"srbf": "SRBF", "sh": "SH", "pca": "PCA", "ptm": "PTM", "hsh": "HSH", "neural": "neural (NeuralRTI-style)", "jpeg": "JPEG + interp.",
         "jpeg2000": "JPEG 2000 + interp.", "mpeg2": "MPEG-2 + interp.", "h264": "H.264 + interp.", "hevc": "HEVC + interp."}


def _label(m):
    """``srbf`` → SRBF; ``srbf:equal`` (ours with bitstream v1's allocation) → SRBF, v1 (equal)."""
    base, _, alloc = m.partition(":")
    lab = LABEL.get(base, base)
    return f"{lab}, v1 ({alloc})" if alloc else lab


def _name(r):
    return os.path.basename(os.path.normpath(r["dataset"]))


def _cell(row, m, key=""):
    v = row.get(m + key)
    return "–" if v is None else f"{v:.2f}"


def _top(r, m):
    """A method's measured point of the highest rate (None without points)."""
    pts = [p for p in r["methods"].get(m, []) if "bpp" in p]
    return max(pts, key=lambda p: p["bpp"]) if pts else None


def _at(r, bpp):
    return next((x for x in r["matched"] if abs(x["bpp"] - bpp) < 1e-12), None)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json", nargs="+")
    ap.add_argument("--bpp", type=float, default=0.05)
    a = ap.parse_args(argv)
    res = [json.load(open(p)) for p in a.json]
    methods = []
    for r in res:
        methods += [m for m in r["methods"] if m not in methods]
    names = [_name(r) for r in res]
    print(f"Held-out lights at {a.bpp:g} bpp: PSNR dB (clamped) / SSIM\n")
    print("| method | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for m in methods:
        cells = []
        for r in res:
            row = _at(r, a.bpp)
            top = _top(r, m)
            if row is not None and row.get(m) is not None:
                cells.append(f"{row[m]:.2f} / {row[m + '_ssim']:.3f}")
            elif top is not None and top["bpp"] < a.bpp:
                cells.append(f"*{top['psnr_db']:.2f} / {top['ssim']:.3f} at {top['bpp']:.3f}*")
            else:
                cells.append("–")
        print(f"| {_label(m)} | " + " | ".join(cells) + " |")
    gt = [r for r in res if r.get("groundtruth")]
    if gt:
        print(f"\nMitsuba point and spot ground truth at {a.bpp:g} bpp: PSNR dB (clamped)\n")
        print("| method | " + " | ".join(_name(r) for r in gt) + " |")
        print("|---|" + "---|" * len(gt))
        for m in methods:
            cells = []
            for r in gt:
                top, row = _top(r, m), _at(r, a.bpp) or {}
                if row.get(m + "_gt") is None and top is not None and top["bpp"] < a.bpp:
                    cells.append(f"*{top['gt_psnr_db']:.2f} at {top['bpp']:.3f}*")
                else:
                    cells.append(_cell(row, m, "_gt"))
            print(f"| {_label(m)} | " + " | ".join(cells) + " |")
    for r in res:
        h = r["held_out"]
        print(f"\n**{_name(r)}** ({r['width']}×{r['height']}, files from {h['kept']} of {r['n_lights']} lights, "
              f"{h['n']} held out): held-out PSNR dB by target rate" + ("; ground truth in brackets" if r.get("groundtruth") else "") + "\n")
        bpps = [x["bpp"] for x in r["matched"]]
        print("| method | " + " | ".join(f"{b:g} bpp" for b in bpps) + " | configuration (ours, per rate) |")
        print("|---|" + "---|" * (len(bpps) + 1))
        for m in r["methods"]:
            cells = []
            top = _top(r, m)
            for row in r["matched"]:
                c = _cell(row, m)
                if r.get("groundtruth") and row.get(m + "_gt") is not None:
                    c += f" ({row[m + '_gt']:.2f})"
                if row.get(m) is None and top is not None and top["bpp"] < row["bpp"]:
                    c = f"*{top['psnr_db']:.2f} at {top['bpp']:.3f}*"  # the file cannot spend this rate: its largest point
                cells.append(c)
            conf = ", ".join(str(p.get("config", "")).split(" ", 1)[-1] for p in r["methods"][m]) if "config" in (r["methods"][m] or [{}])[0] else ""
            print(f"| {_label(m)} | " + " | ".join(cells) + f" | {conf} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
