"""Relighting kernels (drjit LLVM, and CUDA where present) against the numpy reference and Mitsuba."""
import math

import numpy as np
import pytest

import srbf
from srbf.evaluation import eval_groundtruth
from srbf.relight import Relighter, relight_reference, spot_profile

from .conftest import assert_moving_a_point_light_replays


def _has_cuda():
    try:
        import drjit as dr

        return dr.has_backend(dr.JitBackend.CUDA)
    except Exception:
        return False


BACKENDS = ["llvm", pytest.param("cuda", marks=[pytest.mark.gpu, pytest.mark.skipif(not _has_cuda(), reason="no CUDA device")])]


@pytest.fixture(scope="module")
def fitted(small_dataset):
    ds = srbf.read_dataset(small_dataset)
    return ds, {b: srbf.fit(ds, basis=b, k=16) for b in ("srbf", "sh")}


def _rel(a, b):
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-30))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("basis, mode", [("srbf", "poly"), ("srbf", "table"), ("srbf", "table+cull"), ("srbf", "exact"),
                                         ("sh", "exact")])  # the table and culling are SRBF-only
def test_kernels_match_numpy_reference(fitted, backend, basis, mode):
    ds, fits = fitted
    r = fits[basis]
    P, cov = ds.positions(), ds.coverage()
    rl = Relighter(r.maps, r.basis, positions=P, coverage=cov, backend=backend, mode=mode)
    cull = rl.cull if mode == "table+cull" and basis == "srbf" else None
    S = [0.9, -1.4, 2.1]
    for falloff in ("inverse_square", "inverse"):
        assert _rel(rl.point(S, [5.0, 4.0, 3.0], falloff), relight_reference(r.maps, r.basis, P, cov, position=S, intensity=[5, 4, 3], falloff=falloff, cull=cull)) < 1e-5
    L = ds.directions[17]
    assert _rel(rl.directional(L), relight_reference(r.maps, r.basis, P, cov, direction=L)) < 1e-5
    sp = dict(position=[0.5, -0.5, 2.5], target=[0, 0, 0.3], cutoff_angle=25.0, beam_width=15.0)
    assert _rel(rl.spot(intensity=7.0, **sp), relight_reference(r.maps, r.basis, P, cov, spot=sp, intensity=7.0, cull=cull)) < 1e-5
    img = rl.point(S, 5.0)
    assert np.all(img[cov == 0] == 0) and np.all(np.isfinite(img))


def test_culling_error_is_bounded(fitted):
    ds, fits = fitted
    r = fits["srbf"]
    P, cov = ds.positions(), ds.coverage()
    S = [0.9, -1.4, 2.1]
    culled = Relighter(r.maps, r.basis, positions=P, coverage=cov, mode="table+cull").point(S, 5.0)
    exact = relight_reference(r.maps, r.basis, P, cov, position=S, intensity=5.0)
    # each skipped lobe is below exp(-cull^2/2) = 1.1e-3 of its weight
    assert _rel(culled, exact) < 5e-3


def test_float16_maps_close(fitted):
    ds, fits = fitted
    r = fits["srbf"]
    P, cov = ds.positions(), ds.coverage()
    a = Relighter(r.maps, r.basis, positions=P, coverage=cov, dtype="float16", mode="exact").point([1, -1, 2], 4.0)
    b = relight_reference(r.maps, r.basis, P, cov, position=[1, -1, 2], intensity=4.0)
    assert _rel(a, b) < 2e-3


def test_moving_the_light_does_not_recompile(fitted):
    ds, fits = fitted
    r = fits["srbf"]
    rl = Relighter(r.maps, r.basis, positions=ds.positions(), coverage=ds.coverage())
    assert_moving_a_point_light_replays(rl)


@pytest.mark.parametrize("basis", ["srbf", "sh"])
def test_frozen_replays_follow_the_light(fitted, basis):
    """Later frames replay the recorded kernel: each must use its own light, not the first."""
    ds, fits = fitted
    r = fits[basis]
    P, cov = ds.positions(), ds.coverage()
    rl = Relighter(r.maps, r.basis, positions=P, coverage=cov)
    assert rl.frozen
    for S, I in (([0.9, -1.4, 2.1], 5.0), ([-1.2, 0.4, 1.7], [1.0, 2.0, 3.0]), ([0.1, 0.2, 3.0], 9.0)):
        assert _rel(rl.point(S, I), relight_reference(r.maps, r.basis, P, cov, position=S, intensity=I)) < 1e-5
    for L in ds.directions[[3, 17, 30]]:
        assert _rel(rl.directional(L), relight_reference(r.maps, r.basis, P, cov, direction=L)) < 1e-5
    for cut, beam, tgt in ((25.0, 15.0, [0, 0, 0.3]), (40.0, 10.0, [0.2, -0.1, 0.0])):
        sp = dict(position=[0.5, -0.5, 2.5], target=tgt, cutoff_angle=cut, beam_width=beam)
        assert _rel(rl.spot(intensity=7.0, **sp), relight_reference(r.maps, r.basis, P, cov, spot=sp, intensity=7.0)) < 1e-5


def test_unfrozen_and_grouped_kernels_agree(fitted):
    ds, fits = fitted
    r = fits["srbf"]
    P, cov = ds.positions(), ds.coverage()
    S = [0.9, -1.4, 2.1]
    a = Relighter(r.maps, r.basis, positions=P, coverage=cov, freeze=False, group=1).point(S, 5.0)
    b = Relighter(r.maps, r.basis, positions=P, coverage=cov, group=5).point(S, 5.0)
    ref = relight_reference(r.maps, r.basis, P, cov, position=S, intensity=5.0)
    assert _rel(a, ref) < 1e-5 and _rel(b, ref) < 1e-5
    with pytest.raises(srbf.SrbfError, match="group"):
        Relighter(r.maps, r.basis, group=0)


def test_spot_profile_matches_mitsuba_definition():
    ang = np.radians([0, 10, 20, 25, 29.9, 30, 40])
    prof = spot_profile(np.cos(ang), 30.0, 20.0)
    np.testing.assert_allclose(prof, [1, 1, 1, 0.5, 0.01, 0, 0], atol=1e-6)


def test_bad_light_input(fitted):
    ds, fits = fitted
    r = fits["srbf"]
    rl = Relighter(r.maps, r.basis, positions=ds.positions(), coverage=ds.coverage())
    with pytest.raises(srbf.SrbfError, match="unit vector"):
        rl.directional([0, 0, 2])
    with pytest.raises(srbf.SrbfError, match="finite"):
        rl.point([np.nan, 0, 1])
    with pytest.raises(srbf.SrbfError, match="falloff"):
        rl.point([0, 0, 1], falloff="cubic")
    with pytest.raises(srbf.SrbfError, match="positions"):
        Relighter(r.maps, r.basis).point([0, 0, 1])


def test_point_light_matches_mitsuba_direct(tmp_path, test_scene):
    """Unseen scene, direct lighting: the point-light image relit from --raw maps has a mean
    within 2% of Mitsuba's, its PSNR is no more than 1 dB below that of off-grid directional
    lights and at most 0.5 dB below today's figure."""
    from pipeline import render_dataset, render_groundtruth

    scene = tmp_path / "direct.xml"
    scene.write_text(open(test_scene).read().replace('<integrator type="path"><integer name="max_depth" value="3"/></integrator>', '<integrator type="direct"/>'))
    out = tmp_path / "ds"
    render_dataset(scene, out, grid="12x16", size=(48, 32), spp=16, progress=False)
    ds = srbf.read_dataset(out)
    S = np.array([0.6, -1.0, 2.6])
    d = np.linalg.norm(S - [0, 0, 0.3])
    render_groundtruth(scene, out, points=[S], intensity=math.pi * d * d, progress=False)
    # off-grid directional ground truth: a Hammersley set rendered the same way
    lf = tmp_path / "offgrid.txt"
    off, _, _ = srbf.hammersley(12, "upper")
    off = off[np.arccos(off[:, 2]) < np.radians(70)]
    lf.write_text("\n".join(" ".join(map(str, x)) for x in off))
    render_dataset(scene, tmp_path / "off", lights=str(lf), size=(48, 32), spp=16, progress=False)
    offds = srbf.read_dataset(tmp_path / "off")
    srbf.encode(ds, tmp_path / "raw.srbf", k=25, raw=True)
    dec = srbf.decode(tmp_path / "raw.srbf")
    g = eval_groundtruth(dec, ds)[0]
    assert abs(g["mean_ratio"] - 1) < 0.02, g
    rec = srbf.reconstruct(dec, offds.directions)
    p_dir = srbf.psnr(offds.load_images(), rec)
    assert g["psnr_db"] > p_dir - 1.0, (g, p_dir)
    # floors 0.5 dB under what this code measures (31.36 dB; the control image 35.76): a relit
    # image off by a constant factor (a unit slip) or a worse kernel fails them
    assert g["psnr_db"] >= 31.36 - 0.5 and g["control_psnr_db"] >= 35.76 - 0.5, g


def _timed(frame, n=20):
    """Seconds per call of ``frame(i)``, over ``n`` calls after one to compile."""
    import time

    frame(-1)
    t = time.perf_counter()
    for i in range(n):
        frame(i)
    return (time.perf_counter() - t) / n


def test_bench_relight_json_and_steps():
    """`srbf bench relight --json` has the fields the issue specifies, bounds follow from the
    bandwidth and frame bytes, and --steps reports each gain against its predecessor."""
    import json

    from srbf.bench.relight import STEPS

    from .conftest import run_module

    p = run_module("srbf", "bench", "relight", "--size", "64x32", "--ks", "9", "--frames", "10", "--repeats", "2", "--json")
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert {(r["basis"], r["dtype"]) for r in res["results"]} == {(b, d) for b in ("srbf", "sh") for d in ("float32", "float16")} | {
        ("neural", "float32")}
    neural = [r for r in res["results"] if r["basis"] == "neural"]
    assert {r["backend"] for r in neural} >= {"llvm", "numpy"} and all(r["fps"] > 0 for r in neural)
    # the bench's frame rate against a baseline timed here, in the same run: the same frame
    # (SRBF k = 9, float32, 64x32, a point light) relit by a Relighter; a bench whose timer
    # does not wait for the kernel, or times something else, reads far outside 6x of it (6:
    # room for the other test worker's load, which can land on either measurement)
    rng = np.random.default_rng(0)
    ys, xs = np.mgrid[0:32, 0:64].astype(np.float32)
    P = np.stack([xs / 64 - 0.5, 0.25 - ys / 64, np.zeros_like(xs)], -1)
    rl = Relighter(rng.random((9, 32, 64, 3), np.float32), srbf.SRBFBasis.hammersley(9), positions=P)
    best = min(_timed(lambda i: rl.point([0.3 + 0.01 * i, -0.2, 1.5], 1.0)) for _ in range(3))
    bench = next(r["fps"] for r in res["results"] if (r["basis"], r["dtype"], r["backend"]) == ("srbf", "float32", "llvm"))
    assert 1 / 6 < bench * best < 6, (bench, 1 / best)
    for r in (r for r in res["results"] if r["basis"] != "neural"):
        assert {"basis", "k", "dtype", "backend", "light", "width", "height", "fps"} <= set(r)
        assert (r["width"], r["height"], r["k"], r["light"]) == (64, 32, 9, "point") and r["fps"] > 0
        nbytes = 9 * 3 * 64 * 32 * (2 if r["dtype"] == "float16" else 4) + 64 * 32 * 25
        key = f"{r['basis']}-k9-{r['dtype']}-{r['backend']}"
        assert math.isclose(res["bound_fps"][key], r["bandwidth_gb_s"] * 1e9 / nbytes, rel_tol=1e-9)
    assert res["bandwidth_gb_s"] > 0
    p = run_module("srbf", "bench", "relight", "--steps", "--size", "64x32", "--ks", "9", "--frames", "2", "--repeats", "1", "--json")
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    rows = res["rows"]
    assert [r["step"] for r in rows] == [s[0] for s in STEPS]
    last = {}
    for r, (_, basis, _, detour) in zip(rows, STEPS):
        if basis in last:
            assert math.isclose(r["gain_over_previous"], r["fps"] / last[basis] - 1.0, rel_tol=1e-9)
        else:
            assert r["gain_over_previous"] is None
        if not detour:
            last[basis] = r["fps"]
    assert set(res["probe"]) == {"loads_ms", "gathers_ms", "if_taken_ms", "if_not_taken_ms"}
    assert run_module("srbf", "bench", "relight", "--repeats", "0").returncode == 2
