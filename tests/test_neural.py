"""The NeuralRTI-style representation: training, its file, decoding and relighting."""
import numpy as np
import pytest

import srbf
from srbf.relight import Relighter

from .conftest import assert_moving_a_point_light_replays, run_module

jax = pytest.importorskip("jax", reason="the [neural] extra (JAX, optax) is not installed")


@pytest.fixture(scope="module")
def neural_file(analytic_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("neural") / "n.srbf"
    ds = srbf.read_dataset(analytic_dataset)
    r = srbf.encode(ds, out, basis="neural", k=3, bpp=0.2, epochs=6)
    return out, r


def test_neural_trains_codes_and_decodes(analytic_dataset, neural_file):
    """The trained representation beats the best light-independent image (the mean) by a
    wide margin, its file decodes to a decoder that gives exactly what the numpy render of
    the decoded codes gives, and its weights survive the header as float16."""
    out, r = neural_file
    ds = srbf.read_dataset(analytic_dataset)
    dec = srbf.decode(out)
    assert dec.basis.kind == "neural" and dec.k == 3 and dec.basis.code == 9
    # bitstream v2 codes the code maps as they are: no light frame (not a linear basis), no chroma prediction
    assert dec.header["codec"]["version"] == 2 and dec.header["codec"]["frame"] == {"kind": "identity"}
    assert dec.header["codec"]["chroma"] == "planes"
    assert r.fit_result.basis.shapes == dec.basis.shapes
    for (W0, b0), (W1, b1) in zip(r.fit_result.basis.layers, dec.basis.layers):
        np.testing.assert_array_equal(W0, W1)  # rounded to float16 when training ended: what is scored is what is stored
        np.testing.assert_array_equal(b0, b1)
    imgs = ds.load_images()
    rec = srbf.reconstruct(dec, ds.directions)
    mean = np.broadcast_to(imgs.mean(0), imgs.shape)
    assert srbf.psnr(imgs, rec) > srbf.psnr(imgs, mean) + 6
    one = dec.basis.render(dec.maps, ds.directions[7])
    np.testing.assert_allclose(one, rec[7], rtol=1e-5, atol=1e-6)


def test_neural_relights_point_lights_per_pixel(analytic_dataset, neural_file, tmp_path):
    out, _ = neural_file
    ds = srbf.read_dataset(analytic_dataset)
    dec = srbf.decode(out)
    rl = Relighter.from_decoded(dec, positions=ds.positions(), coverage=ds.coverage())
    S = np.array([0.5, -0.4, 2.0])
    img = rl.point(S, 4.0)
    # by hand: each pixel's own light vector through the decoder, times I / (d² E)
    v = S - ds.positions()
    d = np.linalg.norm(v, axis=-1, keepdims=True)
    L = v / d
    codes = dec.maps.transpose(1, 2, 0, 3).reshape(-1, 9)
    x = np.concatenate([codes, dec.basis.frame.to_local(L.reshape(-1, 3))], 1)
    for i, (W, b) in enumerate(dec.basis.layers):
        x = x @ W + b
        if i < len(dec.basis.layers) - 1:
            x = np.where(x > 0, x, np.expm1(np.minimum(x, 0)))
    ref = x.reshape(img.shape) * 4.0 / (d * d * np.pi)
    np.testing.assert_allclose(img, ref, rtol=1e-4, atol=1e-6)
    p = run_module("srbf", "relight", out, "--point", "0.5,-0.4,2", "--positions", analytic_dataset, "-o", tmp_path / "n.exr")
    assert p.returncode == 0, p.stderr
    np.testing.assert_allclose(srbf.read_rgb(tmp_path / "n.exr"), rl.point(S, 1.0), rtol=1e-4, atol=1e-6)
    e = run_module("srbf", "relight", out, "--envmap", "sky", "--rotate", "30", "-o", tmp_path / "e.exr")
    assert e.returncode == 0, e.stderr
    # the environment is the sum of the decoder at the cells' directions (numpy decoder here)
    from srbf.relight.envmaps import builtin
    from srbf.relight.neural import NeuralRelighter

    rl0 = Relighter.from_decoded(dec)
    integ = rl0.environment_integrals(builtin("sky"))
    dirs, wts = integ.lights(30.0)
    assert integ.cells >= 32 and np.all(wts >= 0)
    ref = NeuralRelighter(dec.maps, dec.basis)
    want = sum(ref.directional(d) * w for d, w in zip(dirs, wts))
    np.testing.assert_allclose(srbf.read_rgb(tmp_path / "e.exr"), want, rtol=2e-4, atol=1e-5)




@pytest.mark.slow  # ten methods, H.264/HEVC and a neural training: make test-all
def test_bench_relit_every_method_on_an_unseen_scene_with_groundtruth(small_dataset, tmp_path):
    """The issue's check on a scene the project has not seen, with Mitsuba point and spot
    ground truth: every method reports real file sizes, PSNR and SSIM at the held-out
    lights and against the ground truth.  (That the bench's figures are what srbf encode
    --hold-out + srbf eval give is test_rti's, which runs without JAX.)"""
    import json
    import shutil

    from pipeline import render_groundtruth

    from .conftest import TEST_SCENE

    ds_dir = tmp_path / "unseen"
    shutil.copytree(small_dataset, ds_dir)
    scene = tmp_path / "unseen.xml"
    scene.write_text(TEST_SCENE)
    render_groundtruth(scene, ds_dir, points=[[0.6, -1.0, 2.6]], spots=[{"type": "spot", "position": [0.3, -1.5, 2.5], "target": [0, 0, 0.4],
                       "cutoff_angle": 25.0, "beam_width": 18.0}], intensity=20.0, progress=False,
                       areas=[{"centre": [0.5, -1.5, 2.5], "edge_u": [0.5, 0, 0], "edge_v": [0, 0.4, 0.3], "radiance": 30.0}])
    p = run_module("srbf", "bench", "relit", ds_dir, "--hold-out", "6", "--ks", "9", "16", "--bpps", "0.2", "1.0", "--epochs", "3",
                   "--methods", "srbf", "sh", "pca", "ptm", "hsh", "neural", "jpeg", "jpeg2000", "h264", "hevc", "--json", timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    r = json.loads(p.stdout)
    assert r["groundtruth"] == ["point", "spot"]
    for m in ("srbf", "sh", "pca", "ptm", "hsh", "neural", "jpeg", "jpeg2000", "h264", "hevc"):
        pts = r["methods"][m]
        assert pts, m
        for q in pts:
            assert q["file_bytes"] > 0 and 0 < q["ssim"] <= 1 and np.isfinite(q["psnr_db"]) and np.isfinite(q["gt_psnr_db"]), (m, q)
    # srbf eval of a neural file scores the area light too (the decoder summed over its samples)
    n = tmp_path / "n.srbf"
    assert run_module("srbf", "encode", ds_dir, "-o", n, "--basis", "neural", "--epochs", "1", "--bpp", "4").returncode == 0
    rows = json.loads(run_module("srbf", "eval", n, ds_dir, "--json").stdout)["groundtruth"]
    assert [g["type"] for g in rows] == ["point", "spot", "area"]
    assert all("skipped" not in g for g in rows) and all(np.isfinite(g["psnr_db"]) for g in rows[:2]), rows
    assert rows[2]["psnr_db"] is None  # this area light faces away: Mitsuba's image and ours are black (PSNR inf, JSON null)


def test_the_drjit_kernel_runs_the_numpy_decoder_and_never_recompiles(analytic_dataset, neural_file):
    """Relighter's neural kernel (LLVM) against NeuralRelighter (numpy) for every light it
    takes; a second light position replays the same compiled kernel."""
    from srbf.relight.environment import area_samples
    from srbf.relight.neural import NeuralRelighter

    out, _ = neural_file
    ds = srbf.read_dataset(analytic_dataset)
    dec = srbf.decode(out)
    P, cov = ds.positions(), ds.coverage()
    rl = Relighter.from_decoded(dec, positions=P, coverage=cov, backend="llvm")
    assert rl.backend == "llvm" and rl.kind == "neural"
    ref = NeuralRelighter(dec.maps, dec.basis, positions=P, coverage=cov, irradiance=dec.irradiance)
    L = np.array([0.3, -0.2, 0.93]) / np.linalg.norm([0.3, -0.2, 0.93])
    np.testing.assert_allclose(rl.directional(L), ref.directional(L), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(rl.spot([0.2, -0.3, 2.5], [0, 0, 0.2], 30, 20, 5.0), ref.spot([0.2, -0.3, 2.5], [0, 0, 0.2], 30, 20, 5.0),
                               rtol=1e-4, atol=1e-6)
    # an area light: the decoder at each sample point's per-pixel vector, cosine at the emitter, 1/d²
    centre, eu, ev = [0.3, -0.4, 2.0], [0.4, 0, 0], [0, -0.4, 0]
    pts, n, dA = area_samples(centre, eu, ev, 16)
    want = np.zeros_like(P)
    for p in pts:
        v = p - P
        d2 = np.sum(v * v, -1, keepdims=True)
        Lp = v / np.sqrt(d2)
        want += dec.basis.render(dec.maps, Lp) * (2.0 * dA / np.pi) * np.maximum(-(Lp @ n), 0)[..., None] / d2
    want[cov <= 0] = 0
    np.testing.assert_allclose(rl.area(centre, eu, ev, 2.0, samples=16), want, rtol=1e-3, atol=1e-5)
    assert_moving_a_point_light_replays(rl)


def test_training_in_compiled_chunks_is_the_same_training(monkeypatch):
    """Steps scanned CHUNK at a time in one compiled call give the training of one call per
    step (the same updates, the same random stream)."""
    from srbf.model import neural

    rng = np.random.default_rng(3)
    imgs = rng.uniform(0, 1, (20, 6, 8, 3)).astype(np.float32)
    dirs = rng.normal(size=(20, 3))
    dirs[:, 2] = np.abs(dirs[:, 2])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    out = []
    for chunk in (1, 5):
        monkeypatch.setattr(neural, "CHUNK", chunk)
        maps, basis, info = neural.train_neural(imgs, dirs, epochs=2, batch=4, lights_per_step=8)
        out.append((maps, basis.layers, info["loss"]))
    np.testing.assert_allclose(out[0][0], out[1][0], rtol=1e-5, atol=1e-6)
    for (Wa, ba), (Wb, bb) in zip(out[0][1], out[1][1]):  # float16-rounded weights: at most one ulp apart
        np.testing.assert_allclose(Wa, Wb, rtol=1e-3, atol=1e-4)
        np.testing.assert_allclose(ba, bb, rtol=1e-3, atol=1e-4)
    assert out[0][2] == pytest.approx(out[1][2], rel=1e-5)


def test_few_references_train_with_virtual_lights_between_them():
    """Below FEW_LIGHTS references the trainer adds blended lights between neighbours
    (by default; none from 32 on), and the decoder then follows the blend between two
    neighbouring references better than one trained on the references alone."""
    from srbf.model import neural

    rng = np.random.default_rng(0)
    H = W = 8
    nrm = rng.normal(size=(H, W, 3))
    nrm[..., 2] = np.abs(nrm[..., 2]) + 1
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    alb = rng.uniform(0.2, 0.9, (H, W, 3))
    th = np.radians([20, 40, 40, 40, 60, 60, 60, 60])
    ph = np.radians([0, 0, 120, 240, 60, 180, 300, 0])
    D = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], 1)
    imgs = np.stack([(np.maximum(nrm @ d, 0)[..., None] * alb).astype(np.float32) for d in D])
    assert neural.train_neural(imgs, D, epochs=1)[2]["virtual_lights"] == neural.VIRTUAL_LIGHTS
    many = np.concatenate([imgs] * 4)
    assert neural.train_neural(many, np.concatenate([D] * 4), epochs=1)[2]["virtual_lights"] == 0
    near = np.argsort(-(D @ D.T) + 3 * np.eye(len(D)), axis=1)[:, 0]
    err = {}
    for v in (0, 64):
        maps, b, _ = neural.train_neural(imgs, D, epochs=300, batch=16, virtual=v)
        err[v] = np.mean([np.mean((b.render(maps, (D[a] + D[c]) / np.linalg.norm(D[a] + D[c])) - 0.5 * (imgs[a] + imgs[c])) ** 2)
                          for a, c in enumerate(near)])
    assert err[64] < 0.9 * err[0], err


def test_hdr_training_keeps_highlights_above_one():
    """``hdr=True`` learns a value of 4 where the default (clamped to [0, 1]) cannot."""
    from srbf.model.neural import train_neural

    rng = np.random.default_rng(1)
    M, H, W = 40, 4, 4
    D = rng.normal(size=(M, 3))
    D[:, 2] = np.abs(D[:, 2]) + 0.5
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    imgs = np.repeat(np.clip(D[:, 2], 0, 1)[:, None, None, None], H, 1).repeat(W, 2).repeat(3, 3).astype(np.float32) * 0.5
    top = int(np.argmax(D[:, 2]))
    hi = np.argsort(-D[:, 2])[:16]
    imgs[np.ix_(hi, [1, 2], [1, 2])] = 4.0  # a highlight under the 16 most overhead lights
    got = {}
    for hdr in (False, True):
        maps, b, info = train_neural(imgs, D, epochs=2000, batch=16, hdr=hdr)
        assert info["hdr"] is hdr
        got[hdr] = float(b.render(maps, D[top])[1, 2].mean())
    assert got[False] < 1.5 and got[True] > 2.0, got


def test_hdr_error_counts_an_overshoot_in_full_and_the_excess_in_log():
    """Below 1 the HDR loss is the default's, whatever the prediction: an overshoot of a
    value of 0.5 to 1.5 costs 1.0² (a loss on min(pred, 1) would see 0.5² and let the
    prediction drift above 1 with no push back, the glossy scene's 2 dB); above 1 only
    the log of the excess is compared (log(1 + (e² - 1)) = 2), so highlights of 250 do not swamp the rest."""
    from srbf.model.neural import HDR_WEIGHT, hdr_error

    pred = np.array([1.5, 0.7, 0.5, 3.0, 250.0])
    tgt = np.array([0.5, 0.7, 2.0, 3.0, np.e ** 2])
    want = [1.0 + HDR_WEIGHT * np.log(1.5) ** 2, 0.0, 0.25 + HDR_WEIGHT * np.log(2.0) ** 2, 0.0,
            HDR_WEIGHT * (np.log1p(249.0) - 2.0) ** 2]
    np.testing.assert_allclose(hdr_error(pred, tgt), want, rtol=1e-12)
    import jax.numpy as jnp

    np.testing.assert_allclose(np.asarray(hdr_error(jnp.asarray(pred, jnp.float32), jnp.asarray(tgt, jnp.float32), jnp)), want, rtol=1e-5)
