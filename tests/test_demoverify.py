"""``make demo-verify``'s file comparisons (pipeline/demoverify.py): what counts as the
same file when a rerun cannot repeat the report's timings, or its neural training."""
import json
import shutil
import zlib

import numpy as np
import pytest

import srbf
from pipeline.demoverify import NEURAL_MAPS, _same_file, _same_neural_file, _untimed
from srbf.codec.container import read_header


def _rewrite_header(src, dst, edit):
    """A copy of ``src`` whose header JSON ``edit(header)`` changed (length and checksum
    updated, the chunk table and payloads as they were)."""
    from srbf.codec.container import _PRE

    info = read_header(src)
    raw = open(src, "rb").read()
    magic, major, minor, _, _ = _PRE.unpack_from(raw)
    hb = zlib.compress(json.dumps(edit(json.loads(json.dumps(info.header)))).encode())
    open(dst, "wb").write(_PRE.pack(magic, major, minor, len(hb), zlib.crc32(hb)) + hb + raw[info.header_bytes:])


@pytest.fixture(scope="module")
def auto_file(small_dataset, tmp_path_factory):
    f = tmp_path_factory.mktemp("dv") / "a.srbf"
    srbf.encode(srbf.read_dataset(small_dataset), f, basis="auto", bpp=0.5, budget=1e-3)  # PTM, the rest skipped
    return f


def test_a_rerun_differing_only_in_timings_is_the_same_file(auto_file, tmp_path):
    b = tmp_path / "b.srbf"
    def slower(h):
        h["selection"]["seconds"] = 12345.678
        h["selection"]["scores"][0]["seconds"] = 999.125
        return h
    _rewrite_header(auto_file, b, slower)
    assert read_header(b).header["selection"]["seconds"] == 12345.678
    same, dh = _same_file(auto_file, b)
    assert same and dh == read_header(b).header_bytes - read_header(auto_file).header_bytes
    # anything else in the header, or one chunk byte, is a different file
    c = tmp_path / "c.srbf"
    _rewrite_header(auto_file, c, lambda h: {**h, "selection": {**h["selection"], "bpp": 0.6}})
    assert not _same_file(auto_file, c)[0]
    d = tmp_path / "d.srbf"
    raw = bytearray(open(auto_file, "rb").read())
    raw[-1] ^= 1
    open(d, "wb").write(bytes(raw))
    assert not _same_file(auto_file, d)[0]
    assert "seconds" not in _untimed(read_header(b).header)["selection"]


@pytest.mark.skipif(not __import__("importlib").util.find_spec("jax"), reason="needs JAX (the [neural] extra)")
def test_a_retrained_neural_file_is_judged_by_its_maps_and_scores(small_dataset, tmp_path):
    ds = srbf.read_dataset(small_dataset)
    a, b, c = tmp_path / "a.srbf", tmp_path / "b.srbf", tmp_path / "c.srbf"
    srbf.encode(ds, a, basis="neural", bpp=2.0, epochs=2)
    shutil.copy(a, b)
    ok, rel = _same_neural_file(a, b)
    assert ok and rel == 0.0
    srbf.encode(ds, c, basis="neural", bpp=2.0, epochs=4)  # another training: other maps
    ok, rel = _same_neural_file(a, c)
    ma = srbf.decode(a).maps
    assert rel == pytest.approx(float(np.abs(ma - srbf.decode(c).maps).max() / np.abs(ma).max()))
    assert ok == (rel <= NEURAL_MAPS) and rel > NEURAL_MAPS
