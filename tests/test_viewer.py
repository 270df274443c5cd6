"""The browser viewer in a real headless Chromium (Debian's, software WebGL through
SwiftShader, driven by Playwright): its linear pixels agree with the Python Relighter,
its `&ui=0` screenshot with `srbf relight -o OUT.png`, and `srbf view` serves only the
bundle, only on 127.0.0.1."""
import base64
import io
import os
import shutil
import signal
import subprocess
import sys
import urllib.error
import urllib.request

import numpy as np
import pytest
from PIL import Image
from playwright.sync_api import sync_playwright

import srbf
from srbf.web import build_bundle, serve

from .conftest import run_module, shared_path

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox", "--disable-background-networking",
        "--disable-component-update", "--no-first-run", "--disable-sync"]
LIGHTS = {
    "directional": ("#light=directional:0.3,-0.2,0.9", ["--direction", "0.3,-0.2,0.9"]),
    "point": ("#light=point:0.8,-1.2,2&intensity=7", ["--point", "0.8,-1.2,2", "--intensity", "7"]),
    "spot": ("#light=spot:0.2,-0.5,2.5:0,0,0.3:30:20&intensity=9", ["--spot", "0.2,-0.5,2.5:0,0,0.3:30:20", "--intensity", "9"]),
}


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def coded(small_dataset, tmp_path_factory):
    d = tmp_path_factory.mktemp("viewer")
    ds = srbf.read_dataset(small_dataset)
    out = {}
    for basis in ("srbf", "sh", "hsh", "ptm", "neural"):
        f = d / f"{basis}.srbf"
        if basis == "neural":  # a short training: the page must run the decoder the file holds, good or not
            srbf.encode(ds, f, basis="neural", k=3, bpp=1.0, epochs=6)
        else:
            srbf.encode(ds, f, basis=basis, k=6 if basis == "ptm" else 16, bpp=1.0)
        out[basis] = str(f)
    return ds, out


def open_view(browser, url, W, H):
    page = browser.new_page(viewport={"width": W, "height": H}, device_scale_factor=1)
    page.goto(url)
    page.wait_for_function("document.title === 'ready' || document.title.startsWith('error')", timeout=60000)
    assert page.title() == "ready", page.title()
    return page


def linear_pixels(page, H, W):
    return np.frombuffer(base64.b64decode(page.evaluate("srbfViewer.readPixelsBase64()")), np.float32).reshape(H, W, 3)


def psnr_linear(a, ref, mask):
    peak = float(np.percentile(ref[mask], 99.9))
    return 10 * np.log10(peak**2 / np.mean((a[mask] - ref[mask]) ** 2))


def psnr_8bit(a, b):
    return 10 * np.log10(255.0**2 / np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))


@pytest.mark.parametrize("basis", ["srbf", "sh", "hsh", "ptm", "neural"])
def test_page_pixels_match_the_relighter_and_the_cli_png(browser, coded, basis, tmp_path):
    ds, files = coded
    dec = srbf.decode(files[basis])
    srv, url = serve(build_bundle(dec, ds.positions(), ds.coverage()))
    rl = srbf.Relighter.from_decoded(dec, positions=ds.positions(), coverage=ds.coverage())
    cov = ds.coverage() > 0
    try:
        for light, (frag, cli) in LIGHTS.items():
            page = open_view(browser, url + frag + "&ui=0", ds.width, ds.height)
            got = linear_pixels(page, ds.height, ds.width)
            st = page.evaluate("srbfViewer.state")
            if light == "directional":
                ref = rl.directional(np.asarray(st["dir"]))
            elif light == "point":
                ref = rl.point(st["pos"], st["intensity"], st["falloff"])
            else:
                ref = rl.spot(st["pos"], st["target"], st["cutoff"], st["beam"], st["intensity"], st["falloff"])
            assert np.all(got[~cov] == 0)  # pixels without geometry are black
            p = psnr_linear(got, ref, cov)
            assert p >= 50, (basis, light, p)
            shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))
            page.close()
            png = tmp_path / f"{light}.png"
            r = run_module("srbf", "relight", files[basis], *cli, "--positions", ds.path, "-o", png)
            assert r.returncode == 0, r.stderr
            want = np.asarray(Image.open(png).convert("RGB"))
            assert shot.shape == want.shape
            assert psnr_8bit(shot, want) >= 40, (basis, light, psnr_8bit(shot, want))
    finally:
        srv.shutdown()


def test_the_url_is_the_view_and_the_page_writes_it_back(browser, coded):
    ds, files = coded
    srv, url = serve(build_bundle(srbf.decode(files["srbf"]), ds.positions(), ds.coverage()))
    try:
        page = open_view(browser, url + "#light=point:0.5,-1,2&intensity=3&falloff=inverse&exposure=1.5", 900, 600)
        st = page.evaluate("srbfViewer.state")
        assert st["type"] == "point" and st["pos"] == [0.5, -1, 2] and st["intensity"] == [3, 3, 3] and st["falloff"] == "inverse"
        assert st["exposure"] == 1.5 and st["ui"] is True
        page.keyboard.press("ArrowRight")  # moving the light moves the URL
        page.wait_for_function("location.hash !== '#light=point:0.5,-1,2&intensity=3&falloff=inverse&exposure=1.5'", timeout=5000)
        h = page.evaluate("location.hash")
        assert h.startswith("#light=point:") and "falloff=inverse" in h and "exposure=1.5" in h
        page2 = open_view(browser, url + h, 900, 600)  # the written URL reproduces the view
        assert page2.evaluate("srbfViewer.state")["pos"] == pytest.approx(page.evaluate("srbfViewer.state")["pos"], abs=1e-4)
        # the page's frame rate against the wall clock of the same call: its 20 timed frames lie
        # inside the call (fps >= 20 / wall), and they are most of it — the call adds two more
        # renders — so a timer that does not wait for the GPU (it once reported 66,000 fps:
        # NOTES) reads far above 4 x 22 / wall (4: room for a busy machine's call overhead)
        import time

        t = time.perf_counter()
        fps = page.evaluate("srbfViewer.benchmark(20)")
        wall = time.perf_counter() - t
        assert 20 / wall <= fps <= 4 * 22 / wall, (fps, wall)
    finally:
        srv.shutdown()


def test_u8_planes_are_close_and_smaller(browser, coded):
    ds, files = coded
    dec = srbf.decode(files["srbf"])
    f16, u8 = build_bundle(dec, ds.positions(), ds.coverage()), build_bundle(dec, ds.positions(), ds.coverage(), maps="u8")
    assert sum(map(len, u8.values())) < sum(map(len, f16.values()))
    srv, url = serve(u8)
    try:
        page = open_view(browser, url + LIGHTS["point"][0] + "&ui=0", ds.width, ds.height)
        got = linear_pixels(page, ds.height, ds.width)
        st = page.evaluate("srbfViewer.state")
        ref = srbf.Relighter.from_decoded(dec, positions=ds.positions(), coverage=ds.coverage()).point(st["pos"], st["intensity"])
        assert psnr_linear(got, ref, ds.coverage() > 0) >= 30
    finally:
        srv.shutdown()


def test_export_web_served_by_http_server(browser, coded, tmp_path):
    """The issue's check: export-web, python -m http.server, a screenshot at the image's size."""
    ds, files = coded
    out = tmp_path / "bundle"
    r = run_module("srbf", "export-web", files["srbf"], "-o", out, "--positions", ds.path)
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(out)) == [".srbf-written", "bundle.json", "geometry.f32", "index.html", "maps.f16", "viewer.js"]
    srv = subprocess.Popen([sys.executable, "-m", "http.server", "0", "--bind", "127.0.0.1", "-d", str(out)], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    try:
        line = srv.stdout.readline()
        port = int(line.split("port ")[1].split()[0])
        for light in ("point", "directional"):
            frag, cli = LIGHTS[light]
            page = open_view(browser, f"http://127.0.0.1:{port}/index.html{frag}&ui=0", ds.width, ds.height)
            shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))
            page.close()
            png = tmp_path / f"{light}.png"
            assert run_module("srbf", "relight", files["srbf"], *cli, "--positions", ds.path, "-o", png).returncode == 0
            assert psnr_8bit(shot, np.asarray(Image.open(png).convert("RGB"))) >= 40
    finally:
        srv.terminate()
        srv.wait()


def _listening_addresses(port):
    """Local addresses of the TCP sockets listening on ``port`` (from /proc/net/tcp)."""
    out = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(name):
            continue
        for line in open(name).readlines()[1:]:
            f = line.split()
            addr, p = f[1].split(":")
            if int(p, 16) == port and f[3] == "0A":  # LISTEN
                out.append(addr)
    return out


def test_view_serves_only_the_bundle_on_loopback(coded, tmp_path):
    ds, files = coded
    p = subprocess.Popen([sys.executable, "-m", "srbf", "view", files["srbf"], "--positions", ds.path, "--no-browser"], cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = p.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:") and url.endswith("/index.html"), url
        port = int(url.split(":")[2].split("/")[0])
        assert _listening_addresses(port) == ["0100007F"]  # 127.0.0.1, and nothing else
        base = f"http://127.0.0.1:{port}"
        for path in ("/", "/index.html", "/viewer.js", "/bundle.json", "/maps.f16", "/geometry.f32"):
            with urllib.request.urlopen(base + path) as r:
                assert r.status == 200
        for path in ("/../pyproject.toml", "/..%2fpyproject.toml", "/%2e%2e/%2e%2e/etc/passwd", "//etc/passwd", "/etc/passwd",
                     "/static/viewer.js", "/bundle.json/..", "/.%2e/README.md", "/index.html%00"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(base + path)
            assert e.value.code == 404, path
        p.send_signal(signal.SIGINT)
        # communicate, not wait: a child blocked writing to a full stderr pipe would never exit
        try:
            _, err = p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            _, err = p.communicate()
            pytest.fail(f"srbf view did not stop within 30 s of SIGINT; its stderr ends: {err[-2000:]!r}")
        assert p.returncode == 0 and "stopped" in err, err[-2000:]
    finally:
        if p.poll() is None:
            p.kill()
    assert os.listdir(tmp_path) == []  # it never writes anything
    r = run_module("srbf", "view", files["srbf"], "--port", "70000", "--no-browser")
    assert r.returncode == 2 and "--port" in r.stderr


@pytest.mark.parametrize("sig", ["SIGINT ignored by the parent", "SIGTERM"])
def test_view_stops_on_sigint_even_if_inherited_ignored_and_on_sigterm(coded, tmp_path, sig):
    """A shell's background job or a test runner may start ``srbf view`` with SIGINT
    ignored (Python then keeps it ignored); Ctrl-C must stop it all the same, and so must
    SIGTERM — exit 0, "stopped", nothing left behind."""
    ds, files = coded
    ignore = sig.startswith("SIGINT")
    p = subprocess.Popen([sys.executable, "-m", "srbf", "view", files["srbf"], "--no-browser"], cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignore else None)
    try:
        assert p.stdout.readline().startswith("http://127.0.0.1:")
        p.send_signal(signal.SIGINT if ignore else signal.SIGTERM)
        _, err = p.communicate(timeout=30)
        assert p.returncode == 0 and "stopped" in err, err[-2000:]
    finally:
        if p.poll() is None:
            p.kill()
    assert os.listdir(tmp_path) == []


def test_pca_and_outputs_inside_inputs_are_refused(coded, tmp_path):
    ds, files = coded
    f = tmp_path / "p.srbf"
    srbf.encode(ds, f, basis="pca", k=4, raw=True)
    r = run_module("srbf", "export-web", f, "-o", tmp_path / "w")
    assert r.returncode == 2 and "SRBF, SH, HSH, PTM and neural" in r.stderr
    copy = shutil.copytree(ds.path, tmp_path / "ds")
    r = run_module("srbf", "export-web", files["sh"], "-o", copy / "w", "--positions", copy)
    assert r.returncode == 2 and "input" in r.stderr and not (copy / "w").exists()


def test_view_server_holds_under_load_and_refuses_a_foreign_host(coded, capfd):
    """200 concurrent clients are all answered; 200 idle sockets hold no thread (a normal
    client is still answered at once); a page under another name (DNS rebinding) gets 403;
    a client that hangs up mid-download leaves no traceback (#27 class 7)."""
    import socket
    import threading
    import time
    from concurrent.futures import ThreadPoolExecutor

    ds, files = coded
    bundle = build_bundle(srbf.decode(files["srbf"]), ds.positions(), ds.coverage())
    srv, url = serve(bundle)
    port = srv.server_address[1]
    base = f"http://127.0.0.1:{port}"
    try:
        def get(_):
            with urllib.request.urlopen(base + "/bundle.json", timeout=60) as r:
                return r.status, len(r.read())

        t0 = time.monotonic()
        with ThreadPoolExecutor(200) as ex:
            got = list(ex.map(get, range(200)))
        took = time.monotonic() - t0
        assert got == [(200, len(bundle["bundle.json"]))] * 200 and took < 60, took
        idle = [socket.create_connection(("127.0.0.1", port)) for _ in range(200)]
        try:
            time.sleep(0.5)
            t0 = time.monotonic()
            assert get(0)[0] == 200
            assert time.monotonic() - t0 < 5
            assert threading.active_count() < 60  # idle sockets hold no thread
        finally:
            for s in idle:
                s.close()
        req = urllib.request.Request(base + "/bundle.json", headers={"Host": f"evil.example:{port}"})
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(req, timeout=10)
        assert e.value.code == 403
        with urllib.request.urlopen(urllib.request.Request(base + "/", headers={"Host": f"localhost:{port}"}), timeout=10) as r:
            assert r.status == 200
        for _ in range(5):  # hang up after the headers of the largest file
            s = socket.create_connection(("127.0.0.1", port))
            s.sendall(f"GET /maps.f16 HTTP/1.0\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
            s.recv(100)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\1\0\0\0\0\0\0\0")  # reset, not a clean close
            s.close()
        time.sleep(1.0)
    finally:
        srv.shutdown()
        srv.server_close()
    assert "Traceback" not in capfd.readouterr().err


def test_a_display_valued_file_is_shown_as_openlime_shows_it(browser, tmp_path):
    """A file imported from relight (display values, OpenLIME's HSH clamp): the page shows
    the values without a second sRGB curve, at a light below the clamp too."""
    from .test_openlime import COIN, lights_of, openlime_image, u8

    src = shared_path(*COIN, "hsh")
    f = tmp_path / "coin.srbf"
    assert run_module("srbf", "import-relight", src, "-o", f).returncode == 0
    dec = srbf.decode(f)
    W, H = dec.maps.shape[2], dec.maps.shape[1]
    L = lights_of(src)
    low = L[np.argmin(L[:, 2])]  # 2.5° of elevation
    srv, url = serve(build_bundle(dec))
    try:
        page = open_view(browser, url + "#light=directional:" + ",".join(f"{x:.6f}" for x in low) + "&ui=0", W, H)
        shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))
        page.close()
    finally:
        srv.shutdown()
    assert psnr_8bit(shot, u8(openlime_image(src, low))) >= 40
