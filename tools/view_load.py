"""Load on the viewer's server (``srbf view``): requests per second from 200 concurrent
clients, and a request's latency with 500 idle sockets open.

    python tools/view_load.py
"""
import os
import socket
import sys
import threading
import time
import urllib.request

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from concurrent.futures import ThreadPoolExecutor  # noqa: E402

from srbf.web import serve  # noqa: E402

files = {"index.html": b"x" * 3000, "bundle.json": b"{}" * 20000, "maps.f16": b"\0" * 2_000_000}
srv, url = serve(files)
port = srv.server_address[1]
base = f"http://127.0.0.1:{port}"


def get(_):
    with urllib.request.urlopen(base + "/bundle.json", timeout=60) as r:
        return len(r.read())


for n in (200, 1000):
    t0 = time.monotonic()
    with ThreadPoolExecutor(200) as ex:
        list(ex.map(get, range(n)))
    dt = time.monotonic() - t0
    print(f"{n} GETs of 40 kB from 200 concurrent clients: {dt:.2f} s, {n/dt:.0f} requests/s")
idle = [socket.create_connection(("127.0.0.1", port)) for _ in range(500)]
time.sleep(0.5)
t0 = time.monotonic()
get(0)
print(f"with 500 idle sockets open: one GET in {1000*(time.monotonic()-t0):.1f} ms; threads {threading.active_count()}")
srv.shutdown()
srv.server_close()
