"""The browser viewer: ``srbf export-web`` (a static folder) and ``srbf view`` (the same,
served from memory on 127.0.0.1).

A bundle is ``index.html`` and ``viewer.js`` (plain ES modules, no build step, nothing
fetched from the network), ``bundle.json`` (basis, lobe polynomial, frame, irradiance,
size, the sampled lights, map encoding) and the map data: ``maps.f16`` (the decoded maps
exactly as float16, k × H × W × 3, image rows top first) or, with ``maps='u8'``, one
8-bit RGB PNG per map with a per-plane scale and offset, the way OpenLIME's planes
work.  With positions, ``geometry.f32`` holds per-pixel world position and coverage
(H × W × 4 float32) for point and spot lights.  The page evaluates the model of
:mod:`srbf.relight` in a WebGL2 fragment shader and tone-maps exactly as
``srbf relight -o OUT.png`` does (:func:`srbf.io.colour.to_srgb8`).
"""
from __future__ import annotations

import http.server
import json
import logging
import os
import selectors
import socket
import sys
import threading
import time
import urllib.parse
from concurrent.futures import ThreadPoolExecutor
from importlib import resources

import numpy as np

from .._errors import SrbfError
from .._staging import RECORD, check_replaceable, staged_dir
from ..codec import Decoded
from ..io.colour import png_bytes
from ._meta import basis_meta, geometry_meta, u8_planes
from .tiles import TILE, TILE_NAME, SourceChanged, TileSource

__all__ = ["build_bundle", "export_web", "export_web_files", "export_web_tiles", "serve", "u8_round_trip", "BUNDLE_VERSION", "MAPS",
           "TILE", "TileSource", "TiledFiles"]

log = logging.getLogger("srbf")
BUNDLE_VERSION = 1
MAPS = ("f16", "u8")
_STATIC = ("index.html", "viewer.js")


def _static(name: str) -> bytes:
    return resources.files(__name__).joinpath("static", name).read_bytes()


def u8_round_trip(maps) -> np.ndarray:
    """What the page sees of ``maps (k, H, W, 3)`` in a ``u8`` bundle (float32), to measure its cost."""
    q, lo, scale = u8_planes(np.asarray(maps, np.float64))
    return (lo[:, None, None, :] + scale[:, None, None, :] * (q / 255.0)).astype(np.float32)


def build_bundle(dec: Decoded, positions=None, coverage=None, maps: str = "f16", title: str = "srbf viewer") -> dict:
    """The files of a viewer bundle, ``{name: bytes}``, for a decoded file (all maps).

    Parameters
    ----------
    dec : srbf.Decoded
    positions : ndarray (H, W, 3) float32, optional
        World positions (point and spot lights need them).
    coverage : ndarray (H, W), optional
        Pixels with coverage 0 are drawn black.
    maps : {'f16', 'u8'}
    """
    if not isinstance(dec, Decoded) or not dec.complete:
        raise SrbfError("the viewer needs all maps of a decoded file")
    if maps not in MAPS:
        raise SrbfError(f"maps must be f16 or u8, not {maps!r}", param="maps")
    k, H, W, _ = dec.maps.shape
    meta, files = basis_meta(dec.basis, dec.header, W, H, dec.directions, dec.irradiance, dec.values, title)
    files.update({name: _static(name) for name in _STATIC})
    if maps == "f16":
        files["maps.f16"] = np.ascontiguousarray(dec.maps, "<f2").tobytes()
        meta["maps"] = {"encoding": "f16", "file": "maps.f16"}
    else:
        q, lo, scale = u8_planes(dec.maps.astype(np.float64))
        names = [f"map{i:03d}.png" for i in range(k)]
        for i, n in enumerate(names):
            files[n] = png_bytes(q[i])
        meta["maps"] = {"encoding": "u8", "files": names, "offset": lo.tolist(), "scale": scale.tolist()}
    if positions is not None:
        P = np.asarray(positions, np.float32)
        if P.shape != (H, W, 3) or not np.all(np.isfinite(P)):
            raise SrbfError(f"positions must be finite with shape {(H, W, 3)}")
        cov = np.ones((H, W), np.float32) if coverage is None else np.asarray(coverage, np.float32)
        g = np.concatenate([P, cov[..., None]], axis=-1)
        files["geometry.f32"] = np.ascontiguousarray(g, "<f4").tobytes()
        meta["geometry"] = {"file": "geometry.f32", **geometry_meta(P, cov)}
    elif coverage is not None:
        g = np.zeros((H, W, 4), np.float32)
        g[..., 3] = coverage
        files["geometry.f32"] = np.ascontiguousarray(g, "<f4").tobytes()
        meta["geometry"] = {"file": "geometry.f32", "positions": False}
    files["bundle.json"] = json.dumps(meta).encode()
    return files


def _previous_bundle(out_dir: str) -> bool:
    """Whether ``out_dir`` holds only what an earlier export wrote (its ``bundle.json`` says
    ``srbf-web``, and every file is one a bundle has)."""
    names = set(os.listdir(out_dir)) - {RECORD}  # what each file is, the record checks (check_replaceable)
    try:
        with open(os.path.join(out_dir, "bundle.json")) as f:
            meta = json.load(f)
    except (OSError, ValueError):
        return False
    known = {"index.html", "viewer.js", "bundle.json", "maps.f16", "geometry.f32", "mlp.f32"}
    return isinstance(meta, dict) and meta.get("format") == "srbf-web" and all(
        n in known or (n.startswith("map") and n.endswith(".png")) or TILE_NAME.match(n) for n in names)


def export_web_files(files: dict, out_dir) -> dict:
    """Write a bundle's files into ``out_dir``, all or nothing: into a hidden sibling first,
    renamed into place when complete.  ``out_dir`` may be new, empty, or an earlier export
    (replaced whole); a directory holding anything else is refused untouched, so a user's
    own ``index.html`` is never overwritten.  Returns ``{name: bytes}``."""
    out_dir = os.path.abspath(os.fspath(out_dir))
    check_replaceable(out_dir, _previous_bundle, "earlier viewer export", "srbf export-web")
    with staged_dir(out_dir, "srbf export-web") as tmp:
        os.makedirs(tmp)
        for name, data in files.items():
            with open(os.path.join(tmp, name), "wb") as f:
                f.write(data)
    return {n: len(b) for n, b in files.items()}


class TiledFiles:
    """A tiled bundle's files for :func:`serve`: the page and the :class:`~.tiles.TileSource`'s
    tiles, each made when first asked for."""

    def __init__(self, source: TileSource):
        self.source = source
        self.static = {name: _static(name) for name in _STATIC}

    def get(self, name: str):
        return self.static.get(name) or self.source.get(name)


def export_web_tiles(source: TileSource, out_dir, threads: int = 2, progress=None) -> dict:
    """Write a tiled bundle (every tile of every level, coarse first) into ``out_dir``, all or
    nothing as :func:`export_web_files`; tiles are made ``threads`` at a time, so memory
    holds that many tiles.  ``progress``: a tqdm-like bar to advance per tile.  Returns
    ``{"files": n, "bytes": total, "tile_bytes": tiles' bytes}``."""
    out_dir = os.path.abspath(os.fspath(out_dir))
    check_replaceable(out_dir, _previous_bundle, "earlier viewer export", "srbf export-web")
    names = list(source.names())
    total = tiles = 0
    with staged_dir(out_dir, "srbf export-web") as tmp:
        os.makedirs(tmp)
        for name, data in {**TiledFiles(source).static, **source.extra, "bundle.json": source.get("bundle.json")}.items():
            with open(os.path.join(tmp, name), "wb") as f:
                f.write(data)
            total += len(data)

        def one(name):
            lv, x, y = map(int, TILE_NAME.match(name).groups())
            data = source.make(lv, x, y)
            with open(os.path.join(tmp, name), "wb") as f:
                f.write(data)
            return len(data)

        with ThreadPoolExecutor(max(1, int(threads))) as pool:
            for n in pool.map(one, names):
                tiles += n
                if progress is not None:
                    progress.update(1)
    return {"files": len(names) + len(_STATIC) + 1 + len(source.extra), "bytes": total + tiles, "tile_bytes": tiles}


def export_web(dec: Decoded, out_dir, positions=None, coverage=None, maps: str = "f16", title: str = "srbf viewer") -> dict:
    """Build a bundle (:func:`build_bundle`) and write it into ``out_dir``; returns ``{name: bytes}``."""
    return export_web_files(build_bundle(dec, positions, coverage, maps, title), out_dir)


_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8", ".json": "application/json",
          ".png": "image/png", ".f16": "application/octet-stream", ".f32": "application/octet-stream",
          ".z": "application/octet-stream"}


def _handler(files: dict):
    class Handler(http.server.BaseHTTPRequestHandler):
        server_version = "srbf-view"

        def do_GET(self):  # noqa: N802 (the http.server name)
            self._answer(True)

        def do_HEAD(self):  # noqa: N802
            self._answer(False)

        def _answer(self, body: bool):
            if self.headers.get("Host", "") not in self.server.hosts:  # DNS rebinding: only our own name
                self.send_error(403, "unexpected Host header")
                return
            path = urllib.parse.urlsplit(self.path).path
            name = "index.html" if path in ("", "/") else path[1:] if path.startswith("/") else None
            try:
                data = files.get(name) if name and "/" not in name and "%" not in name else None
            except SourceChanged as e:  # the file was replaced under the server: its tiles are refused, not mixed with the old
                log.warning("view: %s", e)
                self.send_error(409, str(e)[:200])
                return
            except Exception as e:  # a tile that cannot be made (a corrupt chunk): say so, keep serving
                log.warning("view: %s: %s", name, e)
                self.send_error(500, f"{name}: {e}"[:200])
                return
            if data is None:  # only the bundle's own files, by exact name: no '..', no absolute or encoded paths
                self.send_error(404, "not in this bundle")
                return
            self.send_response(200)
            self.send_header("Content-Type", _TYPES.get(os.path.splitext(name)[1], "application/octet-stream"))
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            if body:
                self.wfile.write(data)

        def log_message(self, fmt, *args):
            log.debug("view: " + fmt, *args)

    return Handler


class _Server(http.server.HTTPServer):
    """The viewer's server: a deep listen queue, a bounded pool of handler threads, and
    connections handed to the pool only once they have sent something — so idle sockets
    hold no thread (they are closed after ``IDLE_SECONDS``), a slow client at most one
    thread for ``REQUEST_SECONDS`` per read, and a client that hangs up mid-download is
    no error worth a traceback."""

    allow_reuse_address = True
    request_queue_size = 256
    WORKERS = 16
    IDLE_SECONDS = 30.0
    REQUEST_SECONDS = 10.0

    def __init__(self, address, handler):
        super().__init__(address, handler)
        port = self.server_address[1]
        self.hosts = {f"127.0.0.1:{port}", f"localhost:{port}"}
        self._pool = ThreadPoolExecutor(self.WORKERS, thread_name_prefix="srbf-view")
        self._sel = selectors.DefaultSelector()
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = socket.socketpair()
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        self._closing = False
        self._waiter = threading.Thread(target=self._wait_for_requests, daemon=True)
        self._waiter.start()

    def process_request(self, request, client_address):
        """Park the connection until it is readable (or idle too long)."""
        with self._lock:
            self._sel.register(request, selectors.EVENT_READ, (client_address, time.monotonic()))
        self._wake_w.send(b"x")

    def _wait_for_requests(self):
        while not self._closing:
            for key, _ in self._sel.select(timeout=1.0):
                if key.data is None:
                    self._wake_r.recv(4096)
                    continue
                with self._lock:
                    self._sel.unregister(key.fileobj)
                self._pool.submit(self._handle, key.fileobj, key.data[0])
            now = time.monotonic()
            with self._lock:
                idle = [k for k in self._sel.get_map().values() if k.data is not None and now - k.data[1] > self.IDLE_SECONDS]
                for k in idle:
                    self._sel.unregister(k.fileobj)
            for k in idle:
                self.shutdown_request(k.fileobj)

    def _handle(self, request, client_address):
        try:
            request.settimeout(self.REQUEST_SECONDS)
            self.finish_request(request, client_address)
        except Exception:
            self.handle_error(request, client_address)
        finally:
            self.shutdown_request(request)

    def handle_error(self, request, client_address):
        exc = sys.exc_info()[1]
        if isinstance(exc, (ConnectionError, TimeoutError, socket.timeout)):
            return  # the client hung up or stalled: its business, not the user's terminal
        log.warning("view: error answering %s: %s", client_address[0], exc)

    def server_close(self):
        if not hasattr(self, "_wake_w"):  # the bind failed (a port in use): nothing of ours started
            return super().server_close()
        self._closing = True
        self._wake_w.send(b"x")
        super().server_close()
        self._pool.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            for k in list(self._sel.get_map().values()):
                if k.data is not None:
                    self._sel.unregister(k.fileobj)
                    self.shutdown_request(k.fileobj)


def serve(files: dict, port: int = 0):
    """An HTTP server for ``files`` on 127.0.0.1 only (``port`` 0: any free port), started in
    a thread; returns ``(server, url)``.  Stop it with ``server.shutdown()``."""
    if not 0 <= int(port) <= 65535:
        raise SrbfError(f"port must be in 0..65535, got {port}", param="port")
    try:
        srv = _Server(("127.0.0.1", int(port)), _handler(files))
    except OSError as e:
        raise SrbfError(f"port {port}: cannot listen on 127.0.0.1 ({e.strerror or e})", param="port") from None
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv, f"http://127.0.0.1:{srv.server_address[1]}/index.html"
