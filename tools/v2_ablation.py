"""What each part of bitstream version 2 is worth, at held-out lights.

    python tools/v2_ablation.py data/ding128 --k 81 --hold-out 8 --bpps 0.03 0.05 0.1

fits SRBF maps once (``--k``, ``--spread``) without every ``--hold-out``-th light, codes
them with bitstream v1 (the paper's rules) and with v2 and its variants — each one
change away from the default — and prints the PSNR / SSIM at the held-out lights (as
``srbf eval`` scores a ``--hold-out`` file) and the file bytes.  Rows marked † are not
valid files (a non-orthonormal colour matrix, or v1's per-map allocation in the v2
frame): their bytes are the payloads plus the header of the default v2 file at that
rate, and they are decoded here with the inverse of what coded them.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import srbf  # noqa: E402
from srbf.codec import V2Options, decode, encode  # noqa: E402
from srbf.codec.coder import decode_planes  # noqa: E402
from srbf.codec.container import read_header  # noqa: E402
from srbf.codec.frame import forward_planes, frame_matrices  # noqa: E402
from srbf.codec.header import basis_from_header, header_directions  # noqa: E402
from srbf.codec.ratecontrol import allocation_shares, code_one_step, code_to_rate  # noqa: E402
from srbf.codec.transform import fwd97, inv97  # noqa: E402
from srbf.codec.wavelet import YUV_MATRIX  # noqa: E402
from srbf.metrics import PSNRAccumulator  # noqa: E402

VARIANTS = [
    ("v1: equal bytes per map, YUV 2:1:1 (the paper's rule; before v2)", {"allocation": "equal"}),
    ("v1: variance allocation", {"allocation": "variance"}),
    ("v2 (default)", {}),
    ("v2, chroma as planes (no luma-direction prediction)", {"options": V2Options(chroma="planes")}),
    ("v2, chroma residuals of the first 4 frame planes only (a fixed split, as relight's ycc)", {"options": V2Options(chroma_maps=4)}),
    ("v2, no chroma residuals (LRGB: one colour per pixel times the luminance maps)", {"options": V2Options(chroma_maps=0)}),
    ("v2, fixed opponent colour instead of the per-file KLT", {"options": V2Options(colour="opponent")}),
    ("v2, the basis's own order instead of the energy order", {"options": V2Options(order="natural")}),
    ("v2, no light frame (identity)", {"options": V2Options(frame="identity")}),
    ("v2, ridge 0.03", {"options": V2Options(ridge=0.03)}),
    ("v2, ridge 0.3", {"options": V2Options(ridge=0.3)}),
]


def _score(ds, held, imgs, maps, basis):
    acc = PSNRAccumulator(with_ssim=True)
    for b0 in range(0, len(held), 32):
        for j, im in enumerate(srbf.reconstruct(maps, ds.directions[held[b0 : b0 + 32]], basis)):
            acc.add(imgs[b0 + j], im)
    return acc.psnr(), acc.ssim()


def _internal(maps, default_file, colour, alloc):
    """The v2 frame (of ``default_file``, chroma as planes) with ``colour`` and ``alloc``
    ('one step' or v1's 'equal' shares and chroma floor): ``(maps back, bytes)``."""
    info = read_header(default_file)
    h = info.header
    R, T, order, _ = frame_matrices(h["codec"], basis_from_header(h["basis"]), header_directions(h))
    k, H, W, _ = maps.shape
    L = h["codec"]["levels"]
    C = np.asarray(colour, np.float64)
    coef = fwd97(forward_planes(maps, R, C, False, order=order), L)
    payload = info.file_bytes - sum(c.length for c in info.chunks)  # the default file's header...
    overhead = payload
    payload = h["codec"]["target_bpp"] * len(header_directions(h)) * W * H / 8 - overhead  # ... and its payload budget
    if alloc == "one step":
        chunks = code_one_step(coef, L, payload, version=2)[0]
    else:
        share = allocation_shares(coef.reshape(k, 3, H, W), (2, 1, 1), k, "equal").reshape(-1)
        chunks = code_to_rate(coef, L, share, payload, chroma_floor=True, overhead=overhead, version=2)[0]
    y = inv97(decode_planes(chunks, H, W, L, version=2), L).astype(np.float64).reshape(k, 3, H, W)
    x = np.einsum("cj,kjhw->khwc", np.linalg.inv(C), y)  # colour back (C⁻¹), then the frame (T = R⁻¹)
    out = np.empty(maps.shape, np.float32)
    out[np.asarray(order)] = np.einsum("mi,ihwc->mhwc", T, x)
    return out, overhead + sum(map(len, chunks))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--k", type=int, default=81)
    ap.add_argument("--spread", default="auto", help="SRBF spread scale ('auto' or a number)")
    ap.add_argument("--hold-out", type=int, default=8)
    ap.add_argument("--bpps", type=float, nargs="+", default=[0.03, 0.05, 0.1])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    ds = srbf.read_dataset(a.dataset)
    kept, held = ds.held_out_split(a.hold_out)
    imgs = ds.load_images(held)
    fitted = srbf.fit(ds.subset(kept), k=a.k, spread_scale=a.spread if a.spread == "auto" else float(a.spread))
    rows, planes = [], {}
    with tempfile.TemporaryDirectory() as td:
        raw = os.path.join(td, "raw.srbf")
        encode(ds, raw, raw=True, fitted=fitted, hold_out=a.hold_out)
        rows.append({"variant": "first level (raw float32 maps)", "points": {"raw": _score(ds, held, imgs, fitted.maps, fitted.basis)}})
        extra = [("v2 frame, v1's equal bytes per map and 2:1:1 split †", "equal", None),
                 ("v2 frame, the paper's YUV matrix (not orthonormal) †", "one step", YUV_MATRIX)]
        for label, _kw in VARIANTS:
            rows.append({"variant": label, "points": {}})
        for label, _, _ in extra:
            rows.append({"variant": label, "points": {}})
        for b in a.bpps:
            for (_label, kw), row in zip(VARIANTS, rows[1:]):
                p = os.path.join(td, "v.srbf")
                r = encode(ds, p, bpp=b, fitted=fitted, hold_out=a.hold_out, **kw)
                d = decode(p)
                row["points"][b] = (*_score(ds, held, imgs, d.maps, d.basis), r.file_bytes)
                if not kw:
                    planes[b] = (r.rate_control["nonzero_planes"], r.rate_control["bytes"])
            default = os.path.join(td, "d.srbf")
            encode(ds, default, bpp=b, fitted=fitted, hold_out=a.hold_out, options=V2Options(chroma="planes"))
            for (_label, alloc, colour), row in zip(extra, rows[1 + len(VARIANTS):]):
                C = colour if colour is not None else np.asarray(read_header(default).header["colour"]["matrix"])
                maps, nbytes = _internal(fitted.maps, default, C, alloc)
                row["points"][b] = (*_score(ds, held, imgs, maps, fitted.basis), nbytes)
    spread = (fitted.basis.recipe or {}).get("spread_scale", 1.0)
    if a.json:
        print(json.dumps({"dataset": str(ds.path), "k": a.k, "spread_scale": spread, "hold_out": a.hold_out, "bpps": a.bpps,
                          "rows": [{"variant": r["variant"], "points": {str(k): v for k, v in r["points"].items()}} for r in rows],
                          "v2_planes": {str(b): v for b, v in planes.items()}}))
        return 0
    print(f"{os.path.basename(os.path.normpath(str(ds.path)))}: SRBF k = {a.k} (spread {spread:g}x the paper's), {len(kept)} lights kept, "
          f"{len(held)} held out; held-out PSNR dB / SSIM (file bytes)\n")
    print("| variant | " + " | ".join(f"{b:g} bpp" for b in a.bpps) + " |")
    print("|---|" + "---|" * len(a.bpps))
    for r in rows:
        if "raw" in r["points"]:
            p, s = r["points"]["raw"]
            print(f"| {r['variant']} | " + " | ".join(f"{p:.2f} / {s:.3f}" for _ in a.bpps) + " |")
            continue
        print(f"| {r['variant']} | " + " | ".join(f"{p:.2f} / {s:.3f} ({n:,})" for p, s, n in (r["points"][b] for b in a.bpps)) + " |")
    print("\nv2 (default), planes that carry anything (of k luma, 2k chroma residuals, 2 chroma bases) and their bytes:")
    for b, (nz, by) in planes.items():
        print(f"  {b:g} bpp: luma {nz['luma']} ({by['luma']:,} B), chroma residuals {nz['chroma']} ({by['chroma']:,} B), "
              f"chroma bases {nz['chroma_bases']} ({by['chroma_bases']:,} B)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
