import json
import os

import numpy as np
import pytest

from srbf import DatasetError, DatasetWriter, read_dataset
from srbf.io.exr import atomic_path, read_rgb, write_rgb


def _manifest(n=3, w=8, h=4):
    return {"width": w, "height": h, "pole": [0, 0, 1], "irradiance": np.pi,
            "lights": [{"direction": [0, 0, 1]} for _ in range(n)], "sampling": "list"}


def test_roundtrip(tmp_path):
    w = DatasetWriter(tmp_path / "d", _manifest())
    imgs = np.random.default_rng(1).random((3, 4, 8, 3)).astype(np.float32)
    for i in range(3):
        w.write_image(i, imgs[i])
    w.write_aov(np.ones((4, 8, 3)), np.zeros((4, 8, 3)), np.full((4, 8), 0.5))
    ds = read_dataset(tmp_path / "d")
    assert ds.n_lights == 3 and (ds.width, ds.height) == (8, 4)
    np.testing.assert_array_equal(ds.load_images(), imgs)
    assert ds.load_images().dtype == np.float32
    assert ds.mask().all() and ds.positions().shape == (4, 8, 3)
    m = json.load(open(tmp_path / "d" / "manifest.json"))
    assert m["format"] == "srbf-lightstack" and m["version"] == 1


def test_unknown_version_rejected(tmp_path):
    DatasetWriter(tmp_path / "d", _manifest())
    p = tmp_path / "d" / "manifest.json"
    m = json.load(open(p))
    m["version"] = 2
    p.write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="version 2"):
        read_dataset(tmp_path / "d")


def test_different_dataset_refused(tmp_path):
    DatasetWriter(tmp_path / "d", _manifest())
    with pytest.raises(DatasetError, match="different dataset"):
        DatasetWriter(tmp_path / "d", _manifest(w=16))
    DatasetWriter(tmp_path / "d", _manifest())  # same identity: resume is fine


def test_nonunit_direction_rejected(tmp_path):
    m = _manifest()
    m["lights"][1]["direction"] = [0, 0, 2]
    DatasetWriter(tmp_path / "d", m)
    with pytest.raises(DatasetError, match="not a unit vector"):
        read_dataset(tmp_path / "d")


def test_nan_image_rejected(tmp_path):
    w = DatasetWriter(tmp_path / "d", _manifest(n=1))
    img = np.zeros((4, 8, 3), np.float32)
    img[0, 0, 0] = np.nan
    w.write_image(0, img)
    assert not w.image_done(0)
    with pytest.raises(DatasetError, match="NaN"):
        read_dataset(tmp_path / "d").load_image(0)


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    p = tmp_path / "x.exr"
    write_rgb(p, np.ones((2, 2, 3)))
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            open(tmp, "wb").write(b"partial")
            raise RuntimeError("boom")
    np.testing.assert_array_equal(read_rgb(p), np.ones((2, 2, 3)))
    assert os.listdir(tmp_path) == ["x.exr"]


def test_shared_light_dicts_get_their_own_images(tmp_path):
    """``[{...}] * n`` repeats one dict: each light must still get its own image file,
    and the caller's manifest is left as it was."""
    man = _manifest(n=3)
    man["lights"] = [{"direction": [0, 0, 1]}] * 3
    w = DatasetWriter(tmp_path / "d", man)
    imgs = np.random.default_rng(2).random((3, 4, 8, 3)).astype(np.float32)
    for i in range(3):
        w.write_image(i, imgs[i])
    assert "image" not in man["lights"][0]
    ds = read_dataset(tmp_path / "d")
    assert [ds.image_path(i) for i in range(3)] == [os.path.join(ds.path, "images", f"{i:04d}.exr") for i in range(3)]
    np.testing.assert_array_equal(ds.load_images(), imgs)


def test_geometry_is_read_once_and_handed_out_as_copies(tmp_path, monkeypatch):
    """positions(), normals() and coverage() read aov.exr once per Dataset, and what they
    return is the caller's to change."""
    import srbf.io.geometry as geometry

    w = DatasetWriter(tmp_path / "d", {"width": 5, "height": 4, "pole": [0, 0, 1], "sampling": "list",
                                       "lights": [{"direction": [0, 0, 1]}, {"direction": [0.6, 0, 0.8]}]})
    rng = np.random.default_rng(3)
    P, N, A = rng.random((4, 5, 3)), rng.random((4, 5, 3)), rng.random((4, 5))
    w.write_aov(P, N, A)
    for i in range(2):
        w.write_image(i, rng.random((4, 5, 3)).astype(np.float32))
    reads = []
    real = geometry.read_channels  # the geometry part of Dataset (srbf/io/geometry.py) reads aov.exr
    monkeypatch.setattr(geometry, "read_channels", lambda p: reads.append(p) or real(p))
    ds = read_dataset(tmp_path / "d")
    np.testing.assert_array_equal(ds.positions(), P.astype(np.float32))
    np.testing.assert_array_equal(ds.normals(), N.astype(np.float32))
    cov = ds.coverage()
    np.testing.assert_array_equal(cov, A.astype(np.float32))
    cov[:] = -1
    np.testing.assert_array_equal(ds.coverage(), A.astype(np.float32))
    assert len(reads) == 1


def test_the_manifest_is_read_only(tmp_path):
    """A Dataset's manifest cannot change under the directions, frame and geometry derived
    from it; it still serializes, compares and copies like the dict it was."""
    import copy
    import pickle

    w = DatasetWriter(tmp_path / "d", _manifest())
    for i in range(3):
        w.write_image(i, np.zeros((4, 8, 3), np.float32))
    ds = read_dataset(tmp_path / "d")
    for change in (lambda m: m.__setitem__("width", 7), lambda m: m["lights"].append({}), lambda m: m["lights"][0].update(direction=[1, 0, 0]),
                   lambda m: m["pole"].__setitem__(0, 1.0), lambda m: m.pop("lights"), lambda m: m["lights"].sort()):
        with pytest.raises(TypeError, match="read-only"):
            change(ds.manifest)
    assert ds.width == 8 and ds.manifest["pole"] == [0, 0, 1] and json.loads(json.dumps(ds.manifest)) == json.load(open(tmp_path / "d" / "manifest.json"))
    mine = copy.deepcopy(ds.manifest)
    mine["lights"][0]["direction"] = [1.0, 0.0, 0.0]  # a copy is the caller's own
    assert ds.manifest["lights"][0]["direction"] != [1.0, 0.0, 0.0]
    again = pickle.loads(pickle.dumps(ds))
    assert again.manifest == ds.manifest and np.array_equal(again.directions, ds.directions)
    sub = ds.subset([2, 0])
    assert sub.n_lights == 2 and ds.n_lights == 3


def test_metrics_take_the_reference_first():
    """scikit-image's order, ``(image_true, image_test)``: the HDR PSNR's peak is the
    reference's; the accumulator agrees with the one-shot metrics."""
    from srbf.metrics import PSNRAccumulator, psnr, psnr_hdr, ssim

    rng = np.random.default_rng(0)
    ref = rng.uniform(0, 4, (16, 16, 3))
    test = ref * 0.5
    assert psnr_hdr(ref, test) == pytest.approx(10 * np.log10(ref.max() ** 2 / np.mean((ref - test) ** 2)))
    assert psnr_hdr(ref, test) != pytest.approx(psnr_hdr(test, ref))
    acc = PSNRAccumulator(with_ssim=True)
    acc.add(ref, test)
    assert acc.psnr_hdr() == pytest.approx(psnr_hdr(ref, test)) and acc.psnr() == pytest.approx(psnr(ref, test))
    assert acc.ssim() == pytest.approx(ssim(ref, test))
