"""The fit's projections and energies per scanline: ``sgemm`` from SciPy's ``cython_blas``
table (the BLAS SciPy links against) as a ctypes function, called from compiled code.

numpy's ``z[:, a:b] += A.T @ X[:, a:b]`` writes a temporary product and adds it in a
second pass over ``z``; ``scipy.linalg.blas.sgemm(beta=1)`` accumulates in place but only
into Fortran-contiguous arrays, one Python call at a time.  The fit accumulates ``k × 3W``
projections per scanline and batch (:mod:`srbf.model.projection`): one compiled call per batch,
one sgemm per line.
"""
from __future__ import annotations

import ctypes

import numpy as np
import scipy.linalg.cython_blas as _cython_blas
from numba import njit

__all__ = ["SGEMM", "project_lines"]


def _function(name: str):
    cap = _cython_blas.__pyx_capi__[name]
    get_name = ctypes.pythonapi.PyCapsule_GetName
    get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
    get_ptr = ctypes.pythonapi.PyCapsule_GetPointer
    get_ptr.restype, get_ptr.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    return get_ptr(cap, get_name(cap))


#: SciPy's sgemm as a ctypes function (13 pointers, Fortran's convention), for :func:`project_lines`
SGEMM = ctypes.CFUNCTYPE(None, *([ctypes.c_void_p] * 13))(_function("sgemm"))


@njit(cache=True, nogil=True)
def project_lines(sgemm, X, A, w, z, e):
    """For each line ``y`` of a line-major batch ``X`` (H, n, T) (``X[y]`` one contiguous
    (n, T) block): ``e[y] += Σ_m w_m X[y, m]²`` (float32 products added in float64, light
    by light) and ``z[y] += Aᵀ X[y]`` (``z`` (H, k, T), ``A`` (n, k), float32) by one
    sgemm each, all in one compiled call that holds no GIL (``sgemm`` is :data:`SGEMM`)."""
    H, n, T = X.shape
    k = A.shape[1]
    dims = np.empty(6, np.int32)  # Fortran's view: z[y] (T × k) += X[y] (T × n) · Aᵀ
    dims[0], dims[1], dims[2], dims[3], dims[4], dims[5] = T, k, n, T, k, T
    trans = np.empty(2, np.uint8)
    trans[0], trans[1] = 78, 84  # 'N', 'T'
    one = np.ones(1, np.float32)
    for y in range(H):
        Xy = X[y]
        ey = e[y]
        for m in range(n):
            wm = w[m]
            for p in range(T):
                v = Xy[m, p]
                ey[p] += wm * (v * v)
        sgemm(trans[0:].ctypes.data, trans[1:].ctypes.data, dims[0:].ctypes.data, dims[1:].ctypes.data, dims[2:].ctypes.data,
              one.ctypes.data, Xy.ctypes.data, dims[3:].ctypes.data, A.ctypes.data, dims[4:].ctypes.data,
              one.ctypes.data, z[y].ctypes.data, dims[5:].ctypes.data)
