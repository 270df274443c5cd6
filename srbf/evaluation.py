"""Quality of relighting maps and files: reconstruction of the reference images, the
PSNR of a ``.srbf`` file against its dataset (``srbf eval``), ground truth under point
and spot lights, and leave-one-out prediction."""
from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack

import numpy as np

from ._checks import check_unit, ordinal
from ._errors import SrbfError
from .codec import Decoded, decode
from .codec.outofcore import DEFAULT_STRIP_BYTES, strip_rows
from .io.colour import srgb_to_linear
from .io.dataset import Dataset, read_dataset
from .io.exr import StripWriter, read_rgb
from .metrics import PSNRAccumulator, bits_per_pixel, psnr, psnr_hdr
from .model.fitting import FitResult, fit
from .model.quadrature import voronoi_weights
from .relight import Relighter, control_environment, control_image

__all__ = ["held_out_of", "reconstruct", "iter_reconstruct", "score_file", "evaluate_file", "eval_groundtruth", "relight_groundtruth", "control_groundtruth",
           "leave_one_out"]


def _maps_and_basis(source, basis):
    if isinstance(source, (Decoded, FitResult)):
        if isinstance(source, Decoded) and not source.complete:
            raise SrbfError("reconstruction needs all k maps: decode the file without indices")
        maps, basis = source.maps, basis or source.basis
    elif basis is None:
        raise SrbfError("reconstruct needs the basis of the maps")
    else:
        maps = source
    maps = np.asarray(maps, np.float32)
    if maps.ndim != 4 or maps.shape[-1] != 3 or maps.shape[0] != basis.k:
        raise SrbfError(f"maps must have shape ({basis.k}, H, W, 3) for this basis, got {maps.shape}")
    return maps, basis


def reconstruct(source, directions, basis=None, tile: int = 1 << 16) -> np.ndarray:
    """The images ``(M, H, W, 3)`` float32 at ``directions (M, 3)`` (paper eq. 7).

    ``source`` is maps ``(k, H, W, 3)`` with their ``basis``, a :class:`~srbf.FitResult`
    or a :class:`~srbf.Decoded` (all maps); ``tile``: pixels per batch (the result does not
    depend on it).  The images are linear: a file whose maps reconstruct display values
    (``values: "display"``, imported from relight/OpenLIME) is passed through the sRGB
    decoding curve."""
    maps, basis = _maps_and_basis(source, basis)
    if getattr(source, "values", "linear") == "display":
        return srgb_to_linear(reconstruct(maps, directions, basis, tile))
    if not getattr(basis, "linear", True):  # a neural decoder
        return basis.render(maps, check_unit(directions, "light direction").reshape(-1, 3))
    B = basis.evaluate(check_unit(directions, "light direction"))  # (M, k)
    k, H, W, _ = maps.shape
    flat = maps.reshape(k, -1)
    out = np.empty((B.shape[0], flat.shape[1]), np.float32)
    for c0 in range(0, flat.shape[1], tile):
        out[:, c0 : c0 + tile] = B @ flat[:, c0 : c0 + tile]
    return out.reshape(-1, H, W, 3)


#: the most bytes of reconstructed images :func:`iter_reconstruct` yields at once
RECONSTRUCT_BATCH_BYTES = 256 << 20


def iter_reconstruct(source, directions, basis=None, batch: int = 32):
    """Yield ``(start, images (b, H, W, 3) float32)``: :func:`reconstruct` in batches of
    at most ``batch`` directions and :data:`RECONSTRUCT_BATCH_BYTES`, so memory stays at
    one batch."""
    maps, basis = _maps_and_basis(source, basis)
    display = getattr(source, "values", "linear") == "display"
    batch = max(1, min(int(batch), RECONSTRUCT_BATCH_BYTES // max(1, maps[0].nbytes)))
    for b0 in range(0, len(directions), batch):
        imgs = reconstruct(maps, directions[b0 : b0 + batch], basis)
        yield b0, srgb_to_linear(imgs) if display else imgs


def score_file(path, dataset: Dataset, images=None, progress=None) -> tuple[Decoded, PSNRAccumulator]:
    """Decode ``path`` and accumulate the PSNR of every reconstructed reference image
    against the dataset's (from ``images (M, H, W, 3)`` when given, else read one by one).

    The one decode-and-score loop behind ``srbf eval``, the rate–distortion benchmarks
    and the demo."""
    dec = decode(path)
    H, W = dec.maps.shape[1:3]
    if (W, H) != (dataset.width, dataset.height):
        raise SrbfError(f"{path} is {W}x{H} but dataset {dataset.path} is {dataset.width}x{dataset.height}")
    acc = PSNRAccumulator()
    refs = dataset.iter_images() if images is None else enumerate(images)
    for _, rec in iter_reconstruct(dec, dataset.directions):
        for j in range(len(rec)):
            acc.add(next(refs)[1], rec[j])
            if progress:
                progress(1)
    return dec, acc


def evaluate_file(path, dataset, progress=None, groundtruth: bool = True) -> dict:
    """Quality and size of the ``.srbf`` file at ``path`` against ``dataset`` (a
    :class:`~srbf.Dataset` or its directory; ``srbf eval``).  ``progress`` is called with 1
    per image; ``groundtruth=False`` skips the ground-truth lights.

    Returns a dict with ``psnr_db`` (clamped, docs/design.md §2), ``psnr_hdr_db``, ``bpp``,
    ``file_bytes``, ``k``, ``basis``, ``n_lights``, ``width``, ``height``; for a file
    encoded with ``hold_out`` (``srbf encode --hold-out N``), ``held_out``: ``{every, n,
    psnr_db, psnr_hdr_db, ssim}`` at the lights it was not fitted on (``psnr_db`` itself
    is over all the dataset's lights); where the dataset has ground truth,
    ``groundtruth`` (one row per light, see :func:`eval_groundtruth`).
    """
    ds = dataset if isinstance(dataset, Dataset) else read_dataset(dataset)
    t0 = time.perf_counter()
    dec, acc = score_file(path, ds, progress=progress)
    t1 = time.perf_counter()
    if np.isnan(acc.psnr()) or np.isnan(acc.psnr_hdr()):
        raise SrbfError(f"{path}: the reconstructed images are not finite against {ds.path}")
    H, W = dec.maps.shape[1:3]
    n_ref = int(dec.header.get("source", {}).get("n_lights", ds.n_lights))
    out = {
        "file": str(path),
        "dataset": str(ds.path),
        "psnr_db": acc.psnr(),
        "psnr_hdr_db": acc.psnr_hdr(),
        "hdr_peak": acc.peak,
        "bpp": bits_per_pixel(dec.file_bytes, n_ref, W, H),
        "file_bytes": dec.file_bytes,
        "k": dec.k,
        "basis": dec.basis.kind,
        "codec": dec.header["codec"]["name"],
        "fit": dec.header.get("fit", {}).get("method"),
        "n_lights": ds.n_lights,
        "width": W,
        "height": H,
        "seconds_decode": dec.seconds,
        "seconds_reconstruct": t1 - t0 - dec.seconds,
    }
    held = held_out_of(dec.header, ds, path)
    if held:
        acc = PSNRAccumulator(with_ssim=True)
        refs = ds.iter_images(held[1])
        for _, rec in iter_reconstruct(dec, ds.directions[held[1]]):
            for img in rec:
                acc.add(next(refs)[1], img)
        out["held_out"] = {"every": held[0], "n": len(held[1]), "psnr_db": acc.psnr(), "psnr_hdr_db": acc.psnr_hdr(), "ssim": acc.ssim()}
    if groundtruth and ds.groundtruth():
        out["groundtruth"] = eval_groundtruth(dec, ds)
    return out


def held_out_of(header: dict, ds: Dataset, path) -> tuple | None:
    """``(every, held indices)`` of a file encoded with ``--hold-out`` from ``ds`` (None otherwise)."""
    h = header.get("source", {}).get("held_out")
    if h is None:
        return None
    try:
        every, of = int(h["every"]), int(h["of"])
    except (KeyError, TypeError, ValueError):
        raise SrbfError(f"{path}: bad 'held_out' in the header's source") from None
    if of != ds.n_lights:
        raise SrbfError(f"{path} was fitted without every {ordinal(every)} of {of} lights, but {ds.path} has {ds.n_lights}")
    return every, ds.held_out_split(every)[1]


def relight_groundtruth(rl, ds, g) -> np.ndarray:
    """The image ``(H, W, 3)`` a Relighter gives for a ground-truth entry ``g`` of ``ds``."""
    if g["type"] == "point":
        return rl.point(g["position"], g.get("intensity", 1.0), g.get("falloff", "inverse_square"))
    if g["type"] == "spot":
        return rl.spot(g["position"], g["target"], g["cutoff_angle"], g["beam_width"], g.get("intensity", 1.0))
    if g["type"] == "envmap":
        return rl.environment(_groundtruth_map(ds, g), g.get("rotation", 0.0), g.get("scale", 1.0))
    return rl.area(g["centre"], g["edge_u"], g["edge_v"], g.get("radiance", 1.0))


def control_groundtruth(ds, g, images=None) -> np.ndarray:
    """The control estimate for a ground-truth entry ``g``: the reference images' quadrature
    for an environment map, eq. 4 otherwise."""
    if g["type"] == "envmap":
        return control_environment(ds, _groundtruth_map(ds, g), g.get("rotation", 0.0), g.get("scale", 1.0), images)
    return control_image(ds, g, images)


def _groundtruth_map(ds, g) -> np.ndarray:
    return read_rgb(os.path.join(ds.path, "groundtruth", g["envmap"]))


def eval_groundtruth(dec, ds, with_control: bool = True) -> list:
    """PSNR of each ground-truth light relit from ``dec`` (and of the control image) against Mitsuba."""
    gts = ds.groundtruth()
    if not gts:
        return []
    if not ds.has_geometry:
        raise SrbfError(f"{ds.path}: ground truth needs per-pixel positions (aov.exr)")
    rl = Relighter.from_decoded(dec, positions=ds.positions(), coverage=ds.coverage())
    imgs = ds.load_images() if with_control else None
    out = []
    for i, g in enumerate(gts):
        ref = ds.load_groundtruth(g)
        if g["type"] in ("envmap", "area") and not _takes_integrated_lights(dec.basis, g["type"]):
            # PCA's interpolated eigen-functions have no closed form for area lights
            out.append({"light": i, "type": g["type"], "image": g["image"], "psnr_db": None, "psnr_hdr_db": None,
                        "skipped": f"{dec.basis.kind} files cannot be relit under {g['type']} lights"})
            continue
        img = relight_groundtruth(rl, ds, g)
        row = {"light": i, "type": g["type"], "image": g["image"], "psnr_db": psnr(ref, img), "psnr_hdr_db": psnr_hdr(ref, img),
               "mean_ratio": float(img.mean() / max(ref.mean(), 1e-30))}
        if g["type"] == "envmap":
            row["energy_dropped"] = g.get("energy_dropped")
        if with_control:
            ctl = control_groundtruth(ds, g, imgs)
            row["control_psnr_db"] = psnr(ref, ctl)
            row["control_mean_ratio"] = float(ctl.mean() / max(ref.mean(), 1e-30))
        out.append(row)
    return out


def _takes_integrated_lights(basis, kind: str) -> bool:
    return not (basis.kind == "pca" and kind == "area")


def leave_one_out(ds, basis: str = "srbf", k: int = 25, stride: int = 1, method: str = "constrained", progress=None) -> dict:
    """Leave-one-out prediction: fit without light i, predict image i, average over i.

    The metric relighting tools for captured data report (no ground truth beyond the
    captured images).  Every ``stride``-th light of the dataset ``ds`` is held out in turn;
    the fit is ``basis`` with ``k`` maps and ``method`` (:func:`srbf.fit`); ``progress`` is
    called with 1 per light held out.

    Returns ``{"basis", "k", "psnr_db", "psnr_hdr_db", "n_held_out"}``.
    """
    imgs = ds.load_images()
    M = len(imgs)
    acc = PSNRAccumulator()
    held = list(range(0, M, max(1, int(stride))))
    for i in held:
        keep = np.array([j for j in range(M) if j != i])
        w = voronoi_weights(ds.directions[keep], ds.frame.pole)
        kk = min(k, len(keep)) if basis == "pca" else k
        r = fit(imgs[keep], ds.directions[keep], basis=basis, k=kk, method=method, weights=w, frame=ds.frame)
        acc.add(imgs[i], reconstruct(r, ds.directions[i : i + 1])[0])
        if progress:
            progress(1)
    return {"basis": basis, "k": k, "method": "pca" if basis == "pca" else method, "psnr_db": acc.psnr(), "psnr_hdr_db": acc.psnr_hdr(), "n_held_out": len(held)}


def write_reconstructions(dec, directions, paths, strip_bytes: int | None = None, progress=None) -> None:
    """The images at ``directions`` from ``dec`` (a Decoded whose maps are a MapFile),
    written strip by strip into the EXRs ``paths`` (all open at once, each atomic: a failure
    leaves none of them)."""
    k, H, W, _ = dec.maps.shape
    M = len(directions)
    display = getattr(dec, "values", "linear") == "display"
    rows = strip_rows(W, (k + M) * W * 12, strip_bytes or DEFAULT_STRIP_BYTES)
    with ExitStack() as stack:
        writers = [stack.enter_context(StripWriter(p, W, H)) for p in paths]
        for y0 in range(0, H, rows):
            y1 = min(H, y0 + rows)
            strip = dec.maps.read_rows(y0, y1)
            imgs = reconstruct(strip, directions, dec.basis)
            if display:
                imgs = srgb_to_linear(imgs)
            for w, img in zip(writers, imgs):
                w.write(img)
            if progress:
                progress(M * (y1 - y0) / H)


def write_dataset_images(w, dec, dirs, progress=None) -> None:
    """The images at ``dirs`` reconstructed from ``dec`` written by the DatasetWriter ``w``."""
    # EXR compression dominates (OpenEXR releases the GIL): write in threads, a bounded
    # number of images in flight
    nthreads = max(1, min(os.cpu_count() or 1, 8))
    with ThreadPoolExecutor(nthreads) as ex:
        pending = []
        for b0, imgs in iter_reconstruct(dec, dirs):
            for j in range(len(imgs)):
                pending.append(ex.submit(w.write_image, b0 + j, imgs[j]))
                while len(pending) > 2 * nthreads:
                    pending.pop(0).result()
                    progress and progress(1)
        for f in pending:
            f.result()
            progress and progress(1)
