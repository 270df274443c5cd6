"""``srbf bench codec``: speed, size, quality and memory of the map codec, next to
OpenJPEG coding the same maps at the same total size in the same run.

* the synthetic case: 25 maps of 512×512×3 at 0.05 bpp of 1200 lights;
* real maps: ``srbf bench codec DATASET`` fits its SRBF k = 25 maps and codes them at
  ``--bpp``; ``srbf bench codec FILE.srbf`` re-codes a file's decoded maps at its rate
  (a harder case for the rate control: the coefficients sit on the old quantizer's
  lattice); OpenJPEG on the same maps either way;
* ``--sizes 512 1024 2048``: encode and decode time and peak resident memory of 25
  synthetic maps at each size, each size in a fresh process (so its peak is its own).
"""
from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import scipy.ndimage as ndi

from .._threads import plane_threads
from ..bases import SRBFBasis
from ..codec import decode, encode_maps, read_header
from ..dataset import read_dataset
from ..fitting import fit
from ..sphere import grid_directions
from .report import table

__all__ = ["synthetic_maps", "openjpeg_same_size", "compare", "scaling", "bench_codec", "print_codec"]

_GRID = {"n_theta": 30, "n_phi": 40, "hemisphere": "upper"}


def synthetic_maps(k, H, W, seed=0):
    """Relighting-map-like fields ``(k, H, W, 3)`` float32, made map by map: smooth random
    fields with a sharp disc edge."""
    rng = np.random.default_rng(seed)
    out = np.empty((k, H, W, 3), np.float32)
    yy, xx = np.mgrid[0:H, 0:W]
    edge = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2 < (H / 3) ** 2).astype(np.float32)
    for i in range(k):
        base = ndi.gaussian_filter(rng.normal(size=(H // 8 + 2, W // 8 + 2, 3)), (1.0, 1.0, 0))
        out[i] = ndi.zoom(base, (8, 8, 1), order=3)[:H, :W].astype(np.float32)
        out[i] += 0.3 * edge[:, :, None] * rng.normal(size=(1, 1, 3)).astype(np.float32)
    out *= 0.2
    return out


def _snr(ref, test) -> float:
    ref, test = np.asarray(ref, np.float64), np.asarray(test, np.float64)
    return float(10 * np.log10(np.sum(ref**2) / max(np.sum((test - ref) ** 2), 1e-300)))


def openjpeg_same_size(maps, total_bytes: int) -> dict:
    """OpenJPEG (through Pillow) coding the same maps ``(k, H, W, 3)`` as 16-bit planes, one
    JPEG 2000 codestream per (map, channel), irreversible 9/7, rate-controlled so that all
    of them together take ``total_bytes``: encode and decode seconds, bytes, and the maps'
    SNR (dB, the maps' energy over the error's) after the round trip."""
    from PIL import Image

    k, H, W, _ = maps.shape
    planes = np.ascontiguousarray(maps.transpose(0, 3, 1, 2).reshape(-1, H, W), np.float64)
    lo = planes.min(axis=(1, 2))
    span = np.maximum(planes.max(axis=(1, 2)) - lo, 1e-30)
    q = np.round((planes - lo[:, None, None]) / span[:, None, None] * 65535).astype(np.uint16)
    ratio = q.size * 2 / float(total_bytes)  # compression ratio against the raw 16-bit planes
    t = time.perf_counter()
    blobs = []
    for p in q:
        b = io.BytesIO()
        Image.fromarray(p).save(b, format="JPEG2000", quality_mode="rates", quality_layers=[ratio], irreversible=True, no_jp2=True)
        blobs.append(b.getvalue())
    enc = time.perf_counter() - t
    t = time.perf_counter()
    rec = np.empty(q.shape, np.float64)
    for i, b in enumerate(blobs):
        im = Image.open(io.BytesIO(b))
        im.load()
        rec[i] = np.asarray(im, np.float64)
    dec = time.perf_counter() - t
    rec = lo[:, None, None] + rec / 65535 * span[:, None, None]
    return {"bytes": sum(map(len, blobs)), "seconds_encode": enc, "seconds_decode": dec, "snr_db": _snr(planes, rec)}


def _median_time(fn, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def compare(maps, basis, lights, bpp, sampling=None, repeats: int = 3) -> dict:
    """Our encode (to ``bpp``) and decode of ``maps``, and OpenJPEG at the same total size."""
    fd, tmp = tempfile.mkstemp(suffix=".srbf")
    os.close(fd)
    try:
        k, H, W, _ = maps.shape
        encode_maps(maps[:2, :64, :64], SRBFBasis.hammersley(2), lights, tmp, bpp=0.5)  # load the compiled code first
        t = time.perf_counter()
        r = encode_maps(maps, basis, lights, tmp, bpp=bpp, sampling=sampling)
        enc = time.perf_counter() - t
        one_thread = encode_maps(maps, basis, lights, tmp + ".1", bpp=bpp, sampling=sampling, workers=1)
        same = open(tmp, "rb").read() == open(tmp + ".1", "rb").read()
        dec = _median_time(lambda: decode(tmp), repeats)
        one = _median_time(lambda: decode(tmp, indices=[k // 2]), repeats)
        snr = _snr(maps, decode(tmp).maps)
        oj = openjpeg_same_size(maps, r.file_bytes)
    finally:
        for p in (tmp, tmp + ".1"):
            if os.path.exists(p):
                os.unlink(p)
    mb = maps.nbytes / 2**20
    ours = {"codec": "srbf wavelet-v1", "bytes": r.file_bytes, "seconds_encode": enc, "seconds_decode": dec, "snr_db": snr}
    theirs = {"codec": "OpenJPEG (Pillow), 16-bit planes", **oj}
    for row in (ours, theirs):
        row["encode_mb_s"], row["decode_mb_s"] = mb / row["seconds_encode"], mb / row["seconds_decode"]
    return {"k": k, "width": W, "height": H, "n_lights": len(lights), "bpp": bpp, "target_bytes": bpp * len(lights) * W * H / 8,
            "maps_mb": mb, "threads": plane_threads(3 * k, 3 * k * H * W), "rows": [ours, theirs],
            "seconds_encode_1_thread": one_thread.seconds_code, "same_bytes_1_thread": same, "seconds_decode_one_map": one,
            "walks_per_plane": r.rate_control.get("walks_per_plane"), "rounds": len(r.rate_control.get("rounds", [])),
            "encode_vs_openjpeg": enc / oj["seconds_encode"], "decode_vs_openjpeg": dec / oj["seconds_decode"]}


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _scaling_worker(size: int, k: int, bpp: float) -> dict:
    """One size, in this process: maps made, then encode and decode with the peak RSS of each."""
    maps = synthetic_maps(k, size, size, seed=1)
    lights = grid_directions(30, 40)[0]
    fd, tmp = tempfile.mkstemp(suffix=".srbf")
    os.close(fd)
    encode_maps(maps[:2, :64, :64], SRBFBasis.hammersley(2), lights, tmp, bpp=0.5)
    peak = [0.0]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], _rss_mb())
            time.sleep(0.01)

    threading.Thread(target=sample, daemon=True).start()
    try:
        base = peak[0] = _rss_mb()
        t = time.perf_counter()
        r = encode_maps(maps, SRBFBasis.hammersley(k), lights, tmp, bpp=bpp, sampling={"grid": _GRID})
        enc, enc_peak = time.perf_counter() - t, peak[0]
        del maps
        base_dec = peak[0] = _rss_mb()
        t = time.perf_counter()
        d = decode(tmp)
        dec, dec_peak = time.perf_counter() - t, peak[0]
        del d
    finally:
        stop.set()
        os.unlink(tmp)
    mb = k * size * size * 3 * 4 / 2**20
    return {"size": size, "k": k, "maps_mb": mb, "file_bytes": r.file_bytes, "seconds_encode": enc, "seconds_decode": dec,
            "rss_before_encode_mb": base, "peak_rss_encode_mb": enc_peak, "rss_before_decode_mb": base_dec, "peak_rss_decode_mb": dec_peak,
            "encode_peak_over_maps": enc_peak / mb, "walks_per_plane": r.rate_control.get("walks_per_plane")}


def scaling(sizes, k: int = 25, bpp: float = 0.05) -> list:
    """:func:`_scaling_worker` for each size in a fresh interpreter."""
    out = []
    for s in sizes:
        p = subprocess.run([sys.executable, "-m", "srbf.bench.codec", str(int(s)), str(int(k)), repr(float(bpp))],
                           capture_output=True, text=True, timeout=3600)
        if p.returncode != 0:
            raise RuntimeError(f"scaling run at {s}x{s} failed: {p.stderr.strip().splitlines()[-1:]}")
        out.append(json.loads(p.stdout.strip().splitlines()[-1]))
    return out


def bench_codec(path=None, bpp: float = 0.05, sizes=None, repeats: int = 3) -> dict:
    """The synthetic comparison, a real file's (``path``) and the scaling table (``sizes``)."""
    res = {"synthetic": compare(synthetic_maps(25, 512, 512), SRBFBasis.hammersley(25), grid_directions(30, 40)[0], bpp,
                                sampling={"grid": _GRID}, repeats=repeats)}
    res["synthetic"]["source"] = "synthetic 25 maps, 512x512, 1200 lights"
    if path and os.path.isdir(path):  # a dataset: its SRBF k = 25 maps, fitted first (not timed)
        ds = read_dataset(path)
        f = fit(ds, k=25)
        res["file"] = compare(f.maps, f.basis, ds.directions, bpp, sampling=ds.sampling or None, repeats=repeats)
        res["file"]["source"] = f"{os.path.abspath(path)} (SRBF k = 25, constrained fit)"
    elif path:  # a file: its maps decoded (their coefficients then sit on its quantizer's lattice)
        h = read_header(path).header
        d = decode(path)
        fb = os.path.getsize(path)
        file_bpp = fb * 8 / (len(d.directions) * d.maps.shape[1] * d.maps.shape[2])
        res["file"] = compare(d.maps, d.basis, d.directions, float(h["codec"].get("target_bpp", file_bpp)), repeats=repeats)
        res["file"]["source"] = f"{os.path.abspath(path)} (decoded maps, re-coded)"
    if sizes:
        res["scaling"] = scaling(sizes, 25, bpp)
    return res


def print_codec(res) -> None:
    cols = ["codec", "bytes", "seconds_encode", "seconds_decode", "encode_mb_s", "decode_mb_s", "snr_db"]
    fmt = {"seconds_encode": "{:.2f}", "seconds_decode": "{:.2f}", "encode_mb_s": "{:.1f}", "decode_mb_s": "{:.1f}", "snr_db": "{:.2f}"}
    for key in ("synthetic", "file"):
        if key not in res:
            continue
        r = res[key]
        print(f"{r['source']}: {r['k']} maps of {r['width']}x{r['height']}x3 ({r['maps_mb']:.0f} MB as float32) at {r['bpp']:g} bpp "
              f"of {r['n_lights']} lights ({r['target_bytes']:.0f} bytes), {r['threads']} threads:")
        print(table(r["rows"], cols, fmt))
        print(f"encode / OpenJPEG {r['encode_vs_openjpeg']:.2f}x, decode / OpenJPEG {r['decode_vs_openjpeg']:.2f}x; one map alone "
              f"{r['seconds_decode_one_map']:.3f} s; {r['walks_per_plane']:.1f} walks per plane, {r['rounds']} round(s); "
              f"1 thread: encode {r['seconds_encode_1_thread']:.2f} s, same bytes: {r['same_bytes_1_thread']}\n")
    if "scaling" in res:
        print("scaling (25 synthetic maps, 0.05 bpp of 1200 lights, each size in a fresh process; RSS in MB):")
        print(table(res["scaling"], ["size", "maps_mb", "file_bytes", "seconds_encode", "seconds_decode", "peak_rss_encode_mb",
                                     "encode_peak_over_maps", "peak_rss_decode_mb"],
                    {"maps_mb": "{:.0f}", "seconds_encode": "{:.2f}", "seconds_decode": "{:.2f}", "peak_rss_encode_mb": "{:.0f}",
                     "encode_peak_over_maps": "{:.2f}", "peak_rss_decode_mb": "{:.0f}"}))


if __name__ == "__main__":  # one scaling run: python -m srbf.bench.codec SIZE K BPP
    print(json.dumps(_scaling_worker(int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]))))
