"""Bitstream version 2: the orthonormal frame, its exact and reproducible inverse, one
quantizer step, chroma predicted from luma — and what it buys at held-out lights."""
import json
import logging
import os
import struct
import zlib

import numpy as np
import pytest

import srbf
from srbf import FormatError
from srbf import _threads as parallel
from srbf.codec import decode, encode
from srbf.codec.coder import decode_planes
from srbf.codec.container import read_chunks, read_header, write_file
from srbf.codec.frame import basis_values, cholesky_upper, energy_order, forward_planes, frame_matrices, gram, inverse_maps, inverse_upper, plane_ids
from srbf.codec.header import basis_from_header, header_directions
from srbf.codec.transform import inv97
from srbf.model.bases import HSHBasis, PTMBasis, SHBasis, SRBFBasis
from srbf.model.sphere import grid_directions, hammersley

from .conftest import run_module

GOLDEN = os.path.join(os.path.dirname(__file__), "fixtures", "golden")


def _maps(k, H=24, W=20, seed=0):
    """Correlated maps, as fitted maps are: smooth in the image and across neighbouring lobes."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W] / max(H, W)
    base = np.stack([np.sin(3 * xx + 2 * yy), np.cos(4 * yy - xx), xx * yy], -1)
    mix = rng.normal(size=(k, 3, 3)) * 0.3 + np.eye(3)
    return (np.einsum("kcd,hwd->khwc", mix, base) * 0.2 + 0.02 * rng.normal(size=(k, H, W, 3))).astype(np.float32)


def test_frame_is_orthonormal_over_the_reference_lights():
    """‖R e‖² = eᵀ(GᵀG/M + λ tr/k I)e: the coded error is the images' error at the
    reference lights (plus the ridge's share), whatever the basis's condition number."""
    dirs = grid_directions(12, 16)[0]
    basis = SRBFBasis.hammersley(25)
    G = basis_values(basis, dirs).astype(np.float64)
    A = gram(G)
    np.testing.assert_allclose(A, G.T @ G / len(G), rtol=1e-12, atol=1e-15)
    assert np.linalg.cond(A) > 1e3  # the SRBF lobes are far from orthogonal
    ridge = 0.03
    R = cholesky_upper(A, ridge)
    assert np.allclose(np.tril(R, -1), 0) and np.all(np.diag(R) > 0)
    Ar = A + ridge * np.trace(A) / 25 * np.eye(25)
    np.testing.assert_allclose(R.T @ R, Ar, rtol=1e-12, atol=1e-14)
    T = inverse_upper(R)
    np.testing.assert_allclose(T @ R, np.eye(25), atol=1e-9)
    e = np.random.default_rng(1).normal(size=(25, 7))  # errors of 7 pixels in the frame
    ew = T @ e  # ... as errors of the weights
    image_err = np.sum((G @ ew) ** 2, axis=0) / len(G) + ridge * np.trace(A) / 25 * np.sum(ew**2, axis=0)
    np.testing.assert_allclose(image_err, np.sum(e**2, axis=0), rtol=1e-9)


def test_energy_order_puts_the_maps_energy_first():
    dirs = grid_directions(12, 16)[0]
    basis = SRBFBasis.hammersley(16)
    A = gram(basis_values(basis, dirs))
    maps = np.zeros((16, 8, 8, 3), np.float32)
    maps[11] = 1.0  # all of it in function 11, a little in 3
    maps[3] = 0.01
    order = energy_order(A, maps, 0.03)
    assert sorted(order) == list(range(16)) and order[0] == 11


def _spec_inverse(header, planes):
    """docs/bitstream.md §4a written out independently in numpy, step by step in float64:
    the Gram matrix, its Cholesky factor and inverse, then every pixel (vectorized over
    pixels only, so each pixel's operations run in the spec's order)."""
    codec = header["codec"]
    basis = basis_from_header(header["basis"])
    k = basis.k
    dirs = header_directions(header)
    # the basis at the lights, each value in float64 rounded to the nearest multiple of 2^-20
    G = basis.values.astype(np.float64) if basis.kind == "pca" else np.rint(basis.evaluate(dirs, dtype=np.float64) * 2.0**20) / 2.0**20
    M = len(G)
    order = codec["frame"].get("order", list(range(k)))
    A = np.zeros((k, k))
    for i in range(k):
        for j in range(i, k):
            s = 0.0
            for m in range(M):
                s += G[m, order[i]] * G[m, order[j]]
            A[i, j] = A[j, i] = s / M
    tr = 0.0
    for i in range(k):
        tr += A[i, i]
    lam = codec["frame"]["ridge"] * (tr / k)
    R = np.zeros((k, k))
    for j in range(k):
        s = A[j, j] + lam
        for l in range(j):
            s -= R[l, j] * R[l, j]
        R[j, j] = np.sqrt(s)
        for i in range(j + 1, k):
            t = A[j, i]
            for l in range(j):
                t -= R[l, j] * R[l, i]
            R[j, i] = t / R[j, j]
    T = np.zeros((k, k))
    for j in range(k):
        T[j, j] = 1.0 / R[j, j]
        for i in range(j - 1, -1, -1):
            t = 0.0
            for l in range(i + 1, j + 1):
                t += R[i, l] * T[l, j]
            T[i, j] = -t / R[i, i]
    C = np.array(header["colour"]["matrix"], np.float64)
    p = planes.astype(np.float64)
    y = [[p[3 * i + c] for c in range(3)] for i in range(k)]
    if codec["chroma"] == "luma-direction":
        n2 = np.zeros_like(p[0])
        for i in range(k):
            n2 = n2 + y[i][0] * y[i][0]
        n = np.sqrt(n2)
        safe = np.where(n > 0, n, 1.0)
        for c in (1, 2):
            b = p[3 * k + c - 1]
            for i in range(k):
                u = np.where(n > 0, y[i][0] / safe, 0.0)
                y[i][c] = b * u + y[i][c]
    rgb = [[(C[0, j] * y[i][0] + C[1, j] * y[i][1]) + C[2, j] * y[i][2] for j in range(3)] for i in range(k)]
    out = np.empty((k,) + p.shape[1:] + (3,), np.float32)
    for m in range(k):
        for j in range(3):
            t = np.zeros_like(p[0])
            for i in range(m, k):
                t = t + T[m, i] * rgb[i][j]
            out[order[m], :, :, j] = t.astype(np.float32)
    return out


@pytest.mark.parametrize("name", ["srbf-v2.srbf", "sh-v2.srbf"])
def test_the_spec_alone_reproduces_the_decoder_bit_for_bit(name):
    """A stranger's inverse transform, written from docs/bitstream.md §4a, gives the
    decoder's maps exactly (the wavelet part is pinned by the golden tests)."""
    path = os.path.join(GOLDEN, name)
    info = read_header(path)
    h = info.header
    k = h["k"]
    ids = plane_ids(k, h["codec"]["chroma"] == "luma-direction")
    data = read_chunks(info, ids)
    L = h["codec"]["levels"]
    planes = inv97(decode_planes([data[i] for i in ids], h["height"], h["width"], L, version=2), L)
    np.testing.assert_array_equal(_spec_inverse(h, planes), decode(path).maps)


@pytest.fixture(scope="module")
def v2_file(small_dataset, tmp_path_factory):
    ds = srbf.read_dataset(small_dataset)
    out = tmp_path_factory.mktemp("v2") / "w.srbf"
    fitted = srbf.fit(ds, k=16)
    encode(ds, out, bpp=0.5, fitted=fitted)
    return ds, fitted, out


def test_decoding_is_bit_exact_across_runs_and_thread_counts(v2_file, monkeypatch):
    ds, fitted, path = v2_file
    monkeypatch.setattr(parallel, "THREAD_MIN_COEFFICIENTS", 1 << 60)
    one = decode(path).maps
    assert np.array_equal(one, decode(path).maps)
    monkeypatch.setattr(parallel, "THREAD_MIN_COEFFICIENTS", 0)
    for n in (2, 3, 5):
        monkeypatch.setattr(os, "cpu_count", lambda n=n: n)
        assert np.array_equal(decode(path).maps, one), n
    # the inverse transform itself, split into any number of row blocks
    h = read_header(path).header
    R, T, order, _ = frame_matrices(h["codec"], basis_from_header(h["basis"]), header_directions(h))
    C = np.array(h["colour"]["matrix"])
    planes = forward_planes(fitted.maps, R, C, True, order=order)
    a = inverse_maps(planes, T, C, True, range(16), threads=1, order=order)
    for t in (2, 3, 7):
        assert np.array_equal(inverse_maps(planes, T, C, True, range(16), threads=t, order=order), a)
    np.testing.assert_allclose(a, fitted.maps, atol=2e-5 * np.abs(fitted.maps).max())  # and it inverts the forward transform


def test_encoding_is_the_same_for_any_thread_count(v2_file, tmp_path, monkeypatch):
    ds, fitted, path = v2_file
    monkeypatch.setattr(parallel, "THREAD_MIN_COEFFICIENTS", 0)
    monkeypatch.setattr(os, "cpu_count", lambda: 3)
    out = tmp_path / "par.srbf"
    encode(ds, out, bpp=0.5, fitted=fitted)
    assert out.read_bytes() == path.read_bytes()


def test_one_step_for_every_plane_and_the_rate_is_met(v2_file):
    ds, fitted, path = v2_file
    info = read_header(path)
    h = info.header
    assert h["codec"]["version"] == 2 and h["codec"]["allocation"] == "rd" and len(info.chunks) == 3 * 16 + 2
    target = 0.5 * ds.n_lights * ds.width * ds.height / 8
    assert abs(info.file_bytes - target) <= 0.03 * target
    steps = set()
    with open(path, "rb") as f:
        for c in info.chunks:
            f.seek(c.offset)
            p = f.read(c.length)
            if len(p) > 1:
                steps.add(struct.unpack_from("<f", p, 1)[0])
    assert len(steps) == 1


@pytest.mark.parametrize("basis, k", [("sh", 16), ("ptm", 6), ("hsh", 9), ("pca", 16)])
def test_every_linear_basis_codes_in_its_frame(small_dataset, tmp_path, basis, k):
    ds = srbf.read_dataset(small_dataset)
    fitted = srbf.fit(ds, basis=basis, k=k)
    out = tmp_path / "b.srbf"
    encode(ds, out, bpp=1.0, fitted=fitted)
    d = decode(out)
    assert d.header["codec"]["frame"]["kind"] == "cholesky" and d.basis.kind == basis
    ref = srbf.reconstruct(fitted, ds.directions).astype(np.float64)
    img = srbf.reconstruct(d, ds.directions).astype(np.float64)
    assert 10 * np.log10(np.sum(ref**2) / np.sum((img - ref) ** 2)) > 25


def test_v2_beats_v1_at_held_out_lights(analytic_dataset, tmp_path):
    """At 0.05 bpp (k = 49 on the analytic sphere, 1050 lights kept) v1's per-map bytes lose
    4 dB at the held-out lights and v2 stays within 0.5 dB of the uncoded maps."""
    ds = srbf.read_dataset(analytic_dataset)
    fitted = srbf.fit(ds.subset(ds.held_out_split(8)[0]), k=49)
    score = {}
    for alloc in ("raw", "equal", "rd"):
        p = tmp_path / f"{alloc}.srbf"
        encode(ds, p, fitted=fitted, hold_out=8, **({"raw": True} if alloc == "raw" else {"bpp": 0.05, "allocation": alloc}))
        score[alloc] = srbf.evaluate_file(p, ds)["held_out"]["psnr_db"]
    assert score["rd"] >= score["equal"] + 2.0, score
    assert score["rd"] >= score["raw"] - 0.5, score


def _rewrite(src, dst, edit):
    info = read_header(src)
    h = json.loads(json.dumps(info.header))
    edit(h)
    data = read_chunks(info, [(c.map, c.channel) for c in info.chunks])
    write_file(dst, h, [(c.map, c.channel, c.codec, data[(c.map, c.channel)]) for c in info.chunks])


@pytest.mark.parametrize("edit, needle", [
    (lambda h: h["codec"].update(version=4), "version 4 is not supported"),
    (lambda h: h["codec"].update(version=3), "version 3 needs .tile."),
    (lambda h: h["colour"].update(matrix=[[1, 0, 0], [0, 2, 0], [0, 0, 1]]), "orthonormal"),
    (lambda h: h["colour"].update(space="yuv"), "colour space"),
    (lambda h: h["codec"].update(chroma="ycc"), "chroma"),
    (lambda h: h["codec"]["frame"].update(kind="qr"), "frame kind"),
    (lambda h: h["codec"]["frame"].update(ridge=0), "ridge"),
    (lambda h: h["codec"]["frame"].update(ridge="0.03"), "ridge"),
    (lambda h: h["codec"]["frame"].update(order=[0] * 16), "permutation"),
    (lambda h: h["codec"].pop("frame"), "frame"),
])
def test_bad_v2_headers_are_named(v2_file, tmp_path, edit, needle):
    ds, fitted, path = v2_file
    bad = tmp_path / "bad.srbf"
    _rewrite(path, bad, edit)
    with pytest.raises(FormatError, match=needle):
        decode(bad)


def test_bad_v2_headers_fail_the_cli_with_one_line(v2_file, tmp_path):
    ds, fitted, path = v2_file
    bad = tmp_path / "bad.srbf"
    _rewrite(path, bad, lambda h: h["codec"]["frame"].update(ridge=-1))
    r = run_module("srbf", "eval", bad, ds.path)
    assert r.returncode == 2 and "ridge" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_frame_that_differs_from_the_encoders_is_reported(v2_file, tmp_path, caplog):
    ds, fitted, path = v2_file
    other = tmp_path / "crc.srbf"
    _rewrite(path, other, lambda h: h["codec"]["frame"].update(crc32=(h["codec"]["frame"]["crc32"] + 1) % 2**32))
    with caplog.at_level(logging.WARNING, logger="srbf"):
        d = decode(other)
    assert "differs from the encoder's" in caplog.text
    assert np.array_equal(d.maps, decode(path).maps)


def test_chroma_planes_and_v1_are_still_written(small_dataset, tmp_path):
    ds = srbf.read_dataset(small_dataset)
    fitted = srbf.fit(ds, k=9)
    p = tmp_path / "p.srbf"
    encode(ds, p, bpp=0.5, fitted=fitted, chroma="planes")
    info = read_header(p)
    assert info.header["codec"]["chroma"] == "planes" and len(info.chunks) == 27
    for alloc in ("equal", "variance"):
        encode(ds, p, bpp=0.5, fitted=fitted, allocation=alloc)
        h = read_header(p).header
        assert h["codec"]["version"] == 1 and h["colour"]["space"] == "yuv" and h["codec"]["allocation"] == alloc


def test_cli_allocation_and_info(small_dataset, tmp_path):
    for args, version in ((["--allocation", "equal"], 1), ([], 2), (["--chroma", "planes"], 2)):
        out = tmp_path / "c.srbf"
        r = run_module("srbf", "encode", small_dataset, "-o", out, "--k", "9", "--bpp", "0.5", *args)
        assert r.returncode == 0, r.stderr
        info = run_module("srbf", "info", out)
        assert f"bitstream version {version}" in info.stdout and ("allocation rd" in info.stdout) == (version == 2)
    for args, needle in ((["--strict-split"], "--strict-split"), (["--allocation", "equal", "--chroma", "planes"], "--chroma")):
        r = run_module("srbf", "encode", small_dataset, "-o", tmp_path / "x.srbf", "--k", "9", *args)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr


def test_frame_cost_of_a_hostile_header_is_refused(tmp_path):
    """A small file claiming 4096 maps over 65,536 grid lights: its Gram matrix would take
    hours (M·k² = 2^40); the reader refuses it from the header, at once."""
    import time

    k, n = 4096, 65536
    b = SRBFBasis.hammersley(k)
    h = {"format": "srbf", "k": k, "width": 1, "height": 1,
         "basis": {"kind": "srbf", "k": k, "spread": b.spread, "recipe": b.recipe, "pole": [0, 0, 1], "azimuth_axis": [1, 0, 0]},
         "colour": {"space": "orthonormal", "matrix": np.eye(3).tolist()},
         "codec": {"name": "wavelet-v1", "version": 2, "levels": 1, "chroma": "planes", "frame": {"kind": "cholesky", "ridge": 0.03}},
         "lights": {"n": n, "grid": {"n_theta": 256, "n_phi": 256, "hemisphere": "upper"}, "pole": [0, 0, 1], "azimuth_axis": [1, 0, 0]}}
    p = tmp_path / "hostile.srbf"
    write_file(p, h, [(m, c, 2, bytes([1])) for m in range(k) for c in range(3)])
    t = time.perf_counter()
    with pytest.raises(FormatError, match="too costly"):
        decode(p)
    assert time.perf_counter() - t < 30


def test_basis_values_of_pca_are_its_stored_samples():
    dirs = hammersley(40, "upper")[0]
    vals = np.random.default_rng(0).normal(size=(40, 5)).astype(np.float32)
    from srbf.model.bases import PCABasis

    b = PCABasis(dirs, vals)
    assert np.array_equal(basis_values(b, dirs[:3]), vals)
    for bb in (SHBasis(2), PTMBasis(), HSHBasis(2), SRBFBasis.hammersley(9)):
        g = basis_values(bb, dirs)
        assert g.dtype == np.float64 and np.array_equal(g * 2.0**20, np.rint(g * 2.0**20))
        assert np.abs(g - bb.evaluate(dirs, dtype=np.float64)).max() <= 2.0**-21


def test_the_frame_does_not_depend_on_the_last_bits_of_the_elementary_functions():
    """Machines differ in the last bits of sin/cos/exp/arccos and of BLAS dot products
    (numpy's AVX-512 paths against AVX2, libm, OpenBLAS kernels).  The frame must not: the
    same header gives the same T bit for bit when every basis value is off by a few ulps.
    (With values rounded to float32 a grid light at φ = π/2 has x ≈ 6e-17 instead of 0,
    and its SH values round differently for every such perturbation.)"""
    from srbf.codec.frame import inverse_upper

    rng = np.random.default_rng(5)
    dirs = grid_directions(30, 40)[0]
    for basis in (SHBasis(2), SRBFBasis.hammersley(9), HSHBasis(2), PTMBasis()):
        exact = basis.evaluate(dirs, dtype=np.float64)
        T0 = inverse_upper(cholesky_upper(gram(basis_values(basis, dirs)), 1e-6))
        for _ in range(3):
            noisy = exact * (1 + rng.integers(-4, 5, exact.shape) * 2.0**-52) + rng.integers(-4, 5, exact.shape) * 2.0**-60

            class Noisy:  # the same basis on a machine whose elementary functions differ in the last bits
                kind, k = basis.kind, basis.k

                def evaluate(self, d, dtype=np.float32, values=noisy):
                    return values.astype(dtype)

            T = inverse_upper(cholesky_upper(gram(basis_values(Noisy(), dirs)), 1e-6))
            assert np.array_equal(T, T0), basis.kind
            if basis.kind in ("sh", "hsh"):  # float32 rounding (an earlier draft) moves with the noise: its tiny values
                assert not np.array_equal(gram(noisy.astype(np.float32)), gram(exact.astype(np.float32)))


def test_crc_is_of_the_inverse(v2_file):
    ds, fitted, path = v2_file
    h = read_header(path).header
    R, T, order, crc = frame_matrices(h["codec"], basis_from_header(h["basis"]), header_directions(h))
    assert crc == zlib.crc32(np.ascontiguousarray(T, "<f8").tobytes()) == h["codec"]["frame"]["crc32"]


def test_v2_options_are_validated_and_recorded(small_dataset, tmp_path):
    from srbf.codec import V2Options

    for bad in ({"colour": "yuv"}, {"frame": "qr"}, {"ridge": 0.0}, {"order": "random"}, {"chroma_maps": -1}, {"chroma": "ycc"}):
        with pytest.raises(srbf.SrbfError, match="V2Options"):
            V2Options(**bad)
    ds = srbf.read_dataset(small_dataset)
    fitted = srbf.fit(ds, k=9)
    p = tmp_path / "o.srbf"
    r = encode(ds, p, bpp=0.5, fitted=fitted, options=V2Options(colour="opponent", order="natural", ridge=0.01, chroma_maps=2))
    h = read_header(p).header
    np.testing.assert_allclose(h["colour"]["matrix"], srbf.codec.frame.OPPONENT)
    assert h["codec"]["frame"]["ridge"] == 0.01 and "order" not in h["codec"]["frame"] and h["codec"]["chroma_maps"] == 2
    # chroma residuals beyond the first two frame planes are all-zero chunks (one byte each)
    info = read_header(p)
    lengths = {(c.map, c.channel): c.length for c in info.chunks}
    assert all(lengths[(m, c)] == 1 for m in range(2, 9) for c in (1, 2)) and r.rate_control["nonzero_planes"]["chroma"] <= 4
    d = decode(p)
    ref = srbf.reconstruct(fitted, ds.directions).astype(np.float64)
    assert 10 * np.log10(np.sum(ref**2) / np.sum((srbf.reconstruct(d, ds.directions) - ref) ** 2)) > 20
    # no light frame: the identity, no order, no CRC
    encode(ds, p, bpp=0.5, fitted=fitted, options=V2Options(frame="identity"))
    assert read_header(p).header["codec"]["frame"] == {"kind": "identity"}
