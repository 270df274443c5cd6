"""OpenEXR reading and atomic writing of float images.

Images are ``(H, W, 3)`` float32 RGB; named channel sets (``P.X``, ``N.Y``, ``A``...)
are dicts of ``(H, W)`` float32 arrays.
"""
from __future__ import annotations

import os
import tempfile

import numpy as np

from .._checks import check_not_special, regular_file
from .._errors import SrbfError
from . import _exrzip

__all__ = ["read_rgb", "read_rgb_into", "read_planar_into", "planar_to_rgb", "write_rgb", "read_channels", "write_channels", "atomic_path",
           "remove_stale_temporaries", "StripWriter", "read_rows", "exr_shape", "exr_is_finite", "LARGE_PIXELS"]


_TMP = ".tmp-"


def _owner(name: str):
    """The pid in a temporary's name ``.tmp-<pid>-…`` (None for other names)."""
    if not name.startswith(_TMP):
        return None
    head = name[len(_TMP):].split("-", 1)[0]
    return int(head) if head.isdigit() else -1  # -1: an older, unowned temporary


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(directory) -> int:
    """Delete the temporaries in ``directory`` whose writing process is no longer running
    (a killed run's leftovers); those of live processes are theirs.  Returns the count."""
    n = 0
    try:
        names = os.listdir(directory)
    except OSError:
        return 0
    for name in names:
        pid = _owner(name)
        if pid is not None and pid != os.getpid() and not _alive(pid):
            try:
                os.unlink(os.path.join(directory, name))
                n += 1
            except OSError:
                pass
    return n


class atomic_path:
    """Context manager yielding a temporary path beside ``path``; renamed onto it on success.

    The temporary is named ``.tmp-<pid>-…`` in the output's directory, so it belongs to
    the writing process: an exception removes it and leaves ``path`` untouched, and a
    later writer in that directory removes those of processes that died (a ``kill -9``),
    never those of a process still running.  Errors name ``path``, not the temporary.
    """

    def __init__(self, path, suffix: str | None = None):
        self.path = os.fspath(path)
        self.suffix = suffix if suffix is not None else os.path.splitext(self.path)[1]
        self.tmp = None

    def __enter__(self) -> str:
        if os.path.isdir(self.path):
            raise SrbfError(f"{self.path}: is a directory, not a file to write")
        check_not_special(self.path, "output")
        d = os.path.dirname(os.path.abspath(self.path))
        try:
            os.makedirs(d, exist_ok=True)
            remove_stale_temporaries(d)
            fd, self.tmp = tempfile.mkstemp(prefix=f"{_TMP}{os.getpid()}-", suffix="-" + os.path.basename(self.path) + self.suffix, dir=d)
        except OSError as e:
            raise SrbfError(f"{self.path}: cannot write ({e.strerror or e})") from None
        try:
            os.close(fd)
        except BaseException:  # Ctrl-C or SIGTERM right here: the temporary is not left behind
            self._discard()
            raise
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            mask = os.umask(0)
            os.umask(mask)
            try:
                os.chmod(self.tmp, 0o666 & ~mask)
                os.replace(self.tmp, self.path)
                return False
            except OSError as e:
                self._discard()
                raise SrbfError(f"{self.path}: cannot write ({e.strerror or e})") from None
        self._discard()
        if isinstance(exc, OSError) and not isinstance(exc, SrbfError):
            raise SrbfError(f"{self.path}: cannot write ({exc.strerror or exc})") from None
        return False

    def _discard(self):
        try:
            os.unlink(self.tmp)
        except OSError:
            pass


def _openexr():
    import OpenEXR

    return OpenEXR


def _write_exr(f, tmp: str, path) -> None:
    """``f.write(tmp)``; OpenEXR reports a full disk or a size limit as a bare RuntimeError
    naming the temporary: one line naming ``path`` and the reason instead."""
    try:
        f.write(tmp)
    except RuntimeError as e:
        reason = str(e).splitlines()[0].rsplit('". ', 1)[-1].strip().rstrip(".") if str(e) else type(e).__name__
        raise SrbfError(f"{os.fspath(path)}: cannot write the EXR ({reason})") from None


def write_rgb(path, image, half: bool = False) -> None:
    """Write an ``(H, W, 3)`` image to ``path`` as an RGB EXR, atomically (ZIP compression;
    float16 channels with ``half``, else float32)."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise SrbfError(f"an RGB image must have shape (H, W, 3), got {img.shape}")
    img = np.ascontiguousarray(img, dtype=np.float16 if half else np.float32)
    OpenEXR = _openexr()
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path, ".exr") as tmp:
        _write_exr(OpenEXR.File(header, {"RGB": img}), tmp, path)


def write_channels(path, channels: dict) -> None:
    """Write named ``(H, W)`` float32 channels to one EXR, atomically."""
    OpenEXR = _openexr()
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    data = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in channels.items()}
    with atomic_path(path, ".exr") as tmp:
        _write_exr(OpenEXR.File(header, data), tmp, path)


def read_channels(path) -> dict:
    """Read every channel of an EXR as ``{name: (H, W) float32}``.

    Raises
    ------
    SrbfError
        If the file is missing or cannot be decoded.
    """
    path = regular_file(path, "EXR file")
    fast = _exrzip.read_channels_fast(path)  # srbf's own files: libdeflate + compiled ZIP filter
    if fast is not None:
        return fast
    OpenEXR = _openexr()
    try:
        with OpenEXR.File(path, separate_channels=True) as f:
            return {k: np.asarray(c.pixels, dtype=np.float32) for k, c in f.channels().items()}
    except Exception as e:  # OpenEXR raises a bare RuntimeError/IOError on corrupt data
        raise SrbfError(f"{path}: not a readable EXR file ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None


def _read_rgb_openexr(path) -> np.ndarray:
    path = os.fspath(path)
    if os.path.isfile(path):
        OpenEXR = _openexr()
        try:  # the common case: OpenEXR hands R, G, B over interleaved, no restacking
            with OpenEXR.File(path) as f:
                chans = f.channels()
                if list(chans) == ["RGB"]:
                    px = chans["RGB"].pixels
                    if px.ndim == 3 and px.shape[-1] == 3:
                        return np.asarray(px, dtype=np.float32)
        except Exception:
            pass  # read_channels reports it
    ch = read_channels(path)
    names = list(ch)
    for r, g, b in (("R", "G", "B"),):
        if all(c in ch for c in (r, g, b)):
            return np.stack([ch[r], ch[g], ch[b]], axis=-1)
    if len(names) == 1:
        return np.repeat(ch[names[0]][..., None], 3, axis=-1)
    raise SrbfError(f"{os.fspath(path)}: EXR has no R, G, B channels (has {', '.join(names)})")


def read_rgb(path) -> np.ndarray:
    """Read the RGB EXR at ``path`` as ``(H, W, 3)`` float32 (a one-channel file is replicated)."""
    path = regular_file(path, "EXR file")
    fast = _exrzip.read_rgb_fast(path)
    if fast is not None:
        return fast[0]
    return _read_rgb_openexr(path)


def read_rgb_into(path, out: np.ndarray, expected: str = "the expected") -> float:
    """Read an RGB EXR into ``out`` (``(H, W, 3)`` float32, C-contiguous) and return its
    largest |value| (NaN if a value is NaN, inf if one is infinite), so that callers check
    finiteness and range without another pass.  srbf's own files decode straight into
    ``out``; others go through OpenEXR and are copied.

    Raises
    ------
    SrbfError
        If the file is missing, undecodable, or its size is not ``out``'s.
    """
    return _read_into(path, out, False, expected)


def read_planar_into(path, out: np.ndarray, expected: str = "the expected") -> float:
    """:func:`read_rgb_into` in the scanline layout of srbf's files: ``out`` is
    ``(H, 3, W)`` float32 (each line contiguous, any stride between lines), each line W
    blue values, then W green, then W red (:func:`planar_to_rgb` turns it back).  srbf's
    own files decode with no reordering; others are read by :func:`read_rgb` and
    rearranged."""
    return _read_into(path, out, True, expected)


def _read_into(path, out, planar: bool, expected: str) -> float:
    path = regular_file(path, "EXR file")
    fast = (_exrzip.read_planar_fast if planar else _exrzip.read_rgb_fast)(path, out)
    if fast is not None:
        return fast[1]
    # a planar read declines every channel set but B, G, R: the RGB fast path may still take it
    img = read_rgb(path) if planar else _read_rgb_openexr(path)
    H, W = (out.shape[0], out.shape[2]) if planar else out.shape[:2]
    if img.shape != (H, W, 3):
        raise SrbfError(f"{path}: shape {img.shape[:2]} differs from {expected} {H}x{W}")
    out[...] = img[:, :, ::-1].transpose(0, 2, 1) if planar else img
    return _exrzip.max_abs(img)


def planar_to_rgb(a: np.ndarray) -> np.ndarray:
    """``(..., H, 3, W)`` in :func:`read_planar_into`'s layout (B, G, R) as ``(..., H, W, 3)`` RGB (a view)."""
    return a[..., ::-1, :].swapaxes(-1, -2)


# -- strips: images larger than memory -------------------------------------------------
def _legacy_channels(names, half: bool):
    import Imath

    t = Imath.PixelType(Imath.PixelType.HALF if half else Imath.PixelType.FLOAT)
    return {c: Imath.Channel(t) for c in names}


class StripWriter:
    """Write an EXR of ``height`` lines top to bottom, a strip of lines at a time, so an
    image need never be whole in memory; atomic like :func:`write_rgb` (ZIP compression,
    float32 or float16 with ``half``).  The file is the same format :func:`write_rgb` and
    :func:`write_channels` write, and reads back with every reader here.

    ``channels``: ``("R", "G", "B")`` (the default; :meth:`write` takes ``(h, W, 3)``)
    or any names (``(h, W, len(channels))``, in that order).  Leaving the ``with``
    block before ``height`` lines were written raises and leaves no file.
    """

    def __init__(self, path, width: int, height: int, channels=("R", "G", "B"), half: bool = False):
        self.path, self.width, self.height = os.fspath(path), int(width), int(height)
        self.channels, self.half = tuple(channels), bool(half)
        self.rows = 0
        self._atomic = atomic_path(self.path, ".exr")
        self._out = None

    def __enter__(self):
        import Imath
        import OpenEXR

        tmp = self._atomic.__enter__()
        try:
            h = OpenEXR.Header(self.width, self.height)
            h["compression"] = Imath.Compression(Imath.Compression.ZIP_COMPRESSION)
            h["channels"] = _legacy_channels(self.channels, self.half)
            self._out = OpenEXR.OutputFile(tmp, h)
        except BaseException as e:
            self._atomic.__exit__(type(e), e, None)
            raise
        return self

    def write(self, rows) -> None:
        a = np.asarray(rows)
        C = len(self.channels)
        if a.ndim == 2 and C == 1:
            a = a[..., None]
        if a.ndim != 3 or a.shape[1:] != (self.width, C):
            raise SrbfError(f"{self.path}: a strip must have shape (lines, {self.width}, {C}), got {a.shape}")
        if self.rows + a.shape[0] > self.height:
            raise SrbfError(f"{self.path}: {self.rows + a.shape[0]} lines written to an image of {self.height}")
        dt = np.float16 if self.half else np.float32
        try:
            self._out.writePixels({c: np.ascontiguousarray(a[..., j], dtype=dt).tobytes() for j, c in enumerate(self.channels)}, a.shape[0])
        except (RuntimeError, OSError) as e:
            raise SrbfError(f"{self.path}: cannot write the EXR ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
        self.rows += a.shape[0]

    def __exit__(self, exc_type, exc, tb):
        try:
            if self._out is not None:
                self._out.close()
        except Exception as e:  # pragma: no cover - a close that fails is a write that failed
            if exc_type is None:
                exc_type, exc = SrbfError, SrbfError(f"{self.path}: cannot write the EXR ({e})")
        if exc_type is None and self.rows != self.height:
            exc_type, exc = SrbfError, SrbfError(f"{self.path}: {self.rows} of {self.height} lines written")
        if exc_type is None:
            return self._atomic.__exit__(None, None, None)
        self._atomic.__exit__(exc_type, exc, tb)
        if isinstance(exc, SrbfError) and exc_type is SrbfError and exc is not None and tb is None:
            raise exc
        return False


def _input(path):
    import OpenEXR

    path = regular_file(path, "EXR file")
    try:
        return path, OpenEXR.InputFile(path)
    except Exception as e:
        raise SrbfError(f"{path}: not a readable EXR file ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None


def exr_shape(path) -> tuple:
    """``(height, width, channel names)`` from an EXR's header (no pixels read)."""
    path, f = _input(path)
    try:
        h = f.header()
        dw = h["dataWindow"]
        return dw.max.y - dw.min.y + 1, dw.max.x - dw.min.x + 1, tuple(sorted(h["channels"]))
    finally:
        f.close()


def read_rows(path, y0: int, y1: int, channels=None) -> np.ndarray:
    """Lines ``y0 <= y < y1`` of an EXR as ``(y1 - y0, W, C)`` float32, reading only the
    blocks that hold them.  ``channels``: names in order (default ``R, G, B``; a
    one-channel file gives its channel three times)."""
    import Imath

    if channels is None or tuple(channels) == ("R", "G", "B"):
        fast = _exrzip.read_rows_fast(path, y0, y1) if os.path.isfile(path) else None
        if fast is not None:  # srbf's own files: only those chunks read, decoded without the GIL
            return fast[0]
    path, f = _input(path)
    try:
        h = f.header()
        dw = h["dataWindow"]
        H, W = dw.max.y - dw.min.y + 1, dw.max.x - dw.min.x + 1
        if not (0 <= y0 < y1 <= H):
            raise SrbfError(f"{path}: lines {y0}..{y1} are outside its {H} lines")
        have = list(h["channels"])
        names = list(channels) if channels else (["R", "G", "B"] if all(c in have for c in "RGB") else have[:1] * 3 if len(have) == 1 else None)
        if not names or any(c not in have for c in names):
            raise SrbfError(f"{path}: EXR has no {', '.join(channels or 'RGB')} channels (has {', '.join(have)})")
        ft = Imath.PixelType(Imath.PixelType.FLOAT)
        try:
            raw = f.channels(names, ft, dw.min.y + y0, dw.min.y + y1 - 1)
        except Exception as e:
            raise SrbfError(f"{path}: not a readable EXR file ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
        return np.stack([np.frombuffer(r, np.float32).reshape(y1 - y0, W) for r in raw], axis=-1)
    finally:
        f.close()


#: above this many pixels, checks on finished images read them in strips
LARGE_PIXELS = 1 << 22


def exr_is_finite(path, H, W, channels=None, rows: int = 256) -> bool:
    """True when the EXR at ``path`` is ``H`` x ``W``, decodes, and is finite, read
    ``rows`` lines at a time."""
    if not os.path.isfile(path):
        return False
    try:
        h, w, _ = exr_shape(path)
        if (h, w) != (H, W):
            return False
        for y0 in range(0, H, rows):
            if not np.all(np.isfinite(read_rows(path, y0, min(y0 + rows, H), channels))):
                return False
    except Exception:
        return False
    return True
