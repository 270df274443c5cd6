"""Golden fixtures: the ``.srbf`` bytes are pinned, not only round trips.

``tests/fixtures/golden/`` holds small files (SRBF and SH maps, wavelet-coded and raw),
the maps they were coded from and the maps the decoder returned.  Two kinds:

* the **reference files** (``file``): written by the encoder of their bitstream version
  (``version``; version 1's when the format was pinned, the coding walk then running
  through constriction's range coder; version 2's when it was added).  They are never
  regenerated: the decoder must read exactly their maps, and the coder, given the
  quantizer steps that encoder chose (``steps``, float64), must write exactly their
  chunk payloads;
* the **encoder files** (``encoded``): what today's encoder writes for the same maps,
  rate control included.  A rate control that chooses other steps rewrites these (with
  ``SRBF_REGENERATE_FIXTURES=1 pytest tests/test_golden.py``; say why in the commit)
  without moving the bitstream version.  Each coded file's SNR is recorded beside it
  (``snr_db``, ``encoded_snr_db``) and checked to 0.2 dB, in a regenerate run too: a
  rate control that codes worse cannot be re-pinned without editing that record.

An encoder and decoder that changed together would pass every round-trip test but fail
here.  When the bitstream changes on purpose, move the codec version, describe the
change in ``docs/bitstream.md`` and add reference files of the new version.
"""
import json
import os

import numpy as np
import pytest

import srbf
from srbf.codec.coder import encode_planes
from srbf.codec.container import read_chunks, read_header
from srbf.codec.frame import forward_planes, frame_matrices, plane_ids
from srbf.codec.header import basis_from_header, header_directions
from srbf.codec.tiles import encode_tiles, pack_chunk, tile_grid
from srbf.codec.transform import fwd97
from srbf.codec.wavelet import YUV_MATRIX, to_yuv
from srbf.model.bases import SHBasis, SRBFBasis
from srbf.model.sphere import grid_directions

HERE = os.path.join(os.path.dirname(__file__), "fixtures", "golden")
REGEN = os.environ.get("SRBF_REGENERATE_FIXTURES") == "1"
with open(os.path.join(HERE, "fixtures.json")) as _f:
    SPEC = json.load(_f)


def _write(entry, maps, path):
    """Write a fixture through the public API: the golden files were written by the
    encoder before the codec moved into packages, so the bytes pin that layout too."""
    kind = entry["file"].split("-")[0]
    g = SPEC["lights"]["grid"]
    raw = entry.get("raw")
    srbf.encode_maps(maps, SRBFBasis.hammersley(9) if kind == "srbf" else SHBasis(2), grid_directions(g["n_theta"], g["n_phi"])[0], path,
                     bpp=entry.get("bpp"), raw=raw is not None, raw_dtype="float16" if raw == "f16" else "float32",
                     sampling={"grid": g}, irradiance=np.pi, fit_info=entry["fit"], source="golden", workers=1,
                     allocation=entry.get("allocation", "equal"), chroma=entry.get("chroma", "luma-direction"), tile=entry.get("tile"))


def _want(entry, maps, decoded_key):
    if "raw" in entry:
        return maps if entry["raw"] == "f32" else maps.astype(np.float16).astype(np.float32)
    return np.load(os.path.join(HERE, entry[decoded_key]))


def _check_decode(path, want, name):
    dec = srbf.decode(path)
    assert dec.maps.dtype == np.float32 and dec.maps.shape == want.shape
    assert np.array_equal(dec.maps, want), f"{name}: decoded maps differ from the golden ones"
    # and one map alone (random access) is the same as that map of the whole file
    one = srbf.decode(path, indices=[4]).maps[0]
    assert np.array_equal(one, want[4])


@pytest.mark.parametrize("entry", SPEC["fixtures"], ids=[e["file"] for e in SPEC["fixtures"]])
def test_decoder_reads_the_reference_maps(entry):
    maps = np.load(os.path.join(HERE, entry["maps"]))
    _check_decode(os.path.join(HERE, entry["file"]), _want(entry, maps, "decoded"), entry["file"])


@pytest.mark.parametrize("entry", [e for e in SPEC["fixtures"] if "steps" in e], ids=lambda e: e["file"])
def test_coder_at_the_reference_steps_writes_the_reference_payloads(entry):
    """The compiled walk and range coder write, plane for plane, the bytes the version-1
    encoder wrote through constriction (at the steps its rate control chose)."""
    maps = np.load(os.path.join(HERE, entry["maps"]))
    info = read_header(os.path.join(HERE, entry["file"]))
    h = info.header
    k, H, W, _ = maps.shape
    L = int(h["codec"]["levels"])
    if entry.get("version", 1) == 1:
        coef = fwd97(to_yuv(maps, YUV_MATRIX).reshape(3 * k, H, W), L)
        ids = [(i, c) for i in range(k) for c in range(3)]
    else:  # the planes of the header's frame, colour and chroma coding (docs/bitstream.md §4a)
        R, _, order, _ = frame_matrices(h["codec"], basis_from_header(h["basis"]), header_directions(h))
        predict = h["codec"]["chroma"] == "luma-direction"
        coef = fwd97(forward_planes(maps, R, np.array(h["colour"]["matrix"]), predict, order=order), L)
        ids = plane_ids(k, predict)
    if entry.get("version") == 3:  # a chunk per tile: every plane's payload of it (docs/bitstream.md §4b)
        per_plane = encode_tiles(coef, np.array(entry["steps"]), L, h["codec"]["tile"])
        grid = tile_grid(H, W, L, h["codec"]["tile"])
        ids = [(t.index, t.j) for t in grid]
        payloads = [pack_chunk([p[n] for p in per_plane]) for n in range(len(grid))]
    else:
        payloads = encode_planes(coef, np.array(entry["steps"]), L, version=entry.get("version", 1))
    chunks = read_chunks(info, ids)
    for i, p in enumerate(payloads):
        assert p == chunks[ids[i]], f"{entry['file']}: plane {i} differs from the reference payload"


@pytest.mark.parametrize("entry", SPEC["fixtures"], ids=[e["file"] for e in SPEC["fixtures"]])
def test_encoder_writes_the_golden_bytes(entry, tmp_path):
    maps = np.load(os.path.join(HERE, entry["maps"]))
    name = entry.get("encoded", entry["file"])
    golden = os.path.join(HERE, name)
    out = str(tmp_path / name)
    _write(entry, maps, out)
    new = open(out, "rb").read()
    if REGEN and "encoded" in entry:  # the reference files are never rewritten
        # nor is the quality recorded beside them: a rate control that codes worse fails here
        # instead of being pinned (moving encoded_snr_db in fixtures.json is a visible edit)
        snr = _snr_db(maps, srbf.decode(out).maps, srbf.decode(golden).basis)
        assert abs(snr - entry["encoded_snr_db"]) <= SNR_TOL_DB, f"{name}: regenerated at {snr:.3f} dB, recorded {entry['encoded_snr_db']} dB"
        changed = not os.path.exists(golden) or open(golden, "rb").read() != new
        with open(golden, "wb") as f:
            f.write(new)
        np.save(os.path.join(HERE, entry["encoded_decoded"]), srbf.decode(golden).maps)
        # a file compared with itself proves nothing: a regenerate run reports what it did instead of passing
        pytest.skip(f"{name}: regenerated ({'changed' if changed else 'unchanged'}); rerun without SRBF_REGENERATE_FIXTURES to test")
    old = open(golden, "rb").read()
    assert new == old, f"{name}: the encoder no longer writes the golden bytes ({len(new)} vs {len(old)} bytes)"
    if "encoded" in entry:
        _check_decode(golden, _want(entry, maps, "encoded_decoded"), name)


SNR_TOL_DB = 0.2


def _snr_db(maps, decoded, basis):
    """SNR of the images relit from ``decoded`` at the fixtures' 1,200 lights against those of ``maps``."""
    g = SPEC["lights"]["grid"]
    dirs = grid_directions(g["n_theta"], g["n_phi"])[0]
    ref = srbf.reconstruct(maps, dirs, basis).astype(np.float64)
    img = srbf.reconstruct(decoded, dirs, basis).astype(np.float64)
    return float(10 * np.log10(np.mean(ref**2) / np.mean((img - ref) ** 2)))


def test_golden_wavelet_files_keep_their_recorded_quality():
    """The fixtures are meaningful and pin quality, not only bytes: the images relit from each
    coded file's maps at the reference lights are within 0.2 dB of the SNR recorded beside it
    in fixtures.json (``snr_db``, ``encoded_snr_db``), and the files meet their rate."""
    for e in SPEC["fixtures"]:
        if "raw" in e:
            continue
        maps = np.load(os.path.join(HERE, e["maps"]))
        basis = srbf.decode(os.path.join(HERE, e["file"])).basis
        pairs = [(e["file"], e["decoded"], e["snr_db"])] + ([(e["encoded"], e["encoded_decoded"], e["encoded_snr_db"])] if "encoded" in e else [])
        for f, d, want in pairs:
            snr = _snr_db(maps, np.load(os.path.join(HERE, d)), basis)
            assert abs(snr - want) <= SNR_TOL_DB, (f, snr, want)
            size = os.path.getsize(os.path.join(HERE, f))
            assert abs(size - e["bpp"] * SPEC["lights"]["n"] * maps.shape[1] * maps.shape[2] / 8) <= 0.03 * size, (f, size)


def test_v2_reference_files_are_version_2():
    """The v2 fixtures are what they claim: codec version 2, the frame and chroma they name,
    one quantizer step for every plane."""
    v2 = [e for e in SPEC["fixtures"] if e.get("version") == 2]
    assert {e["chroma"] for e in v2} == {"luma-direction", "planes"}
    for e in v2:
        h = read_header(os.path.join(HERE, e["file"])).header
        assert h["codec"]["version"] == 2 and h["codec"]["chroma"] == e["chroma"] and h["colour"]["space"] == "orthonormal"
        assert h["codec"]["frame"]["kind"] == "cholesky" and len(set(e["steps"])) == 1


def test_v3_reference_files_are_tiled_version_2_and_pin_their_levels():
    """The v3 fixtures: version 2's planes (one step, the frame and chroma they name) in
    tiles, and their coarse level and a region decode to the pinned maps."""
    v3 = [e for e in SPEC["fixtures"] if e.get("version") == 3]
    assert {e["chroma"] for e in v3} == {"luma-direction", "planes"}
    for e in v3:
        path = os.path.join(HERE, e["file"])
        info = read_header(path)
        h = info.header
        assert h["codec"]["version"] == 3 and h["codec"]["tile"] == e["tile"] and h["codec"]["chroma"] == e["chroma"]
        assert len(set(e["steps"])) == 1 and len(info.chunks) == len(tile_grid(h["height"], h["width"], h["codec"]["levels"], e["tile"])) > 3
        assert np.array_equal(srbf.decode(path, level=1).maps, np.load(os.path.join(HERE, e["level1"])))
        x, y, w, hh = e["region"]
        assert np.array_equal(srbf.decode(path, region=(x, y, w, hh)).maps, np.load(os.path.join(HERE, e["decoded"]))[:, y : y + hh, x : x + w])
