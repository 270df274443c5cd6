"""Large captures (#23), first piece: images that need never be whole in memory.

EXR strips (written and read a block of lines at a time), rendering in crop windows
(resumable per window), the position/normal pass in strips, a dataset written as a dome
delivers it (8-bit JPEGs + .lp) and imported back strip by strip.  Memory itself is
measured by the scaling table (README), not here; these check that the windowed paths
give the images the whole ones do.
"""
import json
import os

import numpy as np
import pytest

from srbf import SrbfError, read_dataset
from srbf.io.exr import StripWriter, exr_shape, read_channels, read_rgb, read_rows

from .conftest import ROOT, run_module


def test_strips_write_and_read_the_image_whole_writes(tmp_path):
    rng = np.random.default_rng(0)
    a = (rng.random((70, 53, 3)) * 4).astype(np.float32)
    with StripWriter(tmp_path / "s.exr", 53, 70) as w:
        for y in range(0, 70, 16):
            w.write(a[y : y + 16])
    np.testing.assert_array_equal(read_rgb(tmp_path / "s.exr"), a)  # srbf's fast reader takes it too
    assert exr_shape(tmp_path / "s.exr")[:2] == (70, 53)
    np.testing.assert_array_equal(read_rows(tmp_path / "s.exr", 17, 40), a[17:40])
    with StripWriter(tmp_path / "c.exr", 53, 70, channels=("P.X", "A")) as w:
        w.write(a[..., :2])
    c = read_channels(tmp_path / "c.exr")
    np.testing.assert_array_equal(c["A"], a[..., 1])
    # too few lines, a wrong strip, lines out of range: an error, and no file
    with pytest.raises(SrbfError, match="16 of 70 lines"):
        with StripWriter(tmp_path / "short.exr", 53, 70) as w:
            w.write(a[:16])
    with pytest.raises(SrbfError, match="shape"):
        with StripWriter(tmp_path / "bad.exr", 53, 70) as w:
            w.write(a[:16, :50])
    assert not any(p.name.startswith(("short", "bad", ".tmp-")) for p in tmp_path.iterdir())
    with pytest.raises(SrbfError, match="outside"):
        read_rows(tmp_path / "s.exr", 60, 80)


def test_line_ranges_read_only_their_chunks_and_match_openexr(tmp_path, monkeypatch):
    from srbf.io import _exrzip

    rng = np.random.default_rng(1)
    smooth = np.linspace(0, 3, 61 * 37 * 3, dtype=np.float32).reshape(61, 37, 3)  # ZIP helps
    noise = rng.standard_normal((61, 37, 3)).astype(np.float32)  # chunks stored raw
    for name, a in (("smooth", smooth), ("noise", noise)):
        with StripWriter(tmp_path / f"{name}.exr", 37, 61) as w:
            w.write(a)
        for y0, y1 in ((0, 61), (0, 16), (16, 48), (5, 6), (17, 40), (48, 61), (60, 61)):
            fast = _exrzip.read_rows_fast(str(tmp_path / f"{name}.exr"), y0, y1)
            assert fast is not None
            np.testing.assert_array_equal(fast[0], a[y0:y1])
            assert fast[1] == np.abs(a[y0:y1]).max()  # the range's own maximum
    with monkeypatch.context() as m:  # OpenEXR's reader (no libdeflate) gives the same lines
        m.setattr(_exrzip, "_deflate", None)
        np.testing.assert_array_equal(read_rows(tmp_path / "noise.exr", 17, 40), noise[17:40])
    bad = tmp_path / "cut.exr"  # a file cut short: the fast path declines, OpenEXR reports it
    bad.write_bytes((tmp_path / "smooth.exr").read_bytes()[:-200])
    assert _exrzip.read_rows_fast(str(bad), 48, 61) is None
    with pytest.raises(SrbfError, match="not a readable EXR"):
        read_rows(bad, 48, 61)


def test_windowed_render_matches_the_whole_one_and_resumes_per_window(tmp_path, test_scene, monkeypatch):
    from pipeline import render_dataset
    from pipeline.scene import LoadedScene

    args = dict(grid="2x3", size=(40, 30), spp=16, progress=False)
    whole = render_dataset(test_scene, tmp_path / "whole", **args)
    assert whole["windows"] == 1
    r = render_dataset(test_scene, tmp_path / "win", window=8, **args)
    assert (r["windows"], r["window_rows"]) == (4, 8)  # 8 + 8 + 8 + 6 lines
    A, B = read_dataset(tmp_path / "win"), read_dataset(tmp_path / "whole")
    assert A.manifest["identity"]["window_rows"] == 8 and "window_rows" not in B.manifest["identity"]
    # the position/normal pass, cast in strips, is the whole pass exactly
    for k, v in read_channels(tmp_path / "whole" / "aov.exr").items():
        np.testing.assert_array_equal(read_channels(tmp_path / "win" / "aov.exr")[k], v)
    wi, wh = A.load_images(), B.load_images()
    np.testing.assert_allclose(wi[:, :8], wh[:, :8], atol=1e-5)  # window 0 keeps the seed: the same samples
    other = render_dataset(test_scene, tmp_path / "seed1", seed=1, **args)  # noise of an independent render
    assert other["rendered"] == 6
    noise = np.mean((read_dataset(tmp_path / "seed1").load_images()[:, 8:] - wh[:, 8:]) ** 2)
    err = np.mean((wi[:, 8:] - wh[:, 8:]) ** 2)
    assert 0 < err < 1.5 * noise  # the other windows: independent noise, nothing else (a shifted window would be far off)
    assert not (tmp_path / "win" / ".windows").exists()

    # interrupted after 7 windows: those are kept, a rerun renders the other 17 and gives the same images
    calls = {"n": 0}
    real = LoadedScene.render_window

    def stop_after_7(self, y0, y1, seed=None):
        if calls["n"] == 7:
            raise KeyboardInterrupt
        calls["n"] += 1
        return real(self, y0, y1, seed)

    monkeypatch.setattr(LoadedScene, "render_window", stop_after_7)
    with pytest.raises(KeyboardInterrupt):
        render_dataset(test_scene, tmp_path / "cut", window=8, **args)
    names = sorted(os.listdir(tmp_path / "cut" / "images"))
    assert names == ["0000.exr"]  # light 0's four windows joined; light 1's three wait in .windows
    assert sorted(os.listdir(tmp_path / "cut" / ".windows" / "0001")) == ["w00000.exr", "w00001.exr", "w00002.exr"]
    calls["n"] = -100
    r = render_dataset(test_scene, tmp_path / "cut", window=8, **args)
    assert calls["n"] == -100 + 24 - 7 and (r["kept"], r["rendered"]) == (1, 5)
    np.testing.assert_array_equal(read_dataset(tmp_path / "cut").load_images(), wi)
    assert not (tmp_path / "cut" / ".windows").exists()
    # other windows: another dataset (its noise differs), refused with nothing lost
    p = run_module("pipeline", "render", test_scene, "-o", tmp_path / "win", "--grid", "2x3", "--size", "40x30", "--spp", "16",
                   "--window-rows", "10")
    assert p.returncode == 2 and "different dataset" in p.stderr and len(os.listdir(tmp_path / "win" / "images")) == 6


def test_export_lp_and_import_back_as_a_dome_delivers_it(tmp_path, small_dataset):
    p = run_module("pipeline", "export", "lp", small_dataset, "-o", tmp_path / "cap", "--quality", "95")
    assert p.returncode == 0, p.stderr
    lp = (tmp_path / "cap" / "dirs.lp").read_text().split("\n")
    ds = read_dataset(small_dataset)
    assert int(lp[0]) == ds.n_lights and lp[1].startswith("img_0000.jpg ")
    p = run_module("pipeline", "import", "lp", tmp_path / "cap" / "dirs.lp", "-o", tmp_path / "imp")
    assert p.returncode == 0, p.stderr
    im = read_dataset(tmp_path / "imp")
    # the directions: the world's turned into the camera's by a rotation (not a mirror), x to the image's right
    R, *_ = np.linalg.lstsq(ds.directions, im.directions, rcond=None)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-6)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-6)
    cam = np.array(ds.manifest["camera"]["to_world"])[:3, :3]
    np.testing.assert_allclose(-cam[:, 2] @ R, [0, 0, 1], atol=1e-6)  # towards the camera: +z
    import mitsuba as mi

    from pipeline.scene import LoadedScene, SceneSpec

    sc = LoadedScene(SceneSpec(ds.manifest["provenance"]["scene"], size=(ds.width, ds.height), spp=1))
    ray, _ = sc.sensor.sample_ray(0.0, 0.5, mi.Point2f(0.9, 0.5), mi.Point2f(0.5, 0.5))  # a ray to the image's right
    assert (np.array(ray.d).ravel() @ R)[0] > 0.2
    # the pixels: the linear images through 8-bit sRGB JPEG and back (within JPEG's error, in sRGB)
    from srbf.io.colour import linear_to_srgb

    a, b = (linear_to_srgb(np.clip(x, 0, 1)) for x in (ds.load_images(), im.load_images()))
    assert 10 * np.log10(1 / np.mean((a - b) ** 2)) > 30
    # a rerun replaces its own export; a folder of someone else's is refused
    assert run_module("pipeline", "export", "lp", small_dataset, "-o", tmp_path / "cap").returncode == 0
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    p = run_module("pipeline", "export", "lp", small_dataset, "-o", tmp_path / "mine")
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and (tmp_path / "mine" / "notes.txt").read_text() == "keep"


def test_large_images_are_checked_in_strips(tmp_path, monkeypatch):
    """Above LARGE_PIXELS a finished image is checked strip by strip (never read whole): a
    NaN in its last strip still marks it unfinished."""
    import srbf.io.dataset as dsm
    from srbf.io.dataset import DatasetWriter

    monkeypatch.setattr(dsm, "LARGE_PIXELS", 100)  # the name dataset.py checks against
    man = {"width": 20, "height": 600, "pole": [0, 0, 1], "azimuth_axis": [1, 0, 0], "irradiance": np.pi,
           "lights": [{"direction": [0, 0, 1]}, {"direction": [0.6, 0, 0.8]}], "sampling": "list", "list": {"source": "t"}}
    w = DatasetWriter(tmp_path / "d", json.loads(json.dumps(man)))
    img = np.ones((600, 20, 3), np.float32)
    w.write_image(0, img)
    img[590, 3, 1] = np.nan
    w.write_image(1, img)
    monkeypatch.setattr(dsm, "read_rgb", None)  # a whole read would fail
    assert w.image_done(0) and not w.image_done(1)


@pytest.mark.parametrize("basis,k", [("srbf", 25), ("hsh", 9)])
def test_out_of_core_coding_writes_the_in_memory_file_byte_for_byte(tmp_path, small_dataset, basis, k):
    """Maps on disk (a MapFile) go through bitstream 2's coder a strip or a plane at a time
    and give the very bytes of the in-memory coder; the strip-by-strip fit gives the
    in-memory fit's weights to float rounding."""
    import filecmp

    import srbf
    from srbf.codec.outofcore import MapFile, fit_to_file

    ds = read_dataset(small_dataset)
    r = srbf.fit(ds, basis=basis, k=k)
    with MapFile(*r.maps.shape[:3], directory=tmp_path) as mf:
        mf.write_rows(0, r.maps)
        kw = dict(bpp=1.0, frame=ds.frame, irradiance=ds.irradiance, fit_info=r.info)
        srbf.encode_maps(r.maps, r.basis, ds.directions, tmp_path / "mem.srbf", **kw)
        srbf.encode_maps(mf, r.basis, ds.directions, tmp_path / "ooc.srbf", **kw)
        srbf.encode_maps(r.maps, r.basis, ds.directions, tmp_path / "mem3.srbf", tile=8, **kw)  # bitstream 3 too
        srbf.encode_maps(mf, r.basis, ds.directions, tmp_path / "ooc3.srbf", tile=8, **kw)
    assert filecmp.cmp(tmp_path / "mem.srbf", tmp_path / "ooc.srbf", shallow=False)
    assert filecmp.cmp(tmp_path / "mem3.srbf", tmp_path / "ooc3.srbf", shallow=False)
    mf, info = fit_to_file(ds, r.basis, r.info["method"], scratch=tmp_path, strip_bytes=64 << 10)  # strips of a few lines
    assert info["strip_rows"] < ds.height
    with mf:
        for i in range(k):
            np.testing.assert_allclose(mf[i], r.maps[i], rtol=1e-5, atol=1e-6)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith("srbf-")]  # scratch removed


def test_out_of_core_coder_reads_the_maps_once_and_each_plane_once_a_walk(tmp_path, small_dataset, monkeypatch):
    """The coder's passes over data on disk: the maps' max |value| comes from their
    writes (NaN included), the frame pass reads them once, and the rate model's
    histograms are taken in the wavelet pass — every plane is read once by the wavelet and
    once by each walk of the rate search, no more (at k = 49 and 50 Mpx a pass is 30 GB)."""
    import srbf
    from srbf.codec import outofcore, scratch
    from srbf.codec.outofcore import MapFile, PlaneFile

    ds = read_dataset(small_dataset)
    r = srbf.fit(ds, basis="srbf", k=16)
    k, H, W, _ = r.maps.shape
    with MapFile(k, H, W, directory=tmp_path, rows=16) as mf:
        mf.write_rows(0, r.maps)
        reads = {"maps": 0, "planes": 0}
        real_read = scratch._Scratch._read

        def counted(self, offset, count):
            reads["planes" if isinstance(self, PlaneFile) else "maps"] += count
            return real_read(self, offset, count)

        monkeypatch.setattr(scratch._Scratch, "_read", counted)
        assert mf.max_abs() == float(np.abs(r.maps).max()) and reads["maps"] == 0
        res = srbf.encode_maps(mf, r.basis, ds.directions, tmp_path / "ooc.srbf", bpp=1.0, frame=ds.frame, fit_info=r.info)
        walks = res.rate_control["rounds"]
        n = outofcore.n_planes(k, True)
        assert reads["planes"] == n * H * W * (1 + len(walks))
        # the frame pass, and the energy order's and the colour KLT's subsamples (every line at this size)
        assert reads["maps"] == 3 * r.maps.size
        bad = r.maps[:, :16].copy()
        bad[3, 5, 7, 1] = np.nan
        mf.write_rows(0, bad)
        assert np.isnan(mf.max_abs())
        mf.write_rows(0, r.maps[:, :16])  # written again: the line maxima are the new lines'
        assert mf.max_abs() == float(np.abs(r.maps).max())
    with MapFile(k, H, W, directory=tmp_path) as part:  # lines never written: read
        part.write_rows(0, r.maps[:, :8])
        assert part.max_abs() == float(np.abs(r.maps[:, :8]).max())


def test_planes_on_disk_past_the_page_cache_read_back_what_was_written(tmp_path, small_dataset, monkeypatch):
    """O_DIRECT scratch (planes larger than the page cache): aligned spans go direct, the
    rest (unaligned offsets, lengths and memory) through the page cache, and every read
    gives back what was written — and the coder's file is the in-memory coder's."""
    import errno
    import filecmp

    import srbf
    from srbf.codec import scratch
    from srbf.codec.large import decode_out_of_core
    from srbf.codec.outofcore import MapFile, PlaneFile

    rng = np.random.default_rng(3)
    N, H, W = 3, 37, 53  # a plane of 7844 bytes: unaligned planes, rows and tails
    ref = rng.standard_normal((N, H, W)).astype(np.float32)
    with PlaneFile(N, H, W, tmp_path, direct=True) as pf:
        if pf._dfd is None:
            pytest.skip("this file system has no O_DIRECT")
        assert pf.stride * 4 % 4096 == 0
        for y0 in range(0, H, 10):
            pf.write_rows(y0, ref[:, y0 : y0 + 10])
        np.testing.assert_array_equal(pf[0:N], ref)
        big = rng.standard_normal((H * 4, W * 8)).astype(np.float32)
    with PlaneFile(2, H * 4, W * 8, tmp_path, direct=True) as pf:
        pf.write_plane(1, big[:, :])  # aligned memory or not, both go through
        pf.write_plane(0, big[::-1].copy())
        np.testing.assert_array_equal(pf.plane(1), big)
        np.testing.assert_array_equal(pf.plane(0), big[::-1])
        back = pf.plane(1)
        assert back.ctypes.data % 4096 == 0  # read into aligned memory, written from it directly
        pf.write_plane(0, back)
        pf.forget()
        np.testing.assert_array_equal(pf.plane(0), big)
    for refuse in ("pwritev", "preadv"):  # a file system that opens O_DIRECT but refuses its transfers
        with PlaneFile(2, H * 4, W * 8, tmp_path, direct=True) as pf, monkeypatch.context() as m:
            real = getattr(scratch.os, refuse)

            def refused(fd, *a, real=real, pf=pf):
                if fd == pf._dfd:
                    raise OSError(errno.EINVAL, "Invalid argument")
                return real(fd, *a)

            m.setattr(scratch.os, refuse, refused)
            pf.write_plane(0, big)
            np.testing.assert_array_equal(pf.plane(0), big)
            assert pf._direct_off
    monkeypatch.setattr(scratch, "_mem_available", lambda: 1)  # every PlaneFile goes direct
    ds = read_dataset(small_dataset)
    r = srbf.fit(ds, basis="srbf", k=9)
    kw = dict(bpp=1.0, frame=ds.frame, fit_info=r.info)
    with MapFile(*r.maps.shape[:3], directory=tmp_path) as mf:
        mf.write_rows(0, r.maps)
        srbf.encode_maps(r.maps, r.basis, ds.directions, tmp_path / "mem.srbf", **kw)
        srbf.encode_maps(mf, r.basis, ds.directions, tmp_path / "ooc.srbf", **kw)
    assert filecmp.cmp(tmp_path / "mem.srbf", tmp_path / "ooc.srbf", shallow=False)
    a, b = srbf.decode(tmp_path / "ooc.srbf"), decode_out_of_core(tmp_path / "ooc.srbf", scratch=tmp_path, strip_bytes=32 << 10)
    with b.maps:  # the decoder's planes on disk, direct too
        for i in range(9):
            np.testing.assert_array_equal(b.maps[i], a.maps[i])


def test_encode_goes_out_of_core_beyond_its_memory_and_says_so(tmp_path, small_dataset, monkeypatch):
    import srbf
    from srbf.codec import wavelet

    ds = read_dataset(small_dataset)
    mem = srbf.encode(ds, tmp_path / "mem.srbf", k=25, bpp=1.0, hold_out=8)
    ooc = srbf.encode(ds, tmp_path / "ooc.srbf", k=25, bpp=1.0, hold_out=8, memory=64 << 20, scratch=tmp_path)
    assert mem.rate_control.get("out_of_core") is None and ooc.rate_control["out_of_core"]["memory"] == 64 << 20
    a, b = srbf.evaluate_file(tmp_path / "mem.srbf", ds), srbf.evaluate_file(tmp_path / "ooc.srbf", ds)
    # the fits differ by float rounding (a different tiling of the same sums), so the rate search may stop a step apart
    assert abs(a["held_out"]["psnr_db"] - b["held_out"]["psnr_db"]) < 0.1 and abs(mem.file_bytes - ooc.file_bytes) <= 0.01 * mem.file_bytes
    assert not [p for p in tmp_path.iterdir() if p.name.startswith("srbf-")]
    p = run_module("srbf", "encode", small_dataset, "-o", tmp_path / "cli.srbf", "--memory", "64M", "--bpp", "1")
    assert p.returncode == 0 and "out of core" in p.stderr, p.stderr
    # what cannot be coded out of core is refused with the numbers, nothing written
    for kw in ({"basis": "pca"}, {"raw": True}, {"allocation": "equal"}):
        with pytest.raises(SrbfError, match="out of core only the linear bases"):
            srbf.encode(ds, tmp_path / "no.srbf", memory=64 << 20, **({"bpp": 1.0} | kw))
    for bad in ("10M", "lots"):
        p = run_module("srbf", "encode", small_dataset, "-o", tmp_path / "no.srbf", "--memory", bad)
        assert p.returncode == 2 and "--memory" in p.stderr
    assert not (tmp_path / "no.srbf").exists()
    # interrupted while coding: no output, no scratch left
    monkeypatch.setattr(wavelet, "encode_planes_v2", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        srbf.encode(ds, tmp_path / "cut.srbf", k=25, bpp=1.0, memory=64 << 20, scratch=tmp_path)
    assert not (tmp_path / "cut.srbf").exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(("srbf-", ".tmp-"))]


def test_decode_out_of_core_gives_the_in_memory_maps_and_images(tmp_path, small_dataset):
    import srbf
    from srbf.codec.large import decode_out_of_core as decode_to_file

    ds = read_dataset(small_dataset)
    f = tmp_path / "a.srbf"
    srbf.encode(ds, f, k=16, bpp=1.0)
    srbf.encode(ds, tmp_path / "t.srbf", k=16, bpp=1.0, tile=8)
    for g in (f, tmp_path / "t.srbf"):  # bitstreams 2 and 3
        a = srbf.decode(g)
        b = decode_to_file(g, scratch=tmp_path, strip_bytes=32 << 10)
        with b.maps:
            for i in range(16):  # plane by plane and strip by strip: the same arithmetic
                np.testing.assert_array_equal(b.maps[i], a.maps[i])
    for args in ((), ("--out-of-core", "--scratch", tmp_path)):
        p = run_module("srbf", "decode", f, "-o", tmp_path / f"d{len(args)}", *args)
        assert p.returncode == 0, p.stderr
        assert ("out of core" in p.stderr) == bool(args)
    np.testing.assert_allclose(read_dataset(tmp_path / "d3").load_images(), read_dataset(tmp_path / "d0").load_images(), atol=1e-5)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(("srbf-", ".tmp-"))]
    # a version-1 file is decoded in memory, as before
    srbf.encode(ds, tmp_path / "v1.srbf", k=9, bpp=1.0, allocation="equal")
    with pytest.raises(SrbfError, match="bitstream 2"):
        decode_to_file(tmp_path / "v1.srbf")
    p = run_module("srbf", "decode", tmp_path / "v1.srbf", "-o", tmp_path / "v1", "--out-of-core")
    assert p.returncode == 2 and "bitstream 2" in p.stderr and not (tmp_path / "v1").exists()


@pytest.mark.slow  # a Dask LocalCluster: make test-all
def test_dask_encode_is_the_local_out_of_core_encode_byte_for_byte(tmp_path, small_dataset):
    """``srbf encode --scheduler``: a real ``dask scheduler`` and two ``dask worker``
    processes on loopback fit the strips; the file is the local run's, byte for byte."""
    import socket
    import subprocess
    import sys

    import srbf

    pytest.importorskip("distributed")
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{port}"
    logs = open(tmp_path / "dask.log", "w")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, *filter(None, [os.environ.get("PYTHONPATH")])]))  # this checkout's srbf
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], stdout=logs, stderr=logs,
                              env=env, cwd=ROOT)]
    try:
        from distributed import Client

        procs += [subprocess.Popen([dask, "worker", addr, "--nworkers", "1", "--nthreads", "1", "--no-dashboard", "--name", f"w{i}"],
                                   stdout=logs, stderr=logs, env=env, cwd=ROOT) for i in range(2)]
        with Client(addr, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        ds = read_dataset(small_dataset)
        local = srbf.encode(ds, tmp_path / "local.srbf", k=25, bpp=1.0, memory=64 << 20)
        p = run_module("srbf", "encode", small_dataset, "-o", tmp_path / "dask.srbf", "--k", "25", "--bpp", "1", "--memory", "64M",
                       "--scheduler", addr, "--json")
        assert p.returncode == 0, p.stderr
        assert local.rate_control["out_of_core"] and (tmp_path / "dask.srbf").read_bytes() == (tmp_path / "local.srbf").read_bytes()
    finally:
        for q in procs[::-1]:
            q.terminate()
        for q in procs:
            q.wait(timeout=30)
        logs.close()
    # no scheduler there: one line, exit 2, nothing written
    p = run_module("srbf", "encode", small_dataset, "-o", tmp_path / "none.srbf", "--scheduler", addr)
    assert p.returncode == 2 and "cannot connect" in p.stderr and not (tmp_path / "none.srbf").exists()
