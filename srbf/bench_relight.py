"""``srbf bench relight``: frames per second of the relighting kernels (paper Figure 24).

Point light at 1024×256 by default, k ∈ {9, 16, 25, 36, 49}, SRBF against SH, float32
and float16 maps, on every drjit backend present; beside each, the memory-bandwidth
bound of the same machine measured in the same run: the bytes a frame must read
(all k maps, positions, mask) and write (the image) divided by the streaming
bandwidth of a drjit copy kernel on that backend.
"""
from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

from .bench import _table

__all__ = ["main", "measure_bandwidth", "bench_relight"]


def _backends():
    from ._env import load_drjit

    out = []
    for b in ("llvm", "cuda"):
        try:
            load_drjit(b)
            out.append(b)
        except Exception:
            pass
    return out


def measure_bandwidth(backend: str, mb: int = 512, reps: int = 5) -> float:
    """Streaming bandwidth (GB/s, bytes read + written) of ``y = x * 1.0001`` in drjit."""
    from ._env import load_drjit

    dr, _ = load_drjit(backend)
    m = dr.cuda if backend == "cuda" else dr.llvm
    n = mb * 2**20 // 4
    x = dr.arange(m.Float, n)
    dr.eval(x)
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        y = x * dr.opaque(m.Float, 1.0001)
        dr.eval(y)
        dr.sync_thread()
        best = min(best, time.perf_counter() - t)
        del y
    return 2 * n * 4 / best / 1e9


def _scene(W, H):
    """A plane seen by the camera (world positions) — what a point light relights."""
    x = np.linspace(-2.0, 2.0, W, dtype=np.float32)
    y = np.linspace(-0.5, 0.5, H, dtype=np.float32)
    X, Y = np.meshgrid(x, y)
    P = np.stack([X, Y, 0.05 * np.sin(3 * X) * np.cos(5 * Y)], axis=-1).astype(np.float32)
    return P, np.ones((H, W), np.float32)


def bench_relight(width=1024, height=256, ks=(9, 16, 25, 36, 49), frames=30, backends=None, dtypes=("float32", "float16"),
                  modes=("poly",), light="point", progress=True):
    from tqdm import tqdm

    from .bases import SHBasis, SRBFBasis
    from .relight import Relighter

    backends = backends or _backends()
    P, cov = _scene(width, height)
    rng = np.random.default_rng(0)
    results, bound, bw = [], {}, {}
    jobs = [(b, k, basis, dt, mode) for b in backends for k in ks for basis in ("srbf", "sh") for dt in dtypes
            for mode in (modes if basis == "srbf" else ("exact",))]
    bar = tqdm(total=len(jobs), desc="relight bench", file=sys.stderr, disable=None if progress else True)
    for b in backends:
        bw[b] = measure_bandwidth(b)
    for b, k, basis, dt, mode in jobs:
        maps = rng.normal(size=(k, height, width, 3)).astype(np.float32) * 0.1
        bas = SRBFBasis.hammersley(k) if basis == "srbf" else SHBasis.with_k(k)
        rl = Relighter(maps, bas, positions=P, coverage=cov, backend=b, dtype=dt, mode=mode)
        path = [(0.8 * math.cos(t), -0.6 + 0.3 * math.sin(t), 1.2 + 0.3 * math.sin(2 * t)) for t in np.linspace(0, 2 * math.pi, frames + 3)]

        def frame(s):
            if light == "point":
                rl.point(s, 2.0, to_numpy=False)
            else:
                d = np.asarray(s) / np.linalg.norm(s)
                rl.directional(d, to_numpy=False)

        for s in path[:3]:  # compile + warm up
            frame(s)
        t = time.perf_counter()
        for s in path[3:]:
            frame(s)
        fps = frames / (time.perf_counter() - t)
        nbytes = k * 3 * width * height * (2 if dt == "float16" else 4) + width * height * (12 + 1 + 12)
        key = f"{basis}-k{k}-{dt}-{b}"
        bound[key] = bw[b] * 1e9 / nbytes
        results.append({"basis": basis, "k": k, "dtype": dt, "backend": b, "light": light, "width": width, "height": height,
                        "fps": fps, "mode": mode, "bound_fps": bound[key], "fraction_of_bound": fps / bound[key]})
        del rl
        bar.update(1)
    bar.close()
    first = backends[0] if backends else None
    return {"results": results, "bandwidth_gb_s": bw.get(first), "bandwidth_gb_s_by_backend": bw, "bound_fps": bound}


def main(a) -> int:
    W, H = (int(x) for x in a.size.lower().split("x"))
    ks = tuple(a.ks) if a.ks else (9, 16, 25, 36, 49)
    modes = tuple(a.modes) if a.modes else ("poly",)
    res = bench_relight(W, H, ks=ks, frames=a.frames, dtypes=tuple(a.dtypes), modes=modes, light=a.light)
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"relighting, {a.light} light, {W}x{H}; streaming bandwidth: " + ", ".join(f"{b} {v:.1f} GB/s" for b, v in res["bandwidth_gb_s_by_backend"].items()))
    print(_table(res["results"], ["backend", "basis", "mode", "k", "dtype", "fps", "bound_fps", "fraction_of_bound"],
                 {"fps": "{:.1f}", "bound_fps": "{:.1f}", "fraction_of_bound": "{:.2f}"}))
    return 0
