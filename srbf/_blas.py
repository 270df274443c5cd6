"""``sgemm`` with an accumulating ``C`` and leading dimensions of our choosing, through
SciPy's ``cython_blas`` table (the BLAS SciPy links against) called by ctypes, which
releases the GIL for the call.

numpy's ``z[:, a:b] += A.T @ X[:, a:b]`` writes a temporary product and adds it in a
second pass over ``z``; ``scipy.linalg.blas.sgemm(beta=1)`` accumulates in place but only
into Fortran-contiguous arrays.  The streamed fit accumulates ``k × 3W`` projections per
scanline and batch (:func:`srbf.fitting._project_stream`), for which neither fits.
"""
from __future__ import annotations

import ctypes

import numpy as np
import scipy.linalg.cython_blas as _cython_blas

__all__ = ["accumulate_at_b"]


def _function(name: str):
    cap = _cython_blas.__pyx_capi__[name]
    get_name = ctypes.pythonapi.PyCapsule_GetName
    get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
    get_ptr = ctypes.pythonapi.PyCapsule_GetPointer
    get_ptr.restype, get_ptr.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    return get_ptr(cap, get_name(cap))


_P = ctypes.c_void_p
_SGEMM = ctypes.CFUNCTYPE(None, *([_P] * 13))(_function("sgemm"))
_N, _T = ctypes.c_char(b"N"), ctypes.c_char(b"T")
_ONE = ctypes.c_float(1.0)


def accumulate_at_b(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
    """``c += a.T @ b`` in place, for C-contiguous float32 ``c`` (k, T), ``a`` (n, k) and
    ``b`` (n, T): one BLAS call, no temporary."""
    n, k = a.shape
    T = b.shape[1]
    if not (c.shape == (k, T) and b.shape[0] == n and all(x.dtype == np.float32 and x.flags.c_contiguous for x in (a, b, c))):
        raise ValueError(f"accumulate_at_b: c {c.shape} += a.T {a.shape[::-1]} @ b {b.shape}, C-contiguous float32")
    if not (n and k and T):
        return
    # Fortran's view of the C arrays: c is (T × k), b is (T × n), a is (k × n); c += b · aᵀ
    m_, n_, k_ = ctypes.c_int(T), ctypes.c_int(k), ctypes.c_int(n)
    ld_b, ld_a, ld_c = ctypes.c_int(T), ctypes.c_int(k), ctypes.c_int(T)
    r = ctypes.byref
    _SGEMM(r(_N), r(_T), r(m_), r(n_), r(k_), r(_ONE), _P(b.ctypes.data), r(ld_b), _P(a.ctypes.data), r(ld_a), r(_ONE), _P(c.ctypes.data), r(ld_c))
