import json
import os
import shutil

import numpy as np
import pytest

from srbf import read_dataset

from .conftest import run_module, shared_path


def test_point_light_units_match_directional(small_dataset, test_scene, tmp_path):
    """A point light of intensity I = E d^2 far away along L reproduces the directional image."""
    # ground truth is written into the dataset: into a copy, since the session's dataset is shared
    small_dataset = str(shutil.copytree(small_dataset, tmp_path / "ds"))
    ds = read_dataset(small_dataset)
    i = 20
    L = ds.directions[i]
    d = 300.0
    centre = np.array([0.0, 0.0, 0.3])
    pos = centre + d * L
    I = np.pi * d * d
    r = run_module("pipeline", "groundtruth", test_scene, small_dataset, "--point=" + ",".join(map(str, pos)), "--intensity", str(I),
                   "--spot", "0,0,3:0,0,0:30:20")
    assert r.returncode == 0, r.stderr
    g = json.load(open(os.path.join(small_dataset, "groundtruth", "groundtruth.json")))
    assert [e["type"] for e in g["lights"]] == ["point", "spot"]
    pt = ds.load_groundtruth(g["lights"][0])
    ref = ds.load_image(i)
    mask = ds.coverage() == 1
    assert abs(pt[mask].mean() / ref[mask].mean() - 1) < 0.02
    # and per pixel, away from shadow edges, within noise
    assert np.median(np.abs(pt[mask] - ref[mask])) < 0.05 * ref[mask].mean()
    spot = ds.load_groundtruth(g["lights"][1])
    P = ds.positions()
    # outside the cutoff cone the spot light delivers nothing directly; inside it is lit
    v = P - np.array([0, 0, 3.0])
    ang = np.degrees(np.arccos(np.clip(-v[..., 2] / np.linalg.norm(v, axis=-1), -1, 1)))
    far = mask & (ang > 35)
    near = mask & (ang < 15) & (np.abs(P[..., 2]) < 1e-3)
    assert spot[near].mean() > 20 * max(spot[far].mean(), 1e-6)
    # re-running the same light renders nothing new
    r = run_module("pipeline", "groundtruth", test_scene, small_dataset, "--point=" + ",".join(map(str, pos)), "--intensity", str(I))
    assert r.returncode == 0 and "0 new" in r.stderr


def test_groundtruth_bad_input(small_dataset, test_scene, tmp_path):
    small_dataset = str(shutil.copytree(small_dataset, tmp_path / "ds"))
    r = run_module("pipeline", "groundtruth", test_scene, small_dataset, "--point", "1,2")
    assert r.returncode == 2 and "--point" in r.stderr
    r = run_module("pipeline", "groundtruth", test_scene, small_dataset, "--spot", "0,0,3:0,0,0:120")
    assert r.returncode == 2 and "--spot" in r.stderr
    other = tmp_path / "other.xml"
    other.write_text(open(test_scene).read().replace("0.6,0.3,0.2", "0.1,0.1,0.1"))
    r = run_module("pipeline", "groundtruth", other, small_dataset, "--point", "0,0,3")
    assert r.returncode == 2 and "not the scene" in r.stderr


def test_import_diligent(tmp_path):
    src = shared_path("data", "real", "diligent", "ballPNG")
    r = run_module("pipeline", "import", "diligent", src, "-o", tmp_path / "ball")
    assert r.returncode == 0, r.stderr
    ds = read_dataset(tmp_path / "ball")
    assert ds.n_lights == 96 and (ds.width, ds.height) == (612, 512)
    assert ds.manifest["pole"] == [0.0, 0.0, 1.0] and not ds.has_geometry
    dirs = np.loadtxt(os.path.join(src, "light_directions.txt"))
    np.testing.assert_allclose(ds.directions, dirs / np.linalg.norm(dirs, axis=1, keepdims=True), atol=1e-9)
    inten = np.loadtxt(os.path.join(src, "light_intensities.txt"))
    import imagecodecs

    raw = imagecodecs.imread(os.path.join(src, "001.png")).astype(np.float64) / 65535
    img = ds.load_image(0)
    m = ds.mask()
    assert 0.02 < m.mean() < 0.8
    np.testing.assert_allclose(img[m], (raw / inten[0])[m], rtol=1e-5, atol=1e-7)
    assert np.all(img[~m] == 0)
    # 16 bits survived (Pillow would have truncated to 8)
    assert len(np.unique(raw[m][:, 1])) > 300


def test_import_uwpsm(tmp_path):
    src = shared_path("data", "real", "uw-psm", "cat")
    r = run_module("pipeline", "import", "uwpsm", src, "-o", tmp_path / "cat")
    assert r.returncode == 0, r.stderr
    ds = read_dataset(tmp_path / "cat")
    assert ds.n_lights == 12 and (ds.width, ds.height) == (512, 340)
    L = np.loadtxt(os.path.join(os.path.dirname(src), "lights.txt"), skiprows=1)
    np.testing.assert_allclose(ds.directions, L / np.linalg.norm(L, axis=1, keepdims=True), atol=1e-6)
    assert 0.1 < ds.mask().mean() < 0.9 and ds.load_images().max() <= 1.0


def test_import_lp(tmp_path):
    from PIL import Image

    rng = np.random.default_rng(0)
    lines = ["3"]
    for i, d in enumerate([(0, 0, 1), (0.6, 0, 0.8), (0, 0.6, 0.8)]):
        a = rng.integers(0, 256, (10, 12, 3), dtype=np.uint8)
        Image.fromarray(a).save(tmp_path / f"im{i}.png")
        lines.append(f"im{i}.png {d[0]} {d[1]} {d[2]}")
    (tmp_path / "set.lp").write_text("\n".join(lines) + "\n")
    r = run_module("pipeline", "import", "lp", tmp_path / "set.lp", "-o", tmp_path / "ds")
    assert r.returncode == 0, r.stderr
    ds = read_dataset(tmp_path / "ds")
    assert ds.n_lights == 3 and ds.manifest["provenance"]["gamma"] == "srgb"
    a = np.asarray(Image.open(tmp_path / "im1.png"), np.float64) / 255
    lin = np.where(a <= 0.04045, a / 12.92, ((a + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(ds.load_image(1), lin, atol=1e-5)
    (tmp_path / "bad.lp").write_text("2\nim0.png 0 0 0\nim1.png 0 0 1\n")
    r = run_module("pipeline", "import", "lp", tmp_path / "bad.lp", "-o", tmp_path / "ds2")
    assert r.returncode == 2 and "zero vector" in r.stderr


def test_import_missing_source_exit_2(tmp_path):
    r = run_module("pipeline", "import", "diligent", tmp_path / "nope", "-o", tmp_path / "x")
    assert r.returncode == 2 and "not a directory" in r.stderr


@pytest.mark.parametrize("case", ["count 0", "grey+alpha", "non-UTF-8 name", "empty image", "16-bit then 8-bit"])
def test_lp_import_edge_cases_are_one_line_and_write_nothing(tmp_path, case):
    """The sweep's `.lp` cases (#27 class 8): each is one line and exit 2 with nothing
    written — except grey+alpha, which imports (the alpha is not light)."""
    import imagecodecs

    rng = np.random.default_rng(1)
    names = ["a.png", "b.png", "c.png"]
    for i, n in enumerate(names):
        if case == "grey+alpha":
            a = rng.integers(0, 256, (10, 12, 2), dtype=np.uint8)
        elif case == "16-bit then 8-bit" and i == 0:
            a = rng.integers(0, 65536, (10, 12, 3), dtype=np.uint16)
        else:
            a = rng.integers(0, 256, (10, 12, 3), dtype=np.uint8)
        (tmp_path / n).write_bytes(imagecodecs.png_encode(a))
    if case == "empty image":
        (tmp_path / "c.png").write_bytes(b"")
    dirs = ["0 0 1", "0.6 0 0.8", "0 0.6 0.8"]
    body = "".join(f"{n} {d}\n" for n, d in zip(names, dirs))
    lp = tmp_path / "set.lp"
    if case == "count 0":
        lp.write_text("0\n" + body)
    elif case == "non-UTF-8 name":
        lp.write_bytes(b"3\n" + body.replace("a.png", "\xe9.png").encode("latin-1"))
    else:
        lp.write_text("3\n" + body)
    r = run_module("pipeline", "import", "lp", lp, "-o", tmp_path / "ds")
    if case == "grey+alpha":
        assert r.returncode == 0, r.stderr
        img = read_dataset(tmp_path / "ds").load_image(0)
        assert np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 1], img[..., 2])
        return
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "ds").exists()
