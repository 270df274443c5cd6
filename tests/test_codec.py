"""Second level: wavelet transform, entropy coding, rate control, container robustness."""
import os
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import srbf
from srbf import FormatError
from srbf import _threads as parallel
from srbf.codec import decode, encode, ratecontrol
from srbf.codec.coder import decode_planes, encode_planes, estimate_bytes
from srbf.codec.container import read_chunks, read_header
from srbf.codec.quantize import dequantize, quantize
from srbf.codec.transform import default_levels, fwd97, inv97, subband_gains

from .conftest import run_module


@pytest.mark.parametrize("shape", [(1, 17, 23), (2, 64, 64), (1, 33, 128), (1, 5, 3)])
def test_lifting_97_is_perfect_reconstruction(shape):
    x = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    L = default_levels(*shape[1:])
    c = fwd97(x, L)
    assert c.shape == x.shape  # critically sampled
    np.testing.assert_allclose(inv97(c, L), x, atol=1e-5)


def test_lifting_97_symmetric_edges_beat_periodization():
    """A ramp: symmetric extension leaves almost no high-pass energy; wrapping makes a jump at the edge."""
    import pywt

    x = np.tile(np.linspace(0, 1, 64, dtype=np.float32), (64, 1))
    L = 3
    c = fwd97(x[None], L)[0]
    h, w = 8, 8
    ours = np.sum(c**2) - np.sum(c[:h, :w] ** 2)
    coeffs = pywt.wavedec2(x, "bior4.4", mode="periodization", level=L)
    per = sum(float(np.sum(a**2)) for d in coeffs[1:] for a in d)
    assert ours < 0.01 * per


def test_lifting_codes_better_than_pywt_periodization():
    """Same quantizer and entropy coder: our symmetric lifting needs fewer bytes than pywt's
    bior4.4 'periodization' for the same error on a map-like image (non-periodic borders)."""
    import pywt

    H = W = 128
    yy, xx = np.mgrid[0:H, 0:W] / H
    img = (np.sin(2.5 * xx + 1) * np.cos(1.7 * yy) + 0.8 * xx - 0.5 * yy).astype(np.float32)
    L = 4

    def mallat_pywt(x):
        cs = pywt.wavedec2(x, "bior4.4", mode="periodization", level=L)
        out = np.zeros((H, W), np.float32)
        h, w = cs[0].shape
        out[:h, :w] = cs[0]
        for (cH, cV, cD) in cs[1:]:
            h, w = cH.shape
            out[h : 2 * h, :w] = cH  # high in rows
            out[:h, w : 2 * w] = cV  # high in columns
            out[h : 2 * h, w : 2 * w] = cD
        return out, cs

    def inv_pywt(c, cs):
        lst = [c[: cs[0].shape[0], : cs[0].shape[1]]]
        for (cH, _cV, _cD) in cs[1:]:
            h, w = cH.shape
            lst.append((c[h : 2 * h, :w], c[:h, w : 2 * w], c[h : 2 * h, w : 2 * w]))
        return pywt.waverec2(lst, "bior4.4", mode="periodization")

    ours = fwd97(img[None], L)
    theirs, cs = mallat_pywt(img)
    g = subband_gains(H, W, L)
    for step in (0.02, 0.05):
        st = np.array([step])
        b_ours = estimate_bytes(ours, st, L)[0]
        b_pywt = estimate_bytes(theirs[None], st, L)[0]
        e_ours = np.mean((inv97(dequantize(quantize(ours, st, g, L), st, g, L), L)[0] - img) ** 2)
        e_pywt = np.mean((inv_pywt(dequantize(quantize(theirs[None], st, g, L), st, g, L)[0], cs) - img) ** 2)
        assert b_ours < 0.9 * b_pywt and e_ours < 1.2 * e_pywt, (step, b_ours, b_pywt, e_ours, e_pywt)


def test_vanishing_moments():
    # the 9/7 analysis high-pass kills polynomials up to degree 3 (away from borders)
    t = np.arange(64, dtype=np.float64)
    x = (0.1 * t**3 - 2 * t**2 + t).astype(np.float32)[None, None, :] / 1e4
    c = fwd97(np.repeat(x, 4, axis=1), 1)[0, 0]
    high = c[32:]
    assert np.abs(high[3:-3]).max() < 1e-4 * np.abs(c[:32]).max()


def _smooth_planes(n=3, H=64, W=48, seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W] / H
    planes = [np.sin(rng.uniform(2, 9) * xx + rng.uniform(0, 3)) * np.cos(rng.uniform(2, 6) * yy) + 0.3 * (xx > 0.5) for _ in range(n)]
    return np.array(planes, np.float32)


def test_entropy_coder_roundtrip_and_estimate():
    p = _smooth_planes()
    L = default_levels(64, 48)
    c = fwd97(p, L)
    steps = np.array([0.3, 0.05, 0.01])
    pay = encode_planes(c, steps, L)
    est = estimate_bytes(c, steps, L)
    assert np.all(np.abs(np.array([len(x) for x in pay]) - est) <= 8)
    rec = decode_planes(pay, 64, 48, L)
    # decoded coefficients are exactly the dequantized ones: error bounded by the step
    g = subband_gains(64, 48, L)
    np.testing.assert_allclose(rec, dequantize(quantize(c, steps, g, L), steps, g, L), rtol=1e-6, atol=1e-7)
    err = [np.sqrt(np.mean((inv97(rec, L)[i] - p[i]) ** 2)) for i in range(3)]
    assert err[0] > err[1] > err[2]
    assert len(pay[0]) < len(pay[1]) < len(pay[2])


def test_context_modelling_beats_a_context_free_model():
    """The same quantized coefficients cost fewer bits with neighbour/parent contexts."""
    rng = np.random.default_rng(2)
    H = W = 128
    yy, xx = np.mgrid[0:H, 0:W] / H
    img = np.sin(9 * xx + 3 * np.sin(5 * yy)) * (xx + yy < 1.1) + 0.4 * ((xx - 0.6) ** 2 + (yy - 0.4) ** 2 < 0.05)
    img = (img + 0.01 * rng.normal(size=img.shape)).astype(np.float32)[None]
    L = default_levels(H, W)
    c = fwd97(img, L)
    for step in (0.05, 0.2):
        ctx = estimate_bytes(c, np.array([step]), L)[0]
        flat = estimate_bytes(c, np.array([step]), L, contexts=False)[0]
        assert ctx < 0.9 * flat, (step, ctx, flat)


def test_all_zero_plane_costs_one_byte():
    c = np.zeros((1, 32, 32), np.float32)
    pay = encode_planes(c, np.array([1.0]), 3)
    assert pay == [bytes([1])]
    np.testing.assert_array_equal(decode_planes(pay, 32, 32, 3), 0)


@pytest.fixture(scope="module")
def coded(small_dataset, tmp_path_factory):
    ds = srbf.read_dataset(small_dataset)
    d = tmp_path_factory.mktemp("coded")
    fitted = srbf.fit(ds, k=9)
    raw = d / "raw.srbf"
    encode(ds, raw, raw=True, fitted=fitted)
    wav = d / "w.srbf"
    info = encode(ds, wav, bpp=0.5, fitted=fitted)
    return ds, fitted, raw, wav, info


def test_rate_control_hits_target(coded):
    ds, fitted, raw, wav, info = coded
    size = os.path.getsize(wav)
    target = 0.5 * ds.n_lights * ds.width * ds.height / 8
    assert abs(size - target) <= 0.03 * target
    assert info.file_bytes == size


def test_same_data_elsewhere_codes_to_the_same_bytes(coded, tmp_path):
    """A file depends on the data, not on where the dataset lies (the demo's --verify relies on it)."""
    import shutil

    ds, fitted, raw, wav, info = coded
    moved = tmp_path / "elsewhere" / "deeper" / os.path.basename(str(ds.path))
    shutil.copytree(ds.path, moved)
    ds2 = srbf.read_dataset(moved)
    out = tmp_path / "w.srbf"
    encode(ds2, out, bpp=0.5, fitted=srbf.fit(ds2, k=9))
    assert out.read_bytes() == wav.read_bytes()


def test_raw_roundtrip_and_random_access(coded, monkeypatch, tmp_path):
    ds, fitted, raw, wav, info = coded
    d = decode(raw)
    np.testing.assert_array_equal(d.maps, fitted.maps)
    import srbf.codec.container as ct

    seen = []
    orig = ct.read_chunks

    def spy(info, wanted):
        wanted = list(wanted)
        seen.extend(wanted)
        return orig(info, wanted)

    monkeypatch.setattr("srbf.codec.api.read_chunks", spy)
    # bitstream v1 (the paper's per-map coding): one map alone reads only its three chunks
    v1 = tmp_path / "v1.srbf"
    encode(ds, v1, bpp=0.5, fitted=fitted, allocation="equal")
    one = decode(v1, indices=[4])
    assert seen == [(4, 0), (4, 1), (4, 2)]
    np.testing.assert_array_equal(one.maps[0], decode(v1).maps[4])
    # v2: every map mixes the frame's planes, so it reads them all, and returns the same map
    seen.clear()
    one = decode(wav, indices=[4, 1])
    assert sorted(seen) == sorted([(m, c) for m in range(9) for c in range(3)] + [(9, 1), (9, 2)])
    full = decode(wav)
    np.testing.assert_array_equal(one.maps, full.maps[[4, 1]])


def test_decoding_in_worker_threads_equals_in_one_thread(coded, monkeypatch):
    ds, fitted, raw, wav, info = coded
    monkeypatch.setattr(parallel, "THREAD_MIN_COEFFICIENTS", 1 << 60)
    seq = decode(wav).maps
    monkeypatch.setattr(parallel, "THREAD_MIN_COEFFICIENTS", 0)
    monkeypatch.setattr(os, "cpu_count", lambda: 3)  # also on a one-core machine: three workers
    par = decode(wav).maps
    np.testing.assert_array_equal(par, seq)


def test_rate_search_in_worker_threads_codes_the_same_bytes(coded, tmp_path, monkeypatch):
    """The planes shared out over threads give the single-thread file byte for byte."""
    ds, fitted, raw, wav, info = coded
    used = []
    orig_init = ratecontrol.Estimator.__init__

    def spy(self, *a, **kw):
        orig_init(self, *a, **kw)
        used.append(self.workers)

    monkeypatch.setattr(ratecontrol.Estimator, "__init__", spy)
    monkeypatch.setattr(parallel, "THREAD_MIN_COEFFICIENTS", 0)
    monkeypatch.setattr(os, "cpu_count", lambda: 3)
    out = tmp_path / "par.srbf"
    encode(ds, out, bpp=0.5, fitted=fitted)
    assert used == [3]
    assert out.read_bytes() == wav.read_bytes()


def test_estimator_splits_any_subset_exactly():
    p = _smooth_planes(n=7, seed=3)
    L = default_levels(64, 48)
    c = fwd97(p, L)
    steps = np.geomspace(0.3, 0.003, 7)
    est = ratecontrol.Estimator(c, L, workers=3)
    np.testing.assert_array_equal(est(steps), estimate_bytes(c, steps, L))
    idx = np.array([5, 1, 6])
    np.testing.assert_array_equal(est(steps[idx], idx), estimate_bytes(c[idx], steps[idx], L))
    assert est.walks == 10


def test_header_is_self_describing(coded):
    ds, fitted, raw, wav, info = coded
    h = read_header(wav).header
    for key in ("basis", "k", "width", "height", "colour", "codec", "frame", "lights", "irradiance"):
        assert key in h
    assert h["codec"]["wavelet"] and h["codec"]["levels"] >= 1 and h["colour"]["space"] == "orthonormal"
    assert h["codec"]["version"] == 2 and h["codec"]["allocation"] == "rd" and h["codec"]["frame"]["kind"] == "cholesky"
    d = decode(wav)
    np.testing.assert_allclose(d.basis.centres, fitted.basis.centres, atol=1e-6)
    np.testing.assert_allclose(d.directions, ds.directions, atol=1e-6)


def test_cli_encode_info_eval_decode(coded, tmp_path):
    ds, fitted, raw, wav, info = coded
    r = run_module("srbf", "info", wav, "--json")
    assert r.returncode == 0
    import json

    j = json.loads(r.stdout)
    assert len(j["chunks"]) == 29 and j["file_bytes"] == os.path.getsize(wav)  # 3 per map and the two chroma bases
    r = run_module("srbf", "eval", wav, ds.path, "--json")
    assert r.returncode == 0, r.stderr
    e = json.loads(r.stdout)
    for key in ("psnr_db", "psnr_hdr_db", "bpp", "file_bytes", "k", "basis", "n_lights", "width", "height"):
        assert key in e
    assert e["file_bytes"] == os.path.getsize(wav) and e["bpp"] == pytest.approx(os.path.getsize(wav) * 8 / (48 * 48 * 32))
    r = run_module("srbf", "decode", wav, "-o", tmp_path / "dec")
    assert r.returncode == 0, r.stderr
    dd = srbf.read_dataset(tmp_path / "dec")
    rec = dd.load_images()
    from srbf.metrics import psnr

    assert psnr(ds.load_images(), rec) == pytest.approx(e["psnr_db"], abs=1e-3)


def _mutations(data: bytes, kind: str, pos: int, val: int) -> bytes:
    if kind == "truncate":
        return data[: pos % max(1, len(data))]
    if kind == "flip":
        b = bytearray(data)
        b[pos % len(b)] ^= 1 + val % 255
        return bytes(b)
    if kind == "insert":
        p = pos % len(data)
        return data[:p] + bytes([val % 256]) + data[p:]
    b = bytearray(data)  # overwrite a run
    p = pos % len(b)
    b[p : p + 8] = bytes([val % 256]) * 8
    return bytes(b[: len(data)])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["truncate", "flip", "insert", "overwrite"]), pos=st.integers(0, 1 << 30), val=st.integers(0, 1 << 16))
def test_mutated_files_decode_or_raise_format_error(coded, tmp_path_factory, kind, pos, val):
    ds, fitted, raw, wav, info = coded
    src = wav if val % 2 else raw
    data = open(src, "rb").read()
    bad = _mutations(data, kind, pos, val)
    p = tmp_path_factory.mktemp("mut") / "m.srbf"
    p.write_bytes(bad)
    try:
        d = decode(p)
    except FormatError:
        return
    # decoding succeeded: every byte that matters is covered by a checksum, so it must be
    # exactly the original data (the mutation hit what a reader may ignore, e.g. the minor version)
    np.testing.assert_array_equal(d.maps, decode(src).maps)


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda b: b[:10], "truncated"),
        (lambda b: b"JUNKJUNK" + b[8:], "wrong magic"),
        (lambda b: b[:8] + struct.pack("<H", 9) + b[10:], "version 9"),
        (lambda b: b[:-3] + bytes([b[-3] ^ 0xFF]) + b[-2:], "checksum mismatch in map"),
        (lambda b: b[: len(b) - 100], "truncated"),
    ],
)
def test_each_damage_is_named(coded, tmp_path, mutate, needle):
    ds, fitted, raw, wav, info = coded
    p = tmp_path / "bad.srbf"
    p.write_bytes(mutate(open(wav, "rb").read()))
    with pytest.raises(FormatError, match=needle):
        decode(p)
    r = run_module("srbf", "info" if needle != "checksum mismatch in map" else "eval", p, *([] if needle != "checksum mismatch in map" else [ds.path]))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) <= 2 and "Traceback" not in r.stderr


#: PSNR (dB, docs/design.md) of the analytic sphere (64x64, 1,200 lights, SRBF k = 25) coded
#: by the default bitstream, as this code measures it; raw maps: 31.67 dB.  The rates are
#: where the second level, not the fit, decides (4 and 1 dB below raw).
RD_RECORD = {0.005: 27.72, 0.01: 30.62}


def test_rate_distortion_bound_at_two_rates(analytic_dataset, tmp_path):
    """The default encoder's rate and quality on one scene at two rates: within 1 % of the
    target rate and no more than 0.2 dB under the recorded PSNR (the computation is
    deterministic), more rate buying quality.  A rate control that spends its bytes worse, or
    misses its rate, fails here."""
    ds = srbf.read_dataset(analytic_dataset)
    fitted = srbf.fit(ds, k=25)
    got = {}
    for bpp, want in RD_RECORD.items():
        encode(ds, tmp_path / "c.srbf", bpp=bpp, fitted=fitted)
        e = srbf.evaluate_file(tmp_path / "c.srbf", ds)
        assert abs(e["bpp"] - bpp) <= 0.01 * bpp, e
        assert e["psnr_db"] >= want - 0.2, (bpp, e["psnr_db"], want)
        got[bpp] = e["psnr_db"]
    assert got[0.01] > got[0.005] + 2.0, got


@pytest.mark.slow
@pytest.mark.parametrize("lights, size", [({"grid": "30x40"}, (64, 48)), ({"lights": "hammersley:240"}, (96, 64))])
def test_rate_and_quality_on_an_unseen_scene(tmp_path, test_scene, lights, size):
    """--bpp 0.05 and 0.1 land within 3 % of the target; bitstream v2's PSNR is within 1.0 /
    0.5 dB of the raw first level (v1's was 0.9 / 0.1 dB below on the 30x40 grid, 2.7 / 1.6 dB
    on 240 Hammersley lights at 96x64), and never below v1's."""
    from pipeline import render_dataset

    render_dataset(test_scene, tmp_path / "d", size=size, spp=8, progress=False, **lights)
    ds = srbf.read_dataset(tmp_path / "d")
    fitted = srbf.fit(ds, k=25)
    encode(ds, tmp_path / "raw.srbf", raw=True, fitted=fitted)
    raw = srbf.evaluate_file(tmp_path / "raw.srbf", ds)["psnr_db"]
    for bpp, slack in ((0.05, 1.0), (0.1, 0.5)):
        got = {}
        for alloc in ("rd", "equal"):
            encode(ds, tmp_path / "c.srbf", bpp=bpp, fitted=fitted, allocation=alloc)
            e = srbf.evaluate_file(tmp_path / "c.srbf", ds)
            assert abs(e["bpp"] - bpp) <= 0.03 * bpp, e
            got[alloc] = e["psnr_db"]
        assert got["rd"] >= raw - slack, (bpp, got, raw)
        assert got["rd"] >= got["equal"], (bpp, got)


def test_bad_cli_input_exit_2(small_dataset, tmp_path):
    for args, needle in [
        (["encode", small_dataset, "-o", tmp_path / "x.srbf", "--bpp", "-1"], "--bpp"),
        (["encode", small_dataset, "-o", tmp_path / "x.srbf", "--k", "0"], "--k"),
        (["encode", tmp_path / "nope", "-o", tmp_path / "x.srbf"], "does not exist"),
        (["encode", small_dataset, "-o", tmp_path / "x.srbf", "--basis", "sh", "--k", "20", "--raw"], "square"),
        (["info", tmp_path / "nope.srbf"], "no such file"),
        (["encode", small_dataset, "-o", tmp_path / "x.srbf", "--spread-scale", "0"], "spread scale"),
        (["encode", small_dataset, "-o", tmp_path / "x.srbf", "--spread-scale", "nan"], "spread scale"),
        (["encode", small_dataset, "-o", tmp_path / "x.srbf", "--basis", "sh", "--spread-scale", "0.8"], "applies to --basis srbf only"),
    ]:
        r = run_module("srbf", *args)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "x.srbf").exists()


def test_spread_scale_travels_in_the_file(coded, tmp_path):
    """A scaled spread is fitted, stored as a recipe, and the decoder rebuilds exactly that basis."""
    ds, fitted, raw, wav, info = coded
    f8 = srbf.fit(ds, k=9, spread_scale=0.8)
    assert f8.basis.spread == pytest.approx(0.8 * fitted.basis.spread, rel=1e-12)
    np.testing.assert_array_equal(f8.basis.centres, fitted.basis.centres)
    assert not np.allclose(f8.maps, fitted.maps)  # a different basis gives different weights
    p = tmp_path / "s.srbf"
    r = run_module("srbf", "encode", ds.path, "-o", p, "--k", "9", "--raw", "--spread-scale", "0.8")
    assert r.returncode == 0, r.stderr
    d = decode(p)
    assert d.basis.spread == pytest.approx(f8.basis.spread, rel=1e-12)
    np.testing.assert_array_equal(d.maps, f8.maps)
    # the reconstruction from the file is the fit's own (wrong spread => different images)
    np.testing.assert_allclose(srbf.reconstruct(d, ds.directions), srbf.reconstruct(f8, ds.directions), atol=1e-6)
    assert d.header["basis"]["recipe"]["spread_scale"] == 0.8
    # the relighting kernels (polynomial lobes fitted to the stored spread) agree with it
    L = ds.directions[5]
    img = srbf.relight_directional(d, direction=L)
    ref = srbf.reconstruct(f8, L[None])[0]
    np.testing.assert_allclose(img, ref, atol=2e-4 * max(1.0, float(np.abs(ref).max())))


def test_recoding_decoded_maps_meets_the_rate(coded, tmp_path):
    """Decoded maps put the coefficients on the old quantizer's lattice, so a plane's bytes
    jump as whole groups of them cross a bin edge together: the rate search must still
    land the file within tolerance (this once extrapolated a jump into NaN steps)."""
    ds, fitted, raw, wav, info = coded
    d = decode(wav)
    h = read_header(wav).header
    bpp = h["codec"]["target_bpp"]
    out = tmp_path / "again.srbf"
    target = bpp * len(d.directions) * d.maps.shape[1] * d.maps.shape[2] / 8
    for alloc in ("rd", "equal"):
        r = srbf.encode_maps(d.maps, d.basis, d.directions, out, bpp=bpp, allocation=alloc)
        assert abs(r.file_bytes - target) <= 0.03 * target
        assert np.isfinite(r.rate_control["step"] if alloc == "rd" else r.rate_control["steps"]).all()


def test_a_held_out_file_names_its_lights_as_the_grid_without_every_nth(analytic_dataset, tmp_path):
    """1,050 of a 30x40 grid's lights: 'without_every' instead of 12.6 kB of float32
    directions, and the decoder regenerates exactly the kept lights."""
    import json

    from srbf.codec.container import write_file

    ds = srbf.read_dataset(analytic_dataset)
    kept, _ = ds.held_out_split(8)
    fitted = srbf.fit(ds.subset(kept), k=9)
    out = tmp_path / "h.srbf"
    encode(ds, out, bpp=0.2, fitted=fitted, hold_out=8)
    info = read_header(out)
    L = info.header["lights"]
    assert L["without_every"] == 8 and "grid" in L and "directions_f32" not in L and L["n"] == len(kept)
    assert info.header_bytes < 2000
    np.testing.assert_allclose(decode(out).directions, ds.directions[kept], atol=1e-12)
    data = read_chunks(info, [(c.map, c.channel) for c in info.chunks])
    for edit, needle in ((lambda L: L.update(without_every=7), "does not give its n"),
                         (lambda L: L.update(without_every=1), "without_every"),
                         (lambda L: L.update(directions_f32="AAAA"), "exactly one of")):
        h = json.loads(json.dumps(info.header))
        edit(h["lights"])
        bad = tmp_path / "bad.srbf"
        write_file(bad, h, [(c.map, c.channel, c.codec, data[(c.map, c.channel)]) for c in info.chunks])
        with pytest.raises(FormatError, match=needle):
            decode(bad)
