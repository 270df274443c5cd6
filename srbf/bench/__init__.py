"""``srbf bench {fit,rd,relit,relight,loo,codec,viewer}``: the measurements behind the README's tables.

Every figure printed is measured in the run that prints it.  Tables go to stdout (or
JSON with ``--json``); progress and logs to stderr.  The benchmarks need the
``srbf[bench]`` extra (PyAV, Pillow, matplotlib, psutil, tqdm, Playwright); each subcommand's
module is imported when it runs, so the core command line works without the extra.

Modules: :mod:`.report` (tables, memory, plots), :mod:`.fit`, :mod:`.rd` with
:mod:`.baselines` (one class per codec), :mod:`.relight`, :mod:`.relit`, :mod:`.codec`, :mod:`.loo`, :mod:`.viewer`.
"""
from __future__ import annotations

import argparse
import importlib
import os

from .._checks import check_output
from .._cliutil import int_in, positive_float, print_json
from .._errors import SrbfError

__all__ = ["add_parser", "main"]


def _spread(v: str):
    if v == "auto":
        return v
    try:
        f = float(v)
    except ValueError:
        f = float("nan")
    if not (0.1 <= f <= 4.0):
        raise argparse.ArgumentTypeError(f"spread scale must be 'auto' or a number in [0.1, 4], got {v!r}")
    return v


def add_parser(sub) -> None:
    """Add the ``bench`` subcommand and its benchmarks to an argparse subparsers object."""
    b = sub.add_parser("bench", help="benchmarks behind the README's tables")
    bs = b.add_subparsers(dest="bench", required=True)
    k = int_in("--k", 1, 1024)
    bf = bs.add_parser("fit", help="constrained-fit throughput and memory; Figure 18 with a dataset")
    bf.add_argument("dataset", nargs="?")
    bf.add_argument("--size", default="512x512")
    bf.add_argument("--grid", default="30x40")
    bf.add_argument("--k", type=k, default=25)
    bf.add_argument("--figure18", action="store_true", help="also PSNR vs k for SRBF/SH/PCA (needs a dataset)")
    bf.add_argument("--plot", help="PNG path for the Figure 18 plot")
    bf.add_argument("--json", action="store_true")
    br = bs.add_parser("rd", help="rate-distortion: Figure 21 (all codecs, default) or Figure 20 (constraint x allocation)")
    br.add_argument("dataset")
    br.add_argument("--figure", type=int, default=21, choices=[20, 21])
    br.add_argument("--bpps", type=positive_float, nargs="+", help="target bit rates")
    br.add_argument("--k", type=k, nargs="+", default=[25],
                    help="maps (Figure 21: several k sweep SRBF/SH/PCA at each and match each rate with its best k)")
    br.add_argument("--methods", nargs="+", help="subset of methods (Figure 21)")
    br.add_argument("--allocations", nargs="+", default=["rd"], choices=["rd", "equal", "variance"],
                    help="Figure 21: code srbf/sh/pca with each (rd: bitstream v2, default; equal, variance: v1), reported as METHOD:ALLOC")
    br.add_argument("--plot", help="PNG path for the plot")
    br.add_argument("--json", action="store_true")
    bl = bs.add_parser("relight", help="frames per second of the relighting kernels against the bandwidth bound")
    bl.add_argument("--size", default="1024x256")
    bl.add_argument("--ks", type=k, nargs="+")
    bl.add_argument("--dtypes", nargs="+", default=["float32", "float16"], choices=["float32", "float16"])
    bl.add_argument("--modes", nargs="+", choices=["poly", "table", "table+cull", "exact"], help="SRBF evaluation modes (default poly)")
    bl.add_argument("--light", default="point", choices=["point", "directional", "env"], help="env: the sky map turned by 10° per frame")
    bl.add_argument("--frames", type=int_in("--frames", 1, 100000), default=30)
    bl.add_argument("--repeats", type=int_in("--repeats", 1, 1000), default=3, help="timings per configuration; the best is reported")
    bl.add_argument("--steps", action="store_true", help="what each step of the SRBF kernel gains (k from --ks, default 25)")
    bl.add_argument("--json", action="store_true")
    bt = bs.add_parser("relit", help="relighting quality at held-out lights and against Mitsuba ground truth, every method at "
                                     "matched file sizes (--per-light: raw SRBF/SH/control per ground-truth light)")
    bt.add_argument("dataset")
    bt.add_argument("--hold-out", type=int_in("--hold-out", 2, 1 << 20), default=8, metavar="N", help="hold out every N-th light (default 8)")
    bt.add_argument("--bpps", type=positive_float, nargs="+", help="target bit rates (default 0.01 0.03 0.05 0.1 0.3)")
    bt.add_argument("--methods", nargs="+", help="srbf sh pca ptm hsh neural jpeg jpeg2000 mpeg2 h264 hevc (default all but mpeg2)")
    bt.add_argument("--ks", type=k, nargs="+", default=[25, 49, 81], help="SRBF k to try")
    bt.add_argument("--spreads", nargs="+", default=["auto", "1"], type=_spread,
                    help="SRBF spread scales to try at each k: 'auto' (the hold-out search on the kept lights) and numbers in [0.1, 4] "
                         "(default: auto 1, the paper's)")
    bt.add_argument("--allocations", nargs="+", default=["rd"], choices=["rd", "equal", "variance"],
                    help="code ours with each (rd: bitstream v2, default; equal, variance: v1); the others are reported as METHOD:ALLOC")
    bt.add_argument("--epochs", type=int_in("--epochs", 1, 100000), default=None, help="neural: training epochs (default: srbf encode's)")
    bt.add_argument("--picture", help="PNG: one held-out light, reference | SRBF | best RTI basis | neural | HEVC + interpolation, with error maps")
    bt.add_argument("--per-light", action="store_true", help="the ground-truth report per light (raw maps, --k) instead")
    bt.add_argument("--k", type=k, default=25, help="--per-light: SRBF k")
    bt.add_argument("--plot", help="PNG: PSNR against rate (--per-light: Mitsuba | control | SRBF | SH | error per envmap and area light)")
    bt.add_argument("--json", action="store_true")
    bo = bs.add_parser("loo", help="leave-one-out prediction PSNR per basis (for captured data)")
    bo.add_argument("dataset")
    bo.add_argument("--k", type=k, default=25)
    bo.add_argument("--stride", type=int_in("--stride", 1, 100000), default=1, help="hold out every N-th light")
    bo.add_argument("--json", action="store_true")
    bv = bs.add_parser("viewer", help="frames per second of the browser viewer in headless Chromium (software WebGL without a GPU)")
    bv.add_argument("--size", default="1024x256")
    bv.add_argument("--ks", type=k, nargs="+")
    bv.add_argument("--frames", type=int_in("--frames", 1, 100000), default=30)
    bv.add_argument("--gpu", action="store_true", help="Chromium's hardware GL instead of SwiftShader")
    bv.add_argument("--json", action="store_true")
    bd = bs.add_parser("codec", aliases=["decode"],
                       help="the map codec (bitstreams v1 and v2) next to OpenJPEG, JPEG XL and OpenEXR DWAB at the same size: bytes, "
                            "speed, map SNR, relit quality (synthetic 25 maps of 512x512 at 0.05 bpp; FILE: also that file's maps; "
                            "--sizes: scaling)")
    bd.add_argument("file", nargs="?", help="a dataset (its SRBF maps, fitted without every --hold-out-th light, scored there) or a "
                                            ".srbf file (its maps re-coded at its rate)")
    bd.add_argument("--bpp", type=positive_float, default=0.05)
    bd.add_argument("--k", type=k, default=25, help="dataset: SRBF maps to fit (default 25)")
    bd.add_argument("--hold-out", type=int_in("--hold-out", 2, 1 << 20), default=8, metavar="N", help="dataset: hold out every N-th light (default 8)")
    bd.add_argument("--ours-only", action="store_true", help="only bitstreams v1 and v2 (no OpenJPEG / JPEG XL / DWAB)")
    bd.add_argument("--sizes", type=int_in("--sizes", 64, 8192), nargs="+", help="map sizes for the scaling table, e.g. 512 1024 2048")
    bd.add_argument("--repeats", type=int_in("--repeats", 1, 100), default=3)
    bd.add_argument("--json", action="store_true")


def _run(a):
    """``(result, printer)`` of the benchmark ``a.bench``."""
    name = "codec" if a.bench == "decode" else a.bench
    mod = importlib.import_module(f".{name}", __name__)  # imported on use: the [bench] extra
    if a.bench == "fit":
        return mod.bench_fit(a.dataset, a.size, a.grid, a.k, a.figure18, a.plot), mod.print_fit
    if a.bench == "rd":
        return mod.run_cli(a)
    if a.bench in ("relight", "viewer", "relit"):
        return mod.run_cli(a)
    if a.bench == "loo":
        return mod.bench_loo(a.dataset, a.k, a.stride), mod.print_loo
    return mod.bench_codec(a.file, a.bpp, a.sizes, a.repeats, k=a.k, hold_out=a.hold_out, others=not a.ours_only), mod.print_codec


FIGURE_TYPES = ("", ".png", ".pdf", ".svg")


def main(a) -> int:
    for flag in ("plot", "picture"):  # checked before minutes of benchmarking, not after
        path = getattr(a, flag, None)
        if path:
            check_output(path, [getattr(a, "dataset", None)], f"--{flag}")
            if os.path.splitext(path)[1].lower() not in FIGURE_TYPES:
                raise SrbfError(f"--{flag} {path}: a figure is written as PNG, PDF or SVG (by its extension)")
    res, printer = _run(a)
    if a.json:
        print_json(res)
    else:
        printer(res)
    return 0
