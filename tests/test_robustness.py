"""Hostile and careless input: outputs never overwrite inputs, headers are bounded before
use, nothing exits 0 with non-finite output, wrong types are named, temporaries belong to
their writer.  A command must exit 0, or exit 2 with one line and no traceback, and leave
its inputs byte for byte as they were.  Commands run in this process (``srbf.cli.main``),
except where a limit or a signal is what is tested: the sizes that must be refused before
anything is allocated run in a subprocess limited to 2 GiB of address space (a regression
there would otherwise take the machine's memory), the full-disk cases under a file-size
limit, SIGTERM in a real process."""
import copy
import hashlib
import json
import math
import os
import resource
import shutil
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import srbf
from srbf.codec.container import MAGIC, read_chunks, read_header, write_file
from srbf.io.exr import remove_stale_temporaries

from .conftest import ROOT, run_module, shared_path

LIMIT = 2 << 30


def _limit():
    resource.setrlimit(resource.RLIMIT_AS, (LIMIT, LIMIT))


run = run_module  # ``python -m module args``, in this process (see the module's docstring)


_MANY = """
import contextlib, io, json, sys
from srbf.cli import main
out = []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = main(argv)
        except BaseException as e:  # a traceback, as a user would see it
            import traceback
            traceback.print_exc(file=err)
            rc = 1
    out.append([rc, err.getvalue()])
print(json.dumps(out))
"""


def run_limited_many(*argvs, timeout=120):
    """Several ``srbf`` command lines in one subprocess under the memory limit (one
    interpreter start instead of one each): a CompletedProcess-like result per command."""
    p = subprocess.run([sys.executable, "-c", _MANY, json.dumps([[str(a) for a in argv] for argv in argvs])], capture_output=True,
                       text=True, cwd=ROOT, timeout=timeout, preexec_fn=_limit)
    assert p.returncode == 0, p.stderr[-3000:]
    return [subprocess.CompletedProcess(argv, rc, "", err) for argv, (rc, err) in zip(argvs, json.loads(p.stdout.splitlines()[-1]))]


def run_limited(module, *args, timeout=60, env=None):
    """``python -m module args`` in a subprocess under the memory and time limits."""
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], capture_output=True, text=True, cwd=ROOT, timeout=timeout,
                          preexec_fn=_limit, env=env)


def assert_refused(p, needle=None):
    err = p.stderr.strip()
    assert p.returncode == 2, (p.returncode, err[-2000:])
    assert "Traceback" not in err and len(err.splitlines()) == 1, err[-2000:]
    if needle:
        assert needle in err, err


def tree_digest(path) -> dict:
    """``{relative path: sha256}`` of every file below ``path`` (or of the file itself)."""
    path = os.fspath(path)
    if os.path.isfile(path):
        return {"": hashlib.sha256(open(path, "rb").read()).hexdigest()}
    out = {}
    for dp, _, fs in os.walk(path):
        for f in fs:
            q = os.path.join(dp, f)
            out[os.path.relpath(q, path)] = hashlib.sha256(open(q, "rb").read()).hexdigest()
    return out


def temporaries(*dirs):
    return [os.path.join(d, n) for d in dirs if os.path.isdir(d) for dp, _, fs in os.walk(d) for n in fs if n.startswith(".tmp-")]


def craft(src, dst, edit=None, trailing=b""):
    """A copy of the .srbf ``src`` with its header changed by ``edit(header)`` and every
    checksum recomputed (what a careful forger would do)."""
    info = read_header(src)
    h = copy.deepcopy(info.header)
    if edit:
        edit(h)
    data = read_chunks(info, [(c.map, c.channel) for c in info.chunks])
    write_file(dst, h, [(c.map, c.channel, c.codec, data[(c.map, c.channel)]) for c in info.chunks])
    if trailing:
        with open(dst, "ab") as f:
            f.write(trailing)
    return dst


def raw_file(dst, header_bytes: bytes, table=b"\0\0\0\0"):
    """A .srbf from raw (already compressed) header bytes and a raw chunk table."""
    with open(dst, "wb") as f:
        f.write(MAGIC + struct.pack("<HHII", 1, 0, len(header_bytes), zlib.crc32(header_bytes)) + header_bytes)
        f.write(table + struct.pack("<I", zlib.crc32(table)))
    return dst


@pytest.fixture(scope="module")
def files(small_dataset, tmp_path_factory):
    d = tmp_path_factory.mktemp("robust")
    ds = srbf.read_dataset(small_dataset)
    out = {"ds": small_dataset}
    for name, kw in (("raw", dict(k=9, raw=True)), ("wav", dict(k=9, bpp=0.5)), ("pca", dict(basis="pca", k=4, raw=True)),
                     ("list", dict(k=9, raw=True))):
        src = ds
        if name == "list":  # a dataset whose lights are stored as a list of directions
            lst = d / "listds"
            shutil.copytree(small_dataset, lst)
            m = json.load(open(lst / "manifest.json"))
            m["sampling"] = "list"
            m.pop("grid", None)
            json.dump(m, open(lst / "manifest.json", "w"))
            src = srbf.read_dataset(lst)
        srbf.encode(src, d / f"{name}.srbf", **kw)
        out[name] = str(d / f"{name}.srbf")
    return out


# -- 1. inputs are sacred -------------------------------------------------------------
def test_outputs_inside_the_inputs_are_refused(files, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(files["ds"], ds)
    os.symlink(ds, tmp_path / "link")
    before = tree_digest(ds)
    f = files["raw"]
    fdig = tree_digest(f)
    for args in (["encode", ds, "-o", ds / "manifest.json", "--k", "9", "--raw"],
                 ["encode", ds, "-o", tmp_path / "link" / "images" / "0000.exr", "--k", "9", "--raw"],
                 ["encode", ds, "-o", ds, "--k", "9", "--raw"],
                 ["relight", f, "--point", "0,0,3", "--positions", ds, "-o", ds / "aov.exr"],
                 ["relight", f, "--direction", "0,0,1", "-o", tmp_path / "link" / "aov.exr", "--positions", tmp_path / "link"],
                 ["decode", f, "-o", os.path.dirname(f)],
                 ["bench", "fit", ds, "--k", "4", "--plot", ds / "fig.png"]):
        assert_refused(run("srbf", *args), "input")
    assert_refused(run("pipeline", "import", "uwpsm", ds, "-o", ds / "x"), "input")
    assert tree_digest(ds) == before and tree_digest(f) == fdig
    assert not temporaries(ds)


# -- 2./3. bounded before allocation -------------------------------------------------------
@pytest.mark.parametrize("edit, needle", [
    (lambda h: h.update(width=65536, height=65536), "budget"),
    (lambda h: h["basis"]["recipe"].update(hammersley=100000), "recipe"),
    (lambda h: h["lights"].update(grid={"n_theta": 100000, "n_phi": 100000, "hemisphere": "upper"}), "lights"),
    (lambda h: (h["lights"].pop("grid"), h["lights"].update(hammersley={"n": 10**9, "hemisphere": "upper"}, n=10**9)), "lights"),
    (lambda h: h.update(k=4096), "k = 4096"),
    (lambda h: h.update(width=40), "header altered"),
    (lambda h: h.update(width=h["height"], height=h["width"]), None),
])
def test_sizes_are_checked_before_anything_is_allocated(files, tmp_path, edit, needle):
    bad = craft(files["wav"], tmp_path / "bad.srbf", edit)
    # a size that is in range but not the one the planes were coded with shows only when decoding
    decoding_only = needle in (None, "header altered")
    cmds = (["decode", bad, "-o", tmp_path / "out"], ["eval", bad, files["ds"]]) + (() if decoding_only else (["info", bad],))
    for p in run_limited_many(*cmds):
        assert_refused(p, needle)
    assert not os.path.exists(tmp_path / "out") or not os.listdir(tmp_path / "out")


def test_the_memory_budget_can_be_set(files, tmp_path, monkeypatch):
    monkeypatch.setenv("SRBF_MAX_DECODE_BYTES", "1000")  # read when a decode is planned, not at import
    assert_refused(run("srbf", "decode", files["wav"], "-o", tmp_path / "o"), "SRBF_MAX_DECODE_BYTES")
    # info reads the header only: a budget too small to decode the maps (as a 50 Mpx file's is) does not stop it
    h = read_header(files["wav"]).header
    monkeypatch.setenv("SRBF_MAX_DECODE_BYTES", str(5 * 4 * h["width"] * h["height"]))
    assert_refused(run("srbf", "decode", files["wav"], "-o", tmp_path / "o"), "SRBF_MAX_DECODE_BYTES")
    r = run("srbf", "info", files["wav"])
    assert r.returncode == 0 and f"size {h['width']}x{h['height']}" in r.stdout, r.stderr


def test_a_decompression_bomb_is_refused(tmp_path):
    z = zlib.compressobj(9)
    bomb = z.compress(b'{"pad": "') + b"".join(z.compress(b" " * (1 << 20)) for _ in range(256)) + z.compress(b'"}') + z.flush()
    assert len(bomb) < 1 << 20  # a file under a megabyte whose header inflates to 256 MiB
    p = raw_file(tmp_path / "bomb.srbf", bomb)
    for r in run_limited_many(["info", p], ["decode", p, "-o", tmp_path / "o"]):
        assert_refused(r, "inflates")


def test_a_resized_raw_header_and_trailing_bytes_are_refused(files, tmp_path):
    assert_refused(run("srbf", "decode", craft(files["raw"], tmp_path / "r.srbf", lambda h: h.update(height=h["height"] // 2)), "-o", tmp_path / "o"),
                   "header altered")
    assert_refused(run("srbf", "info", craft(files["raw"], tmp_path / "t.srbf", trailing=b"x" * 10)), "after the last chunk")


# -- 4./5. finite or refused -----------------------------------------------------------------
def _nan_b64(n):
    import base64

    a = np.full(n, np.nan, np.float32)
    return base64.b64encode(a.tobytes()).decode()


def test_non_finite_header_values_are_refused(files, tmp_path):
    def pca_nan(h):
        h["basis"]["values_f32"] = _nan_b64(len(srbf.decode(files["pca"]).basis.values.ravel()))

    def dir_nan(h):
        h["lights"]["directions_f32"] = _nan_b64(3 * h["lights"]["n"])

    def dir_zero(h):
        import base64

        h["lights"]["directions_f32"] = base64.b64encode(np.zeros(3 * h["lights"]["n"], np.float32).tobytes()).decode()

    for src, edit, needle in ((files["pca"], pca_nan, "values_f32"), (files["list"], dir_nan, "directions_f32"),
                              (files["list"], dir_zero, "unit vector"), (files["raw"], lambda h: h.update(irradiance=[0, 1, 1]), "irradiance"),
                              (files["raw"], lambda h: h.update(irradiance="x"), "irradiance"),
                              (files["raw"], lambda h: h["basis"].update(spread=float("nan")), "spread")):
        bad = craft(src, tmp_path / "bad.srbf", edit)
        for cmd in (["decode", bad, "-o", tmp_path / "o"], ["relight", bad, "--direction", "0,0,1", "-o", tmp_path / "o.exr"],
                    ["eval", bad, files["ds"], "--json"]):
            p = run("srbf", *cmd)
            assert_refused(p, needle)
        assert not os.path.exists(tmp_path / "o.exr")


def _dataset_copy(files, tmp_path, edit_manifest=None, edit_image=None):
    ds = tmp_path / "ds"
    shutil.copytree(files["ds"], ds)
    if edit_manifest:
        m = json.load(open(ds / "manifest.json"))
        edit_manifest(m)
        json.dump(m, open(ds / "manifest.json", "w"))
    if edit_image:
        img = srbf.read_rgb(ds / "images" / "0003.exr")
        edit_image(img)
        srbf.write_rgb(ds / "images" / "0003.exr", img)
    return ds


@pytest.mark.parametrize("edit, needle", [
    (lambda m: m.update(irradiance=0), "irradiance"),
    (lambda m: m.update(irradiance="pi"), "irradiance"),
    (lambda m: m.update(irradiance=[1, 2, 3, 4]), "irradiance"),
    (lambda m: m.update(width="wide"), "width"),
    (lambda m: m.update(width=10**9), "width"),
    (lambda m: m.update(pole="z"), "pole"),
    (lambda m: m.update(lights=5), "lights"),
    (lambda m: m["lights"][2].update(direction=[float("nan"), 0, 1]), "direction"),
    (lambda m: m.update(version=float("inf")), "version"),
])
def test_manifest_fields_of_the_wrong_type_are_named(files, tmp_path, edit, needle):
    ds = _dataset_copy(files, tmp_path, edit)
    before = tree_digest(ds)
    assert_refused(run("srbf", "encode", ds, "-o", tmp_path / "x.srbf", "--k", "9", "--raw"), needle)
    assert_refused(run("srbf", "eval", files["raw"], ds), needle)
    assert tree_digest(ds) == before and not os.path.exists(tmp_path / "x.srbf") and not temporaries(tmp_path)


def test_the_encoder_never_writes_what_its_decoder_rejects(files, tmp_path):
    ds = _dataset_copy(files, tmp_path, edit_image=lambda img: img.__setitem__((5, 7, 1), 3e38))
    for extra in (["--bpp", "0.5"], ["--raw", "--half"]):
        assert_refused(run("srbf", "encode", ds, "-o", tmp_path / "x.srbf", "--k", "9", *extra))
        assert not os.path.exists(tmp_path / "x.srbf") and not temporaries(tmp_path)


def test_diligent_intensities_must_be_finite(tmp_path):
    src = shared_path("data", "real", "diligent", "ballPNG")
    cap = tmp_path / "cap"
    cap.mkdir()
    for n in os.listdir(src):
        os.symlink(os.path.join(src, n), cap / n)
    os.unlink(cap / "light_intensities.txt")
    rows = open(os.path.join(src, "light_intensities.txt")).read().splitlines()
    rows[4] = "nan nan nan"
    (cap / "light_intensities.txt").write_text("\n".join(rows) + "\n")
    assert_refused(run("pipeline", "import", "diligent", cap, "-o", tmp_path / "out"), "NaN")
    assert not os.path.exists(tmp_path / "out")


def test_eval_json_is_strict(files):
    p = run("srbf", "eval", files["raw"], files["ds"], "--json")
    assert p.returncode == 0, p.stderr

    def bad(c):
        raise AssertionError(f"non-standard JSON constant {c}")

    json.loads(p.stdout, parse_constant=bad)
    from srbf._cliutil import strict_json

    assert json.dumps(strict_json({"a": float("nan"), "b": [float("-inf"), np.float32(2.5)], "c": np.inf}), allow_nan=False) == \
        '{"a": null, "b": [null, 2.5], "c": null}'


# -- 6. numbers on the command line ------------------------------------------------------------
def test_out_of_range_numbers(files, tmp_path, test_scene):
    for e in ("1e9", "nan", "inf"):
        assert_refused(run("srbf", "relight", files["raw"], "--direction", "0,0,1", "--exposure", e, "-o", tmp_path / "x.png"), "--exposure")
    assert not os.path.exists(tmp_path / "x.png")
    assert_refused(run("pipeline", "render", test_scene, "-o", tmp_path / "r", "--seed", "-1", "--grid", "2x2"), "--seed")
    assert not os.path.exists(tmp_path / "r")


# -- 7./8. temporaries --------------------------------------------------------------------------
def test_writing_onto_a_directory_names_it_and_leaves_nothing(files, tmp_path):
    d = tmp_path / "adir"
    d.mkdir()
    p = run("srbf", "encode", files["ds"], "-o", d, "--k", "9", "--raw")
    assert_refused(p, str(d))
    assert ".tmp-" not in p.stderr and not temporaries(tmp_path)


def test_temporaries_belong_to_their_writer(tmp_path):
    """A dead process's temporary is removed by the next writer; a live one's is kept."""
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True).stdout.strip()
        (tmp_path / f".tmp-{dead}-abc-x.exr").write_bytes(b"partial")
        (tmp_path / f".tmp-{live.pid}-def-y.exr").write_bytes(b"in flight")
        srbf.write_rgb(tmp_path / "z.exr", np.zeros((2, 2, 3), np.float32))
        left = sorted(os.listdir(tmp_path))
        assert left == sorted([f".tmp-{live.pid}-def-y.exr", "z.exr"]), left
        # a second render into a dataset being written keeps the first's in-flight files
        w = srbf.DatasetWriter(tmp_path / "ds", {"width": 2, "height": 2, "pole": [0, 0, 1], "lights": [{"direction": [0, 0, 1]}]})
        (tmp_path / "ds" / "images" / f".tmp-{live.pid}-ghi-0000.exr").write_bytes(b"in flight")
        srbf.DatasetWriter(tmp_path / "ds", w.manifest)
        assert os.path.exists(tmp_path / "ds" / "images" / f".tmp-{live.pid}-ghi-0000.exr")
    finally:
        live.kill()
        live.wait()
    assert remove_stale_temporaries(tmp_path) == 1 and remove_stale_temporaries(tmp_path / "ds" / "images") == 1


# -- 9. -------------------------------------------------------------------------------------------
def test_more_maps_than_lights_is_said(tmp_path, files):
    ds = srbf.read_dataset(files["ds"])
    p = run("srbf", "encode", files["ds"], "-o", tmp_path / "k.srbf", "--k", str(ds.n_lights + 1), "--raw")
    assert p.returncode == 0 and "underdetermined" in p.stderr, p.stderr


# -- property: random manifests and headers --------------------------------------------------------
_values = st.one_of(st.none(), st.booleans(), st.integers(-2, 10**12), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=5), st.lists(st.floats(allow_nan=True), max_size=4), st.just([0, 0, 1]), st.just({}))
_MANIFEST_KEYS = ("width", "height", "pole", "azimuth_axis", "irradiance", "lights", "version", "grid", "sampling")
_HEADER_PATHS = (("k",), ("width",), ("height",), ("irradiance",), ("basis", "spread"), ("basis", "kind"), ("basis", "pole"),
                 ("basis", "recipe", "hammersley"), ("basis", "recipe", "theta_max"), ("lights", "n"), ("lights", "grid", "n_theta"),
                 ("lights", "pole"), ("colour", "space"), ("codec", "name"), ("codec", "levels"), ("codec", "version"), ("source", "n_lights"))


def _api_outcome(fn):
    """``(True, result)`` where the library call succeeds, ``(False, its one-line message)``
    where it refuses the input with SrbfError (anything else is a bug and raises)."""
    try:
        return True, fn()
    except srbf.SrbfError as e:
        return False, str(e).splitlines()[0]


def _as_the_api_says(p, api, out_files=()):
    """Which outcome is expected, and why: the command exits 0 exactly when the library accepts
    the same input (its outputs then finite), and 2 with one line when the library refuses it
    (SrbfError): a command line that refuses what the API takes, or takes what it refuses,
    is a bug either way."""
    ok, what = api
    if not ok:
        assert_refused(p)
        return
    assert p.returncode == 0, (p.returncode, p.stderr[-2000:])
    for f in out_files:
        if os.path.isfile(f) and f.endswith(".exr"):
            assert np.all(np.isfinite(srbf.read_rgb(f))), f


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(key=st.sampled_from(_MANIFEST_KEYS), value=_values)
def test_random_manifest_fields(files, tmp_path_factory, key, value):
    d = tmp_path_factory.mktemp("pm")
    ds = d / "ds"
    shutil.copytree(files["ds"], ds)
    m = json.load(open(ds / "manifest.json"))
    original = m.get(key)
    m[key] = value
    json.dump(m, open(ds / "manifest.json", "w"))
    before = tree_digest(ds)
    api = _api_outcome(lambda: srbf.encode(srbf.read_dataset(ds), d / "api.srbf", k=4, raw=True))
    if key in ("width", "height") and not (type(value) is int and value == original):
        assert not api[0], (key, value)  # a size that is not the images' is never taken
    p = run("srbf", "encode", ds, "-o", d / "x.srbf", "--k", "4", "--raw")
    _as_the_api_says(p, api)
    if api[0]:  # the same file, byte for byte
        assert (d / "x.srbf").read_bytes() == (d / "api.srbf").read_bytes()
    else:
        assert not (d / "x.srbf").exists()
    assert tree_digest(ds) == before and not temporaries(d)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(which=st.sampled_from(["raw", "wav"]), path=st.sampled_from(_HEADER_PATHS), value=_values)
def test_random_header_fields(files, tmp_path_factory, which, path, value):
    from srbf.relight import Relighter

    d = tmp_path_factory.mktemp("ph")

    def edit(h):
        node = h
        for key in path[:-1]:
            node = node.setdefault(key, {}) if isinstance(node.get(key, {}), dict) else {}
        node[path[-1]] = value

    bad = craft(files[which], d / "h.srbf", edit)
    dec = _api_outcome(lambda: srbf.decode(bad))
    _as_the_api_says(run("srbf", "decode", bad, "-o", d / "out"), dec, [os.path.join(d, "out", "images", "0000.exr")])

    def relit():
        img = Relighter.from_decoded(dec[1]).directional(np.array([0.2, 0.1, 0.9]) / np.linalg.norm([0.2, 0.1, 0.9]))
        if not np.all(np.isfinite(img)):
            raise srbf.SrbfError("not finite")
        return img

    _as_the_api_says(run("srbf", "relight", bad, "--direction", "0.2,0.1,0.9", "-o", d / "r.exr"), _api_outcome(relit) if dec[0] else dec,
                     [str(d / "r.exr")])
    assert not temporaries(d)


# -- second sweep (#27): inputs a manifest names, ground truth that is appended to, special files


def _tree_bytes(d):
    return {os.path.relpath(os.path.join(dp, f), d): open(os.path.join(dp, f), "rb").read()
            for dp, _, fs in os.walk(d) for f in fs}


def test_manifest_names_outside_the_dataset_are_refused(small_dataset, tmp_path):
    """A manifest whose image is an absolute path or climbs out of the dataset is refused
    (it was read, and ``srbf encode DS -o THAT_FILE`` then overwrote it with exit 0)."""
    victim = tmp_path / "victim.exr"
    shutil.copy(os.path.join(small_dataset, "images", "0000.exr"), victim)
    before = victim.read_bytes()
    for name in (str(victim), "../victim.exr", "images/../../victim.exr", "", "images/\0.exr"):
        ds = tmp_path / f"ds{abs(hash(name))}"
        shutil.copytree(small_dataset, ds)
        m = json.loads((ds / "manifest.json").read_text())
        m["lights"][0]["image"] = name
        (ds / "manifest.json").write_text(json.dumps(m))
        with pytest.raises(srbf.DatasetError, match="not inside the dataset directory|NUL"):
            srbf.read_dataset(ds)
        r = run("srbf", "encode", ds, "-o", victim, "--k", "4", "--raw")
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
        assert victim.read_bytes() == before


@pytest.mark.parametrize("kind", ["fifo", "device", "directory"])
def test_special_files_are_refused_not_read(small_dataset, tmp_path, kind):
    """A dataset image or an environment map that is a FIFO, /dev/zero or a directory is
    refused before anything reads it (a FIFO hung, /dev/zero filled the memory)."""
    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    img = ds / "images" / "0003.exr"
    img.unlink()
    if kind == "fifo":
        os.mkfifo(img)
    elif kind == "device":
        os.symlink("/dev/zero", img)
    else:
        img.mkdir()
    r = subprocess.run([sys.executable, "-m", "srbf", "encode", ds, "-o", tmp_path / "x.srbf", "--k", "4", "--raw"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not a regular file" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "x.srbf").exists()
    with pytest.raises(srbf.SrbfError, match="not a regular file"):
        srbf.read_rgb(img)
    if kind != "directory":
        from srbf.relight.envmaps import load_envmap

        with pytest.raises(srbf.SrbfError, match="not a regular file"):
            load_envmap(str(img))


def test_ground_truth_names_are_unique_and_a_rerun_repairs(small_dataset, test_scene, tmp_path):
    """Removing an entry and adding a light never overwrites another light's image (it
    did: new images were named by the entry count); a deleted image is rendered again,
    under its own name, without a second entry."""
    from pipeline import render_groundtruth

    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    pts = [[0.6, -1.0, 2.6], [-0.5, -1.2, 2.4], [0.2, 1.0, 2.8]]
    render_groundtruth(test_scene, ds, points=pts[:2], intensity=20.0, spp=4, progress=False)
    g = ds / "groundtruth"
    j = json.loads((g / "groundtruth.json").read_text())
    assert [e["image"] for e in j["lights"]] == ["0000.exr", "0001.exr"]
    second = (g / "0001.exr").read_bytes()
    j["lights"] = j["lights"][1:]  # the user removes the first entry (its image stays)
    (g / "groundtruth.json").write_text(json.dumps(j))
    render_groundtruth(test_scene, ds, points=[pts[2]], intensity=20.0, spp=4, progress=False)
    j = json.loads((g / "groundtruth.json").read_text())
    names = [e["image"] for e in j["lights"]]
    assert len(set(names)) == len(names) == 2 and "0001.exr" in names and "0000.exr" not in names
    assert (g / "0001.exr").read_bytes() == second
    (g / "0001.exr").unlink()
    render_groundtruth(test_scene, ds, points=[pts[1]], intensity=20.0, spp=4, progress=False)
    j2 = json.loads((g / "groundtruth.json").read_text())
    assert [e["image"] for e in j2["lights"]] == names and (g / "0001.exr").read_bytes() == second


def _limited_file_size():
    import signal

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG, like a full disk
    resource.setrlimit(resource.RLIMIT_FSIZE, (2048, 2048))


def test_operating_system_errors_are_one_line(small_dataset, tmp_path):
    """A write that the system refuses (here: past a file-size limit, as a full disk does;
    a name too long) is one line naming the path and the reason, exit 2, no temporary left
    (OpenEXR's RuntimeError used to reach the user as a traceback)."""
    f = tmp_path / "m.srbf"
    srbf.encode(srbf.read_dataset(small_dataset), f, basis="sh", k=4, raw=True)
    out = tmp_path / "out"
    out.mkdir()
    r = subprocess.run([sys.executable, "-m", "srbf", "relight", f, "--direction", "0,0,1", "-o", out / "big.exr"],
                       capture_output=True, text=True, preexec_fn=_limited_file_size, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "big.exr: cannot write" in r.stderr, r.stderr
    assert os.listdir(out) == []
    long = out / ("x" * 300 + ".exr")
    r = run("srbf", "relight", f, "--direction", "0,0,1", "-o", long)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "name too long" in r.stderr.lower(), r.stderr
    assert os.listdir(out) == []


def test_decode_is_all_or_nothing(small_dataset, tmp_path):
    """``srbf decode -o DIR`` writes the whole dataset or nothing: a failure part-way (here
    a file-size limit, as a full disk) leaves no DIR and no hidden sibling; a foreign
    non-empty DIR is refused untouched; a previous decode of the same file is replaced."""
    f = tmp_path / "m.srbf"
    srbf.encode(srbf.read_dataset(small_dataset), f, basis="sh", k=4, raw=True)
    work = tmp_path / "w"
    work.mkdir()
    r = subprocess.run([sys.executable, "-m", "srbf", "decode", f, "-o", work / "out"], capture_output=True, text=True,
                       preexec_fn=_limited_file_size, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and str(work / "out") in r.stderr, r.stderr
    assert ".partial" not in r.stderr and os.listdir(work) == []
    mine = work / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    r = run_module("srbf", "decode", f, "-o", mine)
    assert r.returncode == 2 and "holds no decoded dataset" in r.stderr and _tree_bytes(mine) == {"notes.txt": b"mine"}
    for _ in range(2):  # the second run replaces the first, whole
        assert run_module("srbf", "decode", f, "-o", work / "out").returncode == 0
        assert srbf.read_dataset(work / "out").n_lights == srbf.read_dataset(small_dataset).n_lights
    assert sorted(os.listdir(work)) == ["mine", "out"]


def test_sigterm_is_handled_like_ctrl_c(test_scene, tmp_path):
    """SIGTERM during a render: exit 143 with one line, no temporary left, every image on
    disk complete; the rerun resumes and finishes (SIGTERM used to kill it outright)."""
    import signal
    import time

    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "pipeline", "render", test_scene, "-o", out, "--grid", "6x8", "--size", "48x32", "--spp", "64"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.time()
        while not list((out / "images").glob("0*.exr")) if (out / "images").is_dir() else True:
            assert p.poll() is None and time.time() - t0 < 300, "the render ended before its first image"
            time.sleep(0.05)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    if p.returncode == 0:
        pytest.skip("the render finished before SIGTERM arrived")
    assert p.returncode == 143 and err.strip().splitlines()[-1].endswith("terminated"), err[-2000:]
    assert "Traceback" not in err
    assert not [f for f in _tree_bytes(out) if ".tmp-" in f]
    ds = srbf.read_dataset(out)
    for i in range(ds.n_lights):  # whatever is on disk is whole
        if os.path.exists(ds.image_path(i)):
            assert ds.load_image(i).shape == (32, 48, 3)
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert srbf.read_dataset(out).load_images().shape == (48, 32, 48, 3)


def test_export_web_is_all_or_nothing_and_spares_a_users_files(small_dataset, tmp_path):
    """``srbf export-web -o DIR`` never replaces a user's own files (it overwrote an
    ``index.html``), replaces an earlier export whole, and leaves nothing after a failure."""
    f = tmp_path / "m.srbf"
    srbf.encode(srbf.read_dataset(small_dataset), f, basis="sh", k=4, raw=True)
    site = tmp_path / "site"
    site.mkdir()
    (site / "index.html").write_text("<p>my page</p>")
    r = run_module("srbf", "export-web", f, "-o", site)
    assert r.returncode == 2 and "holds no earlier viewer export" in r.stderr and _tree_bytes(site) == {"index.html": b"<p>my page</p>"}
    out = tmp_path / "web"
    for _ in range(2):
        assert run_module("srbf", "export-web", f, "-o", out, "--positions", small_dataset).returncode == 0
    assert "bundle.json" in os.listdir(out) and sorted(os.listdir(tmp_path)) == ["m.srbf", "site", "web"]
    r = subprocess.run([sys.executable, "-m", "srbf", "export-web", f, "-o", tmp_path / "web2"], capture_output=True, text=True,
                       preexec_fn=_limited_file_size, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and str(tmp_path / "web2") in r.stderr, r.stderr
    assert sorted(os.listdir(tmp_path)) == ["m.srbf", "site", "web"]


def test_small_messages_say_what_they_mean(small_dataset, tmp_path):
    """#27 class 9: ordinals are English ("every 2nd", not "every 2-th"); a dataset too
    small to hold lights out says so instead of "must be in 2..1"; a NUL in a manifest's
    file name is one line."""
    from srbf._checks import ordinal

    assert [ordinal(n) for n in (1, 2, 3, 4, 11, 12, 13, 21, 22, 23, 111)] == \
        ["1st", "2nd", "3rd", "4th", "11th", "12th", "13th", "21st", "22nd", "23rd", "111th"]
    f = tmp_path / "h.srbf"
    assert run_module("srbf", "encode", small_dataset, "-o", f, "--hold-out", "2", "--k", "4", "--raw").returncode == 0
    r = run_module("srbf", "info", f)
    assert "every 2nd of" in r.stdout and "-th" not in r.stdout, r.stdout
    tiny = tmp_path / "tiny"
    w = srbf.DatasetWriter(tiny, {"width": 8, "height": 8, "pole": [0, 0, 1], "sampling": "list",
                                  "lights": [{"direction": [0, 0, 1]}, {"direction": [0.6, 0, 0.8]}]})
    for i in range(2):
        w.write_image(i, np.ones((8, 8, 3), np.float32))
    r = run_module("srbf", "encode", tiny, "-o", tmp_path / "t.srbf", "--hold-out", "2", "--raw")
    assert r.returncode == 2 and "--hold-out: a dataset of 2 light(s) has none to spare" in r.stderr, r.stderr
    m = json.loads((tiny / "manifest.json").read_text())
    m["lights"][0]["image"] = "images/\u0000.exr"
    (tiny / "manifest.json").write_text(json.dumps(m))
    r = run_module("srbf", "encode", tiny, "-o", tmp_path / "t.srbf", "--raw")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr


def _lp_capture(d, n=4, bad=None):
    """An 8-bit ``.lp`` capture of ``n`` 40x48 PNGs of noise (a 23 kB EXR each); image ``bad`` holds bytes that are not
    an image (found only when it is read, after the images before it were imported)."""
    import imagecodecs

    rng = np.random.default_rng(2)
    d.mkdir(exist_ok=True)
    lines = [str(n)]
    for i in range(n):
        data = imagecodecs.png_encode(rng.integers(0, 256, (40, 48, 3), dtype=np.uint8)) if i != bad else b"not an image at all"
        (d / f"im{i}.png").write_bytes(data)
        z = 0.6 + 0.1 * i
        lines.append(f"im{i}.png {math.sqrt(1 - z * z):.6f} 0 {z:.6f}")
    (d / "set.lp").write_text("\n".join(lines) + "\n")
    return d / "set.lp"


def test_import_is_all_or_nothing(tmp_path):
    """``pipeline import -o DIR`` (#27 class 3): an image found bad half-way, or a write the
    system refuses, leaves no DIR and no hidden sibling (a manifest with some of its images
    was left); a foreign non-empty DIR is refused untouched; an earlier import of the same
    capture is replaced whole."""
    bad = _lp_capture(tmp_path / "bad", bad=2)
    before = tree_digest(tmp_path / "bad")
    work = tmp_path / "w"
    work.mkdir()
    r = run("pipeline", "import", "lp", bad, "-o", work / "ds")
    assert_refused(r, "im2.png")
    assert os.listdir(work) == [] and tree_digest(tmp_path / "bad") == before
    good = _lp_capture(tmp_path / "good")
    r = subprocess.run([sys.executable, "-m", "pipeline", "import", "lp", good, "-o", work / "ds"], capture_output=True, text=True,
                       preexec_fn=_limited_file_size, timeout=300, cwd=ROOT)
    assert_refused(r, str(work / "ds"))
    assert ".partial" not in r.stderr and os.listdir(work) == []
    mine = work / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    assert_refused(run("pipeline", "import", "lp", good, "-o", mine), "holds no earlier import of this capture")
    assert _tree_bytes(mine) == {"notes.txt": b"mine"}
    for _ in range(2):  # the second run replaces the first, whole
        assert run("pipeline", "import", "lp", good, "-o", work / "ds").returncode == 0
        assert srbf.read_dataset(work / "ds").load_images().shape == (4, 40, 48, 3)
    assert sorted(os.listdir(work)) == ["ds", "mine"]
    assert_refused(run("pipeline", "import", "lp", bad, "-o", work / "ds"), "holds no earlier import")  # another capture's
    assert srbf.read_dataset(work / "ds").n_lights == 4


def test_bench_figures_are_written_whole(small_dataset, tmp_path):
    """``srbf bench … --plot`` writes its PNG atomically (#27 class 3): a write that fails
    part-way (a file-size limit, as a full disk) is one line and leaves the old figure byte
    for byte (an 8 kB piece of the new PNG used to replace it); a figure type matplotlib
    would reject is refused before the benchmark runs."""
    old = tmp_path / "fig.png"
    cmd = ["srbf", "bench", "fit", small_dataset, "--figure18", "--k", "4", "--plot", old]
    assert run(*cmd, timeout=600).returncode == 0 and old.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # (also fills numba's cache)
    old.write_bytes(b"the previous figure")
    r = subprocess.run([sys.executable, "-m", "srbf", "bench", "fit", small_dataset, "--figure18", "--k", "4", "--plot", old],
                       capture_output=True, text=True, preexec_fn=_limited_file_size, timeout=600, cwd=ROOT)
    assert_refused(r, str(old))
    assert old.read_bytes() == b"the previous figure" and sorted(os.listdir(tmp_path)) == ["fig.png"]
    assert_refused(run("srbf", "bench", "fit", small_dataset, "--figure18", "--plot", tmp_path / "fig.jpq"), "PNG, PDF or SVG")


def test_bench_relit_that_measures_nothing_fails(small_dataset):
    """#27 class 9: a held-out benchmark whose every file stops short of the rates asked
    says so and exits 2 (it printed a table of dashes and exited 0)."""
    r = run("srbf", "bench", "relit", small_dataset, "--methods", "srbf", "--ks", "4", "--spreads", "1", "--bpps", "1e-5", timeout=300)
    assert_refused(r, "measured nothing at --bpps 1e-05")


def test_light_strengths_are_checked_and_warnings_do_not_precede_errors(files, capsys):
    """#27 class 9: ``--radiance 1e300`` is refused as the light's fault (it was reported
    as the file's maps out of range, after numpy's overflow warnings); a RuntimeWarning
    on the way to a one-line error is dropped, one from a command that succeeds is shown."""
    import argparse
    import warnings

    from srbf._cliutil import run_cli

    for flag, light in (("--radiance", ["--area", "0,0,2:1,0,0:0,1,0"]), ("--intensity", ["--point", "0,0,3"])):
        r = run("srbf", "relight", files["raw"], *light, flag, "1e300", "--positions", files["ds"], "-o", "/tmp/never.png")
        assert_refused(r, f"{flag} must be finite and in 0..1e+30")

    def failing(a):
        np.float32(3e38) * np.float32(10)  # an overflow: RuntimeWarning
        raise srbf.SrbfError("the one line")

    def fine(a):
        warnings.warn("worth seeing", RuntimeWarning, stacklevel=2)
        return 0

    for fn, rc in ((failing, 2), (fine, 0)):
        with warnings.catch_warnings(record=True) as shown, np.errstate(over="warn"):
            warnings.simplefilter("always")
            assert run_cli(argparse.ArgumentParser(prog="t"), fn, []) == rc
        if fn is failing:
            assert shown == [] and capsys.readouterr().err.strip().splitlines() == ["t: error: the one line"]
        else:
            assert [str(w.message) for w in shown] == ["worth seeing"]


def test_an_interrupt_wrapped_by_a_kernel_is_still_an_interrupt(capsys):
    """drjit re-raises a Ctrl-C or SIGTERM that lands inside a Mitsuba render as a
    RuntimeError caused by it (seen as a 30-line traceback and exit 1 from a SIGTERM'd
    ``pipeline render``): the CLI follows the cause and exits 143 / 130 with one line."""
    import argparse

    from srbf._cliutil import Terminated, run_cli

    def kernel(interrupt):
        def fn(a):
            try:
                raise interrupt
            except KeyboardInterrupt as e:
                raise RuntimeError("drjit.custom(<_RenderOp>): error while performing a custom differentiable operation") from e
        return fn

    assert run_cli(argparse.ArgumentParser(prog="t"), kernel(Terminated()), []) == 143
    assert capsys.readouterr().err.strip().splitlines() == ["t: terminated"]
    assert run_cli(argparse.ArgumentParser(prog="t"), kernel(KeyboardInterrupt()), []) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["t: interrupted"]

    def bug(a):
        raise RuntimeError("a real bug")

    with pytest.raises(RuntimeError, match="a real bug"):  # anything else still surfaces
        run_cli(argparse.ArgumentParser(prog="t"), bug, [])
