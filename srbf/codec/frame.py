"""The orthonormal frame of bitstream version 2 (docs/bitstream.md §4a): where the maps are
coded so that the coder's squared error *is* the relit images' squared error.

The maps ``w`` weight k basis functions that are far from orthogonal over the reference
lights (an SRBF Gram matrix's condition number is 10³–10⁷).  With

    A = GᵀG / M + λ·(tr(A)/k)·I = RᵀR          (G: the k functions at the M reference lights)

the coded maps are ``v = R w`` per pixel and channel: ``‖R e‖²`` is the squared error of
the images at the reference lights (λ = 10⁻⁶ only keeps a rank-deficient Gram — more
functions than lights — positive definite), so one quantizer step everywhere is the
rate–distortion optimum.  The functions enter the factorization in an encoder-chosen
order, greedy by the maps' energy: directions the references hardly see then come last,
carry little energy and are quantized away instead of being mixed into the first planes.
``R`` follows from the header's basis, lights and order, with a fixed float64 algorithm
(no BLAS, sums in a fixed order) so that every decoder computes the same matrix.

The colour transform is orthonormal too (a per-file KLT of the frame's maps, stored in
the header), and chroma is optionally predicted from luma (``chroma="luma-direction"``):
per pixel, the chroma of the k maps is split into its component along the luma vector
``(Y_0 … Y_{k−1})/‖Y‖`` — one "base" plane per chroma channel, the LRGB idea of one colour
times the luminance maps — and a residual per map, which the quantizer mostly zeroes.
Both steps are rotations per pixel, so Parseval still holds.

Everything the decoder computes here is in float64 with +, −, ×, ÷ and √ in a fixed
order, compiled with numba without fast-math (so without fused multiply-adds): the
same bits on every machine and for any number of threads.
"""
from __future__ import annotations

import zlib

import numpy as np
from numba import njit

from .._errors import FormatError, SrbfError
from .._threads import map_threads

__all__ = ["FRAME_RIDGE", "FRAME_GRID", "OPPONENT", "basis_values", "gram", "cholesky_upper", "inverse_upper", "frame_order", "frame_matrices", "energy_order", "klt_colour",
           "check_orthonormal", "forward_planes", "inverse_maps", "n_planes", "plane_ids"]

#: λ of the frame, relative to the Gram matrix's mean eigenvalue: a floor that keeps a
#: rank-deficient Gram positive definite (an encoder choice recorded in the header;
#: measured in docs/bitstream.md §8: smaller is as good or better everywhere we looked)
FRAME_RIDGE = 1e-6


#: the grid the frame's basis values are rounded to (docs/bitstream.md §4a)
FRAME_GRID = 2.0**-20


def basis_values(basis, directions) -> np.ndarray:
    """``G (M, k)`` float64: the basis at the reference lights as the frame uses it — each
    value computed in float64 and rounded to the nearest multiple of 2⁻²⁰ (ties to even).
    Machines differ in the last bits of ``sin``, ``exp``, ``arccos`` and of BLAS's dot
    products; a value rounded to float32 would inherit that (a value of ~1e-17 that should
    be 0 rounds differently everywhere), one rounded to a fixed absolute grid changes only
    within ~1e-16 of a grid point's midpoint: about once in 10¹⁰ values.  PCA: its stored
    float32 eigen-function values at its own samples, as they are."""
    if basis.kind == "pca":
        return np.ascontiguousarray(basis.values, np.float64)
    g = np.asarray(basis.evaluate(directions, dtype=np.float64), np.float64)
    return np.ascontiguousarray(np.rint(g * (1.0 / FRAME_GRID)) * FRAME_GRID)


@njit(cache=True)
def _gram(Gt):
    k, M = Gt.shape
    A = np.zeros((k, k))
    for i in range(k):
        gi = Gt[i]
        for j in range(i, k):
            gj = Gt[j]
            s = 0.0
            for m in range(M):
                s += np.float64(gi[m]) * np.float64(gj[m])
            A[i, j] = s / M
            A[j, i] = A[i, j]
    return A


def gram(G) -> np.ndarray:
    """``A[i][j] = (Σ_m G[m][i]·G[m][j]) / M`` in float64, m ascending (the products of
    values on :data:`FRAME_GRID` below 64, or of float32 values, are exact, so only the
    fixed order of the sums matters)."""
    G = np.asarray(G, np.float64)
    if G.ndim != 2 or G.shape[0] < 1:
        raise SrbfError("the frame needs the basis at one or more lights")
    return _gram(np.ascontiguousarray(G.T))


@njit(cache=True)
def _cholesky(A, ridge):
    k = A.shape[0]
    tr = 0.0
    for i in range(k):
        tr += A[i, i]
    lam = ridge * (tr / k)
    R = np.zeros((k, k))
    for j in range(k):
        s = A[j, j] + lam
        for l in range(j):
            s -= R[l, j] * R[l, j]
        if not (s > 0.0):
            return R, j
        d = np.sqrt(s)
        R[j, j] = d
        for i in range(j + 1, k):
            t = A[j, i]
            for l in range(j):
                t -= R[l, j] * R[l, i]
            R[j, i] = t / d
    return R, -1


def cholesky_upper(A, ridge: float) -> np.ndarray:
    """Upper-triangular ``R`` with ``RᵀR = A + ridge·(tr(A)/k)·I`` (docs/bitstream.md §4a)."""
    R, bad = _cholesky(np.ascontiguousarray(A, np.float64), float(ridge))
    if bad >= 0:
        raise FormatError(f"the basis's Gram matrix is not positive definite at row {bad} (ridge {ridge:g} too small?)")
    return R


@njit(cache=True)
def _inverse_upper(R):
    k = R.shape[0]
    T = np.zeros((k, k))
    for j in range(k):
        T[j, j] = 1.0 / R[j, j]
        for i in range(j - 1, -1, -1):
            t = 0.0
            for l in range(i + 1, j + 1):
                t += R[i, l] * T[l, j]
            T[i, j] = -t / R[i, i]
    return T


def inverse_upper(R) -> np.ndarray:
    """``T = R⁻¹`` (upper triangular) by back substitution in a fixed order."""
    return _inverse_upper(np.ascontiguousarray(R, np.float64))


def frame_order(fr: dict, k: int) -> np.ndarray:
    """The frame's order of the basis functions (``fr['order']``, a permutation of 0…k−1;
    absent: 0, 1, …, k−1)."""
    order = fr.get("order")
    if order is None:
        return np.arange(k)
    if (not isinstance(order, list) or len(order) != k or not all(isinstance(i, int) and not isinstance(i, bool) for i in order)
            or sorted(order) != list(range(k))):
        raise FormatError(f"frame order must be a permutation of 0..{k - 1}")
    return np.asarray(order, np.int64)


def frame_matrices(codec: dict, basis, directions, A=None):
    """``(R, T, order, crc)`` of a version-2 header's frame: the forward matrix, its inverse
    (both in the frame's order of the functions), that order, and the CRC-32 of ``T``'s
    little-endian float64 bytes (``codec['frame']['crc32']``).  ``A``: the Gram matrix if
    already computed (in the basis's own order)."""
    fr = codec.get("frame") or {}
    kind = fr.get("kind")
    k = basis.k
    if kind == "identity":
        R = np.eye(k)
        return R, R.copy(), np.arange(k), None
    if kind != "cholesky":
        raise FormatError(f"unknown frame kind {kind!r} (this decoder knows cholesky, identity)")
    ridge = fr.get("ridge")
    if not isinstance(ridge, (int, float)) or isinstance(ridge, bool) or not (1e-9 <= ridge <= 1e3):
        raise FormatError(f"frame ridge must be a number in [1e-9, 1e3], got {ridge!r}")
    if not getattr(basis, "linear", True):
        raise FormatError("a cholesky frame needs a linear basis")
    order = frame_order(fr, k)
    if A is None:
        A = gram(basis_values(basis, directions))
    R = cholesky_upper(np.ascontiguousarray(A[np.ix_(order, order)]), float(ridge))
    T = inverse_upper(R)
    return R, T, order, zlib.crc32(np.ascontiguousarray(T, "<f8").tobytes())


def energy_order(A, maps, ridge: float, max_pixels: int = 1 << 16) -> list:
    """The encoder's order of the functions: greedy, each next function the one whose new
    orthonormal coordinate carries the most of the maps' energy (a pivoted Cholesky of
    ``A + ridge·tr(A)/k·I`` with the maps' second moment as the pivot rule).  Energy in
    fewer planes codes better: +0.15 dB at 0.03 bpp on ding128 (k = 81) and on the icon
    capture (k = 49).  The order goes into the header (k small integers)."""
    k = A.shape[0]
    w = _subsample(maps, max_pixels).reshape(k, -1)
    S = w @ w.T
    U = np.array(A, np.float64) + ridge * (np.trace(A) / k) * np.eye(k)  # the Schur complement, updated in place
    US = U @ S
    left = np.ones(k, bool)
    order = []
    for _ in range(k):
        d = np.diag(U).copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            e = np.einsum("ji,ji->j", U, US) / d
        e[~left | ~(d > 0)] = -np.inf
        j = int(np.argmax(e))
        if not left[j]:  # nothing positive left (cannot happen with a ridge > 0)
            j = int(np.flatnonzero(left)[0])
        order.append(j)
        left[j] = False
        if d[j] > 0:
            r, rs = U[j] / np.sqrt(d[j]), US[j] / np.sqrt(d[j])
            U -= np.outer(r, r)
            US -= np.outer(r, rs)
    return order


def check_orthonormal(matrix, where: str) -> np.ndarray:
    """A version-2 colour matrix ``(3, 3)`` float64, orthonormal to 1e-6 (its inverse is its transpose)."""
    try:
        M = np.asarray(matrix, np.float64)
    except (TypeError, ValueError):
        raise FormatError(f"{where}: the colour matrix is not a 3x3 array of numbers") from None
    if M.shape != (3, 3) or not np.all(np.isfinite(M)) or np.abs(M @ M.T - np.eye(3)).max() > 1e-6:
        raise FormatError(f"{where}: the colour matrix of version 2 must be a 3x3 orthonormal matrix")
    return M


def _subsample(maps, max_pixels: int):
    """``(k, P, 3)`` float64: the maps on a regular subsample of at most ``max_pixels`` pixels."""
    k, H, W, _ = maps.shape
    s = max(1, int(np.ceil(np.sqrt(H * W / max_pixels))))
    return np.asarray(maps[:, ::s, ::s, :], np.float64).reshape(k, -1, 3)


#: a fixed orthonormal colour transform (luma (R+G+B)/√3 and two opponent axes), the
#: alternative to the per-file KLT (``V2Options(colour="opponent")``)
OPPONENT = np.array([[1, 1, 1], [1, 0, -1], [1, -2, 1]], np.float64) / np.sqrt([[3.0], [2.0], [6.0]])


def klt_colour(maps, R, order=None, max_pixels: int = 1 << 14) -> np.ndarray:
    """The encoder's colour transform: rows = eigenvectors of the frame maps' 3×3 second
    moment (largest first, each with a positive sum), from at most ``max_pixels`` pixels
    on a regular subsample (the maps taken in the frame's ``order``).  Any orthonormal
    matrix decodes; this one compacts energy (``tools/v2_ablation.py`` measures it against
    the fixed :data:`OPPONENT` and the paper's YUV)."""
    k = maps.shape[0]
    sub = _subsample(maps, max_pixels)
    if order is not None:
        sub = sub[np.asarray(order)]
    v = (R @ sub.reshape(k, -1)).reshape(-1, 3)
    S = v.T @ v
    if not np.all(np.isfinite(S)) or np.trace(S) <= 0:
        return np.eye(3)
    e, U = np.linalg.eigh(S)
    M = U[:, ::-1].T.copy()
    for i in range(3):
        if M[i].sum() < 0:
            M[i] = -M[i]
    # re-orthonormalize in float64 (eigh's vectors are orthonormal to ~1e-16 already)
    q, r = np.linalg.qr(M.T)
    M = (q * np.sign(np.diag(r))).T
    return np.ascontiguousarray(M)


def n_planes(k: int, predict: bool) -> int:
    """Coded planes of a version-2 file: 3 per map, plus the two chroma bases."""
    return 3 * k + (2 if predict else 0)


def plane_ids(k: int, predict: bool) -> list:
    """The chunk ``(map, channel)`` of each coded plane, in plane order (the two chroma
    bases are chunks ``(k, 1)`` and ``(k, 2)``)."""
    ids = [(m, c) for m in range(k) for c in range(3)]
    return ids + ([(k, 1), (k, 2)] if predict else [])


#: pixels of a row segment the kernels keep in their buffers at once (vectorized across them)
_SEG = 128


@njit(cache=True, nogil=True)
def _forward_rows(maps, order, R, C, predict, out, y0, y1):
    k, H, W, _ = maps.shape
    col = np.empty((k, 3, _SEG))
    v = np.empty((k, 3, _SEG))
    n = np.empty(_SEG)
    for y in range(y0, y1):
        for x0 in range(0, W, _SEG):
            nx = min(_SEG, W - x0)
            for j in range(k):
                o = order[j]
                for ch in range(3):
                    c0, c1, c2 = C[ch, 0], C[ch, 1], C[ch, 2]
                    for x in range(nx):
                        col[j, ch, x] = (c0 * np.float64(maps[o, y, x0 + x, 0]) + c1 * np.float64(maps[o, y, x0 + x, 1])) \
                            + c2 * np.float64(maps[o, y, x0 + x, 2])
            for i in range(k):
                for ch in range(3):
                    for x in range(nx):
                        v[i, ch, x] = 0.0
                    for j in range(i, k):
                        r = R[i, j]
                        for x in range(nx):
                            v[i, ch, x] += r * col[j, ch, x]
            if predict:
                for x in range(nx):
                    n[x] = 0.0
                for i in range(k):
                    for x in range(nx):
                        n[x] += v[i, 0, x] * v[i, 0, x]
                for x in range(nx):
                    n[x] = np.sqrt(n[x])
                for ch in (1, 2):
                    for x in range(nx):
                        bsum = 0.0
                        if n[x] > 0.0:
                            for i in range(k):
                                bsum += (v[i, 0, x] / n[x]) * v[i, ch, x]
                            for i in range(k):
                                v[i, ch, x] = v[i, ch, x] - bsum * (v[i, 0, x] / n[x])
                        out[3 * k + ch - 1, y, x0 + x] = bsum
            for i in range(k):
                for ch in range(3):
                    for x in range(nx):
                        out[3 * i + ch, y, x0 + x] = v[i, ch, x]


@njit(cache=True, nogil=True)
def _inverse_rows(planes, T, Ci, predict, sel, out, y0, y1):
    N, H, W = planes.shape
    k = T.shape[0]
    y3 = np.empty((k, 3, _SEG))
    rgb = np.empty((k, 3, _SEG))
    n = np.empty(_SEG)
    acc = np.empty(_SEG)
    m0 = k
    for s in range(sel.shape[0]):
        if sel[s] < m0:
            m0 = sel[s]
    for y in range(y0, y1):
        for x0 in range(0, W, _SEG):
            nx = min(_SEG, W - x0)
            for i in range(k):
                for ch in range(3):
                    for x in range(nx):
                        y3[i, ch, x] = np.float64(planes[3 * i + ch, y, x0 + x])
            if predict:
                for x in range(nx):
                    n[x] = 0.0
                for i in range(k):
                    for x in range(nx):
                        n[x] += y3[i, 0, x] * y3[i, 0, x]
                for x in range(nx):
                    n[x] = np.sqrt(n[x])
                for ch in (1, 2):
                    for x in range(nx):
                        b = np.float64(planes[3 * k + ch - 1, y, x0 + x])
                        if n[x] > 0.0:
                            for i in range(k):
                                y3[i, ch, x] = b * (y3[i, 0, x] / n[x]) + y3[i, ch, x]
                        else:
                            for i in range(k):
                                y3[i, ch, x] = b * 0.0 + y3[i, ch, x]
            for i in range(m0, k):
                for j in range(3):
                    c0, c1, c2 = Ci[j, 0], Ci[j, 1], Ci[j, 2]
                    for x in range(nx):
                        rgb[i, j, x] = (c0 * y3[i, 0, x] + c1 * y3[i, 1, x]) + c2 * y3[i, 2, x]
            for s in range(sel.shape[0]):
                m = sel[s]
                for j in range(3):
                    for x in range(nx):
                        acc[x] = 0.0
                    for i in range(m, k):
                        t = T[m, i]
                        for x in range(nx):
                            acc[x] += t * rgb[i, j, x]
                    for x in range(nx):
                        out[s, y, x0 + x, j] = np.float32(acc[x])


def _row_blocks(H: int, threads: int):
    n = max(1, min(H, 4 * threads))
    edges = np.linspace(0, H, n + 1).astype(np.int64)
    return [(int(edges[i]), int(edges[i + 1])) for i in range(n) if edges[i + 1] > edges[i]]


def forward_planes(maps, R, C, predict: bool, out=None, threads: int = 1, order=None) -> np.ndarray:
    """The coded planes ``(n_planes, H, W)`` float32 of maps ``(k, H, W, 3)``: colour ``C``,
    then frame ``R`` (acting on the maps taken in ``order``), then (``predict``) the chroma
    split into bases and residuals."""
    k, H, W, _ = maps.shape
    maps = np.ascontiguousarray(maps, np.float32)
    order = np.arange(k, dtype=np.int64) if order is None else np.asarray(order, np.int64)
    if out is None:
        out = np.empty((n_planes(k, predict), H, W), np.float32)
    R, C = np.ascontiguousarray(R, np.float64), np.ascontiguousarray(C, np.float64)
    blocks = _row_blocks(H, threads)
    map_threads(lambda i: _forward_rows(maps, order, R, C, bool(predict), out, *blocks[i]), len(blocks), threads)
    return out


def inverse_maps(planes, T, C, predict: bool, indices, threads: int = 1, order=None) -> np.ndarray:
    """Maps ``(len(indices), H, W, 3)`` float32 from decoded planes (the exact inverse of
    :func:`forward_planes`, docs/bitstream.md §4a): chroma rebuilt from its base and
    residual, colour by ``Cᵀ``, frame by ``T = R⁻¹`` (map ``order[m]`` is row m of T);
    float64 throughout, one pixel at a time, so the bits do not depend on ``threads``."""
    N, H, W = planes.shape
    k = T.shape[0]
    pos = np.empty(k, np.int64)
    pos[np.arange(k) if order is None else np.asarray(order, np.int64)] = np.arange(k)
    sel = pos[np.asarray(indices, np.int64)]
    out = np.empty((len(sel), H, W, 3), np.float32)
    planes = np.ascontiguousarray(planes, np.float32)
    T = np.ascontiguousarray(T, np.float64)
    Ci = np.ascontiguousarray(np.asarray(C, np.float64).T)
    blocks = _row_blocks(H, threads)
    map_threads(lambda i: _inverse_rows(planes, T, Ci, bool(predict), sel, out, *blocks[i]), len(blocks), threads)
    return out
