"""Baseline codecs for the rate–distortion comparison (paper §8.3, Figure 21).

Every method codes exactly the dataset's reference images and is measured the same
way: the bytes of the real files it wrote, bit rate per DESIGN §2
(bytes × 8 / (images × pixels)), PSNR in the linear domain, both images clamped to
[0, 1] (DESIGN §2), over all images.

* ``jpeg`` — libjpeg through Pillow, one file per reference image, 8-bit sRGB
  (4:2:0, optimized Huffman tables), quality swept.
* ``jpeg2000`` — OpenJPEG through Pillow, one file per image, irreversible 9/7,
  8-bit sRGB, rate-controlled (``quality_mode='rates'``) at each target.
* ``mpeg2`` / ``h264`` / ``hevc`` — ffmpeg's mpeg2video, libx264 and libx265 through
  PyAV, raw elementary streams, 8-bit sRGB in 4:2:0, frames in the paper's order
  (groups of equal θ ordered by φ, groups ordered by θ); quantizer (MPEG-2) or CRF
  (x264/x265, preset medium) swept.
* ``srbf`` / ``sh`` / ``pca`` — our first level (SRBF and SH with the constrained fit: unconstrained
  SH weights on hemisphere-only data are huge and code badly) + our second-level coder at each target.

8-bit sRGB is the usual input of these codecs; since the headline PSNR clamps at 1,
nothing the clamp keeps is lost by it (the quantization to 8 bits itself costs about
0.004 in linear value at the top of the range and is part of each codec's error).
"""
from __future__ import annotations

import math
import os
import sys
import tempfile
import time

import numpy as np

from ._errors import SrbfError
from .bench import _table
from .metrics import PSNRAccumulator, bits_per_pixel

__all__ = ["METHODS", "run_method", "figure21", "print_figure21", "srgb_encode", "srgb_decode", "paper_order"]

METHODS = ("srbf", "sh", "pca", "jpeg", "jpeg2000", "mpeg2", "h264", "hevc")
DEFAULT_BPPS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3)


def srgb_encode(lin) -> np.ndarray:
    """Linear float → 8-bit sRGB (clamped)."""
    x = np.clip(np.asarray(lin, np.float64), 0, 1)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


_LUT = None


def srgb_decode(u8) -> np.ndarray:
    """8-bit sRGB → linear float32 (exact table)."""
    global _LUT
    if _LUT is None:
        s = np.arange(256) / 255.0
        _LUT = np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4).astype(np.float32)
    return _LUT[np.asarray(u8)]


def paper_order(ds) -> np.ndarray:
    """Frame order for video codecs: by θ group, then φ (paper §8.3)."""
    th, ph = ds.frame.to_angles(ds.directions)
    return np.lexsort((ph, np.round(th, 6)))


def _pad_to(a, H2, W2):
    H, W = a.shape[:2]
    return np.pad(a, ((0, H2 - H), (0, W2 - W), (0, 0)), mode="edge")


def _video_size(method, H, W):
    """Frame size for a codec: even (4:2:0); x265 also needs at least one 64x64 CTU (it
    corrupts memory on smaller frames), so small images are edge-padded (the padding
    is coded too and counted in the file size)."""
    m = 64 if method == "hevc" else 2
    return max(m, H + H % 2), max(m, W + W % 2)


def _jpeg(ds, imgs, quality, td):
    from PIL import Image

    total = 0
    acc = PSNRAccumulator()
    for i in range(len(imgs)):
        p = os.path.join(td, f"{i:04d}.jpg")
        Image.fromarray(srgb_encode(imgs[i])).save(p, format="JPEG", quality=int(quality), optimize=True, subsampling=2)
        total += os.path.getsize(p)
        acc.add(srgb_decode(np.asarray(Image.open(p).convert("RGB"))), imgs[i])
    return total, acc


def _jpeg2000(ds, imgs, bpp, td):
    from PIL import Image

    total = 0
    acc = PSNRAccumulator()
    H, W = imgs.shape[1:3]
    ratio = 24.0 / bpp  # 24-bit RGB input
    for i in range(len(imgs)):
        p = os.path.join(td, f"{i:04d}.j2k")
        Image.fromarray(srgb_encode(imgs[i])).save(p, format="JPEG2000", quality_mode="rates", quality_layers=[ratio],
                                                   irreversible=True, no_jp2=True)
        total += os.path.getsize(p)
        acc.add(srgb_decode(np.asarray(Image.open(p).convert("RGB"))), imgs[i])
    return total, acc


_VIDEO = {"mpeg2": ("mpeg2video", "mpeg2video"), "h264": ("libx264", "h264"), "hevc": ("libx265", "hevc")}


def _video(ds, imgs, method, q, td):
    import av

    codec, fmt = _VIDEO[method]
    order = paper_order(ds)
    p = os.path.join(td, f"stream.{fmt}")
    out = av.open(p, "w", format=fmt)
    if method == "mpeg2":
        opts = {"qmin": str(q), "qmax": str(q), "g": "12", "bf": "2"}
    elif method == "h264":
        opts = {"crf": str(q), "preset": "medium"}
    else:
        opts = {"crf": str(q), "preset": "medium", "x265-params": "log-level=error"}
    st = out.add_stream(codec, rate=25, options=opts)
    H, W = imgs.shape[1:3]
    H2, W2 = _video_size(method, H, W)
    st.width, st.height = W2, H2
    st.pix_fmt = "yuv420p"
    for i in order:
        fr = av.VideoFrame.from_ndarray(_pad_to(srgb_encode(imgs[i]), H2, W2), format="rgb24")
        for pk in st.encode(fr):
            out.mux(pk)
    for pk in st.encode():
        out.mux(pk)
    out.close()
    size = os.path.getsize(p)
    acc = PSNRAccumulator()
    inp = av.open(p)
    n = 0
    for j, fr in enumerate(inp.decode(video=0)):
        a = fr.to_ndarray(format="rgb24")[:H, :W]
        acc.add(srgb_decode(a), imgs[order[j]])
        n += 1
    inp.close()
    if n != len(imgs):
        raise SrbfError(f"{method}: decoded {n} frames of {len(imgs)}")
    return size, acc


def _ours(ds, imgs, basis, bpp, td, fitted):
    from .codec import decode, encode
    from .evaluation import reconstruct

    p = os.path.join(td, f"{basis}.srbf")
    encode(ds, p, bpp=bpp, fitted=fitted)
    dec = decode(p)
    acc = PSNRAccumulator()
    for b0, rec in reconstruct(dec, ds.directions):
        for j in range(len(rec)):
            acc.add(rec[j], imgs[b0 + j])
    return os.path.getsize(p), acc


_SWEEPS = {
    "jpeg": (1, 3, 5, 8, 12, 20, 35, 50, 70, 90),
    "mpeg2": (31, 24, 18, 12, 8, 5, 3, 2),
    "h264": (51, 46, 42, 38, 34, 30, 26, 22, 18, 14),
    "hevc": (51, 46, 42, 38, 34, 30, 26, 22, 18, 14),
}
# if a sweep ends below the highest target rate (very compressible data), it goes on with these
_EXTEND = {"jpeg": (95, 98, 100), "mpeg2": (1,), "h264": (10, 6, 3, 1), "hevc": (10, 6, 3, 1)}


def run_method(ds, imgs, method, bpps=DEFAULT_BPPS, k=25, fits=None, progress=None) -> list:
    """Points ``[{bpp, psnr_db, psnr_hdr_db, file_bytes, param}]`` of one method."""
    M, H, W = imgs.shape[:3]
    rows = []
    with tempfile.TemporaryDirectory() as td:
        if method in ("srbf", "sh", "pca", "jpeg2000"):
            params = list(bpps)
        else:
            params = list(_SWEEPS[method])
        extra = list(_EXTEND.get(method, ()))
        i = 0
        while i < len(params):
            q = params[i]
            i += 1
            t = time.perf_counter()
            try:
                if method in ("srbf", "sh", "pca"):
                    size, acc = _ours(ds, imgs, method, q, td, fits[method])
                elif method == "jpeg":
                    size, acc = _jpeg(ds, imgs, q, td)
                elif method == "jpeg2000":
                    size, acc = _jpeg2000(ds, imgs, q, td)
                else:
                    size, acc = _video(ds, imgs, method, q, td)
            except SrbfError as e:
                rows.append({"param": q, "error": str(e)})
                continue
            rows.append({"param": q, "bpp": bits_per_pixel(size, M, W, H), "psnr_db": acc.psnr(), "psnr_hdr_db": acc.psnr_hdr(),
                         "file_bytes": int(size), "seconds": time.perf_counter() - t})
            if progress:
                progress(1)
            if i == len(params) and extra and max(r.get("bpp", 0.0) for r in rows) < max(bpps):
                params.append(extra.pop(0))
    return rows


def _interp(points, bpp):
    pts = sorted((p["bpp"], p["psnr_db"]) for p in points if "bpp" in p)
    if len(pts) < 1:
        return None
    xs = np.log([p[0] for p in pts])
    ys = np.array([p[1] for p in pts])
    x = math.log(bpp)
    tol = math.log(1.03)  # rate control lands within 3 % of a target: such a point counts as at the target
    if x < xs[0] - tol or x > xs[-1] + tol:
        return None  # never extrapolate further
    x = min(max(x, xs[0]), xs[-1])
    return float(np.interp(x, xs, ys))


OURS = ("srbf", "sh", "pca")


def _k_for(basis, k, n_lights):
    return min(k, n_lights) if basis == "pca" else (int(round(k**0.5)) ** 2 if basis == "sh" else k)


def figure21(ds, bpps=None, k=25, plot=None, methods=None, progress=True) -> dict:
    """All methods on one dataset: the rate sweeps and PSNR interpolated at matched rates.

    ``k`` may be a list: SRBF, SH and PCA are then swept at every k (each point carries its
    ``k``), and the matched table takes, at each rate, the best k for that rate (``matched_k``
    says which) — the operating curve of a user who picks k for the rate."""
    from tqdm import tqdm

    from .fit import fit

    bpps = tuple(bpps) if bpps else DEFAULT_BPPS
    ks = [int(k)] if np.isscalar(k) else [int(x) for x in k]
    if not ks or min(ks) < 1:
        raise SrbfError("k must be at least 1")
    methods = list(methods) if methods else list(METHODS)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise SrbfError(f"unknown method(s) {', '.join(bad)}; choose from {', '.join(METHODS)}")
    imgs = ds.load_images()
    runs = {m: sorted({_k_for(m, kk, ds.n_lights) for kk in ks}) if m in OURS else [None] for m in methods}
    n = sum(len(runs[m]) * len(bpps) if m in ("srbf", "sh", "pca", "jpeg2000") else len(_SWEEPS[m]) for m in methods)
    bar = tqdm(total=n, desc="figure 21", file=sys.stderr, disable=None if progress else True)
    res = {"dataset": str(ds.path), "width": ds.width, "height": ds.height, "n_lights": ds.n_lights,
           "k": ks[0] if len(ks) == 1 else ks, "methods": {}}
    for m in methods:
        pts = []
        for kb in runs[m]:
            fits = {m: fit(ds, basis=m, k=kb, method="constrained")} if m in OURS else None  # SH constrained too: unconstrained SH weights blow up on hemisphere data
            rows = run_method(ds, imgs, m, bpps, kb, fits, progress=bar.update)
            if m in OURS:
                for r in rows:
                    r["k"] = kb
            pts += rows
            del fits
        res["methods"][m] = pts
    bar.close()

    def best(m, b):
        if m not in OURS:
            return _interp(res["methods"][m], b), None
        cand = [(_interp([p for p in res["methods"][m] if p.get("k") == kb], b), kb) for kb in runs[m]]
        cand = [c for c in cand if c[0] is not None]
        return max(cand) if cand else (None, None)

    res["matched"], res["matched_k"] = [], []
    for b in bpps:
        got = {m: best(m, b) for m in methods}
        res["matched"].append({"bpp": b, **{m: got[m][0] for m in methods}})
        res["matched_k"].append({"bpp": b, **{m: got[m][1] for m in methods if m in OURS}})
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4.5))
        for m in methods:
            for kb in runs[m]:
                pts = sorted((p["bpp"], p["psnr_db"]) for p in res["methods"][m] if "bpp" in p and p.get("k") == kb)
                if pts:
                    lab = m if kb is None or len(runs[m]) == 1 else f"{m} k={kb}"
                    ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-" if m in OURS else ".--", label=lab)
        ax.set_xscale("log")
        ax.set_xlim(0.005, 1.0)
        ax.set_xlabel("overall bit rate (bpp, real file sizes)")
        ax.set_ylabel("PSNR (dB, clamped, linear)")
        ax.set_title(f"Figure 21: {os.path.basename(str(ds.path))} ({ds.width}x{ds.height}, {ds.n_lights} lights)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, ncol=2)
        fig.tight_layout()
        fig.savefig(plot, dpi=110)
    return res


def print_figure21(res) -> None:
    methods = list(res["methods"])
    print(f"Figure 21: {res['dataset']} ({res['width']}x{res['height']}, {res['n_lights']} lights), k={res['k']}; "
          "PSNR dB (clamped), interpolated at matched rates ('-': that rate is outside the method's sweep)")
    print(_table(res["matched"], ["bpp"] + methods, {"bpp": "{:g}", **{m: "{:.2f}" for m in methods}}))
    if not np.isscalar(res["k"]) and res.get("matched_k"):
        ours = [m for m in methods if m in OURS]
        print("the k that gave each of those figures (best of k=" + ", ".join(map(str, res["k"])) + " at that rate):")
        print(_table(res["matched_k"], ["bpp"] + ours, {"bpp": "{:g}"}))
