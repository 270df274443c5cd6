"""``srbf bench decode``: time decoding all maps and one map alone, and (on synthetic maps)
encoding to a rate in one process and in the default number of processes."""
from __future__ import annotations

import os
import tempfile
import time

import numpy as np
import scipy.ndimage as ndi

from .._threads import plane_threads
from ..bases import SRBFBasis
from ..codec import decode, encode_maps, read_header
from ..sphere import grid_directions
from .report import table

__all__ = ["smooth_maps", "bench_decode", "print_decode"]


def smooth_maps(k, H, W, seed=0):
    """Relighting-map-like fields: smooth random fields with a few sharp edges."""
    rng = np.random.default_rng(seed)
    base = ndi.gaussian_filter(rng.normal(size=(k, H // 8 + 2, W // 8 + 2, 3)), (0, 1.0, 1.0, 0))
    maps = ndi.zoom(base, (1, 8, 8, 1), order=3)[:, :H, :W].astype(np.float32)
    yy, xx = np.mgrid[0:H, 0:W]
    edge = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2 < (H / 3) ** 2).astype(np.float32)
    maps += 0.3 * edge[None, :, :, None] * rng.normal(size=(k, 1, 1, 3)).astype(np.float32)
    return maps * 0.2


def openjpeg_same_size(maps, total_bytes: int) -> dict:
    """OpenJPEG (through Pillow) coding the same maps ``(k, H, W, 3)`` as 16-bit planes, one
    JPEG 2000 codestream per (map, channel), irreversible 9/7, rate-controlled so that all
    of them together take ``total_bytes``: encode and decode seconds, bytes, and the maps'
    SNR (dB, the maps' energy over the error's) after the round trip."""
    import io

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


def _snr(ref, test) -> float:
    ref, test = np.asarray(ref, np.float64), np.asarray(test, np.float64)
    return float(10 * np.log10(np.sum(ref**2) / max(np.sum((test - ref) ** 2), 1e-300)))


def _timed(fn, repeats):
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def bench_decode(path=None, bpp: float = 0.05, repeats: int = 5) -> dict:
    """Decode timings of ``path``, or of 25 synthetic 512×512 maps coded at ``bpp`` (with
    the encode timings, in one process and shared out, and whether their bytes agree)."""
    enc = {}
    tmp = None
    if not path:
        W, H, k = 512, 512, 25
        maps = smooth_maps(k, H, W)
        lights = grid_directions(30, 40)[0]
        kw = dict(bpp=bpp, sampling={"grid": {"n_theta": 30, "n_phi": 40, "hemisphere": "upper"}})
        fd, tmp = tempfile.mkstemp(suffix=".srbf")
        os.close(fd)
        # the rate search in one process, then shared out as `srbf encode` does (same bytes)
        t = time.perf_counter()
        encode_maps(maps, SRBFBasis.hammersley(k), lights, tmp, workers=1, **kw)
        enc1_s = time.perf_counter() - t
        with open(tmp, "rb") as f:
            serial_bytes = f.read()
        t = time.perf_counter()
        encode_maps(maps, SRBFBasis.hammersley(k), lights, tmp, **kw)
        enc_s = time.perf_counter() - t
        with open(tmp, "rb") as f:
            same = f.read() == serial_bytes
        enc = {"seconds_encode": enc_s, "encode_processes": plane_threads(3 * k, 3 * k * H * W), "seconds_encode_1_process": enc1_s,
               "encode_same_bytes": same, "bpp": bpp, "snr_db": _snr(maps.transpose(0, 3, 1, 2), decode(tmp).maps.transpose(0, 3, 1, 2)),
               "openjpeg": openjpeg_same_size(maps, len(serial_bytes))}
        path = tmp
    try:
        h = read_header(path).header
        runs = _timed(lambda: decode(path), repeats)
        one = _timed(lambda: decode(path, indices=[h["k"] // 2]), repeats)
        res = {"file": path if not tmp else f"(synthetic 25 maps, 512x512, {bpp} bpp of 1200 lights)", "k": h["k"], "width": h["width"],
               "height": h["height"], "file_bytes": os.path.getsize(path), "codec": h["codec"]["name"], "threads": os.cpu_count(),
               "seconds_all_maps_median": float(np.median(runs)), "seconds_all_maps_min": float(np.min(runs)),
               "seconds_one_map_median": float(np.median(one)), **enc}
    finally:
        if tmp:
            os.unlink(tmp)
    return res


def print_decode(res) -> None:
    print(f"decode {res['k']} maps of {res['width']}x{res['height']}x3 ({res['codec']}, {res['file_bytes']} bytes), {res['threads']} threads:")
    cols = ["seconds_all_maps_median", "seconds_all_maps_min", "seconds_one_map_median"]
    print(table([res], cols, {c: "{:.3f}" for c in cols}))
    if "seconds_encode" in res:
        print(f"encode to {res['bpp']} bpp (rate control): {res['seconds_encode_1_process']:.2f} s in 1 process, "
              f"{res['seconds_encode']:.2f} s in {res['encode_processes']}; same bytes: {res['encode_same_bytes']}")
        oj = res["openjpeg"]
        mb = res["k"] * res["width"] * res["height"] * 3 * 4 / 2**20
        rows = [{"codec": "srbf wavelet-v1", "bytes": res["file_bytes"], "seconds_encode": res["seconds_encode"],
                 "seconds_decode": res["seconds_all_maps_median"], "snr_db": res["snr_db"]},
                {"codec": "OpenJPEG (Pillow), 16-bit planes", "bytes": oj["bytes"], "seconds_encode": oj["seconds_encode"],
                 "seconds_decode": oj["seconds_decode"], "snr_db": oj["snr_db"]}]
        for r in rows:
            r["encode_mb_s"], r["decode_mb_s"] = mb / r["seconds_encode"], mb / r["seconds_decode"]
        print(f"\nthe same maps ({mb:.0f} MB as float32) at the same total size, in the same run:")
        print(table(rows, ["codec", "bytes", "seconds_encode", "seconds_decode", "encode_mb_s", "decode_mb_s", "snr_db"],
                    {"seconds_encode": "{:.2f}", "seconds_decode": "{:.2f}", "encode_mb_s": "{:.1f}", "decode_mb_s": "{:.1f}", "snr_db": "{:.2f}"}))
