"""``srbf bench relit DATASET``: relighting quality where it matters — at lights that were
not sampled, and against Mitsuba's ground truth — for every representation at matched
file sizes.

The file of each method is made from the dataset *without* every n-th light (the
held-out split of ``srbf encode --hold-out N``) and scored at those held-out lights (PSNR
as docs/design.md §2 and SSIM, both on images clamped to [0, 1]), and, where the dataset has
point or spot ground truth, against those renders.

* Ours and the RTI bases (``srbf``, ``sh``, ``pca``, ``ptm``, ``hsh``, ``neural``): one fit
  (or training) per configuration, then our second-level coder at each target rate —
  exactly ``srbf encode --hold-out N [--basis B --k K --spread-scale auto] --bpp R``
  followed by ``srbf eval``.  SRBF is run at each of ``--ks`` with the spread search; HSH
  at orders 1–3; the best configuration at each rate is the method's point (the rows
  carry which, and every configuration's points are in ``configs``).
* Codec + interpolation (``jpeg``, ``jpeg2000``, ``mpeg2``, ``h264``, ``hevc``): the kept
  reference images coded by the real encoder, decoded, and each held-out light predicted
  by the paper's eq. 4 control image from the decoded references (four nearest lights,
  inverse squared distance).  That needs every decoded reference resident:
  ``resident_bytes`` says how much, next to the k maps of ours.
"""
from __future__ import annotations

import importlib.util
import logging
import math
import os
import tempfile

import numpy as np

from .. import registry
from .._checks import ordinal
from .._errors import SrbfError
from ..codec import decode, encode
from ..codec.api import fit_representation
from ..evaluation import reconstruct, relight_groundtruth
from ..io.colour import to_srgb8
from ..io.dataset import read_dataset
from ..metrics import PSNRAccumulator, bits_per_pixel
from ..model.bases import interpolate_directions
from ..relight import Relighter, control_image
from .baselines import codec_for
from .rd import interp_at
from .report import progress, save_figure, table

log = logging.getLogger("srbf")

__all__ = ["bench_heldout", "print_heldout", "OURS_RELIT", "CODECS_RELIT", "DEFAULT_BPPS_RELIT"]

OURS_RELIT = registry.names()
CODECS_RELIT = ("jpeg", "jpeg2000", "mpeg2", "h264", "hevc")
DEFAULT_METHODS = OURS_RELIT + ("jpeg", "jpeg2000", "h264", "hevc")
DEFAULT_BPPS_RELIT = (0.01, 0.03, 0.05, 0.1, 0.3)
#: the rate at which the table compares and the picture shows the methods
PICTURE_BPP = 0.05


def _configs(method, ks, n_lights, spreads=("auto",)):
    """(label, encode keywords) of each configuration a method is run at."""
    if method == "srbf":
        return [(f"srbf k={k}" + ("" if s == "auto" else f" spread={s:g}"), {"basis": "srbf", "k": k, "spread_scale": s})
                for k in ks for s in spreads]
    if method == "pca":
        k = min(registry.default_k("pca"), n_lights)
        return [(f"pca k={k}", {"basis": "pca", "k": k})]
    if method == "hsh":  # the orders RTI tools use
        return [(f"hsh k={k}", {"basis": "hsh", "k": k}) for k in (4, 9, 16)]
    k = registry.default_k(method)  # sh, ptm, neural (3 code maps: NeuralRTI's 9 values)
    return [(f"{method} k={k}", {"basis": method, "k": k})]


class _Scorer:
    """Held-out and ground-truth scores of one prediction; keeps the picture light's image."""

    def __init__(self, ds, held, imgs_held, gts, pic):
        self.ds, self.held, self.imgs_held, self.gts, self.pic = ds, held, imgs_held, gts, pic
        self.gt_imgs = [ds.load_groundtruth(g) for g in gts]

    def score(self, predict, relight) -> tuple[dict, np.ndarray]:
        acc = PSNRAccumulator(with_ssim=True)
        pic = None
        for b0 in range(0, len(self.held), 32):
            pred = predict(self.ds.directions[self.held[b0 : b0 + 32]])
            for j, img in enumerate(pred):
                acc.add(self.imgs_held[b0 + j], img)
                if b0 + j == self.pic:
                    pic = img
        row = {"psnr_db": acc.psnr(), "psnr_hdr_db": acc.psnr_hdr(), "ssim": acc.ssim()}
        if self.gts:
            gacc = PSNRAccumulator(with_ssim=True)
            for g, ref in zip(self.gts, self.gt_imgs):
                gacc.add(ref, relight(g))
            row.update(gt_psnr_db=gacc.psnr(), gt_ssim=gacc.ssim())
        return row, pic


def _ours(ds, sub, every, kw, bpps, scorer, td, epochs, show, allocations=("rd",)):
    """Points of one configuration of ours: fit once, code at each rate with each
    allocation (``{allocation: points}``), decode and score."""
    basis = kw["basis"]
    fitted = fit_representation(sub, basis, kw["k"], spread_scale=kw.get("spread_scale", 1.0), epochs=epochs)
    out = {}
    for alloc in allocations:
        out[alloc] = _code_ours(ds, fitted, every, basis, bpps, scorer, td, show, alloc)
    extra = {"seconds_fit": fitted.info.get("seconds")}
    if basis == "srbf":
        extra["spread_scale"] = (fitted.basis.recipe or {}).get("spread_scale", 1.0)
    if basis == "neural":
        extra["epochs"] = fitted.info.get("epochs")
    return out, extra


def _code_ours(ds, fitted, every, basis, bpps, scorer, td, show, alloc):
    pts, pics = [], []
    pos = ds.positions() if scorer.gts else None
    cov = ds.coverage() if scorer.gts else None
    for b in bpps:
        p = os.path.join(td, f"{basis}.srbf")
        try:
            r = encode(ds, p, bpp=b, fitted=fitted, hold_out=every, allocation=alloc)
        except SrbfError as e:  # a rate below the header's own size
            pts.append({"target_bpp": b, "error": str(e)})
            show(1)
            continue
        dec = decode(p)
        rl = Relighter.from_decoded(dec, positions=pos, coverage=cov) if scorer.gts else None
        row, pic = scorer.score(lambda d, dec=dec: reconstruct(dec, d), lambda g, rl=rl: relight_groundtruth(rl, ds, g))
        pts.append({"target_bpp": b, "bpp": r.bpp, "file_bytes": r.file_bytes, **row, "resident_bytes": int(dec.maps.nbytes),
                    "bitstream": dec.header["codec"].get("version", 1), "seconds_code": r.seconds_code})
        pics.append(pic)
        show(1)
    return pts, pics


def _codec_params(codec, bpps) -> list:
    """A codec's runs: the target rates (rate-controlled codecs) or its sweep and the first extension."""
    return codec.params(bpps) if codec.rate_controlled else list(codec.sweep) + list(codec.extend[:1])


def _codec(ds, sub, method, imgs_kept, scorer, td, show, bpps):
    """Points of a baseline codec + eq. 4 interpolation of its decoded references."""
    codec = codec_for(method)
    params = _codec_params(codec, bpps)
    M, H, W = imgs_kept.shape[:3]
    dec = np.empty_like(imgs_kept)
    pts, pics = [], []
    for q in params:
        size, _ = codec.code(sub, imgs_kept, q, td, keep=dec)

        def predict(dirs):  # eq. 4: the 4 nearest decoded references, inverse squared distance
            idx, w = interpolate_directions(sub.directions, dirs, n=4)
            out = np.zeros((len(dirs),) + dec.shape[1:], np.float32)
            for j in range(idx.shape[1]):
                out += w[:, j, None, None, None].astype(np.float32) * dec[idx[:, j]]
            return out

        row, pic = scorer.score(predict, lambda g: control_image(sub, g, dec))
        pts.append({"param": q, "bpp": bits_per_pixel(size, M, W, H), "file_bytes": int(size), **row, "resident_bytes": int(dec.nbytes)})
        pics.append(pic)
        show(1)
    return pts, pics


def method_key(m: str, alloc: str) -> str:
    """The results' name of our method ``m`` coded with ``alloc``: ``m`` for the default
    ('rd', bitstream v2), ``m:alloc`` for the others (``srbf:equal`` is bitstream v1)."""
    return m if alloc == "rd" else f"{m}:{alloc}"


def bench_heldout(dataset, every: int = 8, bpps=None, methods=None, ks=(25, 49, 81), epochs: int | None = None, plot=None,
                  picture=None, show_progress: bool = True, allocations=("rd",), spreads=("auto", 1.0)) -> dict:
    """Every method at held-out lights (and ground truth) at matched rates; see the module doc.

    ``allocations``: our methods are coded with each (``'rd'``: bitstream v2, the default;
    ``'equal'``/``'variance'``: v1), from the same fit, and reported as :func:`method_key`.
    ``spreads``: SRBF's spread scales (``'auto'``: the hold-out search on the kept lights).

    Returns ``{"dataset", "held_out", "n_lights", "width", "height", "bpps", "methods": {name:
    [{"bpp", "file_bytes", "psnr_db", "ssim", "gt_psnr_db"?, "gt_ssim"?, ...}]}, "configs",
    "matched", "extra"}``: ``methods`` holds each method's best configuration per target rate
    (ours) or its sweep (codecs), ``configs`` every configuration's points, ``matched`` the
    PSNR/SSIM interpolated at each target rate (log rate; never extrapolated).
    """
    ds = read_dataset(dataset)
    bpps = tuple(bpps) if bpps else DEFAULT_BPPS_RELIT
    if methods:
        methods = list(methods)
    else:
        methods = list(DEFAULT_METHODS)
        if importlib.util.find_spec("jax") is None or importlib.util.find_spec("optax") is None:
            log.warning("bench relit: the neural representation needs the [neural] extra (JAX, optax); running without it")
            methods.remove("neural")
    bad = [m for m in methods if m not in OURS_RELIT + CODECS_RELIT]
    if bad:
        raise SrbfError(f"unknown method(s) {', '.join(bad)}; choose from {', '.join(OURS_RELIT + CODECS_RELIT)}")
    kept, held = ds.held_out_split(every)
    sub = ds.subset(kept)
    imgs_held = ds.load_images(held)
    gts = [g for g in ds.groundtruth() if g["type"] in ("point", "spot")]
    if gts and not ds.has_geometry:
        gts = []
    pic = int(np.argmax([float(np.clip(x, 0, 1).mean()) for x in imgs_held]) if len(held) else 0)  # the brightest held-out light
    scorer = _Scorer(ds, held, imgs_held, gts, pic)
    allocations = tuple(allocations)
    confs = {m: _configs(m, ks, len(kept), spreads) if m in OURS_RELIT else [(m, None)] for m in methods}
    n = sum(len(c) * len(bpps) * len(allocations) for m, c in confs.items() if m in OURS_RELIT)
    n += sum(len(_codec_params(codec_for(m), bpps)) for m in methods if m in CODECS_RELIT)
    bar = progress(n, "bench relit", show_progress)
    res = {"dataset": str(ds.path), "held_out": {"every": every, "n": len(held), "kept": len(kept)}, "n_lights": ds.n_lights,
           "width": ds.width, "height": ds.height, "bpps": list(bpps), "groundtruth": [g["type"] for g in gts],
           "picture_light": held[pic] if held else None, "methods": {}, "configs": {}, "extra": {}}
    pictures = {}
    imgs_kept = None
    with tempfile.TemporaryDirectory() as td:
        for m in methods:
            if m in OURS_RELIT:
                per = {a: [] for a in allocations}
                for label, kw in confs[m]:
                    got, extra = _ours(ds, sub, every, kw, bpps, scorer, td, epochs, bar.update, allocations)
                    res["extra"][label] = extra
                    for a, (pts, pics) in got.items():
                        res["configs"][method_key(label, a)] = pts
                        per[a].append((label, pts, pics))
                for a in allocations:
                    best = []
                    for j in range(len(bpps)):
                        cand = [(p[j], lab, pics) for lab, p, pics in per[a] if "psnr_db" in p[j]]
                        if cand:
                            pt, lab, _ = max(cand, key=lambda c: c[0]["psnr_db"])
                            best.append({**pt, "config": lab})
                    res["methods"][method_key(m, a)] = best
                    pictures[method_key(m, a)] = _pick_picture(per[a], bpps)
            else:
                if imgs_kept is None:
                    imgs_kept = sub.load_images()
                pts, pics = _codec(ds, sub, m, imgs_kept, scorer, td, bar.update, bpps)
                res["methods"][m] = pts
                j = int(np.argmin([abs(math.log(p["bpp"] / PICTURE_BPP)) for p in pts]))
                pictures[m] = (pts[j]["bpp"], pics[j])
    bar.close()
    res["allocations"] = list(allocations)
    res["matched"] = []
    for b in bpps:
        row = {"bpp": b}
        for m in res["methods"]:
            pts = [p for p in res["methods"][m] if "bpp" in p]
            row[m] = interp_at(pts, b)
            row[m + "_ssim"] = interp_at([{"bpp": p["bpp"], "psnr_db": p["ssim"]} for p in pts], b)
            if gts:
                row[m + "_gt"] = interp_at([{"bpp": p["bpp"], "psnr_db": p["gt_psnr_db"]} for p in pts], b)
        res["matched"].append(row)
    if not any(v is not None for row in res["matched"] for k, v in row.items() if k != "bpp"):
        errs = [p["error"] for pts in res["configs"].values() for p in pts if "error" in p]
        why = f": {errs[0]}" if errs else " (no method's files reach any of the rates asked)"
        raise SrbfError(f"bench relit measured nothing at --bpps {','.join(f'{b:g}' for b in bpps)}{why}")
    if plot:
        _plot(plot, res, list(res["methods"]))
    if picture:
        _picture(picture, ds, res, pictures, imgs_held[pic] if held else None)
    return res


def _pick_picture(per, bpps):
    """The best configuration's image at the target rate nearest PICTURE_BPP."""
    j = int(np.argmin([abs(math.log(b / PICTURE_BPP)) for b in bpps]))
    cand = [(p[j]["psnr_db"], p[j]["bpp"], pics[sum("psnr_db" in q for q in p[:j])]) for _, p, pics in per if "psnr_db" in p[j]]
    if not cand:
        return None
    _, b, img = max(cand, key=lambda c: c[0])
    return b, img


def _plot(path, res, methods):
    name = os.path.basename(os.path.normpath(res["dataset"]))
    h = res["held_out"]
    two = bool(res["groundtruth"])
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2 if two else 1, figsize=(12 if two else 7, 4.5), squeeze=False)
    for ax, key, lab in zip(axes[0], ("psnr_db", "gt_psnr_db"), (f"held-out lights (every {ordinal(h['every'])}, {h['n']})", "Mitsuba point/spot ground truth")):
        for m in methods:
            pts = sorted((p["bpp"], p[key]) for p in res["methods"][m] if key in p)
            base = m.split(":")[0]
            if pts:
                style = ("o-" if ":" not in m else "x:") if base in OURS_RELIT else ".--"
                lab = (m if ":" not in m else f"{base} (v1, {m.split(':')[1]})") if base in OURS_RELIT else f"{m} + interp."
                ax.plot([p[0] for p in pts], [p[1] for p in pts], style, label=lab)
        ax.set_xscale("log")
        ax.set_xlim(0.005, 1.0)
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("bit rate (bpp of the kept lights, real file sizes)")
        ax.set_ylabel("PSNR (dB, clamped)")
        ax.set_title(f"{name}: {lab}", fontsize=9)
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def _picture(path, ds, res, pictures, ref):
    """One held-out light: reference | SRBF (bitstream v1, when run) | SRBF | best RTI basis |
    neural | HEVC + interpolation, and the error maps (|difference| × 4) below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    matched = {m: v for m, v in next((r for r in res["matched"] if r["bpp"] == PICTURE_BPP), res["matched"][0]).items()}
    rti = [m for m in ("ptm", "hsh") if pictures.get(m)]
    best_rti = max(rti, key=lambda m: matched.get(m) or -1) if rti else None
    video = next((m for m in ("hevc", "h264", "jpeg2000", "jpeg") if pictures.get(m)), None)
    v1 = next((m for m in pictures if m.startswith("srbf:")), None)  # SRBF with bitstream v1, before v2
    cols = [("reference (held out)", None)] + [(m, pictures[m]) for m in (v1, "srbf", best_rti, "neural", video) if m and pictures.get(m)]
    fig, axes = plt.subplots(2, len(cols), figsize=(2.6 * len(cols) * max(1.0, ds.width / ds.height), 5.6), squeeze=False)
    for j, (m, pb) in enumerate(cols):
        img = ref if pb is None else pb[1]
        axes[0, j].imshow(to_srgb8(img))
        if pb is None:
            axes[0, j].set_title(f"{m}\nlight {res['picture_light']}", fontsize=8)
        else:
            err = float(np.mean((np.clip(img, 0, 1) - np.clip(ref, 0, 1)) ** 2))
            base = m.split(":")[0]
            lab = (f"{base} v2" if v1 and m == "srbf" else m if ":" not in m else f"{base} v1 ({m.split(':')[1]})") if base in OURS_RELIT \
                else f"{m} + interp."
            axes[0, j].set_title(f"{lab} ({pb[0]:.3f} bpp)\n{-10 * math.log10(max(err, 1e-20)):.2f} dB", fontsize=8)
            axes[1, j].imshow(np.clip(np.abs(np.clip(img, 0, 1) - np.clip(ref, 0, 1)).mean(-1) * 4, 0, 1), cmap="magma", vmin=0, vmax=1)
            axes[1, j].set_title("|error| x4", fontsize=8)
        for a in axes[:, j]:
            a.axis("off")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def print_heldout(res) -> None:
    h = res["held_out"]
    print(f"{res['dataset']} ({res['width']}x{res['height']}): files made from {h['kept']} of {res['n_lights']} lights, "
          f"scored at the {h['n']} held out (every {ordinal(h['every'])}); PSNR dB (clamped) / SSIM at matched rates"
          + ("; gt: Mitsuba " + ", ".join(res["groundtruth"]) if res["groundtruth"] else ""))
    methods = list(res["methods"])
    rows = []
    for r in res["matched"]:
        row = {"bpp": r["bpp"]}
        for m in methods:
            v, s = r.get(m), r.get(m + "_ssim")
            cell = "-" if v is None else f"{v:.2f} / {s:.3f}"
            if r.get(m + "_gt") is not None:
                cell += f" (gt {r[m + '_gt']:.2f})"
            row[m] = cell
        rows.append(row)
    print(table(rows, ["bpp"] + methods, {"bpp": "{:g}"}))
    chosen = {m: [p.get("config") for p in res["methods"][m]] for m in methods if m.split(":")[0] in OURS_RELIT}
    for m, c in chosen.items():
        print(f"  {m}: best configuration per rate {', '.join(str(x) for x in c)}")
    for lab, e in res["extra"].items():
        if e.get("seconds_fit") is not None:
            print(f"  {lab}: fit/training {e['seconds_fit']:.1f} s" + (f", spread scale {e['spread_scale']:g}" if "spread_scale" in e else ""))
