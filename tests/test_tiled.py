"""Bitstream version 3: version 2's planes in tiles of every resolution level — a region at
a level decodes to exactly the whole decode's pixels there, reading only its own tiles."""
import json
import struct
import zlib

import numpy as np
import pytest

import srbf
from srbf import FormatError, SrbfError
from srbf.codec import container, decode
from srbf.codec.coder import decode_planes, encode_planes
from srbf.codec.tiles import decode_plane_v3, encode_tiles, level_scale, pack_chunk, tile_grid, unpack_all, unpack_chunk
from srbf.codec.transform import fwd97
from srbf.model.bases import SRBFBasis
from srbf.model.sphere import grid_directions

from .conftest import run_module
from .test_bitstream_v2 import _maps

DIRS = grid_directions(6, 8)[0]


@pytest.fixture(scope="module")
def coded(tmp_path_factory):
    """The same maps (75 x 93: odd sizes, every band's last tile partial) as bitstream 2
    and as bitstream 3 in tiles of 8 and 16 coefficients."""
    d = tmp_path_factory.mktemp("tiled")
    maps = _maps(9, 75, 93)
    b = SRBFBasis.hammersley(9)
    out = {"maps": maps, "v2": str(d / "v2.srbf")}
    srbf.encode_maps(maps, b, DIRS, out["v2"], bpp=2.0)
    for B in (8, 16):
        out[B] = str(d / f"v3-{B}.srbf")
        srbf.encode_maps(maps, b, DIRS, out[B], bpp=2.0, tile=B)
    return out


def test_tiles_are_a_rearrangement_of_the_whole_plane_coefficients():
    """At one quantizer step, version 3's tiles dequantize to exactly version 2's
    coefficients: the mini-pyramids carry the whole image's subband gains."""
    rng = np.random.default_rng(3)
    for H, W, B in ((75, 93, 8), (64, 64, 16), (33, 17, 8), (9, 130, 8)):
        L = 3
        coef = fwd97(np.cumsum(rng.normal(size=(2, H, W)), axis=2).astype(np.float32), L)
        steps = np.array([0.05, 0.2])
        whole = decode_planes(encode_planes(coef, steps, L, version=2), H, W, L, version=2)
        per_plane = encode_tiles(coef, steps, L, B)
        grid = tile_grid(H, W, L, B)
        assert len(per_plane[0]) == len(grid) > 1
        data = {(t.index, t.j): pack_chunk([per_plane[i][n] for i in range(2)]) for n, t in enumerate(grid)}
        parts = unpack_all(data, grid, 2)
        for i in range(2):
            out = np.full((H, W), np.nan, np.float32)
            decode_plane_v3(parts, i, H, W, L, B, out)
            assert np.array_equal(out, whole[i]), (H, W, B, i)
        # every coefficient of the layout belongs to exactly one tile
        cover = np.zeros((H, W), np.int32)
        from srbf.codec.tiles import _pieces
        from srbf.codec.transform import _sizes

        hs, ws = _sizes(H, L), _sizes(W, L)
        for t in grid:
            for _, _, pr, pc in _pieces(t, hs, ws):
                cover[pr, pc] += 1
        assert np.all(cover == 1), (H, W, B)


def test_a_chunk_packs_its_plane_payloads():
    ps = [b"\x01", b"x" * 300, b"", b"abc" * 50000]
    data = pack_chunk(ps)
    assert unpack_chunk(data, 4) == ps
    with pytest.raises(FormatError):
        unpack_chunk(data[:-1], 4)
    with pytest.raises(FormatError):
        unpack_chunk(data[:2], 4)


@pytest.mark.parametrize("B", [8, 16])
def test_a_region_at_a_level_is_the_whole_decode_there_bit_for_bit(coded, B):
    path = coded[B]
    full = decode(path)
    k, H, W, _ = full.maps.shape
    L = full.header["codec"]["levels"]
    assert full.header["codec"]["version"] == 3 and full.header["codec"]["tile"] == B
    regions = [(0, 0, W, H), (17, 5, 30, 41), (60, 50, 33, 25), (0, 0, 1, 1), (92, 74, 1, 1), (40, 0, 8, 75)]
    for level in range(L + 1):
        whole = decode(path, level=level).maps
        f = 1 << level
        assert whole.shape == (k, -(-H // f), -(-W // f), 3)
        for x, y, w, h in regions:
            part = decode(path, region=(x, y, w, h), level=level, indices=[2, 7]).maps
            want = whole[[2, 7], y // f : -(-(y + h) // f), x // f : -(-(x + w) // f)]
            assert np.array_equal(part, want), (B, level, (x, y, w, h))
        if level == 0:
            assert np.array_equal(whole, full.maps)
    # bitstream 2 answers the same questions (decoding its planes whole)
    v2 = decode(coded["v2"])
    assert np.array_equal(decode(coded["v2"], region=(17, 5, 30, 41)).maps, v2.maps[:, 5:46, 17:47])
    assert decode(coded["v2"], level=2).maps.shape == (k, 19, 24, 3)


def test_a_region_reads_only_its_tiles(coded, monkeypatch):
    path = coded[8]
    info = container.read_header(path)
    total = len(info.chunks)
    seen = []
    real = container.read_chunks

    def spy(inf, wanted):
        wanted = list(wanted)
        seen.append(wanted)
        return real(inf, wanted)

    monkeypatch.setattr("srbf.codec.api.read_chunks", spy)
    decode(path)
    assert len(seen[-1]) == total
    decode(path, region=(0, 0, 8, 8))
    small = seen[-1]
    assert 0 < len(small) < total / 3
    L = info.header["codec"]["levels"]
    decode(path, level=L)
    assert {j for _, j in seen[-1]} == {L}  # the coarsest level: LL_L's tiles only
    decode(path, level=L - 1, region=(60, 50, 33, 25))
    assert {j for _, j in seen[-1]} == {L}
    decode(path, level=1)
    assert 1 not in {j for _, j in seen[-1]}  # level 1's details are not needed at level 1


def test_coarse_levels_are_the_maps_at_lower_resolution(tmp_path):
    """LL_l scaled by the 9/7's DC gain: a constant map stays that constant at every level,
    and smooth maps come out as their values at the coarse pixels' centres (pixel i of
    level l sits on full-resolution pixel i·2^l: the 9/7's low band is centred on the even
    samples) to within the low-pass filter's smoothing."""
    H, W = 64, 96
    yy, xx = np.mgrid[0:H, 0:W] / 96.0
    smooth = np.stack([np.sin(2 * xx + yy), np.cos(3 * yy) * 0.5, 0.3 + 0 * xx], -1).astype(np.float32)
    maps = np.stack([smooth * (0.5 + 0.1 * i) for i in range(9)])
    maps[:, :, :, 2] = 0.3
    srbf.encode_maps(maps, SRBFBasis.hammersley(9), DIRS, tmp_path / "s.srbf", bpp=40.0, tile=16)
    dec0 = decode(tmp_path / "s.srbf").maps
    for level in (1, 2, 3):
        f = 1 << level
        m = decode(tmp_path / "s.srbf", level=level).maps
        at = dec0[:, ::f, ::f]
        inner = (slice(None), slice(1, -1), slice(1, -1))
        err = np.abs(m - at)[inner].max()
        assert err < 0.02 * np.abs(at).max(), (level, err)
        shifted = dec0.reshape(9, H // f, f, W // f, f, 3).mean((2, 4))  # the block averages sit half a block off
        assert np.abs(m - shifted)[inner].max() > 2 * err
        np.testing.assert_allclose(m[..., 2], dec0[..., 2].mean(), atol=2e-3)
    assert abs(float(level_scale(1)) * 2.0 - 1.0) < 1e-6  # the 9/7 analysis has DC gain √2 per axis


def test_bad_regions_levels_and_tiles_are_clear_errors(coded, tmp_path):
    path = coded[8]
    with pytest.raises(SrbfError, match="not inside"):
        decode(path, region=(90, 0, 10, 10))
    with pytest.raises(SrbfError, match="level must be"):
        decode(path, level=9)
    with pytest.raises(SrbfError, match="region must be"):
        decode(path, region=(1, 2, 3))
    with pytest.raises(SrbfError, match="tile must be"):
        srbf.encode_maps(coded["maps"], SRBFBasis.hammersley(9), DIRS, tmp_path / "x.srbf", bpp=2.0, tile=4)
    # a header whose tile size does not match its chunk table is refused before decoding
    raw = open(path, "rb").read()
    hlen = struct.unpack_from("<I", raw, 12)[0]
    h = json.loads(zlib.decompress(raw[20 : 20 + hlen]))
    h["codec"]["tile"] = 16
    hb = zlib.compress(json.dumps(h, separators=(",", ":"), sort_keys=True).encode(), 9)
    bad = raw[:12] + struct.pack("<II", len(hb), zlib.crc32(hb)) + hb + raw[20 + hlen :]
    (tmp_path / "bad.srbf").write_bytes(bad)
    with pytest.raises(FormatError, match="tiles"):
        decode(tmp_path / "bad.srbf")


def test_a_regions_positions_are_read_alone(small_dataset, monkeypatch):
    """``srbf relight --region`` reads only the region's lines of the positions (aov.exr)
    and coverage: the same values as the whole images' lines there, without reading them whole."""
    import srbf.cli as cli
    import srbf.io.geometry as geometry

    ds = srbf.read_dataset(small_dataset)
    W, H = ds.width, ds.height
    P, A = cli._positions(str(small_dataset), W, H)
    Q, B = cli._positions("plane", W, H)
    monkeypatch.setattr(geometry, "read_channels", lambda *a, **k: pytest.fail("the whole aov.exr was read"))
    p, a = cli._positions(str(small_dataset), W, H, rows=(5, 17))
    assert np.array_equal(p, P[5:17]) and np.array_equal(a, A[5:17])
    q, b = cli._positions("plane", W, H, rows=(5, 17))
    assert np.array_equal(q, Q[5:17]) and b is None and B is None


def test_cli_tiled_encode_info_and_relight_of_a_region(small_dataset, tmp_path):
    test_dataset = small_dataset
    f = tmp_path / "t.srbf"
    r = run_module("srbf", "encode", str(test_dataset), "-o", str(f), "--k", "9", "--bpp", "1", "--tiled", "16")
    assert r.returncode == 0, r.stderr
    info = run_module("srbf", "info", str(f))
    assert "bitstream version 3" in info.stdout and "tiles of 16" in info.stdout
    whole, part, coarse = tmp_path / "w.exr", tmp_path / "p.exr", tmp_path / "c.exr"
    for out, extra in ((whole, []), (part, ["--region", "5,7,20,11"]), (coarse, ["--level", "1"])):
        r = run_module("srbf", "relight", str(f), "--direction", "0.3,0.2,0.93", "-o", str(out), *extra)
        assert r.returncode == 0, r.stderr
    from srbf.io.exr import read_rgb

    w, p, c = read_rgb(whole), read_rgb(part), read_rgb(coarse)
    assert np.array_equal(p, w[7:18, 5:25])
    assert c.shape == (-(-w.shape[0] // 2), -(-w.shape[1] // 2), 3)
    # a point light: the region's positions are the whole image's there
    pw, pp = tmp_path / "pw.exr", tmp_path / "pp.exr"
    for out, extra in ((pw, []), (pp, ["--region", "5,7,20,11"])):
        r = run_module("srbf", "relight", str(f), "--point", "0.5,0.5,2", "--positions", str(test_dataset), "-o", str(out), *extra)
        assert r.returncode == 0, r.stderr
    assert np.array_equal(read_rgb(pp), read_rgb(pw)[7:18, 5:25])
    r = run_module("srbf", "relight", str(f), "--direction", "0,0,1", "-o", str(tmp_path / "z.exr"), "--region", "1,2")
    assert r.returncode == 2 and "X,Y,W,H" in r.stderr
    r = run_module("srbf", "encode", str(test_dataset), "-o", str(tmp_path / "y.srbf"), "--raw", "--tiled")
    assert r.returncode == 2 and "--tiled" in r.stderr
