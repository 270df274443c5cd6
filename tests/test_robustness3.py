"""The third adversarial sweep (#40): reruns that would delete a user's files, outputs that
would replace devices and FIFOs, scratch that outlived a crash, tracebacks, wrong data
with exit 0, and the API's region/level arguments and the tile server.  Each case was
failing before; each is held here on other file names and other commands of its class."""
import json
import os
import shutil
import stat
import subprocess
import sys
import urllib.error
import urllib.request

import numpy as np
import pytest

import srbf

from .conftest import ROOT, run_module
from .test_robustness import _lp_capture, assert_refused, craft, run_limited_many, tree_digest


@pytest.fixture(scope="module")
def coded(small_dataset, tmp_path_factory):
    d = tmp_path_factory.mktemp("r3")
    ds = srbf.read_dataset(small_dataset)
    sh, ptm = d / "sh.srbf", d / "ptm.srbf"
    srbf.encode(ds, sh, basis="sh", k=4, raw=True)
    srbf.encode(ds, ptm, basis="ptm", raw=True)
    cap = _lp_capture(d / "cap")
    return {"ds": small_dataset, "sh": str(sh), "ptm": str(ptm), "lp": str(cap), "dir": d}


# -- 1. a rerun replaces only what an earlier run wrote --------------------------------------------
def _command(files, which, out):
    return {"decode": ("srbf", "decode", files["sh"], "-o", out),
            "export-relight": ("srbf", "export-relight", files["ptm"], "-o", out),
            "export-web": ("srbf", "export-web", files["sh"], "-o", out),
            "export lp": ("pipeline", "export", "lp", files["ds"], "-o", out),
            "import lp": ("pipeline", "import", "lp", files["lp"], "-o", out)}[which]


@pytest.mark.parametrize("which", ["decode", "export-relight", "export-web", "export lp", "import lp"])
def test_a_rerun_never_deletes_a_users_file(coded, tmp_path, which):
    """A user's note beside (or below) an earlier output, or an edited output file: the rerun
    names it, exits 2 and touches nothing; the untouched output is replaced as before."""
    out = tmp_path / "out"
    cmd = _command(coded, which, out)
    assert run_module(*cmd).returncode == 0
    assert run_module(*cmd).returncode == 0  # its own earlier output: replaced whole
    sub = next((p for p in sorted(out.iterdir()) if p.is_dir()), out)
    for note in (out / "NOTES.txt", sub / "NOTES.txt"):
        note.write_text("mine")
        before = tree_digest(out)
        r = run_module(*cmd)
        assert_refused(r, os.path.relpath(note, out))
        assert tree_digest(out) == before and note.read_text() == "mine"
        note.unlink()
    victim = next(p for p in sorted(out.rglob("*")) if p.is_file() and p.name != ".srbf-written")
    victim.write_bytes(victim.read_bytes() + b"edited")  # an output the user changed since
    before = tree_digest(out)
    assert_refused(run_module(*cmd), os.path.relpath(victim, out))
    assert tree_digest(out) == before


def test_a_folder_that_only_claims_to_be_an_export_is_not_replaced(coded, tmp_path):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "info.json").write_text(json.dumps({"generator": "srbf", "type": "ptm"}))
    (out / "thesis.tex").write_text("\\chapter{}")
    before = tree_digest(out)
    assert_refused(run_module("srbf", "export-relight", coded["ptm"], "-o", out))
    assert tree_digest(out) == before


# -- 2. a FIFO or a device at -o is never replaced ------------------------------------------------
def _special(path, kind):
    if kind == "fifo":
        os.mkfifo(path)
    elif os.geteuid() == 0:  # a character device node of our own (/dev/null's numbers), not the system's
        os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    else:
        os.symlink("/dev/null", path)
    return path


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_outputs_that_are_fifos_or_devices_are_refused(coded, tmp_path, kind):
    """Refused with one line, the node left as it is (docs/design.md: outputs are written
    whole and renamed into place, so a special file is never a target; a regression renames
    over the node, it does not block on it)."""
    folder = tmp_path / "folder"
    assert run_module("srbf", "export-relight", coded["ptm"], "-o", folder).returncode == 0
    for name, argv in (("x.srbf", ["encode", coded["ds"], "--k", "4", "--raw"]), ("i.srbf", ["import-relight", folder]),
                       ("r.png", ["relight", coded["sh"], "--direction", "0,0,1"]), ("r.exr", ["relight", coded["sh"], "--direction", "0,0,1"])):
        node = _special(tmp_path / name, kind)
        mode = os.lstat(node).st_mode
        assert_refused(run_module("srbf", *argv, "-o", node), "not a regular file")
        assert os.lstat(node).st_mode == mode, name


# -- 3. scratch carries its owner and a lock; dead owners' scratch is removed, live ones' kept --------------
_OWN_SCRATCH = """
import os, signal, sys, time
from srbf.codec.scratch import MapFile, PlaneFile
m = PlaneFile(3, 8, 8, sys.argv[1])
print(os.path.basename(m.path), flush=True)
if sys.argv[2] == "die":
    os.kill(os.getpid(), signal.SIGKILL)  # as kill -9 does: no clean-up runs
time.sleep(120)
"""


def test_scratch_of_a_killed_run_is_removed_and_a_live_runs_kept(coded, tmp_path):
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    from srbf.codec.scratch import _OWNED

    live = subprocess.Popen([sys.executable, "-c", _OWN_SCRATCH, scratch, "live"], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        live_name = live.stdout.readline().split()[0]
        dead = subprocess.run([sys.executable, "-c", _OWN_SCRATCH, scratch, "die"], capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert dead.returncode == -9
        dead_name = dead.stdout.split()[0]
        assert int(_OWNED.match(live_name).group(3)) == live.pid and _OWNED.match(dead_name)  # srbf-planes-<host>-<pid>-…
        assert sorted(os.listdir(scratch)) == sorted([dead_name, live_name])  # the dead run found the live one's and kept it
        (scratch / "srbf-planes-notours.f32").write_bytes(b"x")  # not an owned name: never touched
        r = run_module("srbf", "encode", coded["ds"], "-o", tmp_path / "e.srbf", "--k", "4", "--raw", "--scratch", scratch)
        assert r.returncode == 0 and "removed 1 scratch file" in r.stderr, r.stderr
        assert sorted(os.listdir(scratch)) == sorted([live_name, "srbf-planes-notours.f32"])
        r = run_module("srbf", "decode", coded["sh"], "-o", tmp_path / "d", "--scratch", scratch)
        assert r.returncode == 0 and live_name in os.listdir(scratch)  # a live run's, whatever runs beside it
    finally:
        live.kill()
        live.wait()
    # the kill -9'd owner's file again, now swept by an encode whose scratch is beside -o
    dead2 = subprocess.run([sys.executable, "-c", _OWN_SCRATCH, tmp_path, "die"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    name2 = dead2.stdout.split()[0]
    assert run_module("srbf", "encode", coded["ds"], "-o", tmp_path / "e2.srbf", "--k", "4", "--raw").returncode == 0
    assert name2 not in os.listdir(tmp_path)


def test_scratch_inside_an_input_is_refused(coded, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(coded["ds"], ds)
    before = tree_digest(ds)
    for where in (ds, ds / "images"):
        assert_refused(run_module("srbf", "encode", ds, "-o", tmp_path / "x.srbf", "--k", "4", "--raw", "--scratch", where), "--scratch")
    assert tree_digest(ds) == before and not (tmp_path / "x.srbf").exists()


# -- 4. tracebacks that are one line now ------------------------------------------------------------
def test_sizes_beyond_any_machine_and_a_port_in_use_are_one_line(coded, tmp_path):
    for argv in (["encode", coded["ds"], "-o", tmp_path / "x.srbf", "--memory", "99999999999G"],
                 ["decode", coded["sh"], "-o", tmp_path / "d", "--memory", "5000T"]):
        assert_refused(run_module("srbf", *argv), "--memory")
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        p = subprocess.run([sys.executable, "-m", "srbf", "view", coded["sh"], "--port", str(s.getsockname()[1])], capture_output=True,
                           text=True, cwd=ROOT, timeout=120)
    assert_refused(p, "in use")


def _relight_folder(coded, tmp_path, edit=None):
    folder = tmp_path / "folder"
    if not folder.exists():
        assert run_module("srbf", "export-relight", coded["ptm"], "-o", folder).returncode == 0
    info = json.loads((folder / "info.json").read_text())
    if edit:
        edit(info)
    bad = tmp_path / "bad"
    shutil.rmtree(bad, ignore_errors=True)
    shutil.copytree(folder, bad)
    (bad / "info.json").write_text(json.dumps(info))
    return bad


@pytest.mark.parametrize("typ", [["ptm"], {"a": 1}, 7, None])
def test_relight_folder_types_that_are_not_names_are_one_line(coded, tmp_path, typ):
    bad = _relight_folder(coded, tmp_path, lambda i: i.update(type=typ))
    assert_refused(run_module("srbf", "import-relight", bad, "-o", tmp_path / "i.srbf"), "'type'")
    assert not (tmp_path / "i.srbf").exists()


def test_a_relight_folder_that_lies_about_its_size_is_refused_before_allocating(coded, tmp_path):
    """16384x16384 declared, 48x32 planes: refused under a 2 GiB address-space limit (it
    allocated 27 GiB before reading a plane), by the planes' size or the memory budget."""
    for w, h in ((16384, 16384), (4096, 4096)):
        bad = _relight_folder(coded, tmp_path, lambda i, w=w, h=h: i.update(width=w, height=h))
        (p,) = run_limited_many(["import-relight", bad, "-o", tmp_path / "i.srbf"])
        assert_refused(p)
        assert "pixels" in p.stderr and not (tmp_path / "i.srbf").exists()


def test_a_black_environment_map_relights_every_basis_to_black(coded, tmp_path):
    pytest.importorskip("jax", reason="the [neural] extra")
    neural = tmp_path / "n.srbf"
    srbf.encode(srbf.read_dataset(coded["ds"]), neural, basis="neural", epochs=1, raw=True)
    black = tmp_path / "zero.exr"
    srbf.write_rgb(black, np.zeros((8, 16, 3), np.float32))
    for f in (neural, coded["sh"], coded["ptm"]):
        r = run_module("srbf", "relight", f, "--envmap", black, "-o", tmp_path / "z.exr")
        assert r.returncode == 0, r.stderr
        assert np.all(srbf.read_rgb(tmp_path / "z.exr") == 0)
    # and a map whose radiance no light has (3e38: the neural file relit to ±2e38) is refused for every basis
    huge = tmp_path / "huge.exr"
    srbf.write_rgb(huge, np.full((8, 16, 3), 3e38, np.float32))
    for f in (neural, coded["sh"], coded["ptm"]):
        assert_refused(run_module("srbf", "relight", f, "--envmap", huge, "-o", tmp_path / "h.exr"), "radiance")
    assert not (tmp_path / "h.exr").exists()


# -- 5. wrong data that exited 0 ----------------------------------------------------------------------
def test_16_bit_planes_are_read_at_their_depth(coded, tmp_path):
    """A 16-bit greyscale PNG plane (relight writes 8 bits; others write 16): its 65,536
    levels, not the 2 an 8-bit conversion kept."""
    from PIL import Image

    from srbf.io.openlime import read_relight

    folder = _relight_folder(coded, tmp_path, lambda i: i.update(format="png"))
    rng = np.random.default_rng(4)
    want = []
    info = json.loads((folder / "info.json").read_text())
    for j in range(len(info["materials"][0]["scale"]) // 3):
        (folder / f"plane_{j}.jpg").unlink()
        v = rng.integers(0, 65536, (info["height"], info["width"]), dtype=np.uint16)
        Image.fromarray(v.astype(np.int32), mode="I").convert("I;16").save(folder / f"plane_{j}.png")
        want.append(v)
    f, q = read_relight(folder)
    sc, bi = np.asarray(info["materials"][0]["scale"], np.float32), np.asarray(info["materials"][0]["bias"], np.float32)
    for j, v in enumerate(want):
        exp = (v.astype(np.float32)[..., None] / np.float32(65535) - bi[3 * j : 3 * j + 3]) * sc[3 * j : 3 * j + 3]
        np.testing.assert_allclose(q[j], exp, rtol=1e-6, atol=1e-7)
        assert len(np.unique(q[j][..., 0])) > 256  # 16 bits of levels, not 8 (nor 2)
    assert run_module("srbf", "import-relight", folder, "-o", tmp_path / "i.srbf").returncode == 0


def test_lights_of_any_magnitude_import_into_a_file_that_decodes_and_relights(coded, tmp_path):
    def huge(i):
        i["lights"][0:3] = [1e308, 1e308, 1e308]  # the direction (1, 1, 1)/√3; its norm overflowed to inf

    bad = _relight_folder(coded, tmp_path, huge)
    assert run_module("srbf", "import-relight", bad, "-o", tmp_path / "i.srbf").returncode == 0
    d = srbf.decode(tmp_path / "i.srbf")
    np.testing.assert_allclose(d.directions[0], np.ones(3) / np.sqrt(3), atol=1e-6)
    assert run_module("srbf", "decode", tmp_path / "i.srbf", "-o", tmp_path / "dec").returncode == 0
    assert run_module("srbf", "relight", tmp_path / "i.srbf", "--direction", "0,0,1", "-o", tmp_path / "r.png").returncode == 0
    bad = _relight_folder(coded, tmp_path, lambda i: i["lights"].__setitem__(slice(0, 3), [0.0, 0.0, 0.0]))
    assert_refused(run_module("srbf", "import-relight", bad, "-o", tmp_path / "z.srbf"), "zero vector")


@pytest.mark.parametrize("value", [0.0, 0.37])
def test_auto_on_images_the_light_does_not_change_takes_the_simplest_basis(coded, tmp_path, value):
    ds = srbf.read_dataset(coded["ds"])
    w = srbf.DatasetWriter(tmp_path / "flat", {**{k: v for k, v in ds.manifest.items() if k != "lights"},
                                               "lights": [{"direction": x.tolist()} for x in ds.directions]})
    for i in range(ds.n_lights):
        w.write_image(i, np.full((ds.height, ds.width, 3), value, np.float32))
    r = run_module("srbf", "encode", tmp_path / "flat", "-o", tmp_path / "a.srbf", "--basis", "auto", "--bpp", "1")
    assert r.returncode == 0 and "the light changes nothing" in r.stderr, r.stderr
    d = srbf.decode(tmp_path / "a.srbf")
    assert (d.basis.kind, d.maps.shape[0]) == ("hsh", 4)
    img = srbf.reconstruct(d, ds.directions[:5])
    assert np.abs(img - value).max() < 2e-3


# -- 6. the API's region, level and indices; the tile server; a forged tiled size ------------------------------
def test_regions_levels_and_indices_must_be_integers(tmp_path):
    from .test_bitstream_v2 import _maps

    f = tmp_path / "t.srbf"
    srbf.encode_maps(np.abs(_maps(4, 64, 80)) + 0.05, srbf.SRBFBasis.hammersley(4), srbf.hammersley(24, "upper")[0], f, bpp=2.0, tile=16)
    for kw in ({"region": (float("inf"), 0, 10, 10)}, {"region": (1.9, 0, 10.7, 10)}, {"region": "0011"}, {"region": (0, 0, 10)},
               {"region": (True, 0, 10, 10)}, {"indices": [1.5]}, {"indices": [True]}, {"indices": 3}, {"level": 1.0}, {"level": "1"}):
        with pytest.raises(srbf.SrbfError):
            srbf.decode(f, **kw)
    whole = srbf.decode(f).maps
    np.testing.assert_array_equal(srbf.decode(f, region=(np.int64(8), 4, 20, 30), indices=[np.int32(2)]).maps[0], whole[2, 4:34, 8:28])


def test_a_forged_tiled_size_is_refused_for_a_region_too(tmp_path):
    """A tiled file whose header height is edited (checksums recomputed): a region far from
    the edges read only interior tiles and returned pixels of the image the file is not."""
    from .test_bitstream_v2 import _maps

    f = tmp_path / "t.srbf"
    srbf.encode_maps(np.abs(_maps(4, 150, 200)) + 0.05, srbf.SRBFBasis.hammersley(4), srbf.hammersley(24, "upper")[0], f, bpp=2.0, tile=16)
    for edit in (lambda h: h.update(height=145), lambda h: h.update(width=199)):
        bad = craft(f, tmp_path / "bad.srbf", edit)
        for kw in ({}, {"region": (20, 20, 30, 30)}, {"region": (20, 20, 30, 30), "level": 1}):
            with pytest.raises(srbf.SrbfError):
                srbf.decode(bad, **kw)


def test_the_tile_server_refuses_a_file_replaced_under_it(tmp_path):
    from srbf.web import TiledFiles, TileSource, serve

    from .test_bitstream_v2 import _maps

    f, other = tmp_path / "t.srbf", tmp_path / "o.srbf"
    for p, seed in ((f, 0), (other, 1)):
        maps = np.abs(_maps(9, 96, 128, seed)) + 0.05
        srbf.encode_maps(maps, srbf.SRBFBasis.hammersley(9), srbf.grid_directions(6, 8)[0], p, bpp=2.0, tile=16)
    src = TileSource(f, size=64)
    srv, url = serve(TiledFiles(src))
    base = url.rsplit("/", 1)[0]
    try:
        tile = next(n for n in src.names())
        assert urllib.request.urlopen(f"{base}/{tile}", timeout=30).status == 200
        os.replace(other, f)  # the user writes another file onto the served one
        for name in (tile, "bundle.json"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(f"{base}/{name}", timeout=30)
            assert e.value.code == 409 and "changed" in e.value.read().decode(errors="replace")
    finally:
        srv.shutdown()
