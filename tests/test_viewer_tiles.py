"""The streaming viewer (a tiled bundle: `srbf view --tiles`, `srbf export-web --tiles`) in
headless Chromium: each tile's pixels agree with the Python Relighter on the same region
at the same level, the first frame needs only the coarsest level, and the page fetches
exactly the tiles its view shows — panning to an unseen region fetches only that region's."""
import base64
import json
import os
import subprocess
import sys
import urllib.error
import urllib.request
import zlib

import numpy as np
import pytest

import srbf
from srbf.model.bases import SRBFBasis
from srbf.model.sphere import grid_directions
from srbf.web import TiledFiles, TileSource, serve, u8_round_trip

from . import test_viewer
from .conftest import ROOT, run_module
from .test_bitstream_v2 import _maps
from .test_viewer import open_view, psnr_linear

pytest.importorskip("playwright")
browser = test_viewer.browser  # its headless Chromium fixture (module scope: one per module)

H, W, T = 300, 420, 64


def plane(H, W):
    s = 1.0 / max(W, H)
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    return np.stack([(xs + 0.5 - W / 2) * s, (H / 2 - ys - 0.5) * s, np.zeros_like(xs)], -1).astype(np.float32)


@pytest.fixture(scope="module")
def tiled_file(tmp_path_factory):
    """420 x 300 maps (partial tiles at every level) as bitstream 3 and as bitstream 2."""
    d = tmp_path_factory.mktemp("tiles")
    maps = np.abs(_maps(9, H, W)) + 0.05
    out = {}
    for name, tile in (("v3", 16), ("v2", None)):
        out[name] = str(d / f"{name}.srbf")
        srbf.encode_maps(maps, SRBFBasis.hammersley(9), grid_directions(6, 8)[0], out[name], bpp=2.0, tile=tile)
    return out


class Counting(TiledFiles):
    """The files, with every name the page asked for."""

    def __init__(self, source):
        super().__init__(source)
        self.asked = []

    def get(self, name):
        self.asked.append(name)
        return super().get(name)


def idle(page):
    page.wait_for_function("(() => { const s = srbfViewer.tileStats(); return s.pending === 0 && s.ready === s.want; })()", timeout=60000)


def tile_pixels(page, lv, x, y):
    r = page.evaluate(f"srbfViewer.tilePixels({lv}, {x}, {y})")
    return np.frombuffer(base64.b64decode(r["data"]), np.float32).reshape(r["height"], r["width"], 3)


@pytest.mark.parametrize("enc", ["f16", "u8"])
def test_tile_pixels_match_the_relighter_at_two_levels(browser, tiled_file, enc):
    P = plane(H, W)
    src = TileSource(tiled_file["v3"], P, None, maps=enc, size=T)
    srv, url = serve(TiledFiles(src))
    try:
        pages = {frag: open_view(browser, url + frag, 120, 90) for frag in ("#light=directional:0.3,-0.2,0.9",
                                                                                "#light=point:0.2,-0.1,0.8&intensity=0.5")}  # a small view: the tiles asked for come on demand
        for lv, x, y in ((0, 2, 1), (0, 6, 4), (1, 1, 1), (2, 1, 0)):  # each tile decoded and relit here once, for both lights
            x0, y0, w, h = src.rect(lv, x, y)
            f = 1 << lv
            dec = srbf.decode(tiled_file["v3"], region=(x0 * f, y0 * f, min(w * f, W - x0 * f), min(h * f, H - y0 * f)), level=lv)
            if enc == "u8":
                dec.maps = u8_round_trip(dec.maps)
            rl = srbf.Relighter.from_decoded(dec, positions=P[np.ix_(np.arange(y0, y0 + h) * f, np.arange(x0, x0 + w) * f)])
            for frag, page in pages.items():
                st = page.evaluate("srbfViewer.state")
                got = tile_pixels(page, lv, x, y)
                ref = rl.directional(np.asarray(st["dir"])) if "directional" in frag else rl.point(st["pos"], st["intensity"], st["falloff"])
                assert got.shape == ref.shape == (h, w, 3)
                p = psnr_linear(got, ref, np.ones((h, w), bool))
                assert p >= 50, (enc, frag, lv, x, y, p)
        for page in pages.values():
            page.close()
    finally:
        srv.shutdown()


def test_the_page_fetches_only_the_tiles_its_view_shows(browser, tiled_file):
    src = TileSource(tiled_file["v3"], None, None, size=T)
    files = Counting(src)
    srv, url = serve(files)
    tiles = lambda: [n for n in files.asked if n.endswith(".z")]  # noqa: E731
    size = lambda names: sum(len(src.get(n)) for n in names)  # noqa: E731
    try:
        # 120 x 90 fits the image at zoom 0.29: level 1 (4 x 3 tiles); the first frame is level 3's one tile
        page = open_view(browser, url + "#light=directional:0.3,-0.2,0.9&ui=0", 120, 90)
        s = page.evaluate("srbfViewer.tileStats()")
        assert s["requested"][0] == "t3_0_0.z" and s["firstFrameBytes"] == size(["t3_0_0.z"])
        idle(page)
        want = {f"t1_{x}_{y}.z" for x in range(4) for y in range(3)}
        assert set(tiles()) == want | {"t3_0_0.z"} and len(tiles()) == len(set(tiles()))
        assert page.evaluate("srbfViewer.tileStats()")["bytes"] == size(tiles())
        # zoom to 1:1 on pixels [100, 220) x [50, 140): level 0's tiles 1..3 x 0..2 only
        n = len(tiles())
        page.evaluate("srbfViewer.setView(1, -100, -50)")
        idle(page)
        assert set(tiles()[n:]) == {f"t0_{x}_{y}.z" for x in (1, 2, 3) for y in (0, 1, 2)}
        # pan to [300, 420) x [200, 290): only that region's tiles
        n = len(tiles())
        page.evaluate("srbfViewer.setView(1, -300, -200)")
        idle(page)
        assert set(tiles()[n:]) == {f"t0_{x}_{y}.z" for x in (4, 5, 6) for y in (3, 4)}
        # back where it was: nothing fetched again
        n = len(tiles())
        page.evaluate("srbfViewer.setView(1, -100, -50)")
        idle(page)
        assert tiles()[n:] == []
        assert page.evaluate("srbfViewer.benchmark(3)") > 0
    finally:
        srv.shutdown()


def test_tiles_of_a_whole_file_and_export_web_tiles(tiled_file, tmp_path):
    """A tile is its file's decode at that level there, as float16 — bitstream 3 from the
    region's chunks, bitstream 2 decoded whole per level and cut; export-web --tiles writes
    every tile, the bytes a server would send, all or nothing."""
    a, b = TileSource(tiled_file["v3"], size=T), TileSource(tiled_file["v2"], size=T)
    assert a.levels == b.levels == [(420, 300, 7, 5), (210, 150, 4, 3), (105, 75, 2, 2), (53, 38, 1, 1)]
    assert a.meta["tiles"]["source"] == "regions" and b.meta["tiles"]["source"] == "whole"
    for lv, x, y in ((0, 6, 4), (2, 1, 1), (3, 0, 0)):
        x0, y0, w, h = a.rect(lv, x, y)
        for src, f in ((a, tiled_file["v3"]), (b, tiled_file["v2"])):
            got = np.frombuffer(zlib.decompress(src.get(f"t{lv}_{x}_{y}.z")), "<f2").reshape(9, h, w, 3)
            np.testing.assert_array_equal(got, srbf.decode(f, level=lv).maps[:, y0 : y0 + h, x0 : x0 + w].astype("<f2"))
    out = tmp_path / "web"
    r = run_module("srbf", "export-web", tiled_file["v3"], "-o", out, "--tiles", "128", "--maps", "u8", "--positions", "plane")
    assert r.returncode == 0, r.stderr
    names = sorted(os.listdir(out))
    src = TileSource(tiled_file["v3"], plane(H, W), None, maps="u8", size=128)
    assert names == sorted([".srbf-written", "bundle.json", "index.html", "viewer.js", *src.names()])  # and the record of what it wrote
    assert json.loads((out / "bundle.json").read_text())["tiles"]["levels"] == [list(v) for v in src.levels] and len(src.levels) == 3
    for n in ("t0_3_2.z", "t2_0_0.z"):
        assert (out / n).read_bytes() == src.get(n)
    assert run_module("srbf", "export-web", tiled_file["v3"], "-o", out, "--tiles", "256").returncode == 0  # replaces an export (larger tiles: fewer to make)
    (out / "mine.txt").write_text("x")
    before = sorted(os.listdir(out))
    r = run_module("srbf", "export-web", tiled_file["v3"], "-o", out, "--tiles", str(T))
    assert r.returncode == 2 and sorted(os.listdir(out)) == before  # a folder with other files is left alone
    r = run_module("srbf", "export-web", tiled_file["v3"], "-o", tmp_path / "w2", "--tiles", "8")
    assert r.returncode == 2 and "--tiles" in r.stderr and not (tmp_path / "w2").exists()


def test_view_tiles_serves_tiles_as_asked(tiled_file, tmp_path):
    p = subprocess.Popen([sys.executable, "-m", "srbf", "view", tiled_file["v3"], "--tiles", str(T), "--no-browser"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = p.stdout.readline().strip()
        base = url.rsplit("/", 1)[0]
        with urllib.request.urlopen(base + "/bundle.json") as r:
            meta = json.load(r)
        assert meta["version"] == 2 and meta["tiles"]["size"] == T and meta["tiles"]["source"] == "regions"
        with urllib.request.urlopen(base + "/t1_3_2.z") as r:
            data = r.read()
        assert data == TileSource(tiled_file["v3"], size=T).get("t1_3_2.z")
        for bad in ("/t1_4_0.z", "/t9_0_0.z", "/t0_0_0.zz", "/maps.f16"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(base + bad)
            assert e.value.code == 404, bad
    finally:
        p.terminate()
        p.wait(timeout=20)
