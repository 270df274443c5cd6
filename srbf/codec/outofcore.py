"""Maps and coded planes larger than memory: fitting and coding a capture in strips.

A 50-megapixel capture's maps at k = 25 are 15 GB of float32, more than this project's
machines hold with the images beside them.  :func:`fit_to_file` fits a linear basis strip
by strip — each strip of lines read from every reference image (:func:`srbf.io.exr.read_rows`),
projected and solved exactly as :func:`srbf.model.fitting.fit` does (the same light batches,
the same kernels, so the same weights bit for bit) — into a :class:`MapFile` on disk.
:func:`srbf.codec.api.encode_maps` takes a MapFile where it takes maps, and bitstream 2's
coder then works a strip or a plane at a time (:func:`encode_planes_v2`): the frame and
colour transform strip by strip into a :class:`PlaneFile`, the wavelet plane by plane,
the one-step rate search reading each plane when it codes it.  The file is the one the
in-memory coder writes, byte for byte: the wavelet is the whole image's, so there are no
tile seams to measure.

Memory: a strip of every image (``rows`` lines x M lights) while fitting, then per coding
thread one plane and its quantized copy — bounded by the image's width and height, not by
k or the number of lights beyond those strips.  Scratch space on disk: the maps and the
planes (about twice the maps), in ``scratch`` (default: beside the output file), removed
afterwards.
"""
from __future__ import annotations

import os
import time

import numpy as np
from threadpoolctl import threadpool_limits

from .._errors import SrbfError
from .._threads import map_threads, plane_threads
from ..io._exrzip import max_abs
from ..io.exr import read_rows
from ..model.fitting import RTI_BASES, RTI_RIDGE, _Problem, _solve_tiles
from ..model.projection import MAX_VALUE, project_array
from ..model.quadrature import dataset_weights
from .frame import forward_planes, n_planes
from .ratecontrol import HIST_STRIDE, _log2_hist
from .scratch import MapFile, PlaneFile
from .transform import fwd97

__all__ = ["MapFile", "PlaneFile", "fit_to_file", "fit_strip", "strip_rows", "encode_planes_v2", "decode_bytes", "DEFAULT_STRIP_BYTES"]

#: bytes of images read per strip while fitting (all lights' lines of the strip)
DEFAULT_STRIP_BYTES = 256 << 20
#: planes the rate search's walks read ahead of the coder (:class:`PlaneFile`)
READ_AHEAD = 1


def strip_rows(width: int, per_line_bytes: int, budget: int = DEFAULT_STRIP_BYTES) -> int:
    """Lines per strip so that a strip's ``per_line_bytes`` (per line) fit ``budget``: at
    least 1, a multiple of 16 when more."""
    r = max(1, int(budget) // max(1, int(per_line_bytes)))
    return r if r < 16 else r // 16 * 16


def fit_strip(paths, y0: int, y1: int, W: int, prob, wq32, b: int, method: str, tol: float, solver: str, ridge, tile: int,
              where: str = "") -> tuple:
    """One strip of :func:`fit_to_file`: lines ``y0..y1`` of every image in ``paths`` read,
    projected and solved.  Returns ``(y0, maps (k, y1 - y0, W, 3) float32, pixels
    constrained)``; the same numbers wherever it runs."""
    M, k = len(paths), prob.A.shape[1]
    X = np.empty((M, y1 - y0, W, 3), np.float32)

    def read(j, X=X):
        X[j] = read_rows(paths[j], y0, y1)

    map_threads(read, M, plane_threads(M, X.size))  # the chunk decoders hold no GIL
    amax = max_abs(X.reshape(M, -1))
    if not np.isfinite(amax):
        raise SrbfError(f"{where}: images contain NaN or Inf (lines {y0}..{y1})")
    if not amax <= MAX_VALUE:
        raise SrbfError(f"{where}: values reach {amax:.3g}; the fit takes |value| <= {MAX_VALUE:g}")
    with threadpool_limits(1, user_api="blas"):
        z, energy = project_array(X.reshape(M, -1), prob.A, wq32, b)
    del X
    maps, lam, _ = _solve_tiles(prob, z, energy, method, tol, solver, ridge, tile)
    return y0, maps.reshape(k, y1 - y0, W, 3), int(np.count_nonzero(lam > 0)) if method == "constrained" else 0


def _fit_strip_task(paths, y0, y1, W, basis, directions, weights, method, tol, solver, ridge, tile, b, where):
    """A Dask task: :func:`fit_strip` with the problem built on the worker (G and its
    eigendecomposition: k × k, the same arithmetic as the client's)."""
    prob = _Problem(basis, directions, weights)
    return fit_strip(paths, y0, y1, W, prob, weights.astype(np.float32), b, method, tol, solver, ridge, tile, where)


def _dask_client(address):
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - distributed is a core dependency
        raise SrbfError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from None
    try:
        return Client(address, timeout=20)
    except Exception as e:
        raise SrbfError(f"--scheduler {address}: cannot connect ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None


def fit_to_file(ds, basis, method: str = "constrained", *, weights=None, tol: float = 1e-3, solver: str = "newton",
                ridge: float | None = None, batch: int = 64, tile: int = 1 << 14, scratch=None, strip_bytes: int | None = None,
                progress=None, scheduler: str | None = None):
    """:func:`srbf.model.fitting.fit` of the linear ``basis`` to dataset ``ds`` strip by
    strip into a :class:`MapFile`.  Returns ``(MapFile, info)`` (``info`` as fit's, without
    the per-pixel λ and N_o; ``fraction_constrained`` over all pixels).

    ``scheduler``: the address of a Dask scheduler; the strips are then fitted by its
    workers (each reads its lines of the images itself: the dataset's path must be the same
    on every worker, e.g. a shared file system) and written here as they come back, at most
    two per worker in flight.  The strips and their arithmetic are the local run's, so on
    machines with the same numerics the maps — and the file — are the same bytes."""
    t0 = time.perf_counter()
    M, H, W, k = ds.n_lights, ds.height, ds.width, basis.k
    weights = dataset_weights(ds) if weights is None else np.asarray(weights, np.float64)
    prob = _Problem(basis, ds.directions, weights)
    if method == "ridge" and ridge is None:
        ridge = (RTI_RIDGE if basis.kind in RTI_BASES else 1e-3) * float(prob.s.max())
    wq32 = weights.astype(np.float32)
    # lights per sgemm: ``batch`` whatever the image's size.  A strip holds every image's
    # lines already, so the batch costs no memory (project_array copies ``b`` × 1536 values
    # per thread); the in-memory fit's batch shrinks with the image (two batches of whole
    # images in STREAM_BATCH_BYTES: one light per sgemm above 5.6 Mpx at 48 lights), and one
    # light per sgemm projects 9x slower than 48 (2.79 against 0.31 s/Mpx, 2 cores), the
    # fit's whole growth per pixel from 4 to 50 Mpx.  The weights then differ from the
    # in-memory fit's by float rounding only (test_large).
    b = max(1, min(int(batch), M))
    rows = strip_rows(W, M * W * 3 * 4, strip_bytes or DEFAULT_STRIP_BYTES)
    paths = [os.path.abspath(ds.image_path(j)) for j in range(M)]
    strips = [(y0, min(H, y0 + rows)) for y0 in range(0, H, rows)]
    where = str(ds.path)
    out = MapFile(k, H, W, scratch, rows=rows)
    n_constrained, workers = 0, None

    def keep(res):
        nonlocal n_constrained
        y0, maps, nc = res
        out.write_rows(y0, maps)
        n_constrained += nc
        if progress:
            progress(maps.shape[1])

    try:
        if scheduler is None:
            for y0, y1 in strips:
                keep(fit_strip(paths, y0, y1, W, prob, wq32, b, method, tol, solver, ridge, tile, where))
        else:
            from distributed import as_completed

            client = _dask_client(scheduler)
            try:
                workers = len(client.scheduler_info().get("workers", {})) or 1
                dirs = np.asarray(ds.directions, np.float64)
                submit = lambda y0, y1: client.submit(_fit_strip_task, paths, y0, y1, W, basis, dirs, weights, method, tol,  # noqa: E731
                                                      solver, ridge, tile, b, where, pure=False)
                todo = iter(strips)
                ac = as_completed([submit(*s) for s, _ in zip(todo, range(2 * workers))])
                for fut in ac:
                    keep(fut.result())
                    nxt = next(todo, None)
                    if nxt is not None:
                        ac.add(submit(*nxt))
            finally:
                client.close()
    except BaseException:
        out.close()
        raise
    info = {"method": method, "solver": solver if method == "constrained" else None, "tol": tol, "rho": prob.rho, "ridge": ridge,
            "eigenvalues": prob.s.tolist(), "fraction_constrained": n_constrained / (H * W * 3) if method == "constrained" else 0.0,
            "seconds": time.perf_counter() - t0, "strip_rows": rows, "out_of_core": True}
    if scheduler is not None:
        info["dask_workers"] = workers
    return out, info


def encode_planes_v2(maps: MapFile, R, C, predict: bool, L: int, order, chroma_maps, scratch=None, workers=None,
                     strip_bytes: int | None = None):
    """The planes of :func:`srbf.codec.wavelet.encode_maps_v2` — frame and colour, then
    the wavelet — in a :class:`PlaneFile`, strip by strip and plane by plane.  Returns
    ``(PlaneFile, max |coefficient|, hist)``: ``hist`` the rate model's histograms of the
    planes as :func:`srbf.codec.ratecontrol.code_one_step` would take them, taken while each
    plane is in memory for its wavelet — one read of every plane fewer (30 GB at k = 49
    and 50 Mpx, more than the page cache keeps)."""
    k, H, W, _ = maps.shape
    N = n_planes(k, predict)
    pf = PlaneFile(N, H, W, scratch)
    try:
        rows = strip_rows(W, (k * 3 + N) * W * 4, strip_bytes or DEFAULT_STRIP_BYTES)
        t = plane_threads(N, N * H * W) if workers is None else max(1, int(workers))
        for y0 in range(0, H, rows):
            y1 = min(H, y0 + rows)
            planes = forward_planes(maps.read_rows(y0, y1), R, C, predict, threads=t, order=order)
            if chroma_maps is not None:
                for i in range(min(chroma_maps, k), k):
                    planes[3 * i + 1] = 0.0
                    planes[3 * i + 2] = 0.0
            pf.write_rows(y0, planes)
            del planes
            if maps.consumable:  # the encoder's own maps: their disk back as soon as coded
                maps.release_above(y1)
        amax, hist = np.zeros(N), [None] * N

        def one(i):
            p = pf._fetch(i).reshape(1, H, W)
            fwd97(p, L, inplace=True, threads=1)
            hist[i] = _log2_hist(p, L, 1, 2, HIST_STRIDE)  # bitstream 2's model, as code_one_step's
            amax[i] = hist[i][1][0] if p.size else 0.0
            pf.write_plane(i, p[0])

        map_threads(one, N, t)
        pf.read_ahead = READ_AHEAD  # from here on the walks read the planes, in order
    except BaseException:
        pf.close()
        raise
    counts = np.concatenate([h[0] for h in hist]) if N else np.zeros((0, 1))
    return pf, float(amax.max()) if N else 0.0, (counts, amax)


def decode_bytes(k: int, H: int, W: int) -> int:
    """About what decoding ``k`` maps of ``H × W`` in memory holds (the maps, and as much again)."""
    return 2 * k * H * W * 12

