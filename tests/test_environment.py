"""Environment maps and area lights: Mitsuba's map convention, converging integrals, the
Fourier rotation, and relit images against Mitsuba on a scene the project has not seen."""
import math

import numpy as np
import pytest

import srbf
from srbf._env import load_mitsuba
from srbf.model.sphere import Frame
from srbf.relight import EnvironmentIntegrals, area_samples
from srbf.relight.envmaps import builtin, energy_outside, local_directions, mask_to_cone, to_world_matrix, world_lookup

from .conftest import run_module


def test_maps_are_read_as_mitsubas_envmap_reads_them():
    mi = load_mitsuba()
    rng = np.random.default_rng(3)
    m = rng.uniform(0, 2, size=(7, 12, 3)).astype(np.float32)
    frame = Frame([0.2, 0.1, 1.0], [1, 0, 0])
    M = np.eye(4)
    M[:3, :3] = to_world_matrix(frame, 25.0)
    em = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(m), "to_world": mi.ScalarTransform4f(M.tolist())})
    d = rng.normal(size=(40, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    si = mi.SurfaceInteraction3f()
    theirs = []
    for x in d:
        si.wi = mi.Vector3f(*map(float, -x))
        theirs.append(np.array(em.eval(si)).ravel()[:3])
    np.testing.assert_allclose(world_lookup(m, d, frame, 25.0), np.array(theirs), rtol=2e-5, atol=2e-5)


@pytest.fixture(scope="module")
def basis():
    return srbf.SRBFBasis.hammersley(25)


def test_integrals_converge_and_the_fourier_rotation_is_exact(basis):
    sky = builtin("sky")
    E = np.full(3, np.pi)
    e = {s: EnvironmentIntegrals(sky, basis, basis.frame, E, oversample=s).coefficients(0.0) for s in (1, 2, 4)}
    rel = lambda a, b: np.abs(a - b).max() / np.abs(b).max()  # noqa: E731
    assert rel(e[2], e[4]) < 1e-4 and rel(e[1], e[4]) > rel(e[2], e[4])
    # turning the map: the series against a brute-force quadrature of the turned map
    integ = EnvironmentIntegrals(sky, basis, basis.frame, E, oversample=2)
    H, W, _ = sky.shape
    R, N = 2 * (H - 1), 2 * W
    v = (np.arange(R) + 0.5) / R
    u = (np.arange(N) + 0.5) / N
    from srbf.relight.envmaps import lookup

    Lm = lookup(mask_to_cone(sky, np.pi / 2), u[None, :], v[:, None]).astype(np.float64)
    dw = 2 * np.pi**2 * np.sin(np.pi * v) / (R * N)
    for rot in (0.0, 10.0, 137.5):
        dirs = local_directions(np.pi * v[:, None], 2 * np.pi * u[None, :]) @ to_world_matrix(basis.frame, rot).T
        G = basis.evaluate(dirs.reshape(-1, 3)).reshape(R, N, -1).astype(np.float64)
        brute = np.einsum("j,jnk,jnc->kc", dw, G, Lm) / E
        assert rel(integ.coefficients(rot), brute) < 1e-5, rot
    assert integ.dropped == pytest.approx(energy_outside(sky, np.pi / 2)) and 0.05 < integ.dropped < 0.3  # the ground


def test_area_samples_and_bad_area_input():
    pts, n, dA = area_samples([0, 0, 2], [1, 0, 0], [0, 0.5, 0], 16)
    assert pts.shape == (16, 3) and np.allclose(n, [0, 0, 1]) and dA == pytest.approx(0.5 / 16)
    assert np.allclose(pts.mean(axis=0), [0, 0, 2]) and np.abs(pts[:, 0]).max() == pytest.approx(0.375)
    with pytest.raises(srbf.SrbfError, match="square"):
        area_samples([0, 0, 2], [1, 0, 0], [0, 1, 0], 10)
    with pytest.raises(srbf.SrbfError, match="span"):
        area_samples([0, 0, 2], [1, 0, 0], [2, 0, 0], 16)


@pytest.fixture(scope="module")
def direct(tmp_path_factory, test_scene):
    """The unseen scene with direct lighting, its grid covering the upper hemisphere, ground
    truth under the sky map (turned 40°) and an area light, and --raw k = 25 maps."""
    from pipeline import render_dataset, render_groundtruth

    d = tmp_path_factory.mktemp("env")
    scene = d / "direct.xml"
    scene.write_text(open(test_scene).read().replace('<integrator type="path"><integer name="max_depth" value="3"/></integrator>',
                                                     '<integrator type="direct"/>'))
    out = d / "ds"
    render_dataset(scene, out, grid="12x16", size=(48, 32), spp=32, progress=False)
    render_groundtruth(scene, out, envmaps=[("sky", 40.0)], spp=512, progress=False)
    render_groundtruth(scene, out, areas=[{"centre": [0.4, -0.6, 2.4], "edge_u": [0, 0.8, 0.2], "edge_v": [0.9, 0, 0], "radiance": 6.0}],
                       spp=128, progress=False)
    ds = srbf.read_dataset(out)
    f = d / "raw.srbf"
    srbf.encode(ds, f, k=25, raw=True)
    return ds, f, scene


def test_environment_and_area_light_against_mitsuba(direct):
    ds, f, _ = direct
    r = srbf.evaluate_file(f, ds)
    rows = {g["type"]: g for g in r["groundtruth"]}
    env, area = rows["envmap"], rows["area"]
    assert abs(env["mean_ratio"] - 1) < 0.02, env
    # floors 0.5 dB under what this code measures (envmap 43.59, area 48.21 dB; the control
    # images 41.92 / 52.21): a relighting that is off by a constant factor (units) fails them
    assert env["psnr_db"] >= 43.59 - 0.5, env
    assert env["energy_dropped"] > 0.05  # the sky's ground is below the sampled hemisphere
    assert abs(area["mean_ratio"] - 1) < 0.03, area
    assert area["psnr_db"] >= 48.21 - 0.5 and area["control_psnr_db"] >= 52.21 - 0.5, area


def test_cli_envmap_and_area(direct, tmp_path):
    ds, f, _ = direct
    a = tmp_path / "sky.exr"
    r = run_module("srbf", "relight", f, "--envmap", "sky", "--rotate", "40", "-o", a)
    assert r.returncode == 0 and "dropped" in r.stderr, r.stderr
    dec = srbf.decode(f)
    rl = srbf.Relighter.from_decoded(dec)  # no --positions: every pixel is relit
    np.testing.assert_allclose(srbf.read_rgb(a), rl.environment(builtin("sky"), 40.0), rtol=1e-5, atol=1e-6)
    r = run_module("srbf", "relight", f, "--area", "0.4,-0.6,2.4:0,0.8,0.2:0.9,0,0", "--radiance", "6", "--positions", ds.path,
                   "-o", tmp_path / "area.exr")
    assert r.returncode == 0, r.stderr
    for args, needle in ((["--envmap", tmp_path / "none.exr"], "no such EXR"), (["--area", "0,0,2:1,0,0:2,0,0", "--positions", ds.path], "span"),
                         (["--area", "0,0,2:1,0,0:0,1,0", "--positions", ds.path, "--samples", "10"], "square"),
                         (["--area", "0,0,2:1,0,0:0,1,0"], "--positions")):
        r = run_module("srbf", "relight", f, *map(str, args), "-o", tmp_path / "x.exr")
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_area_light_samples_converge(direct):
    ds, f, _ = direct
    rl = srbf.Relighter.from_decoded(srbf.decode(f), positions=ds.positions(), coverage=ds.coverage())
    args = ([0.4, -0.6, 2.4], [0, 0.8, 0.2], [0.9, 0, 0], 6.0)
    ref = rl.area(*args, samples=1024)
    err = {n: float(np.abs(rl.area(*args, samples=n) - ref).max() / ref.max()) for n in (4, 16, 64, 256)}
    assert err[4] > err[16] > err[64] > err[256] and err[64] < 2e-3, err
    assert math.isfinite(sum(err.values()))


def test_neural_files_under_environment_and_area_lights_against_mitsuba(direct, tmp_path):
    """The decoder integrated over the map's cells and the area light's samples: the mean
    within 3 % of Mitsuba's on the unseen scene (the issue's bar), PSNR recorded."""
    pytest.importorskip("jax", reason="the [neural] extra (JAX, optax) is not installed")
    ds, _, _ = direct
    f = tmp_path / "n.srbf"
    srbf.encode(ds, f, basis="neural", raw=True, epochs=40)
    rows = {g["type"]: g for g in srbf.evaluate_file(f, ds)["groundtruth"]}
    for kind in ("envmap", "area"):
        g = rows[kind]
        print(kind, {k: g[k] for k in ("mean_ratio", "psnr_db", "control_psnr_db")})
        assert "skipped" not in g and abs(g["mean_ratio"] - 1) < 0.03, g
        # 0.5 dB under what this training measures (envmap 40.27, area 41.17 dB)
        assert g["psnr_db"] >= {"envmap": 40.27, "area": 41.17}[kind] - 0.5, g

