"""``srbf bench rd`` (rate–distortion: the paper's Figures 20 and 21) and ``srbf bench decode``."""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time

import numpy as np

from ._errors import SrbfError
from .bench import _table

__all__ = ["figure20", "bench_decode", "main"]

DEFAULT_BPPS_20 = (0.01, 0.02, 0.05, 0.1, 0.2)


def _psnr_of(path, ds, imgs):
    from .codec import decode
    from .evaluation import reconstruct
    from .metrics import PSNRAccumulator

    dec = decode(path)
    acc = PSNRAccumulator()
    for b0, rec in reconstruct(dec, ds.directions):
        acc.add(rec, imgs[b0 : b0 + len(rec)])
    return acc.psnr(), acc.psnr_hdr()


def figure20(ds, k: int = 25, bpps=DEFAULT_BPPS_20, plot=None, progress=True) -> dict:
    """PSNR vs overall bit rate for constrained/unconstrained maps × equal/variance allocation."""
    from tqdm import tqdm

    from .codec import encode
    from .fit import fit

    imgs = ds.load_images()
    fits = {m: fit(ds, k=k, method=m) for m in ("constrained", "unconstrained")}
    rows = []
    raw = {}
    with tempfile.TemporaryDirectory() as td:
        for m, r in fits.items():
            p = os.path.join(td, f"raw-{m}.srbf")
            encode(ds, p, raw=True, fitted=r)
            raw[m] = _psnr_of(p, ds, imgs)[0]
        bar = tqdm(total=len(bpps) * 4, desc="figure 20", file=sys.stderr, disable=None if progress else True)
        for bpp in bpps:
            row = {"bpp": bpp}
            for m, r in fits.items():
                for alloc in ("equal", "variance"):
                    p = os.path.join(td, f"{m}-{alloc}.srbf")
                    try:
                        info = encode(ds, p, bpp=bpp, fitted=r, allocation=alloc)
                        ps, ph = _psnr_of(p, ds, imgs)
                        row[f"{m}_{alloc}"] = ps
                        row[f"{m}_{alloc}_bpp"] = info["bpp"]
                    except SrbfError as e:  # a rate below the header's own size
                        row[f"{m}_{alloc}"] = None
                        row[f"{m}_{alloc}_error"] = str(e)
                    bar.update(1)
            rows.append(row)
        bar.close()
    out = {"dataset": str(ds.path), "k": k, "width": ds.width, "height": ds.height, "n_lights": ds.n_lights,
           "raw_psnr_db": raw, "rows": rows}
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for key, lab, st in (("constrained_equal", "constrained, equal rate", "o-"), ("constrained_variance", "constrained, variance alloc.", "o--"),
                             ("unconstrained_equal", "unconstrained, equal rate", "s-"), ("unconstrained_variance", "unconstrained, variance alloc.", "s--")):
            xs = [r[key + "_bpp"] for r in rows if r.get(key) is not None]
            ys = [r[key] for r in rows if r.get(key) is not None]
            ax.plot(xs, ys, st, label=lab)
        for m, v in raw.items():
            ax.axhline(v, ls=":", lw=0.8, color="k" if m == "constrained" else "gray")
        ax.set_xscale("log")
        ax.set_xlabel("overall bit rate (bpp, real file size)")
        ax.set_ylabel("PSNR (dB, clamped)")
        ax.set_title(f"Figure 20: {os.path.basename(str(ds.path))}, k={k} SRBF")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(plot, dpi=110)
    return out


def _smooth_maps(k, H, W, seed=0):
    """Relighting-map-like fields: smooth random fields with a few sharp edges."""
    import scipy.ndimage as ndi

    rng = np.random.default_rng(seed)
    base = ndi.gaussian_filter(rng.normal(size=(k, H // 8 + 2, W // 8 + 2, 3)), (0, 1.0, 1.0, 0))
    maps = ndi.zoom(base, (1, 8, 8, 1), order=3)[:, :H, :W].astype(np.float32)
    yy, xx = np.mgrid[0:H, 0:W]
    edge = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2 < (H / 3) ** 2).astype(np.float32)
    maps += 0.3 * edge[None, :, :, None] * rng.normal(size=(k, 1, 1, 3)).astype(np.float32)
    return maps * 0.2


def bench_decode(a) -> int:
    """Time decoding all k maps and one map alone from a .srbf file (synthetic 512x512 by default)."""
    from .codec import YUV_MATRIX, decode
    from .container import read_header

    path = getattr(a, "file", None)
    tmp = None
    if not path:
        from .bases import SRBFBasis
        from .codec import _basis_header
        from .wavelet import encode_maps_to_rate

        W, H = 512, 512
        k = 25
        maps = _smooth_maps(k, H, W)
        header = {"format": "srbf", "k": k, "width": W, "height": H, "basis": _basis_header(SRBFBasis.hammersley(k)),
                  "colour": {"space": "yuv", "matrix": YUV_MATRIX.tolist(), "split": [2, 1, 1]},
                  "frame": {"pole": [0, 0, 1], "azimuth_axis": [1, 0, 0]},
                  "lights": {"n": 1200, "grid": {"n_theta": 30, "n_phi": 40, "hemisphere": "upper"}, "pole": [0, 0, 1], "azimuth_axis": [1, 0, 0]},
                  "irradiance": [np.pi] * 3, "source": {"n_lights": 1200}}
        from .wavelet import rate_processes

        bpp = getattr(a, "bpp", None) or 0.05
        fd, tmp = tempfile.mkstemp(suffix=".srbf")
        os.close(fd)
        # the rate search in one process, then shared out as `srbf encode` does (same bytes)
        t = time.perf_counter()
        encode_maps_to_rate(maps, header, tmp, bpp=bpp, n_images=1200, processes=1)
        enc1_s = time.perf_counter() - t
        with open(tmp, "rb") as f:
            serial_bytes = f.read()
        t = time.perf_counter()
        encode_maps_to_rate(maps, header, tmp, bpp=bpp, n_images=1200)
        enc_s = time.perf_counter() - t
        with open(tmp, "rb") as f:
            same = f.read() == serial_bytes
        enc_procs = rate_processes(3 * k, H, W)
        path = tmp
    try:
        info = read_header(path)
        h = info.header
        runs = []
        for _ in range(5):
            t = time.perf_counter()
            d = decode(path)
            runs.append(time.perf_counter() - t)
        one = []
        for _ in range(5):
            t = time.perf_counter()
            decode(path, maps=[h["k"] // 2])
            one.append(time.perf_counter() - t)
        res = {"file": path if not tmp else "(synthetic 25 maps, 512x512, 0.05 bpp of 1200 lights)", "k": h["k"], "width": h["width"], "height": h["height"],
               "file_bytes": info.file_bytes, "codec": h["codec"]["name"], "threads": os.cpu_count(),
               "seconds_all_maps_median": float(np.median(runs)), "seconds_all_maps_min": float(np.min(runs)),
               "seconds_one_map_median": float(np.median(one))}
        if tmp:
            res.update({"seconds_encode": enc_s, "encode_processes": enc_procs, "seconds_encode_1_process": enc1_s,
                        "encode_same_bytes": same})
    finally:
        if tmp:
            os.unlink(tmp)
    if getattr(a, "json", False):
        print(json.dumps(res))
    else:
        print(f"decode {res['k']} maps of {res['width']}x{res['height']}x3 ({res['codec']}, {res['file_bytes']} bytes), {res['threads']} threads:")
        print(_table([res], ["seconds_all_maps_median", "seconds_all_maps_min", "seconds_one_map_median"],
                     {"seconds_all_maps_median": "{:.3f}", "seconds_all_maps_min": "{:.3f}", "seconds_one_map_median": "{:.3f}"}))
        if tmp:
            print(f"encode to {bpp} bpp (rate control): {res['seconds_encode_1_process']:.2f} s in 1 process, "
                  f"{res['seconds_encode']:.2f} s in {res['encode_processes']}; same bytes: {same}")
    return 0


def main(a) -> int:
    from .dataset import read_dataset

    ds = read_dataset(a.dataset)
    if a.figure == 20:
        bpps = tuple(a.bpps) if a.bpps else DEFAULT_BPPS_20
        if len(a.k) != 1:
            raise SrbfError("--figure 20 takes one --k")
        res = figure20(ds, k=a.k[0], bpps=bpps, plot=a.plot)
        if a.json:
            print(json.dumps(res))
            return 0
        print(f"Figure 20: {res['dataset']} ({res['width']}x{res['height']}, {res['n_lights']} lights), SRBF k={res['k']}; PSNR dB (clamped)")
        print(f"first level alone (raw float32 maps): constrained {res['raw_psnr_db']['constrained']:.2f}, unconstrained {res['raw_psnr_db']['unconstrained']:.2f}")
        cols = ["bpp", "constrained_equal", "constrained_variance", "unconstrained_equal", "unconstrained_variance"]
        print(_table(res["rows"], cols, {c: "{:.2f}" for c in cols[1:]} | {"bpp": "{:g}"}))
        return 0
    from .baselines import figure21, print_figure21

    res = figure21(ds, bpps=a.bpps, k=a.k[0] if len(a.k) == 1 else a.k, plot=a.plot, methods=a.methods)
    if a.json:
        print(json.dumps(res))
    else:
        print_figure21(res)
    return 0
