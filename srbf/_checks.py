"""Validation shared by the library and both command lines: 3-vectors, unit vectors,
``W×H`` pairs.  Every failure is a :class:`~srbf.SrbfError` with one line naming the
argument."""
from __future__ import annotations

import math
import os
import re
import stat

import numpy as np

from ._errors import SrbfError


def ordinal(n) -> str:
    """``2`` → ``'2nd'``, ``3`` → ``'3rd'``, ``8`` → ``'8th'``, ``11`` → ``'11th'``, ``21`` → ``'21st'``."""
    try:
        n = int(n)
    except (TypeError, ValueError):
        return f"{n}-th"
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def regular_file(path, what: str = "file") -> str:
    """``path`` as a string if it is an existing regular file (symlinks followed); a device,
    FIFO, socket or directory is refused before anything reads it (``/dev/zero`` would be
    read until memory runs out, a FIFO would hang)."""
    path = os.fspath(path)
    if "\0" in path:
        raise SrbfError(f"{path!r}: a file name cannot contain a NUL byte")
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise SrbfError(f"{path}: no such {what}") from None
    except OSError as e:
        raise SrbfError(f"{path}: cannot read the {what} ({e.strerror or e})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device or socket"
        raise SrbfError(f"{path}: the {what} is {kind}, not a regular file; refusing to read it")
    return path

__all__ = ["vec3", "unit_vector", "check_unit", "parse_vec3", "parse_wh", "parse_intensity", "parse_spot", "check_output", "get_int",
           "get_number", "get_vec3", "get_irradiance", "memory_budget", "parse_envmap", "parse_area"]

#: how far from length 1 a direction may be and still count as a unit vector
UNIT_TOL = 1e-3


def vec3(v, name: str) -> np.ndarray:
    """Three finite numbers as a float64 array ``(3,)``."""
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise SrbfError(f"{name} must be three finite numbers, got {v!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise SrbfError(f"{name} must be three finite numbers, got {v!r}")
    return a


def unit_vector(v, name: str, normalize: bool = False) -> np.ndarray:
    """A non-zero 3-vector as a unit vector.

    ``normalize=False`` (library default): its length must be 1 within ``UNIT_TOL``.
    ``normalize=True`` (what a person types on a command line): any non-zero length is
    scaled to 1.
    """
    a = vec3(v, name)
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise SrbfError(f"{name} must not be the zero vector")
    if abs(n - 1.0) > UNIT_TOL and not normalize:
        raise SrbfError(f"{name} must be a unit vector (length {n:.6g})")
    return a / n


def check_unit(v, name: str = "direction", tol: float = UNIT_TOL) -> np.ndarray:
    """Validate ``(..., 3)`` unit vectors: finite and of length 1 within ``tol``.

    Returns them as float64, renormalized.
    """
    a = np.asarray(v, dtype=np.float64)
    if a.shape[-1:] != (3,):
        raise SrbfError(f"{name} must have 3 components, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise SrbfError(f"{name} contains NaN or Inf")
    n = np.linalg.norm(a, axis=-1)
    bad = np.abs(n - 1.0) > tol
    if np.any(bad):
        i = int(np.flatnonzero(bad.ravel())[0])
        what = "the zero vector" if n.ravel()[i] < 1e-12 else f"not a unit vector (length {n.ravel()[i]:.6g})"
        raise SrbfError(f"{name} #{i} is {what}")
    return a / n[..., None]


def parse_vec3(s, name: str) -> np.ndarray:
    """``'X,Y,Z'`` (spaces allowed) → float64 array ``(3,)`` of finite numbers."""
    try:
        v = np.array([float(x) for x in str(s).replace(" ", "").split(",")], dtype=np.float64)
    except ValueError:
        v = np.zeros(0)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise SrbfError(f"{name} must be three finite numbers X,Y,Z, got {s!r}")
    return v


_WH = re.compile(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*")


def parse_wh(s, name: str = "--size", what: str = "WIDTHxHEIGHT", limit: int = 16384) -> tuple[int, int]:
    """``'WxH'`` (``x``, ``X`` or ``×``) → two integers in ``1..limit``."""
    m = _WH.fullmatch(str(s))
    if not m or not (1 <= int(m.group(1)) <= limit and 1 <= int(m.group(2)) <= limit):
        raise SrbfError(f"{name} must be {what} with integers in 1..{limit} (e.g. 64x48), got {s!r}")
    return int(m.group(1)), int(m.group(2))


MAX_STRENGTH = 1e30  # a light's intensity or radiance: beyond it a relit float32 image overflows


def parse_intensity(s, name: str = "--intensity"):
    """``'I'`` or ``'R,G,B'`` → a float or a list of three floats."""
    try:
        v = [float(x) for x in str(s).split(",")]
    except ValueError:
        v = []
    if len(v) not in (1, 3):
        raise SrbfError(f"{name} must be I or R,G,B, got {s!r}")
    if not all(math.isfinite(x) and 0.0 <= x <= MAX_STRENGTH for x in v):
        raise SrbfError(f"{name} must be finite and in 0..{MAX_STRENGTH:g}, got {s!r}")
    return v[0] if len(v) == 1 else v


def parse_spot(s: str) -> dict:
    """``'PX,PY,PZ:TX,TY,TZ:CUTOFF[:BEAM]'`` → spot description (angles in degrees)."""
    parts = str(s).split(":")
    if len(parts) not in (3, 4):
        raise SrbfError(f"--spot must be POSITION:TARGET:CUTOFF_DEG[:BEAM_WIDTH_DEG], got {s!r}")
    pos = parse_vec3(parts[0], "--spot position")
    tgt = parse_vec3(parts[1], "--spot target")
    try:
        cutoff = float(parts[2])
        beam = float(parts[3]) if len(parts) == 4 else cutoff * 0.75
    except ValueError:
        raise SrbfError(f"--spot angles must be numbers, got {s!r}") from None
    if not (0 < cutoff <= 90) or not (0 < beam <= cutoff):
        raise SrbfError(f"--spot needs 0 < beam_width <= cutoff <= 90 degrees, got cutoff {cutoff}, beam {beam}")
    if np.linalg.norm(tgt - pos) < 1e-9:
        raise SrbfError("--spot target must differ from its position")
    return {"type": "spot", "position": pos.tolist(), "target": tgt.tolist(), "cutoff_angle": cutoff, "beam_width": beam}


# -- outputs never overwrite inputs -----------------------------------------------------
def _inside(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def is_integer(v) -> bool:
    """An integer (Python or numpy), not a bool, not a float that happens to be whole."""
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def file_stamp(path):
    """``(real path, device, inode, size, mtime_ns)`` of a file, None if it cannot be stat'ed:
    what tells that a file was replaced or rewritten since it was last looked at."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return os.path.realpath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


def check_not_special(output, name: str = "-o") -> None:
    """Refuse an output path that is a FIFO, a device or a socket (or a link to one): every
    output is written whole beside it and renamed onto the path, which would replace the
    node itself (as root, ``-o /dev/null`` replaced the system's /dev/null)."""
    p = os.fspath(output)
    try:
        st = os.stat(p)
    except OSError:
        return  # absent (or unreachable: the write says why)
    if not (stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode)):
        kind = "a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "a socket"
        raise SrbfError(f"{name} {p}: is {kind}, not a regular file; srbf writes outputs whole and renames them into place, "
                        f"which would replace it: choose a file path")


def check_not_inside(path, inputs, name: str) -> None:
    """Refuse a path a command writes scratch into that is, or lies inside, an input."""
    out = os.path.realpath(os.fspath(path))
    for inp in inputs:
        if inp is not None and _inside(out, os.path.realpath(os.fspath(inp))):
            raise SrbfError(f"{name} {path}: is or lies inside the input {inp}; scratch goes elsewhere (choose another path)")


def check_output(output, inputs, name: str = "-o") -> None:
    """Refuse an output path that is, or lies inside, any of ``inputs`` (files or
    directories the command reads), or — for an output directory — that holds one of
    them; paths are compared after resolving symlinks.  The one check every writer uses."""
    out = os.path.realpath(os.fspath(output))
    check_not_special(output, name)
    for inp in inputs:
        if inp is None:
            continue
        src = os.path.realpath(os.fspath(inp))
        if _inside(out, src):
            raise SrbfError(f"{name} {output}: is or lies inside the input {inp}, which it would overwrite; choose another path")
        if os.path.isdir(out) and _inside(src, out):
            raise SrbfError(f"{name} {output}: holds the input {inp}, which writing there could overwrite; choose another path")


# -- typed fields of manifests and headers ----------------------------------------------
def get_int(d: dict, key: str, lo: int, hi: int, where: str, error=SrbfError, default=None) -> int:
    """``d[key]`` as an integer in ``lo..hi`` (not a bool, not a float), or ``default`` when absent and given."""
    if key not in d and default is not None:
        return default
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, int):
        raise error(f"{where}: field {key!r} must be an integer, got {v!r}")
    if not lo <= v <= hi:
        raise error(f"{where}: field {key!r} = {v} is out of range {lo}..{hi}")
    return v


def get_number(d: dict, key: str, lo: float, hi: float, where: str, error=SrbfError, default=None, open_lo: bool = False) -> float:
    """``d[key]`` as a finite number in ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``)."""
    if key not in d and default is not None:
        return default
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise error(f"{where}: field {key!r} must be a finite number, got {v!r}")
    if not (lo < v if open_lo else lo <= v) or v > hi:
        raise error(f"{where}: field {key!r} = {v} is out of range {'(' if open_lo else '['}{lo}, {hi}]")
    return float(v)


def get_vec3(d: dict, key: str, where: str, error=SrbfError, nonzero: bool = True, default=None) -> np.ndarray:
    """``d[key]`` as three finite numbers (non-zero length with ``nonzero``)."""
    if key not in d and default is not None:
        return np.asarray(default, np.float64)
    v = d.get(key)
    if not isinstance(v, (list, tuple)) or len(v) != 3 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise error(f"{where}: field {key!r} must be three numbers, got {v!r}")
    a = np.asarray(v, np.float64)
    if not np.all(np.isfinite(a)) or (nonzero and np.linalg.norm(a) < 1e-12):
        raise error(f"{where}: field {key!r} must be three finite numbers{' of non-zero length' if nonzero else ''}, got {v!r}")
    return a


def get_irradiance(d: dict, where: str, error=SrbfError) -> np.ndarray:
    """``d['irradiance']``: one positive finite number or three (π when absent), as ``(3,)``."""
    v = d.get("irradiance", math.pi)
    vals = v if isinstance(v, (list, tuple)) else [v]
    if len(vals) not in (1, 3) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in vals):
        raise error(f"{where}: field 'irradiance' must be a number or three (R, G, B), got {v!r}")
    a = np.broadcast_to(np.asarray(vals, np.float64), (3,)).copy()
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise error(f"{where}: field 'irradiance' must be finite and > 0, got {v!r}")
    return a


def memory_budget() -> int:
    """Bytes a decode may allocate: ``SRBF_MAX_DECODE_BYTES`` if set, else half the machine's memory."""
    env = os.environ.get("SRBF_MAX_DECODE_BYTES")
    if env:
        try:
            v = int(float(env))
        except ValueError:
            raise SrbfError(f"SRBF_MAX_DECODE_BYTES must be a number of bytes, got {env!r}") from None
        if v <= 0:
            raise SrbfError(f"SRBF_MAX_DECODE_BYTES must be positive, got {env!r}")
        return v
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2)
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return 8 << 30


def parse_envmap(s) -> tuple:
    """``'SKY.exr[:ROTATE_DEG]'`` (or a built-in name) → ``(map, rotation degrees)``."""
    text = str(s)
    name, rot = text, 0.0
    head, sep, tail = text.rpartition(":")
    if sep and head:
        try:
            rot = float(tail)
            name = head
        except ValueError:
            pass
    if not math.isfinite(rot):
        raise SrbfError(f"--envmap rotation must be a finite number of degrees, got {s!r}")
    return name, rot


def parse_area(s, with_radiance: bool = False) -> dict:
    """``'CENTRE:EDGE_U:EDGE_V[:RADIANCE]'`` (X,Y,Z each; radiance R or R,G,B) → dict."""
    parts = str(s).split(":")
    if len(parts) != (4 if with_radiance else 3):
        raise SrbfError(f"--area must be CENTRE:EDGE_U:EDGE_V{':RADIANCE' if with_radiance else ''} (X,Y,Z each), got {s!r}")
    out = {k: parse_vec3(v, f"--area {k}") for k, v in zip(("centre", "edge_u", "edge_v"), parts)}
    if np.linalg.norm(np.cross(out["edge_u"], out["edge_v"])) < 1e-12:
        raise SrbfError("--area edges must span a rectangle (EDGE_U x EDGE_V is zero)")
    if with_radiance:
        r = np.broadcast_to(np.asarray(parse_intensity(parts[3], "--area radiance"), np.float64), (3,))
        if not np.all(np.isfinite(r)) or np.any(r < 0):
            raise SrbfError(f"--area radiance must be finite and >= 0, got {parts[3]!r}")
        out["radiance"] = r
    return out
