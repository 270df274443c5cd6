"""Slow: relighting `ding` against Mitsuba ground truth, direct lighting and full path tracing.

Run with ``make test-slow`` (or ``pytest -m slow -s`` to see the figures).
"""
import math
import os

import pytest

import srbf

from .conftest import SCENES

pytestmark = pytest.mark.slow

POINTS = [(1.2, -1.5, 1.9), (-1.4, -0.9, 1.6), (0.3, -2.2, 1.2)]
SPOT = {"type": "spot", "position": [0.3, -1.6, 2.4], "target": [0.0, 0.0, 0.5], "cutoff_angle": 22.0, "beam_width": 14.0}


@pytest.mark.parametrize("max_depth", [2, 8], ids=["direct", "path"])
def test_ding_point_and_spot_against_mitsuba(tmp_path, max_depth):
    from pipeline import render_dataset, render_groundtruth

    out = tmp_path / "ding"
    render_dataset(os.path.join(SCENES, "ding.xml"), out, grid="30x40", size=(96, 96), spp=32, progress=False,
                   defines={"max_depth": str(max_depth)})
    I = math.pi * 2.2**2
    render_groundtruth(os.path.join(SCENES, "ding.xml"), out, points=POINTS, spots=[SPOT], intensity=I, progress=False)
    ds = srbf.read_dataset(out)
    srbf.encode(ds, tmp_path / "raw.srbf", k=25, raw=True)
    srbf.encode(ds, tmp_path / "c.srbf", k=25, bpp=0.05)
    for f in ("raw.srbf", "c.srbf"):
        r = srbf.evaluate_file(tmp_path / f, ds)
        print(f"\nmax_depth={max_depth} {f}: reference images {r['psnr_db']:.2f} dB at {r['bpp']:.4f} bpp")
        for g in r["groundtruth"]:
            print(f"  {g['type']:5s} light {g['light']}: SRBF {g['psnr_db']:.2f} dB (mean ratio {g['mean_ratio']:.3f}), "
                  f"control {g['control_psnr_db']:.2f} dB (mean ratio {g['control_mean_ratio']:.3f})")
            assert g["psnr_db"] > 20
            if max_depth == 2 or g["type"] == "point":
                assert abs(g["mean_ratio"] - 1) < 0.06
            else:
                # with global illumination the reference images carry the indirect light of a
                # fully lit scene, which a narrow spot does not produce: relit spots come out
                # brighter than Mitsuba's (the per-pixel relighting model is exact only for
                # direct light); the control image shares the bias
                assert 1.0 < g["mean_ratio"] < 1.3 and g["control_mean_ratio"] > 1.0
