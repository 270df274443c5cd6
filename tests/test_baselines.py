"""Figure 21's baselines and `srbf bench rd`: real encoders, real sizes, one PSNR definition."""
import io
import json
import math

import numpy as np
import pytest

import srbf
from srbf.bench.baselines import METHODS, paper_order
from srbf.bench.rd import figure21, interp_at, run_method
from srbf.io.colour import srgb8_to_linear, to_srgb8
from srbf.metrics import bits_per_pixel

from .conftest import run_module


@pytest.fixture(scope="module")
def ds(small_dataset):
    return srbf.read_dataset(small_dataset)


def test_srgb_round_trip_is_exact_on_8_bit_values():
    u = np.arange(256, dtype=np.uint8)
    assert np.array_equal(to_srgb8(srgb8_to_linear(u)), u)


def test_jpeg_point_is_what_pillow_writes(ds):
    """Recompute one JPEG point independently: bytes Pillow writes for each image, PSNR of
    what it decodes (linear, clamped) against the EXR references."""
    from PIL import Image

    imgs = ds.load_images()
    pt = next(q for q in run_method(ds, imgs, "jpeg") if q["param"] == 35)
    total, se = 0, 0.0
    for im in imgs:
        b = io.BytesIO()
        Image.fromarray(to_srgb8(im)).save(b, format="JPEG", quality=int(pt["param"]), optimize=True, subsampling=2)
        total += b.tell()
        b.seek(0)
        dec = srgb8_to_linear(np.asarray(Image.open(b).convert("RGB")))
        se += float(np.sum((np.clip(dec, 0, 1) - np.clip(im, 0, 1)) ** 2, dtype=np.float64))
    assert pt["file_bytes"] == total
    assert pt["bpp"] == bits_per_pixel(total, len(imgs), ds.width, ds.height)
    assert math.isclose(pt["psnr_db"], -10 * math.log10(se / imgs.size), abs_tol=1e-6)


def test_video_frames_follow_the_papers_order(ds):
    th, ph = ds.frame.to_angles(ds.directions)
    o = paper_order(ds)
    key = list(zip(np.round(th[o], 6), ph[o]))
    assert key == sorted(key) and sorted(o) == list(range(ds.n_lights))


@pytest.mark.parametrize("methods", [
    ["srbf", "jpeg2000", "h264"],  # one of ours, one per-image codec, one video codec
    pytest.param(list(METHODS), marks=pytest.mark.slow),
], ids=["three", "all"])
def test_bench_rd_json_reports_every_method(ds, small_dataset, methods):
    p = run_module("srbf", "bench", "rd", small_dataset, "--json", "--bpps", "0.5", "1.5", "--methods", *methods, timeout=900)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert set(res["methods"]) == set(methods)
    for m, pts in res["methods"].items():
        ok = [q for q in pts if "bpp" in q]
        assert ok, f"{m}: no point"
        for q in ok:
            assert q["file_bytes"] > 0 and math.isfinite(q["psnr_db"])
            assert q["bpp"] == bits_per_pixel(q["file_bytes"], ds.n_lights, ds.width, ds.height)
        # every codec, ours or a baseline's real encoder, buys quality with bytes: the larger
        # file of a method is never the worse one (a baseline fed the wrong images, or scored
        # against the wrong ones, breaks this before anything else)
        by_size = sorted(ok, key=lambda q: q["file_bytes"])
        assert all(b["psnr_db"] >= a["psnr_db"] - 0.05 for a, b in zip(by_size, by_size[1:])), (m, by_size)
        assert len(by_size) == 1 or by_size[-1]["psnr_db"] > by_size[0]["psnr_db"], (m, by_size)  # PCA's header may leave one rate
    # our rate control lands near its targets; more rate never costs much PSNR
    s = sorted((q["bpp"], q["psnr_db"]) for q in res["methods"]["srbf"] if "bpp" in q)
    assert [round(b, 1) for b, _ in s] == [0.5, 1.5] and s[1][1] >= s[0][1] - 0.05
    assert [r["bpp"] for r in res["matched"]] == [0.5, 1.5]


def test_several_k_match_each_rate_with_its_best_k(ds):
    res = figure21(ds, bpps=(0.5, 2.0), k=[4, 16], methods=["srbf"], show_progress=False)
    pts = res["methods"]["srbf"]
    assert {q["k"] for q in pts} == {4, 16} and res["k"] == [4, 16]
    for row, rk in zip(res["matched"], res["matched_k"]):
        per_k = {kk: interp_at([q for q in pts if q["k"] == kk], row["bpp"]) for kk in (4, 16)}
        per_k = {kk: v for kk, v in per_k.items() if v is not None}
        assert per_k, row
        assert rk["srbf"] == max(per_k, key=per_k.get) and row["srbf"] == max(per_k.values())
    # k = 16 costs more header and fits better: with enough rate it must win
    assert res["matched_k"][-1]["srbf"] == 16
    p = run_module("srbf", "bench", "rd", ds.path, "--figure", "20", "--k", "4", "9")
    assert p.returncode == 2 and "one --k" in p.stderr
