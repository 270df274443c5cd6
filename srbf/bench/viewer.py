"""``srbf bench viewer``: frames per second of the browser viewer's shader in headless
Chromium (Debian's, through Playwright), at a size and k, for SRBF and SH (and the
neural decoder at its default shape) under a point and a directional light.  On a machine without a GPU Chromium renders WebGL with
SwiftShader on the CPU: those figures are not GPU figures, and the table says which
renderer ran."""
from __future__ import annotations

import os
import shutil
import tempfile

import numpy as np
from playwright.sync_api import sync_playwright

from .._checks import parse_wh
from .._errors import BackendError
from ..codec import decode, encode_maps
from ..model.bases import SHBasis, SRBFBasis
from ..model.sphere import grid_directions
from ..web import build_bundle, serve
from .relight import _neural_basis, _scene
from .report import progress, table

__all__ = ["bench_viewer", "print_viewer", "run_cli", "screenshot", "CHROMIUM_ARGS"]

#: software WebGL where there is no GPU (SwiftShader through ANGLE)
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run", "--disable-sync"]


def chromium_path() -> str:
    p = shutil.which("chromium") or shutil.which("chromium-browser")
    if not p:
        raise BackendError("the viewer benchmark needs Debian's chromium (make setup installs it)")
    return p


def screenshot(url, path, width, height, timeout_ms: int = 120000) -> None:
    """A PNG of the page at ``url`` in headless Chromium (software WebGL), once it says ``ready``."""
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": width, "height": height}, device_scale_factor=1)
            page.goto(url)
            page.wait_for_function("document.title === 'ready' || document.title.startsWith('error')", timeout=timeout_ms)
            if page.title() != "ready":
                raise BackendError(f"the viewer did not start in chromium: {page.title()}")
            page.wait_for_timeout(300)  # the panel's widgets
            page.screenshot(path=os.fspath(path))
        finally:
            browser.close()


def bench_viewer(width=1024, height=256, ks=(25,), frames=30, gpu: bool = False) -> dict:
    """``{"results": [{basis, k, light, fps, ms_per_frame, renderer}], ...}`` (``gpu``: Chromium's hardware GL)."""
    P, cov = _scene(width, height)
    rows = []
    lights = {"point": "#light=point:0.8,-0.6,1.2&intensity=2", "directional": "#light=directional:0.3,-0.2,0.93"}
    args = [] if gpu else CHROMIUM_ARGS
    configs = [SRBFBasis.hammersley(k) if kind == "srbf" else SHBasis.with_k(k) for k in ks for kind in ("srbf", "sh")]
    configs.append(_neural_basis())  # the NeuralRTI-style decoder at its default shape
    bar = progress(len(configs) * len(lights), "viewer bench")
    with tempfile.TemporaryDirectory() as td, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium_path(), args=args)
        try:
            for basis in configs:
                kind = basis.kind
                maps = np.random.default_rng(0).normal(size=(basis.k, height, width, 3)).astype(np.float32) * 0.1
                f = os.path.join(td, f"{kind}{basis.k}.srbf")
                encode_maps(maps, basis, grid_directions(6, 8)[0], f, raw=True)
                srv, url = serve(build_bundle(decode(f), P, cov))
                try:
                    for light, frag in lights.items():
                        page = browser.new_page(viewport={"width": width, "height": height})
                        page.goto(url + frag + "&ui=0")
                        page.wait_for_function("document.title === 'ready' || document.title.startsWith('error')", timeout=120000)
                        if page.title() != "ready":
                            raise BackendError(f"the viewer did not start in chromium: {page.title()}")
                        renderer = page.evaluate("(() => { const gl = document.getElementById('canvas').getContext('webgl2');"
                                                 " const e = gl.getExtension('WEBGL_debug_renderer_info');"
                                                 " return e ? gl.getParameter(e.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER); })()")
                        fps = max(page.evaluate(f"srbfViewer.benchmark({frames})") for _ in range(2))
                        rows.append({"basis": kind, "k": basis.k, "light": light, "width": width, "height": height, "fps": fps,
                                     "ms_per_frame": 1000.0 / fps, "renderer": renderer})
                        page.close()
                        bar.update(1)
                finally:
                    srv.shutdown()
        finally:
            browser.close()
    bar.close()
    return {"results": rows, "software": not gpu, "frames": frames}


def print_viewer(res) -> None:
    r0 = res["results"][0] if res["results"] else {}
    kind = "software WebGL (SwiftShader on the CPU: not a GPU figure)" if res["software"] else "Chromium's hardware GL"
    print(f"browser viewer, headless Chromium, {kind}; renderer: {r0.get('renderer')}; best of 2 runs of {res['frames']} frames")
    print(table(res["results"], ["basis", "k", "light", "width", "height", "fps", "ms_per_frame"], {"fps": "{:.1f}", "ms_per_frame": "{:.1f}"}))


def run_cli(a):
    W, H = parse_wh(a.size)
    return bench_viewer(W, H, ks=tuple(a.ks) if a.ks else (25,), frames=a.frames, gpu=a.gpu), print_viewer
