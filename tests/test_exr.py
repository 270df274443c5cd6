"""The fast EXR reader (srbf.io._exrzip: libdeflate + compiled ZIP filter) against OpenEXR.

Every file the fast path decodes must give OpenEXR's values bit for bit; every file it
does not handle (other compressions, half or UINT channels, odd channel sets, corrupt
data) must go to OpenEXR, so that results and error messages stay OpenEXR's.
"""
import os

import numpy as np
import OpenEXR
import pytest

from srbf import DatasetWriter, SrbfError, read_dataset
from srbf._blas import SGEMM, project_lines
from srbf.io import _exrzip
from srbf.io.exr import planar_to_rgb, read_channels, read_planar_into, read_rgb, read_rgb_into, write_channels, write_rgb
from srbf.model.projection import _swap_blocks


def _openexr_rgb(path):
    with OpenEXR.File(str(path), separate_channels=True) as f:
        ch = {k: np.asarray(c.pixels, np.float32) for k, c in f.channels().items()}
    return np.stack([ch["R"], ch["G"], ch["B"]], -1)


def _write(path, channels: dict, compression):
    OpenEXR.File({"compression": compression, "type": OpenEXR.scanlineimage}, channels).write(str(path))


def _image(rng, h, w, kind="smooth"):
    if kind == "noise":  # incompressible mantissas: ZIP stores chunks raw
        return rng.standard_normal((h, w, 3)).astype(np.float32)
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([np.sin(x / 5.0) * y, np.cos(y / 3.0) + x, np.zeros_like(x, float)], -1).astype(np.float32)
    img[: h // 3] = 0  # a black band, as rendered backgrounds have
    return img


@pytest.mark.parametrize("h,w", [(1, 1), (5, 7), (16, 8), (17, 12), (33, 64), (64, 48)])
@pytest.mark.parametrize("comp", ["ZIP_COMPRESSION", "ZIPS_COMPRESSION", "NO_COMPRESSION"])
@pytest.mark.parametrize("kind", ["smooth", "noise"])
def test_fast_path_is_bit_exact(tmp_path, h, w, comp, kind):
    rng = np.random.default_rng(h * 100 + w)
    img = _image(rng, h, w, kind)
    p = tmp_path / "a.exr"
    _write(p, {"RGB": img}, getattr(OpenEXR, comp))
    ref = _openexr_rgb(p)
    fast = _exrzip.read_rgb_fast(str(p))
    assert fast is not None, "srbf's own layout must take the fast path"
    assert np.array_equal(fast[0].view(np.uint32), ref.view(np.uint32))
    assert fast[1] == float(np.abs(ref).max())
    # into a given image, the planar layout (contiguous and with lines apart), the channels
    out = np.full((h, w, 3), 7, np.float32)
    assert read_rgb_into(p, out) == float(np.abs(ref).max()) and np.array_equal(out, ref)
    pl = np.empty((h, 3, w), np.float32)
    read_planar_into(p, pl)
    assert np.array_equal(planar_to_rgb(pl), ref)
    batch = np.full((h, 3, 3, w), 5, np.float32)  # three images' lines interleaved
    read_planar_into(p, batch[:, 1])
    assert np.array_equal(planar_to_rgb(batch[:, 1]), ref)
    assert (batch[:, 0] == 5).all() and (batch[:, 2] == 5).all(), "neighbouring images untouched"
    ch = read_channels(p)
    assert sorted(ch) == ["B", "G", "R"] and np.array_equal(ch["G"], ref[..., 1])


def test_nonfinite_values_are_reported(tmp_path):
    img = _image(np.random.default_rng(0), 20, 16)
    for bad, expect in ((np.nan, np.isnan), (np.inf, np.isinf), (-np.inf, np.isinf)):
        img2 = img.copy()
        img2[11, 3, 1] = bad
        write_rgb(tmp_path / "a.exr", img2)
        out = np.empty_like(img2)
        assert expect(read_rgb_into(tmp_path / "a.exr", out))
        pl = np.empty((20, 3, 16), np.float32)
        assert expect(read_planar_into(tmp_path / "a.exr", pl))


@pytest.mark.parametrize("case", ["half", "rgba", "gray", "piz", "rle", "tiled"])
def test_other_files_go_through_openexr(tmp_path, case):
    rng = np.random.default_rng(3)
    img = _image(rng, 19, 13)
    p = tmp_path / "a.exr"
    if case == "half":
        write_rgb(p, img, half=True)
    elif case == "rgba":
        _write(p, {"RGBA": np.concatenate([img, np.ones((19, 13, 1), np.float32)], -1)}, OpenEXR.ZIP_COMPRESSION)
    elif case == "gray":
        _write(p, {"Y": img[..., 0].copy()}, OpenEXR.ZIP_COMPRESSION)
    elif case == "tiled":
        td = OpenEXR.TileDescription()
        td.xSize = td.ySize = 8
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.tiledimage, "tiles": td}, {"RGB": img}).write(str(p))
    else:
        _write(p, {"RGB": img}, OpenEXR.PIZ_COMPRESSION if case == "piz" else OpenEXR.RLE_COMPRESSION)
    if case in ("half", "gray"):
        assert _exrzip.read_rgb_fast(str(p)) is None
    if case in ("piz", "rle", "tiled"):
        assert _exrzip.read_channels_fast(str(p)) is None
    got = read_rgb(p)
    if case == "gray":
        np.testing.assert_array_equal(got, np.repeat(img[..., :1], 3, -1))
    elif case == "half":
        np.testing.assert_array_equal(got, img.astype(np.float16).astype(np.float32))
    else:
        np.testing.assert_array_equal(got, img)
    pl = np.empty((19, 3, 13), np.float32)
    read_planar_into(p, pl)
    np.testing.assert_array_equal(planar_to_rgb(pl), got)


def test_aov_channels_fast(tmp_path):
    rng = np.random.default_rng(4)
    ch = {n: rng.random((9, 10)).astype(np.float32) for n in ("P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "A")}
    write_channels(tmp_path / "aov.exr", ch)
    assert _exrzip.read_channels_fast(str(tmp_path / "aov.exr")) is not None
    got = read_channels(tmp_path / "aov.exr")
    assert sorted(got) == sorted(ch)
    for k in ch:
        np.testing.assert_array_equal(got[k], ch[k])


def test_corrupt_files_never_crash_and_never_disagree(tmp_path):
    """Flip bytes all over a file: the fast path either declines (and OpenEXR answers) or
    gives exactly what OpenEXR gives; reading never crashes and errors stay SrbfError."""
    rng = np.random.default_rng(5)
    # half the rows compressible (zlib streams with checksums), half noise (chunks stored raw)
    img = np.concatenate([_image(rng, 32, 24), _image(rng, 32, 24, "noise")])
    p = tmp_path / "a.exr"
    write_rgb(p, img)
    good = p.read_bytes()
    q = tmp_path / "b.exr"
    n_fast = 0
    for trial in range(300):
        b = bytearray(good)
        if trial % 3 == 0:  # truncation
            b = b[: rng.integers(0, len(b))]
        else:
            for _ in range(1 + trial % 4):
                b[rng.integers(0, len(b))] ^= 1 << int(rng.integers(0, 8))
        q.write_bytes(bytes(b))
        fast = _exrzip.read_rgb_fast(str(q))
        try:
            ref = _openexr_rgb(q)
        except Exception:
            ref = None
        if fast is not None:
            n_fast += 1
            if ref is not None:  # both read it: same shape, same bits (a shape mismatch is a disagreement too)
                assert fast[0].shape == ref.shape, f"trial {trial}: fast path {fast[0].shape}, OpenEXR {ref.shape}"
                assert np.array_equal(fast[0].view(np.uint32), ref.view(np.uint32)), f"trial {trial}"
        try:
            read_rgb(q)
        except SrbfError:
            pass
    assert n_fast > 0  # some flips (in pixel-free header bytes or raw data) still decode


def test_missing_file_and_wrong_shape(tmp_path):
    with pytest.raises(SrbfError, match="no such EXR"):
        read_rgb_into(tmp_path / "nope.exr", np.empty((2, 2, 3), np.float32))
    write_rgb(tmp_path / "a.exr", np.zeros((4, 6, 3), np.float32))
    with pytest.raises(SrbfError, match="differs"):
        read_rgb_into(tmp_path / "a.exr", np.empty((4, 5, 3), np.float32))
    with pytest.raises(SrbfError, match="differs"):
        read_planar_into(tmp_path / "a.exr", np.empty((4, 3, 5), np.float32))


@pytest.mark.parametrize("w", [8, 7])  # 7: lines not a whole number of 8-byte words (the scratch path)
def test_dataset_batches_match_images(tmp_path, w):
    rng = np.random.default_rng(6)
    n, h = 11, 18
    man = {"width": w, "height": h, "pole": [0, 0, 1], "sampling": "list", "lights": [{"direction": [0, 0, 1]} for _ in range(n)]}
    dw = DatasetWriter(tmp_path / "d", man)
    imgs = rng.random((n, h, w, 3)).astype(np.float32) * 3
    for i in range(n):
        dw.write_image(i, imgs[i])
    ds = read_dataset(tmp_path / "d")
    np.testing.assert_array_equal(ds.load_images(), imgs)
    seen = []
    for b0, batch, amax in ds.iter_batches(4, lines=True):
        assert batch.shape == (h, min(4, n - b0), 3, w)
        for j in range(batch.shape[1]):
            np.testing.assert_array_equal(planar_to_rgb(batch[:, j]), imgs[b0 + j])
        assert amax == float(np.abs(imgs[b0 : b0 + batch.shape[1]]).max())
        seen.append(b0)
    assert seen == [0, 4, 8]
    for b0, batch, _ in ds.iter_batches(5):
        np.testing.assert_array_equal(batch, imgs[b0 : b0 + 5])
    # a bad image stops the iteration with its name
    bad = imgs[6].copy()
    bad[2, 3, 0] = np.nan
    write_rgb(os.path.join(ds.path, "images", "0006.exr"), bad)
    with pytest.raises(SrbfError, match="0006.exr: contains NaN"):
        for _ in read_dataset(tmp_path / "d").iter_batches(4, lines=True):
            pass


@pytest.mark.parametrize("rows,cols", [(1, 1), (1, 5), (4, 1), (3, 7), (6, 4), (25, 9)])
def test_swap_blocks_is_a_transpose(rows, cols):
    a = np.arange(rows * cols * 3, dtype=np.float32).reshape(rows * cols, 3)
    ref = a.reshape(rows, cols, 3).transpose(1, 0, 2).reshape(rows * cols, 3).copy()
    _swap_blocks(a, rows, cols)
    np.testing.assert_array_equal(a, ref)


def test_project_lines():
    """Per line of a line-major batch (lines of a bigger buffer, as the fit's batches are):
    z += Aᵀ X and e += Σ w X², against float64 numpy."""
    rng = np.random.default_rng(7)
    H, n, k, T = 3, 9, 5, 13
    buf = rng.random((H, n + 2, T), dtype=np.float32)
    X = buf[:, :n]  # the batch's first n images: each line's block contiguous, lines apart
    A = rng.random((n, k), dtype=np.float32)
    w = rng.random(n, dtype=np.float32)
    z = rng.random((H, k, T), dtype=np.float32)
    e = rng.random((H, T))
    z_ref = z.astype(np.float64) + np.einsum("mk,ymt->ykt", A.astype(np.float64), X.astype(np.float64))
    e_ref = e + np.einsum("m,ymt->yt", w.astype(np.float64), X.astype(np.float64) ** 2)
    project_lines(SGEMM, X, A, w, z, e)
    np.testing.assert_allclose(z, z_ref, rtol=1e-6)
    np.testing.assert_allclose(e, e_ref, rtol=1e-6)


def test_absurd_data_window_allocates_nothing(tmp_path):
    """A header claiming a huge image in a small file goes to OpenEXR, which refuses it."""
    write_rgb(tmp_path / "a.exr", np.zeros((4, 4, 3), np.float32))
    b = bytearray((tmp_path / "a.exr").read_bytes())
    i = b.find(b"dataWindow\0box2i\0") + len("dataWindow\0box2i\0") + 4
    b[i + 8 : i + 12] = (1 << 26).to_bytes(4, "little")  # xMax: 4 lines of 2^26 pixels, 3 GB of float32
    (tmp_path / "b.exr").write_bytes(bytes(b))
    assert _exrzip.read_channels_fast(str(tmp_path / "b.exr")) is None
    assert _exrzip.read_rgb_fast(str(tmp_path / "b.exr")) is None
    with pytest.raises(SrbfError):
        read_rgb(tmp_path / "b.exr")
