"""Golden fixtures: the ``.srbf`` bytes are pinned, not only round trips.

``tests/fixtures/golden/`` holds small files (SRBF and SH maps, wavelet-coded and raw)
written by the encoder, the maps they were coded from and the maps the decoder
returned.  The encoder must write exactly those bytes and the decoder must read
exactly those maps; an encoder and decoder that changed together would pass every
round-trip test but fail here.  When the bitstream changes on purpose, move the codec
version, describe the change in ``docs/bitstream.md`` and regenerate with
``SRBF_REGENERATE_FIXTURES=1 pytest tests/test_golden.py`` (then commit the files and
say why in the commit).
"""
import json
import os

import numpy as np
import pytest

import srbf
from srbf.bases import SHBasis, SRBFBasis
from srbf.sphere import grid_directions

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
                     sampling={"grid": g}, irradiance=np.pi, fit_info=entry["fit"], source="golden", processes=1)


@pytest.mark.parametrize("entry", SPEC["fixtures"], ids=[e["file"] for e in SPEC["fixtures"]])
def test_encoder_writes_the_golden_bytes_and_decoder_reads_the_golden_maps(entry, tmp_path):
    maps = np.load(os.path.join(HERE, entry["maps"]))
    golden = os.path.join(HERE, entry["file"])
    out = str(tmp_path / entry["file"])
    _write(entry, maps, out)
    new = open(out, "rb").read()
    if REGEN:
        with open(golden, "wb") as f:
            f.write(new)
    old = open(golden, "rb").read()
    assert new == old, f"{entry['file']}: the encoder no longer writes the golden bytes ({len(new)} vs {len(old)} bytes)"
    dec = srbf.decode(golden)
    if "raw" in entry:
        want = maps if entry["raw"] == "f32" else maps.astype(np.float16).astype(np.float32)
    else:
        dpath = os.path.join(HERE, entry["decoded"])
        if REGEN:
            np.save(dpath, dec.maps)
        want = np.load(dpath)
    assert dec.maps.dtype == np.float32 and dec.maps.shape == maps.shape
    assert np.array_equal(dec.maps, want), f"{entry['file']}: decoded maps differ from the golden ones"
    # and one map alone (random access) is the same as that map of the whole file
    one = srbf.decode(golden, indices=[4]).maps[0]
    assert np.array_equal(one, want[4])


def test_golden_wavelet_files_are_close_to_their_maps():
    """The fixtures are meaningful: coded maps are near the originals (not zero planes)."""
    for e in SPEC["fixtures"]:
        if "raw" in e:
            continue
        maps = np.load(os.path.join(HERE, e["maps"]))
        dec = np.load(os.path.join(HERE, e["decoded"]))
        snr = 10 * np.log10(np.mean(maps.astype(np.float64) ** 2) / np.mean((dec - maps).astype(np.float64) ** 2))
        assert 10 < snr < 80, (e["file"], snr)
        assert os.path.getsize(os.path.join(HERE, e["file"])) <= 1.03 * e["bpp"] * SPEC["lights"]["n"] * maps.shape[1] * maps.shape[2] / 8
