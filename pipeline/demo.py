"""``make demo``: render a small default dataset of the bundled ``ding`` scene.

Later stages (fit, encode, relight, report) extend this script.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys

from srbf._cliutil import run_cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def build_parser():
    p = argparse.ArgumentParser(prog="python -m pipeline.demo", description="Render a small ding dataset.")
    p.add_argument("-o", "--output", default=os.path.join(ROOT, "demo"))
    p.add_argument("--size", default="128x128")
    p.add_argument("--grid", default="15x20")
    p.add_argument("--spp", type=int, default=16)
    return p


def _main(args):
    from .lights import parse_size
    from .render import render_dataset

    ds = os.path.join(args.output, "ding")
    res = render_dataset(os.path.join(ROOT, "scenes", "ding.xml"), ds, grid=args.grid, size=parse_size(args.size), spp=args.spp)
    print(f"demo dataset: {res['path']} ({res['n_lights']} lights, {res['seconds_per_light']:.3f} s per light)")
    return 0


def main(argv=None):
    return run_cli(build_parser(), _main, argv)


if __name__ == "__main__":
    sys.exit(main())
