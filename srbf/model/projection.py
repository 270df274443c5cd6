"""The first level's projections ``z = Aᵀ X`` and energies ``Σ_m w_m X_m²`` per
pixel-channel, for images streamed from a dataset or held in an array.

Both sum batch by batch in the same order (float32 sgemm per batch of lights, float64
energies light by light: :func:`srbf._blas.project_lines`), so an array and a dataset of
the same images give the same projections bit for bit.  From a dataset the batches come
line-major in the files' own scanline layout (:meth:`srbf.Dataset.iter_batches`), two at
a time (one read while one is computed on).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .._blas import SGEMM, project_lines
from .._errors import SrbfError
from .._threads import map_threads, plane_threads
from ..io.exr import planar_to_rgb

__all__ = ["MAX_VALUE", "STREAM_BATCH_BYTES", "batch_size", "project_array", "project_stream"]

#: the largest |value| a reference image may hold: the fit sums squares in float32
MAX_VALUE = 1e15


#: the most bytes of images in one batch of a streamed fit (it holds two: one read while one is computed on)
STREAM_BATCH_BYTES = 128 << 20


def batch_size(batch: int, M: int, P: int) -> int:
    """Lights per batch: ``batch``, at most ``M`` and :data:`STREAM_BATCH_BYTES` of images."""
    return max(1, min(batch, M, STREAM_BATCH_BYTES // (4 * P)))


@njit(cache=True, nogil=True)
def _swap_blocks(a, rows, cols):
    """Transpose in place the ``rows × cols`` matrix of blocks ``a`` (``(rows·cols, T)``,
    row-major) into ``cols × rows``: cycle by cycle, one block of scratch."""
    n = rows * cols
    done = np.zeros(n, np.bool_)
    tmp = np.empty(a.shape[1], a.dtype)
    for start in range(n):
        if done[start]:
            continue
        tmp[:] = a[start]
        cur = start
        while True:
            done[cur] = True
            src = (cur % rows) * cols + cur // rows  # the block that belongs at cur
            if src == start:
                a[cur] = tmp
                break
            a[cur] = a[src]
            cur = src


#: pixel-channels per column tile of an in-memory fit's projections
_ARRAY_TILE = 1536


def project_array(X, A, wq32, batch):
    """:func:`project_stream` for images in memory (``X`` (M, P) float32): column tiles in
    threads, each copying ``batch`` lights at a time into a contiguous block for the same
    kernel (:func:`~srbf._blas.project_lines`), so the sums are the streamed fit's."""
    M, P = X.shape
    k = A.shape[1]
    z = np.empty((k, P), np.float32)
    energy = np.empty(P, np.float64)
    As = [np.ascontiguousarray(A[b0 : b0 + batch]) for b0 in range(0, M, batch)]
    starts = list(range(0, P, _ARRAY_TILE))

    def tile(i):
        c0 = starts[i]
        c1 = min(P, c0 + _ARRAY_TILE)
        zt = np.zeros((k, c1 - c0), np.float32)
        et = np.zeros(c1 - c0, np.float64)
        blk = np.empty((min(batch, M), c1 - c0), np.float32)
        for j, b0 in enumerate(range(0, M, batch)):
            nb = min(batch, M - b0)
            Xb = blk[:nb]
            Xb[...] = X[b0 : b0 + nb, c0:c1]
            project_lines(SGEMM, Xb[None], As[j], wq32[b0 : b0 + nb], zt[None], et[None])
        z[:, c0:c1] = zt
        energy[c0:c1] = et

    map_threads(tile, len(starts), plane_threads(len(starts), X.size))
    return z, energy


def project_stream(data, A, wq32, batch, progress=None):
    """The projections ``z = Aᵀ X`` (k, H·W·3) float32 and energies ``Σ w X²`` (H·W·3)
    float64 of a dataset's images, in the maps' (H, W, RGB) order.

    The images come in batches, line-major in the files' own scanline layout
    (:meth:`~srbf.Dataset.iter_batches`), so each scanline of a batch is one contiguous
    block: its energy and its ``k × 3W`` projections are computed while it is in cache,
    the latter by one sgemm that accumulates in place, the whole batch in one compiled
    call that holds no GIL (:func:`~srbf._blas.project_lines`).  The projections gather
    line-major, ``(H, k, 3W)``, and are rearranged in place at the end."""
    H, W = data.height, data.width
    T = 3 * W
    k = A.shape[1]
    z = np.zeros((H, k, T), np.float32)
    e = np.zeros((H, T), np.float64)
    for b0, imgs, amax in data.iter_batches(batch, lines=True):
        nb = imgs.shape[1]
        if progress:
            progress(nb)
        if not amax <= MAX_VALUE:  # the readers' by-product: no pass over the batch
            raise SrbfError(f"{data.path}: images {b0}..{b0 + nb - 1}: values reach {amax:.3g}; the fit takes |value| <= {MAX_VALUE:g} (its squares are summed in float32)")
        X = imgs.reshape(H, nb, T)  # a view: each line's block is contiguous
        project_lines(SGEMM, X, np.ascontiguousarray(A[b0 : b0 + nb]), wq32[b0 : b0 + nb], z, e)
    z = z.reshape(H * k, T)
    _swap_blocks(z, H, k)  # (H, k, 3W) -> (k, H, 3W)
    z = z.reshape(k, H, 3, W)
    for j in range(k):  # B G R planes of each line -> (W, RGB), one map of scratch
        z[j] = planar_to_rgb(z[j]).reshape(H, 3, W)
    energy = np.ascontiguousarray(planar_to_rgb(e.reshape(H, 3, W))).reshape(-1)
    return z.reshape(k, -1), energy
