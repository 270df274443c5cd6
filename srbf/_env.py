"""Locate LLVM for drjit and choose a Mitsuba variant.

drjit's CPU backend loads ``libLLVM`` at run time and finds it only through the
``DRJIT_LIBLLVM_PATH`` environment variable.  LLVM 14/15 crash on current drjit
("Cannot select: fmaximum"), so this module looks for LLVM >= 17 on the system and
sets the variable *before* drjit is first imported.  A user-supplied
``DRJIT_LIBLLVM_PATH`` that points at an existing file always wins.
"""
from __future__ import annotations

import glob
import os
import re

from ._errors import BackendError, SrbfError

__all__ = ["find_libllvm", "configure_llvm", "load_mitsuba", "load_drjit"]

_MIN_LLVM = 17
_INSTALL_HINT = (
    "drjit's CPU backend needs LLVM >= 17: install the Debian package libllvm19 "
    "(apt-get install -y libllvm19) or set DRJIT_LIBLLVM_PATH to a libLLVM-17+ shared library"
)


def _llvm_version(path: str) -> int:
    m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(path))
    if m:
        return int(m.group(1))
    m = re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else 0


def find_libllvm() -> str | None:
    """Return the path of the newest libLLVM >= 17 on this system, or None.

    Returns
    -------
    str or None
        An existing shared-library path such as
        ``/usr/lib/x86_64-linux-gnu/libLLVM-19.so``.
    """
    patterns = [
        "/usr/lib/*/libLLVM-*.so*",
        "/usr/lib/*/libLLVM.so.*",
        "/usr/lib/llvm-*/lib/libLLVM*.so*",
        "/usr/lib64/libLLVM*.so*",
        "/usr/local/lib/libLLVM*.so*",
        "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
        "/usr/local/opt/llvm/lib/libLLVM.dylib",
    ]
    found: list[tuple[int, str]] = []
    for pat in patterns:
        for p in glob.glob(pat):
            v = _llvm_version(p)
            if v >= _MIN_LLVM and os.path.isfile(p):
                found.append((v, p))
    if not found:
        return None
    found.sort(key=lambda t: (t[0], -len(t[1])))
    return found[-1][1]


def configure_llvm() -> str | None:
    """Point drjit at LLVM >= 17 unless the user already did.

    Returns the path in use, or None when no suitable LLVM was found (the CPU
    backend will then be unavailable and :func:`load_mitsuba` explains why).
    """
    cur = os.environ.get("DRJIT_LIBLLVM_PATH")
    if cur and os.path.isfile(cur):
        return cur
    path = find_libllvm()
    if path:
        os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path


configure_llvm()


def _cuda_available() -> bool:
    try:
        import drjit as dr

        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # pragma: no cover - depends on the machine
        return False


def _llvm_available() -> bool:
    try:
        import drjit as dr

        return bool(dr.has_backend(dr.JitBackend.LLVM))
    except Exception:  # pragma: no cover
        return False


def load_drjit(backend: str = "auto"):
    """Import drjit and return ``(drjit, backend_name)`` with backend 'llvm' or 'cuda'.

    Raises
    ------
    BackendError
        If the requested backend is unavailable (with the package to install).
    SrbfError
        If ``backend`` is not one of the names.
    """
    configure_llvm()
    import drjit as dr

    if backend not in ("auto", "llvm", "cuda"):
        raise SrbfError(f"backend must be 'auto', 'llvm' or 'cuda', not {backend!r}")
    if backend == "auto":
        backend = "llvm" if _llvm_available() else ("cuda" if _cuda_available() else "")
        if not backend:
            raise BackendError(_INSTALL_HINT)
    if backend == "llvm" and not _llvm_available():
        raise BackendError(_INSTALL_HINT)
    if backend == "cuda" and not _cuda_available():
        raise BackendError("the CUDA backend is not available on this machine (no NVIDIA GPU/driver found)")
    return dr, backend


def load_mitsuba(variant: str | None = None):
    """Import Mitsuba 3 with a variant set and return the module.

    Parameters
    ----------
    variant : str, optional
        ``llvm_ad_rgb`` (default, CPU), ``cuda_ad_rgb`` or ``scalar_rgb``; the
        environment variable ``SRBF_VARIANT`` overrides the default.

    Raises
    ------
    SrbfError
        If the variant is not one Mitsuba has.
    BackendError
        If the variant cannot be used on this machine (e.g. LLVM or the GPU missing).
    """
    configure_llvm()
    variant = variant or os.environ.get("SRBF_VARIANT") or "llvm_ad_rgb"
    import mitsuba as mi

    if variant not in mi.variants():
        raise SrbfError(f"Mitsuba variant {variant!r} is not available; choose one of {', '.join(mi.variants())}")
    if variant.startswith("llvm") and not _llvm_available():
        raise BackendError(_INSTALL_HINT)
    if variant.startswith("cuda") and not _cuda_available():
        raise BackendError(f"Mitsuba variant {variant!r} needs an NVIDIA GPU, and none was found")
    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi
