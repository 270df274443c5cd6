"""``srbf bench relight``: frames per second of the relighting kernels (paper Figure 24).

``--light env`` turns the built-in sky map by 10° every frame: each frame computes the
k coefficients of the turned map (the integrals are precomputed once per map) and runs
the kernel.

Point light at 1024×256 by default, k ∈ {9, 16, 25, 36, 49}, SRBF against SH, float32
and float16 maps, on every drjit backend present; beside each, the memory-bandwidth
bound of the same machine measured in the same run: the bytes a frame must read
(all k maps, positions, mask) and write (the image) divided by the bandwidth of a
drjit streaming kernel (``y = a·x``) over an array of the same total size — the
bandwidth this machine sustains for a working set that large, which is higher than
its DRAM bandwidth where the set fits in cache (both are reported).

``--steps`` prints what each step of the SRBF kernel gained, at one k (default 25)
and float32: exact ``acos``/``exp`` traced every frame, the paper's 1-D table, lobe
culling by masked gathers, the polynomial, frozen kernels (``drjit.freeze``), and
computing a group of lobe values before reading their maps.  Every figure is the best
of ``--repeats`` timings of ``--frames`` frames along a moving light path.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .._checks import parse_wh
from .._env import load_drjit
from ..model.bases import SHBasis, SRBFBasis
from ..model.neural import DECODER_HIDDEN, NeuralBasis
from ..model.sphere import Frame
from ..relight import Relighter
from ..relight.envmaps import builtin
from ..relight.neural import NeuralRelighter
from .report import progress, table

__all__ = ["run_cli", "measure_bandwidth", "bench_relight", "bench_steps", "probe_loads", "STEPS"]


def _backends():
    out = []
    for b in ("llvm", "cuda"):
        try:
            load_drjit(b)
            out.append(b)
        except Exception:
            pass
    return out


def measure_bandwidth(backend: str, mb: float = 512, reps: int = 7) -> float:
    """Streaming bandwidth (GB/s, bytes read + written) of ``y = x * a`` in drjit, over a
    ``mb`` MiB array (``mb`` MiB read and ``mb`` MiB written per pass; best of ``reps``)."""
    dr, _ = load_drjit(backend)
    m = dr.cuda if backend == "cuda" else dr.llvm
    n = max(1 << 16, int(mb * 2**20) // 4)
    x = dr.arange(m.Float, n)
    dr.eval(x)
    best = float("inf")
    for i in range(reps + 1):
        t = time.perf_counter()
        y = x * dr.opaque(m.Float, 1.0001 + i * 1e-6)
        dr.eval(y)
        dr.sync_thread()
        if i:  # the first pass compiles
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


def _frame_bytes(k, W, H, dtype):
    return k * 3 * W * H * (2 if dtype == "float16" else 4) + W * H * (12 + 1 + 12)


def _fps(rl, light, frames, repeats):
    """Best of ``repeats`` timings of ``frames`` frames along a light path (3 warm-up frames)."""
    path = [(0.8 * math.cos(t), -0.6 + 0.3 * math.sin(t), 1.2 + 0.3 * math.sin(2 * t)) for t in np.linspace(0, 2 * math.pi, frames + 3)]

    env = rl.environment_integrals(builtin("sky")) if light == "env" else None  # once per map; each frame turns it by 10°
    angle = iter(range(0, 10**9, 10))

    def frame(s):
        if light == "point":
            rl.point(s, 2.0, to_numpy=False)
        elif light == "env":
            rl.environment(env, rotation=float(next(angle)), to_numpy=False)
        else:
            rl.directional(np.asarray(s) / np.linalg.norm(s), to_numpy=False)

    for s in path[:3]:  # compile + warm up
        frame(s)
    best = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        for s in path[3:]:
            frame(s)
        best = max(best, frames / (time.perf_counter() - t))
    return best


def _neural_basis(seed=0) -> NeuralBasis:
    """The NeuralRTI-style decoder at its default shape (a 9-value code, three ELU layers of
    32), random weights: what a frame costs does not depend on their values."""
    rng = np.random.default_rng(seed)
    dims = [9 + 3, *DECODER_HIDDEN, 3]
    return NeuralBasis(9, [(rng.normal(0, 1 / math.sqrt(a), (a, b)), rng.normal(0, 0.1, b)) for a, b in zip(dims, dims[1:])],
                       1.0, Frame())


def _maps(k, W, H, seed=0):
    return np.random.default_rng(seed).normal(size=(k, H, W, 3)).astype(np.float32) * 0.1


def bench_relight(width=1024, height=256, ks=(9, 16, 25, 36, 49), frames=30, backends=None, dtypes=("float32", "float16"),
                  modes=("poly",), light="point", show_progress=True, repeats=3):
    backends = backends or _backends()
    P, cov = _scene(width, height)
    results, bound, bw, bw_ws = [], {}, {}, {}
    jobs = [(b, k, basis, dt, mode) for b in backends for k in ks for basis in ("srbf", "sh") for dt in dtypes
            for mode in (modes if basis == "srbf" else ("exact",))]
    bar = progress(len(jobs), "relight bench", show_progress)
    for b in backends:
        bw[b] = measure_bandwidth(b)
    for b, k, basis, dt, mode in jobs:
        bas = SRBFBasis.hammersley(k) if basis == "srbf" else SHBasis.with_k(k)
        rl = Relighter(_maps(k, width, height), bas, positions=P, coverage=cov, backend=b, dtype=dt, mode=mode)
        fps = _fps(rl, light, frames, repeats)
        nbytes = _frame_bytes(k, width, height, dt)
        ws = (b, nbytes)
        if ws not in bw_ws:
            bw_ws[ws] = measure_bandwidth(b, mb=nbytes / 2 / 2**20)  # half read, half written: the frame's bytes in all
        key = f"{basis}-k{k}-{dt}-{b}"
        bound[key] = bw_ws[ws] * 1e9 / nbytes
        results.append({"basis": basis, "k": k, "dtype": dt, "backend": b, "light": light, "width": width, "height": height,
                        "fps": fps, "mode": mode, "bound_fps": bound[key], "fraction_of_bound": fps / bound[key],
                        "bandwidth_gb_s": bw_ws[ws], "dram_bound_fps": bw[b] * 1e9 / nbytes})
        del rl
        bar.update(1)
    nb = _neural_basis()  # the neural decoder at its default shape (environment maps: one decoder pass per cell)
    for b in (*backends, *(("numpy",) if light != "env" else ())):
        maps = _maps(nb.k, width, height)
        rl = (NeuralRelighter(maps, nb, positions=P, coverage=cov) if b == "numpy"
              else Relighter(maps, nb, positions=P, coverage=cov, backend=b))
        slow = b == "numpy" or light == "env"
        fps = _fps(rl, light, max(3, frames // 10) if slow else frames, 1 if slow else repeats)
        n1 = nb.layers[0][0].shape[1]
        nbytes = (n1 * 4 + 12) * width * height + width * height * (12 + 1 + 12)  # resident first-layer sums + RGB out
        results.append({"basis": "neural", "k": nb.k, "dtype": "float32", "backend": b, "light": light, "width": width,
                        "height": height, "fps": fps, "mode": "mlp", "bound_fps": None, "fraction_of_bound": None,
                        "bandwidth_gb_s": None, "dram_bound_fps": bw[b] * 1e9 / nbytes if b in bw else None})
        del rl
    bar.close()
    first = backends[0] if backends else None
    return {"results": results, "bandwidth_gb_s": bw.get(first), "bandwidth_gb_s_by_backend": bw, "bound_fps": bound}


# (label, basis, Relighter options, detour): each SRBF row adds one step to the last row that is
# not a detour, and its gain is against that row
STEPS = [
    ("SRBF exact acos+exp, traced per frame", "srbf", dict(mode="exact", freeze=False, group=1), False),
    ("SRBF paper's 1-D table", "srbf", dict(mode="table", freeze=False, group=1), False),
    ("SRBF table + lobe culling (masked gathers)", "srbf", dict(mode="table+cull", freeze=False, group=1), True),
    ("SRBF polynomial p(c)^(2^m) instead of the table", "srbf", dict(mode="poly", freeze=False, group=1), False),
    ("SRBF + frozen kernel (drjit.freeze)", "srbf", dict(mode="poly", freeze=True, group=1), False),
    ("SRBF + lobe values before map loads (group 16) = default", "srbf", dict(mode="poly", freeze=True, group=16), False),
    ("SRBF culling again, with freeze and grouping", "srbf", dict(mode="table+cull", freeze=True, group=16), True),
    ("SH sh_eval, traced per frame", "sh", dict(freeze=False), False),
    ("SH + frozen kernel = default", "sh", dict(freeze=True), False),
]


def bench_steps(width=1024, height=256, k=25, frames=30, backend=None, light="point", show_progress=True, repeats=3):
    backend = backend or _backends()[0]
    P, cov = _scene(width, height)
    maps = _maps(k, width, height)
    nbytes = _frame_bytes(k, width, height, "float32")
    bw = measure_bandwidth(backend, mb=nbytes / 2 / 2**20)
    rows, prev = [], {}
    bar = progress(len(STEPS), "relight steps", show_progress)
    for label, basis, opts, detour in STEPS:
        bas = SRBFBasis.hammersley(k) if basis == "srbf" else SHBasis.with_k(k)
        rl = Relighter(maps, bas, positions=P, coverage=cov, backend=backend, **opts)
        fps = _fps(rl, light, frames, repeats)
        rows.append({"step": label, "basis": basis, "k": k, "backend": backend, "fps": fps, "fraction_of_bound": fps * nbytes / (bw * 1e9),
                     "gain_over_previous": fps / prev[basis] - 1.0 if basis in prev else None})
        if not detour:
            prev[basis] = fps
        del rl
        bar.update(1)
    bar.close()
    return {"rows": rows, "bandwidth_gb_s": bw, "bound_fps": bw * 1e9 / nbytes, "width": width, "height": height, "k": k}


def probe_loads(n: int = 1024 * 256, planes: int = 75, backend=None, reps: int = 5) -> dict:
    """Milliseconds for one kernel summing ``planes`` arrays of ``n`` floats: by contiguous
    loads, by gathers at ``arange`` indices (what skipping lobes per pixel needs), and with
    each read inside a symbolic ``if`` that is always / never taken (whether the backend
    skips a branch's memory)."""
    dr, backend = load_drjit(backend or _backends()[0])
    m = dr.cuda if backend == "cuda" else dr.llvm
    rng = np.random.default_rng(1)
    st = {"a": [m.Float(rng.normal(size=n).astype(np.float32)) for _ in range(planes)], "i": dr.arange(m.UInt32, n)}
    dr.eval(st)

    def loads(st, s, thr):
        acc = m.Float(0.0)
        for x in st["a"]:
            acc = dr.fma(acc, s, x)
        return acc

    def gathers(st, s, thr):
        acc = m.Float(0.0)
        for x in st["a"]:
            acc = dr.fma(acc, s, dr.gather(m.Float, x, st["i"]))
        return acc

    def branches(st, s, thr):
        acc = m.Float(0.0)
        cond = dr.fma(m.Float(st["i"]), 0.0, s) > thr  # per lane, read before the branches
        for x in st["a"]:  # x is read inside the branch only
            acc = dr.if_stmt(args=(acc, s), cond=cond, true_fn=lambda a, s_, x=x: dr.fma(a, s_, x), false_fn=lambda a, s_: a)
        return acc

    out = {}
    for name, fn, thr in (("loads", loads, 0.0), ("gathers", gathers, 0.0), ("if_taken", branches, 0.0), ("if_not_taken", branches, 10.0)):
        f = dr.freeze(fn)
        best = float("inf")
        for i in range(reps + 2):
            t = time.perf_counter()
            dr.eval(f(st, dr.opaque(m.Float, 1.0 + 1e-4 * i), dr.opaque(m.Float, thr)))
            dr.sync_thread()
            if i >= 2:
                best = min(best, time.perf_counter() - t)
        out[name + "_ms"] = best * 1e3
    return out


def print_steps(res) -> None:
    k, W, H = res["k"], res["width"], res["height"]
    print(f"SRBF kernel steps, {res['light']} light, {W}x{H}, k={k}, float32, {res['rows'][0]['backend']}; "
          f"bandwidth at the frame's size {res['bandwidth_gb_s']:.1f} GB/s, bound {res['bound_fps']:.0f} fps")
    rows = [{**r, "gain": "" if r["gain_over_previous"] is None else f"{100 * r['gain_over_previous']:+.0f} %"} for r in res["rows"]]
    print(table(rows, ["step", "fps", "fraction_of_bound", "gain"], {"fps": "{:.0f}", "fraction_of_bound": "{:.2f}"}))
    p = res["probe"]
    print(f"\nreading {3 * k} planes of {W * H} floats in one kernel: {p['loads_ms']:.2f} ms by contiguous loads, "
          f"{p['gathers_ms']:.2f} ms by gathers; inside a symbolic if: {p['if_taken_ms']:.2f} ms taken, "
          f"{p['if_not_taken_ms']:.2f} ms never taken")


def print_relight(res) -> None:
    print(f"relighting, {res['light']} light, {res['width']}x{res['height']}; DRAM streaming bandwidth (512 MiB): "
          + ", ".join(f"{b} {v:.1f} GB/s" for b, v in res["bandwidth_gb_s_by_backend"].items())
          + "; bound_fps uses the bandwidth measured at each frame's size (bandwidth_gb_s)")
    print(table(res["results"], ["backend", "basis", "mode", "k", "dtype", "fps", "bandwidth_gb_s", "bound_fps", "fraction_of_bound", "dram_bound_fps"],
                {"fps": "{:.1f}", "bound_fps": "{:.1f}", "fraction_of_bound": "{:.2f}", "bandwidth_gb_s": "{:.1f}", "dram_bound_fps": "{:.1f}"}))


def run_cli(a):
    """``srbf bench relight``: ``(result, printer)``."""
    W, H = parse_wh(a.size)
    if a.steps:
        k = a.ks[0] if a.ks else 25
        res = bench_steps(W, H, k=k, frames=a.frames, light=a.light, repeats=a.repeats)
        res["probe"] = probe_loads(W * H, 3 * k, reps=a.repeats)
        res["light"] = a.light
        return res, print_steps
    ks = tuple(a.ks) if a.ks else (9, 16, 25, 36, 49)
    modes = tuple(a.modes) if a.modes else ("poly",)
    res = bench_relight(W, H, ks=ks, frames=a.frames, dtypes=tuple(a.dtypes), modes=modes, light=a.light, repeats=a.repeats)
    res.update(light=a.light, width=W, height=H)
    return res, print_relight
