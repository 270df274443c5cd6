"""``srbf bench codec``: speed, size and quality of the map codec — bitstream versions 1 and
2 — next to the image codecs a user would code the same maps with instead, all at the
same total size in the same run:

* OpenJPEG (Pillow), 16-bit planes, irreversible 9/7, rate-controlled;
* JPEG XL (imagecodecs/libjxl) on float32 planes, its distance searched to the size;
* OpenEXR's lossy DWAB (the OpenEXR binding), the maps as layers of one float file, its
  compression level searched to the size.  (OpenEXR's HTJ2K is lossless in 3.4/3.5, so it
  cannot be brought to these sizes and is left out.)

Each row: bytes, encode and decode seconds, the maps' SNR, and what matters for
relighting — the images relit from the decoded maps at lights the maps were not fitted
to: against the real held-out images of a dataset (PSNR/SSIM as docs/design.md §2) and, always,
against the same images relit from the uncoded maps (relit SNR).

* the synthetic case: 25 maps of 512×512×3 at 0.05 bpp of 1200 lights (relit SNR at 256
  Hammersley lights);
* real maps: ``srbf bench codec DATASET`` fits SRBF maps (``--k``, default 25) without
  every 8th light and codes them at ``--bpp``; ``srbf bench codec FILE.srbf`` re-codes a
  file's decoded maps at its rate (the coefficients then sit on the old quantizer's lattice);
* ``--sizes 512 1024 2048``: encode and decode time and peak resident memory of 25
  synthetic maps at each size with bitstreams v2 and v1, each in a fresh process (so its
  peak is its own).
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
from ..codec import decode, encode_maps, read_header
from ..evaluation import reconstruct
from ..io.dataset import read_dataset
from ..metrics import PSNRAccumulator
from ..model.bases import SRBFBasis
from ..model.fitting import fit
from ..model.sphere import grid_directions, hammersley
from .report import table

__all__ = ["synthetic_maps", "openjpeg_same_size", "jpegxl_same_size", "dwab_same_size", "compare", "scaling", "bench_codec",
           "print_codec"]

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


def _planes(maps):
    """``(3k, H, W)`` float64 planes, their minima and spans (the float codecs' [0, 1] range;
    8 bytes of side information per plane, counted in their sizes)."""
    k, H, W, _ = maps.shape
    planes = np.ascontiguousarray(maps.transpose(0, 3, 1, 2).reshape(-1, H, W), np.float64)
    lo = planes.min(axis=(1, 2))
    span = np.maximum(planes.max(axis=(1, 2)) - lo, 1e-30)
    return planes, lo, span


def _to_maps(planes, k, H, W):
    return np.ascontiguousarray(planes.reshape(k, 3, H, W).transpose(0, 2, 3, 1), np.float32)


def openjpeg_same_size(maps, total_bytes: int) -> dict:
    """OpenJPEG (through Pillow) coding the same maps ``(k, H, W, 3)`` as 16-bit planes, one
    JPEG 2000 codestream per (map, channel), irreversible 9/7, rate-controlled so that all
    of them together take ``total_bytes``: encode and decode seconds, bytes, and the
    decoded maps."""
    from PIL import Image

    k, H, W, _ = maps.shape
    planes, lo, span = _planes(maps)
    q = np.round((planes - lo[:, None, None]) / span[:, None, None] * 65535).astype(np.uint16)
    ratio = q.size * 2 / float(max(total_bytes - 8 * len(q), 1))  # compression ratio against the raw 16-bit planes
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
    return {"bytes": sum(map(len, blobs)) + 8 * len(q), "seconds_encode": enc, "seconds_decode": dec, "maps": _to_maps(rec, k, H, W)}


def _search_size(code_at, total_bytes, lo, hi, increasing: bool, iters: int = 14):
    """The parameter in ``[lo, hi]`` (log scale) whose ``code_at(p)`` bytes come nearest to
    ``total_bytes`` from below (bytes fall as p grows unless ``increasing``)."""
    best = None
    a, b = np.log(lo), np.log(hi)
    for _ in range(iters):
        m = 0.5 * (a + b)
        n, out = code_at(float(np.exp(m)))
        if n <= total_bytes and (best is None or n > best[0]):
            best = (n, float(np.exp(m)), out)
        if (n > total_bytes) != increasing:
            a = m
        else:
            b = m
    if best is None:  # even the coarsest setting is too big: report it as it is
        n, out = code_at(float(np.exp(b if not increasing else a)))
        best = (n, float(np.exp(b if not increasing else a)), out)
    return best


def jpegxl_same_size(maps, total_bytes: int) -> dict:
    """libjxl (imagecodecs) on float32 planes (each scaled to [0, 1], as libjxl's float
    input wants), one codestream per (map, channel), the Butteraugli distance searched so
    that all of them together take at most ``total_bytes``."""
    import imagecodecs

    k, H, W, _ = maps.shape
    planes, lo, span = _planes(maps)
    unit = ((planes - lo[:, None, None]) / span[:, None, None]).astype(np.float32)

    def code_at(dist):
        blobs = [imagecodecs.jpegxl_encode(p, distance=dist, effort=7) for p in unit]
        return sum(map(len, blobs)) + 8 * len(unit), blobs

    n, dist, _ = _search_size(code_at, total_bytes, 0.05, 25.0, increasing=False)
    t = time.perf_counter()
    n, blobs = code_at(dist)
    enc = time.perf_counter() - t
    t = time.perf_counter()
    rec = np.stack([imagecodecs.jpegxl_decode(b) for b in blobs]).astype(np.float64)
    dec = time.perf_counter() - t
    rec = lo[:, None, None] + rec * span[:, None, None]
    return {"bytes": n, "seconds_encode": enc, "seconds_decode": dec, "maps": _to_maps(rec, k, H, W), "param": {"distance": dist}}


def dwab_same_size(maps, total_bytes: int) -> dict:
    """OpenEXR's lossy DWAB: the k maps as layers ``mNNN.R/G/B`` (float32) of one scanline
    EXR, the DWA compression level searched so that the file takes at most ``total_bytes``."""
    import OpenEXR

    k, H, W, _ = maps.shape
    chans = {f"m{i:03d}.{c}": np.ascontiguousarray(maps[i, :, :, j], np.float32) for i in range(k) for j, c in enumerate("RGB")}
    td = tempfile.mkdtemp()
    path = os.path.join(td, "maps.exr")

    def code_at(level):
        hdr = {"compression": OpenEXR.DWAB_COMPRESSION, "type": OpenEXR.scanlineimage, "dwaCompressionLevel": float(level)}
        OpenEXR.File(hdr, chans).write(path)
        return os.path.getsize(path), None

    try:
        n, level, _ = _search_size(code_at, total_bytes, 1.0, 1e6, increasing=False, iters=20)
        t = time.perf_counter()
        n, _ = code_at(level)
        enc = time.perf_counter() - t
        t = time.perf_counter()
        f = OpenEXR.File(path, separate_channels=True)
        ch = f.channels()
        rec = np.stack([np.stack([ch[f"m{i:03d}.{c}"].pixels for c in "RGB"], -1) for i in range(k)]).astype(np.float32)
        dec = time.perf_counter() - t
    finally:
        if os.path.exists(path):
            os.unlink(path)
        os.rmdir(td)
    return {"bytes": n, "seconds_encode": enc, "seconds_decode": dec, "maps": rec, "param": {"dwa_level": level}}


def _median_time(fn, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def _relit_scores(maps, dec_maps, basis, novel, held):
    """Relit SNR of ``dec_maps`` against ``maps`` at the ``novel`` directions, and with
    ``held = (directions, images)`` the held-out PSNR/SSIM against those images."""
    out = {"relit_snr_db": _snr(reconstruct(maps, novel, basis), reconstruct(dec_maps, novel, basis))}
    if held is not None:
        acc = PSNRAccumulator(with_ssim=True)
        dirs, imgs = held
        for b0 in range(0, len(dirs), 32):
            for j, im in enumerate(reconstruct(dec_maps, dirs[b0 : b0 + 32], basis)):
                acc.add(imgs[b0 + j], im)
        out.update(held_out_psnr_db=acc.psnr(), held_out_ssim=acc.ssim())
    return out


def compare(maps, basis, lights, bpp, sampling=None, repeats: int = 3, held=None, others: bool = True) -> dict:
    """Our encode (version 2 to ``bpp``, and version 1 at the same target) and decode of
    ``maps``; OpenJPEG, JPEG XL and DWAB at version 2's total size; each row's relit
    quality (see the module)."""
    fd, tmp = tempfile.mkstemp(suffix=".srbf")
    os.close(fd)
    k, H, W, _ = maps.shape
    novel = hammersley(256, "upper", basis.frame)[0]
    rows = []
    mb = maps.nbytes / 2**20
    try:
        for alloc in ("equal", "rd"):  # load the compiled code first
            encode_maps(maps[:2, :64, :64], SRBFBasis.hammersley(2), lights, tmp, bpp=0.5, allocation=alloc)
        for alloc, name in (("rd", "srbf bitstream v2 (rd)"), ("equal", "srbf bitstream v1 (equal)")):
            t = time.perf_counter()
            r = encode_maps(maps, basis, lights, tmp, bpp=bpp, sampling=sampling, allocation=alloc)
            enc = time.perf_counter() - t
            one_thread = encode_maps(maps, basis, lights, tmp + ".1", bpp=bpp, sampling=sampling, workers=1, allocation=alloc)
            same = open(tmp, "rb").read() == open(tmp + ".1", "rb").read()
            dec = _median_time(lambda: decode(tmp), repeats)
            one = _median_time(lambda: decode(tmp, indices=[k // 2]), repeats)
            dm = decode(tmp).maps
            rows.append({"codec": name, "bytes": r.file_bytes, "seconds_encode": enc, "seconds_decode": dec, "snr_db": _snr(maps, dm),
                         **_relit_scores(maps, dm, basis, novel, held), "seconds_encode_1_thread": one_thread.seconds_code,
                         "same_bytes_1_thread": same, "seconds_decode_one_map": one,
                         "walks_per_plane": r.rate_control.get("walks_per_plane"), "rounds": len(r.rate_control.get("rounds", []))})
            if alloc == "rd":
                size = r.file_bytes
    finally:
        for p in (tmp, tmp + ".1"):
            if os.path.exists(p):
                os.unlink(p)
    for name, fn in (("OpenJPEG (Pillow), 16-bit planes", openjpeg_same_size), ("JPEG XL (libjxl), float32 planes", jpegxl_same_size),
                     ("OpenEXR DWAB, float32 layers", dwab_same_size)) if others else ():
        try:
            o = fn(maps, size)
        except ImportError as e:
            rows.append({"codec": name, "error": f"not installed ({e})"})
            continue
        dm = o.pop("maps")
        rows.append({"codec": name, **o, "snr_db": _snr(maps, dm), **_relit_scores(maps, dm, basis, novel, held)})
    for row in rows:
        if "seconds_encode" in row:
            row["encode_mb_s"], row["decode_mb_s"] = mb / row["seconds_encode"], mb / row["seconds_decode"]
    return {"k": k, "width": W, "height": H, "n_lights": len(lights), "bpp": bpp, "target_bytes": bpp * len(lights) * W * H / 8,
            "maps_mb": mb, "threads": plane_threads(3 * k, 3 * k * H * W), "rows": rows, "held_out": held is not None,
            "n_held_out": 0 if held is None else len(held[0])}


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _scaling_worker(size: int, k: int, bpp: float, allocation: str = "rd") -> dict:
    """One size, in this process: maps made, then encode and decode with the peak RSS of each
    (``allocation`` "rd": bitstream v2, "equal": v1)."""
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
        r = encode_maps(maps, SRBFBasis.hammersley(k), lights, tmp, bpp=bpp, sampling={"grid": _GRID}, allocation=allocation)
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
    return {"size": size, "bitstream": 2 if allocation == "rd" else 1, "k": k, "maps_mb": mb, "file_bytes": r.file_bytes, "seconds_encode": enc, "seconds_decode": dec,
            "rss_before_encode_mb": base, "peak_rss_encode_mb": enc_peak, "rss_before_decode_mb": base_dec, "peak_rss_decode_mb": dec_peak,
            "encode_peak_over_maps": enc_peak / mb, "walks_per_plane": r.rate_control.get("walks_per_plane")}


def scaling(sizes, k: int = 25, bpp: float = 0.05, allocations=("rd", "equal")) -> list:
    """:func:`_scaling_worker` for each size and allocation (v2, then v1) in a fresh interpreter."""
    out = []
    for s, a in ((s, a) for s in sizes for a in allocations):
        p = subprocess.run([sys.executable, "-m", "srbf.bench.codec", str(int(s)), str(int(k)), repr(float(bpp)), a],
                           capture_output=True, text=True, timeout=3600)
        if p.returncode != 0:
            raise RuntimeError(f"scaling run at {s}x{s} failed: {p.stderr.strip().splitlines()[-1:]}")
        out.append(json.loads(p.stdout.strip().splitlines()[-1]))
    return out


def bench_codec(path=None, bpp: float = 0.05, sizes=None, repeats: int = 3, k: int = 25, hold_out: int = 8, others: bool = True) -> dict:
    """The synthetic comparison, a dataset's or a file's (``path``) and the scaling table (``sizes``)."""
    res = {"synthetic": compare(synthetic_maps(25, 512, 512), SRBFBasis.hammersley(25), grid_directions(30, 40)[0], bpp,
                                sampling={"grid": _GRID}, repeats=repeats, others=others)}
    res["synthetic"]["source"] = "synthetic 25 maps, 512x512, 1200 lights"
    if path and os.path.isdir(path):  # a dataset: its SRBF maps fitted without every hold_out-th light (not timed)
        ds = read_dataset(path)
        kept, held = ds.held_out_split(hold_out)
        sub = ds.subset(kept)
        f = fit(sub, k=k)
        res["file"] = compare(f.maps, f.basis, sub.directions, bpp, repeats=repeats, held=(ds.directions[held], ds.load_images(held)),
                              others=others)
        res["file"]["source"] = f"{os.path.abspath(path)} (SRBF k = {k}, constrained fit of {len(kept)} lights, {len(held)} held out)"
    elif path:  # a file: its maps decoded (their coefficients then sit on its quantizer's lattice)
        h = read_header(path).header
        d = decode(path)
        fb = os.path.getsize(path)
        file_bpp = fb * 8 / (len(d.directions) * d.maps.shape[1] * d.maps.shape[2])
        res["file"] = compare(d.maps, d.basis, d.directions, float(h["codec"].get("target_bpp", file_bpp)), repeats=repeats, others=others)
        res["file"]["source"] = f"{os.path.abspath(path)} (decoded maps, re-coded)"
    if sizes:
        res["scaling"] = scaling(sizes, 25, bpp)
    return res


def print_codec(res) -> None:
    cols = ["codec", "bytes", "seconds_encode", "seconds_decode", "snr_db", "relit_snr_db", "held_out_psnr_db", "held_out_ssim"]
    fmt = {"seconds_encode": "{:.2f}", "seconds_decode": "{:.2f}", "snr_db": "{:.2f}", "relit_snr_db": "{:.2f}",
           "held_out_psnr_db": "{:.2f}", "held_out_ssim": "{:.4f}"}
    for key in ("synthetic", "file"):
        if key not in res:
            continue
        r = res[key]
        print(f"{r['source']}: {r['k']} maps of {r['width']}x{r['height']}x3 ({r['maps_mb']:.0f} MB as float32) at {r['bpp']:g} bpp "
              f"of {r['n_lights']} lights ({r['target_bytes']:.0f} bytes), {r['threads']} threads; relit SNR at 256 novel lights "
              f"against the uncoded maps" + (f", held-out PSNR/SSIM at {r['n_held_out']} lights" if r["held_out"] else "") + ":")
        print(table(r["rows"], cols, fmt))
        for row in r["rows"]:
            if "error" in row:
                print(f"  {row['codec']}: {row['error']}")
            elif "walks_per_plane" in row:
                print(f"  {row['codec']}: one map alone {row['seconds_decode_one_map']:.3f} s; {row['walks_per_plane']:.1f} walks per plane, "
                      f"{row['rounds']} round(s); 1 thread: encode {row['seconds_encode_1_thread']:.2f} s, same bytes: {row['same_bytes_1_thread']}")
            elif "param" in row:
                print(f"  {row['codec']}: " + ", ".join(f"{a} {b:.4g}" for a, b in row["param"].items()))
        print()
    if "scaling" in res:
        print("scaling (25 synthetic maps, 0.05 bpp of 1200 lights, each size and bitstream in a fresh process; RSS in MB):")
        print(table(res["scaling"], ["size", "bitstream", "maps_mb", "file_bytes", "seconds_encode", "seconds_decode", "peak_rss_encode_mb",
                                     "encode_peak_over_maps", "peak_rss_decode_mb"],
                    {"maps_mb": "{:.0f}", "seconds_encode": "{:.2f}", "seconds_decode": "{:.2f}", "peak_rss_encode_mb": "{:.0f}",
                     "encode_peak_over_maps": "{:.2f}", "peak_rss_decode_mb": "{:.0f}"}))


if __name__ == "__main__":  # one scaling run: python -m srbf.bench.codec SIZE K BPP [rd|equal]
    print(json.dumps(_scaling_worker(int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), *sys.argv[4:5])))
