"""The render pipeline against independent Mitsuba renders, resume, fan-out, bad input."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from srbf import read_dataset
from srbf.io.exr import read_rgb

from .conftest import ROOT, run_module


def _independent_render(scene_path, L, size, spp, seed, irradiance=np.pi):
    """Plain Mitsuba: the scene file with its emitters replaced by directional(direction=-L)."""
    import xml.etree.ElementTree as ET

    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    root = ET.parse(scene_path).getroot()
    for e in root.findall("emitter"):
        root.remove(e)
    film = root.find("sensor/film")
    for el in film:
        if el.get("name") == "width":
            el.set("value", str(size[0]))
        if el.get("name") == "height":
            el.set("value", str(size[1]))
    root.append(ET.fromstring(
        f'<emitter type="directional"><vector name="direction" value="{-L[0]},{-L[1]},{-L[2]}"/>'
        f'<rgb name="irradiance" value="{irradiance}"/></emitter>'))
    scene = mi.load_string(ET.tostring(root, encoding="unicode"))
    return np.array(mi.render(scene, spp=spp, seed=seed))[..., :3]


def test_unseen_scene_images_match_independent_mitsuba(small_dataset, test_scene):
    ds = read_dataset(small_dataset)
    assert ds.n_lights == 48 and (ds.width, ds.height) == (48, 32)
    m = ds.manifest
    assert m["grid"] == {"n_theta": 6, "n_phi": 8, "hemisphere": "upper"}
    # directions follow docs/design.md §2: theta from the pole, phi from the azimuth axis
    pole, a = np.array(m["pole"]), np.array(m["azimuth_axis"])
    b = np.cross(pole, a)
    for l in m["lights"]:
        t, p = l["theta"], l["phi"]
        exp = np.cos(t) * pole + np.sin(t) * (np.cos(p) * a + np.sin(p) * b)
        np.testing.assert_allclose(l["direction"], exp, atol=1e-9)
    assert np.all(ds.directions @ pole > 0)
    for i in (0, 13, 47):
        L = ds.directions[i]
        mine = ds.load_image(i)
        same_seed = _independent_render(test_scene, L, (48, 32), 8, 0)
        assert np.abs(mine - same_seed).max() < 1e-4 * max(1.0, same_seed.max())
        other = _independent_render(test_scene, L, (48, 32), 64, 7)  # independent noise
        assert abs(mine.mean() - other.mean()) < 0.03 * other.mean() + 1e-4


def test_irradiance_pi_makes_white_lambertian_display_white(tmp_path):
    scene = tmp_path / "white.xml"
    scene.write_text("""<scene version="3.0.0"><integrator type="direct"/>
      <sensor type="perspective"><float name="fov" value="20"/>
        <transform name="to_world"><lookat origin="0,0,5" target="0,0,0" up="0,1,0"/></transform>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/></film></sensor>
      <shape type="rectangle"><transform name="to_world"><scale value="5"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="1"/></bsdf></shape></scene>""")
    lf = tmp_path / "lights.txt"
    lf.write_text("0 0 1\n")
    from pipeline import render_dataset

    render_dataset(scene, tmp_path / "d", lights=str(lf), spp=4, progress=False)
    img = read_dataset(tmp_path / "d").load_image(0)
    np.testing.assert_allclose(img, 1.0, rtol=2e-3)


def test_aov_positions_normals_coverage(small_dataset):
    ds = read_dataset(small_dataset)
    P, N, A = ds.positions(), ds.normals(), ds.coverage()
    cov = A > 0
    assert 0.3 < cov.mean() < 1.0  # plane and sphere, some sky
    # covered pixels lie on the plane z=0 or on the sphere (but for pixels straddling both)
    full = A == 1
    p = P[full]
    on_plane = np.abs(p[:, 2]) < 1e-4
    on_sphere = np.abs(np.linalg.norm(p - [0, 0, 0.5], axis=1) - 0.5) < 1e-3
    assert np.mean(on_plane | on_sphere) > 0.93
    assert on_plane.sum() > 100 and on_sphere.sum() > 50
    n = N[full]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-4)
    np.testing.assert_allclose(n[on_plane], [[0, 0, 1]] * on_plane.sum(), atol=1e-4)


def test_same_seed_same_images_and_resume(tmp_path, test_scene):
    from pipeline import render_dataset

    args = dict(grid="2x3", size=(24, 16), spp=4, progress=False)
    out = tmp_path / "d"
    r = render_dataset(test_scene, out, **args)
    assert r["rendered"] == 6
    first = read_dataset(out).load_images()
    mt = {i: os.stat(out / "images" / f"{i:04d}.exr").st_mtime_ns for i in range(6)}
    os.unlink(out / "images" / "0002.exr")
    with open(out / "images" / "0004.exr", "r+b") as f:  # damage one
        f.truncate(100)
    r = render_dataset(test_scene, out, **args)
    assert (r["rendered"], r["kept"]) == (2, 4)
    for i in (0, 1, 3, 5):
        assert os.stat(out / "images" / f"{i:04d}.exr").st_mtime_ns == mt[i]
    again = read_dataset(out).load_images()
    np.testing.assert_allclose(again, first, atol=1e-5)
    render_dataset(test_scene, tmp_path / "e", **args)
    np.testing.assert_allclose(read_dataset(tmp_path / "e").load_images(), first, atol=1e-5)


def test_killed_run_leaves_no_partial_file_and_resumes(tmp_path, test_scene):
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "pipeline", "render", test_scene, "-o", str(out), "--grid", "4x10", "--size", "96x64", "--spp", "16"]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline:
        imgs = os.listdir(out / "images") if (out / "images").exists() else []
        if len([x for x in imgs if x.endswith(".exr") and not x.startswith(".tmp")]) >= 3:
            break
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)
    p.wait()
    names = [x for x in os.listdir(out / "images") if not x.startswith(".tmp-")]
    assert 3 <= len(names) < 40
    for n in names:
        assert read_rgb(out / "images" / n).shape == (64, 96, 3)  # every visible file is whole
    r = run_module("pipeline", "render", test_scene, "-o", out, "--grid", "4x10", "--size", "96x64", "--spp", "16")
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(out / "images")) == [f"{i:04d}.exr" for i in range(40)]


def test_workers_equal_serial(tmp_path, test_scene):
    from pipeline import render_dataset

    args = dict(grid="2x3", size=(24, 16), spp=4, progress=False)
    render_dataset(test_scene, tmp_path / "s", **args)
    render_dataset(test_scene, tmp_path / "p", workers=2, **args)
    np.testing.assert_allclose(read_dataset(tmp_path / "p").load_images(), read_dataset(tmp_path / "s").load_images(), atol=1e-5)


@pytest.mark.slow  # a Dask LocalCluster: make test-all
def test_dask_local_cluster_equals_serial(tmp_path, test_scene):
    distributed = pytest.importorskip("distributed")
    from pipeline import render_dataset

    args = dict(grid="2x3", size=(24, 16), spp=4, progress=False)
    render_dataset(test_scene, tmp_path / "s", **args)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", processes=True,
                                  dashboard_address=None, silence_logs=40) as cluster:
        r = render_dataset(test_scene, tmp_path / "k", scheduler=cluster.scheduler_address, **args)
    assert r["rendered"] == 6
    np.testing.assert_allclose(read_dataset(tmp_path / "k").load_images(), read_dataset(tmp_path / "s").load_images(), atol=1e-5)


def test_emitters_removed_and_warned(tmp_path, test_scene):
    r = run_module("pipeline", "render", test_scene, "-o", tmp_path / "d", "--grid", "1x1", "--size", "8x8", "--spp", "1")
    assert r.returncode == 0, r.stderr
    assert "removed 1 emitter" in r.stderr


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--grid", "30by40"], "--grid"),
        (["--grid", "0x4"], "--grid"),
        (["--size", "64"], "--size"),
        (["--size", "-3x4"], "--size"),
        (["--lights", "hammersley:zero"], "hammersley"),
        (["--lights", "/nonexistent/lights.txt"], "no such file"),
        (["--spp", "0"], "--spp"),
    ],
)
def test_bad_options_exit_2(tmp_path, test_scene, extra, needle):
    r = run_module("pipeline", "render", test_scene, "-o", tmp_path / "d", *extra)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("content, needle", [("0 0 2\n", "not a unit vector"), ("0 0 0\n", "zero vector"), ("1 2\n", "expected 3 numbers"), ("0 0 nan\n", "NaN")])
def test_bad_light_file_exit_2(tmp_path, test_scene, content, needle):
    lf = tmp_path / "l.txt"
    lf.write_text("0 0 1\n" + content)
    r = run_module("pipeline", "render", test_scene, "-o", tmp_path / "d", "--lights", lf)
    assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_bad_scene_exit_2(tmp_path):
    r = run_module("pipeline", "render", tmp_path / "missing.xml", "-o", tmp_path / "d")
    assert r.returncode == 2 and "does not exist" in r.stderr
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene version='3.0.0'><shape type='sphere'>")
    r = run_module("pipeline", "render", bad, "-o", tmp_path / "d")
    assert r.returncode == 2 and "parsable" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    bad.write_text("<scene version='3.0.0'><shape type='no_such_shape'/></scene>")
    r = run_module("pipeline", "render", bad, "-o", tmp_path / "d")
    assert r.returncode == 2 and "Mitsuba could not load" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_other_dataset_in_output_exit_2_and_nothing_lost(tmp_path, test_scene):
    out = tmp_path / "d"
    assert run_module("pipeline", "render", test_scene, "-o", out, "--grid", "1x2", "--size", "8x8", "--spp", "1").returncode == 0
    before = {n: (out / "images" / n).read_bytes() for n in os.listdir(out / "images")}
    man = (out / "manifest.json").read_text()
    r = run_module("pipeline", "render", test_scene, "-o", out, "--grid", "2x2", "--size", "8x8", "--spp", "1")
    assert r.returncode == 2 and "different dataset" in r.stderr
    assert {n: (out / "images" / n).read_bytes() for n in os.listdir(out / "images")} == before
    assert (out / "manifest.json").read_text() == man
