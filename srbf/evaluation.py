"""Quality of a ``.srbf`` file against a dataset (``srbf eval``)."""
from __future__ import annotations

import time

import numpy as np

from ._errors import SrbfError
from .codec import Decoded, decode
from .dataset import read_dataset
from .metrics import PSNRAccumulator, bits_per_pixel

__all__ = ["eval_file", "reconstruct"]


def reconstruct(dec: Decoded, directions, batch: int = 32):
    """Yield ``(start, images (b, H, W, 3) float32)`` reconstructed at ``directions`` in batches."""
    B = dec.basis.evaluate(directions)  # (M, k)
    k = dec.k
    if len(dec.indices) != k:
        raise SrbfError("reconstruction needs all k maps")
    flat = dec.maps.reshape(k, -1)
    H, W = dec.maps.shape[1:3]
    for b0 in range(0, len(B), batch):
        yield b0, (B[b0 : b0 + batch] @ flat).reshape(-1, H, W, 3)


def eval_file(path, dataset, progress=None, groundtruth: bool = True) -> dict:
    """PSNR (clamped and HDR, DESIGN §2) of the reconstructed reference images, and the bit rate."""
    ds = read_dataset(dataset) if isinstance(dataset, (str, bytes)) or hasattr(dataset, "__fspath__") else dataset
    t0 = time.perf_counter()
    dec = decode(path)
    t1 = time.perf_counter()
    H, W = dec.maps.shape[1:3]
    if (W, H) != (ds.width, ds.height):
        raise SrbfError(f"{path} is {W}x{H} but dataset {ds.path} is {ds.width}x{ds.height}")
    acc = PSNRAccumulator()
    t_rec = 0.0
    ta = time.perf_counter()
    for b0, imgs in reconstruct(dec, ds.directions):
        t_rec += time.perf_counter() - ta
        for j in range(len(imgs)):
            acc.add(imgs[j], ds.load_image(b0 + j))
            if progress:
                progress(1)
        ta = time.perf_counter()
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
        "seconds_decode": t1 - t0,
        "seconds_reconstruct": t_rec,
    }
    if groundtruth and ds.groundtruth():
        from .relight import eval_groundtruth

        out["groundtruth"] = eval_groundtruth(dec, ds)
    return out


def leave_one_out(ds, basis: str = "srbf", k: int = 25, stride: int = 1, method: str = "constrained", progress=None) -> dict:
    """Leave-one-out prediction: fit without light i, predict image i, average over i.

    The metric relighting tools for captured data report (no ground truth beyond the
    captured images).  Every ``stride``-th light is held out in turn.

    Returns ``{"basis", "k", "psnr_db", "psnr_hdr_db", "n_held_out"}``.
    """
    import numpy as np

    from .fit import evaluate, fit
    from .metrics import PSNRAccumulator
    from .quadrature import voronoi_weights

    imgs = ds.load_images()
    M = len(imgs)
    acc = PSNRAccumulator()
    held = list(range(0, M, max(1, int(stride))))
    for i in held:
        keep = np.array([j for j in range(M) if j != i])
        w = voronoi_weights(ds.directions[keep], ds.frame.pole)
        kk = min(k, len(keep)) if basis == "pca" else k
        r = fit(imgs[keep], ds.directions[keep], basis=basis, k=kk, method=method, weights=w, frame=ds.frame)
        acc.add(evaluate(r.maps, r.basis, ds.directions[i : i + 1])[0], imgs[i])
        if progress:
            progress(1)
    return {"basis": basis, "k": k, "method": "pca" if basis == "pca" else method, "psnr_db": acc.psnr(), "psnr_hdr_db": acc.psnr_hdr(), "n_held_out": len(held)}
