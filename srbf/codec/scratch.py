"""Scratch arrays on disk for the out-of-core coder (:mod:`srbf.codec.outofcore`): maps
(:class:`MapFile`) and coefficient planes (:class:`PlaneFile`) larger than memory, read
and written by explicit I/O — past the page cache (O_DIRECT) where they are larger than
it can keep."""
from __future__ import annotations

import errno
import fcntl
import logging
import os
import re
import socket
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .._errors import SrbfError
from ..io._exrzip import max_abs

__all__ = ["MapFile", "PlaneFile", "remove_stale_scratch"]

log = logging.getLogger("srbf")

#: a scratch file's name: its kind, the host and pid of the run that owns it, a unique tail
_OWNED = re.compile(r"^srbf-(maps|planes|scratch)-([A-Za-z0-9._]+)-(\d+)-[A-Za-z0-9_]+\.f32$")


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9.]", "_", socket.gethostname() or "host")


def remove_stale_scratch(directory) -> int:
    """Remove the scratch files in ``directory`` that runs on this host left when they died
    (``kill -9``, a power cut): a file is stale when its owner no longer holds its lock (the
    kernel drops a dead process's locks) — never one a live run holds, never one of another
    host's (its locks cannot be seen from here).  Says what it removed; returns the count."""
    d = os.fspath(directory or tempfile.gettempdir())
    try:
        names = os.listdir(d)
    except OSError:
        return 0
    host, gone, size = _host(), [], 0
    for n in names:
        m = _OWNED.match(n)
        if not m or m.group(2) != host or int(m.group(3)) == os.getpid():
            continue
        q = os.path.join(d, n)
        try:
            fd = os.open(q, os.O_RDWR | getattr(os, "O_NOFOLLOW", 0))
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # held by its owner while it runs
        except OSError:
            os.close(fd)
            continue
        try:
            size += os.fstat(fd).st_size
            os.unlink(q)
            gone.append(n)
        except OSError:
            pass
        finally:
            os.close(fd)
    if gone:
        log.warning(f"{d}: removed {len(gone)} scratch file(s) ({size / 2**20:.0f} MiB) that ended runs left behind")
    return len(gone)


_cleaned = set()  # (pid, directory): each directory is swept once per process

#: the alignment of O_DIRECT transfers (offset, length and buffer address)
_ALIGN = 4096
#: bytes copied at a time into an aligned buffer for a direct write of unaligned memory
_COPY_BYTES = 16 << 20


def _aligned_empty(count: int) -> np.ndarray:
    """``count`` float32, the first at an address aligned for O_DIRECT."""
    raw = np.empty(count * 4 + _ALIGN, np.uint8)
    off = (-raw.ctypes.data) % _ALIGN
    return raw[off : off + count * 4].view(np.float32)


class _Refused(Exception):
    """A direct write the file system refused (see :meth:`_Scratch._refused`)."""


def _mem_available() -> int:
    """The kernel's estimate of memory available to new work (page cache included), or 0."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


class _Scratch:
    """A float32 array of ``shape`` in a scratch file, read and written by explicit I/O
    (never memory-mapped: mapped pages would count as the process's memory).

    ``direct``: move aligned spans with O_DIRECT, past the page cache (the rest, and file
    systems without O_DIRECT, through it).  For scratch larger than the page cache can
    keep: each pass would otherwise evict what the next needs, and on this project's VM a
    buffered write runs at 0.76 GB/s and an uncached buffered read at 0.97, against 1.75
    and 3.3 direct (200 MB transfers).  ``size``: floats in the file if more than the
    shape's (padding)."""

    def __init__(self, shape, directory=None, prefix="srbf-scratch-", direct: bool = False, size: int | None = None):
        self.shape = tuple(int(s) for s in shape)
        self.size = int(np.prod(self.shape)) if size is None else int(size)
        self.dtype = np.dtype(np.float32)
        self._dfd, self._direct_off = None, False  # _direct_off: the file system refused a direct transfer
        where = os.path.abspath(directory or tempfile.gettempdir())
        if (os.getpid(), where) not in _cleaned:
            _cleaned.add((os.getpid(), where))
            remove_stale_scratch(where)
        try:  # the owner in the name, its lock held as long as the file is open (see remove_stale_scratch)
            fd, self.path = tempfile.mkstemp(prefix=f"{prefix}{_host()}-{os.getpid()}-", suffix=".f32", dir=directory)
        except OSError as e:
            raise SrbfError(f"{directory or tempfile.gettempdir()}: cannot make scratch space there ({e.strerror or e})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            pass  # a file system without locks: the name still says whose it is
        try:
            os.ftruncate(fd, self.size * 4)
        except OSError as e:
            os.close(fd)
            os.unlink(self.path)
            raise SrbfError(f"{self.path}: cannot make {self.size * 4 / 2**30:.1f} GiB of scratch space ({e.strerror or e})") from None
        self._fd = fd
        if direct and hasattr(os, "O_DIRECT"):
            try:
                self._dfd = os.open(self.path, os.O_RDWR | os.O_DIRECT)
            except OSError:  # e.g. tmpfs: the page cache it is
                self._dfd = None

    @property
    def ndim(self):
        return len(self.shape)

    def _direct_span(self, offset: int, nbytes: int, address: int | None) -> int:
        """Bytes from the start of a transfer at float ``offset`` that can go direct."""
        if self._dfd is None or self._direct_off or (offset * 4) % _ALIGN or (address is not None and address % _ALIGN):
            return 0
        return nbytes // _ALIGN * _ALIGN

    def _refused(self, e: OSError) -> bool:
        """A direct transfer refused as such (EINVAL: a file system that opens O_DIRECT but
        does not do it): the rest goes through the page cache."""
        if e.errno == errno.EINVAL:
            self._direct_off = True
            return True
        return False

    def _read(self, offset: int, count: int) -> np.ndarray:
        out = np.empty(count, np.float32) if self._dfd is None else _aligned_empty(count)
        mv = memoryview(out).cast("B")
        nd = self._direct_span(offset, mv.nbytes, out.ctypes.data)
        done = 0
        while done < mv.nbytes:
            direct = done < nd
            try:
                n = os.preadv(self._dfd if direct else self._fd, [mv[done:nd] if direct else mv[done:]], offset * 4 + done)
            except OSError as e:
                if direct and self._refused(e):
                    nd = 0
                    continue
                raise SrbfError(f"{self.path}: cannot read scratch data ({e.strerror or e})") from None
            if n <= 0:
                raise SrbfError(f"{self.path}: scratch file ended early")
            done += n
        return out

    def _pwrite(self, fd: int, mv, at: int) -> None:
        done = 0
        while done < mv.nbytes:
            try:
                n = os.pwritev(fd, [mv[done:]], at + done)
            except OSError as e:
                if fd == self._dfd and self._refused(e):
                    raise _Refused() from None
                raise SrbfError(f"{self.path}: cannot write scratch data ({e.strerror or e})") from None
            done += n

    def _write(self, offset: int, a: np.ndarray) -> None:
        a = np.ascontiguousarray(a, np.float32)
        mv = memoryview(a.reshape(-1)).cast("B")
        nd = self._direct_span(offset, mv.nbytes, None)
        try:
            if nd and a.ctypes.data % _ALIGN == 0:
                self._pwrite(self._dfd, mv[:nd], offset * 4)
            elif nd:  # unaligned memory: through an aligned buffer, a few MB at a time
                buf = memoryview(_aligned_empty(min(nd, _COPY_BYTES) // 4)).cast("B")
                for b0 in range(0, nd, buf.nbytes):
                    n = min(buf.nbytes, nd - b0)
                    buf[:n] = mv[b0 : b0 + n]
                    self._pwrite(self._dfd, buf[:n], offset * 4 + b0)
        except _Refused:
            nd = 0
        if nd < mv.nbytes:
            self._pwrite(self._fd, mv[nd:], offset * 4 + nd)

    def close(self) -> None:
        if self._dfd is not None:
            os.close(self._dfd)
            self._dfd = None
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
            try:
                os.unlink(self.path)
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __del__(self):  # pragma: no cover - a forgotten close still frees the disk
        try:
            self.close()
        except Exception:
            pass


class MapFile:
    """Maps ``(k, H, W, 3)`` float32 on disk, in strips of ``rows`` lines (one scratch
    file per strip, every map's lines of it), so that a consumer going down the image can
    give each strip's disk back when it is done with it (:meth:`release_above`).

    ``m[i]`` reads map i; ``m[:, rows, cols, :]`` with slices reads those lines of every
    map (what the coder's subsamples ask for); :meth:`read_rows`/:meth:`write_rows` a strip
    of lines of every map.  ``consumable``: the encoder may release strips as it codes
    (set by whoever made the maps only for the encoder)."""

    def __init__(self, k, H, W, directory=None, rows: int | None = None):
        self.shape = (int(k), int(H), int(W), 3)
        self.ndim, self.dtype = 4, np.dtype(np.float32)
        self.size = int(np.prod(self.shape))
        self.rows = int(rows) if rows else int(H)
        self.directory = directory
        self.consumable = False
        self._strips = {}
        self._line_max = np.full(int(H), -1.0)  # max |value| of each line as written (-1: not written)
        try:
            for y0 in range(0, H, self.rows):
                self._strips[y0] = _Scratch((k, min(self.rows, H - y0), W, 3), directory, "srbf-maps-")
        except BaseException:
            self.close()
            raise

    @property
    def path(self) -> str:
        return next(iter(self._strips.values())).path if self._strips else ""

    def _spans(self, y0: int, y1: int):
        """``(strip start, strip, first line, last line)`` of the strips lines y0..y1 cross."""
        for s0 in range(y0 // self.rows * self.rows, y1, self.rows):
            st = self._strips.get(s0)
            if st is None:
                raise SrbfError("maps on disk: these lines were released already")
            yield s0, st, max(y0, s0) - s0, min(y1, s0 + st.shape[1]) - s0

    def write_rows(self, y0: int, a) -> None:
        k, H, W, _ = self.shape
        a = np.asarray(a, np.float32)
        for r in range(a.shape[1]):  # each line's max |value| (NaN if it holds one): max_abs without a read
            self._line_max[y0 + r] = max_abs(a[:, r])
        for s0, st, r0, r1 in self._spans(y0, y0 + a.shape[1]):
            n = st.shape[1]
            for i in range(k):
                st._write((i * n + r0) * W * 3, a[i, s0 + r0 - y0 : s0 + r1 - y0])

    def read_rows(self, y0: int, y1: int) -> np.ndarray:
        k, H, W, _ = self.shape
        out = np.empty((k, y1 - y0, W, 3), np.float32)
        for s0, st, r0, r1 in self._spans(y0, y1):
            n = st.shape[1]
            for i in range(k):
                out[i, s0 + r0 - y0 : s0 + r1 - y0] = st._read((i * n + r0) * W * 3, (r1 - r0) * W * 3).reshape(r1 - r0, W, 3)
        return out

    def release_above(self, y: int) -> None:
        """Give back the disk of every strip that ends at or above line ``y``."""
        for s0 in list(self._strips):
            if s0 + self._strips[s0].shape[1] <= y:
                self._strips.pop(s0).close()

    def __getitem__(self, key):
        k, H, W, _ = self.shape
        if isinstance(key, (int, np.integer)):
            i = int(key)
            out = np.empty((H, W, 3), np.float32)
            for s0, st, r0, r1 in self._spans(0, H):
                n = st.shape[1]
                out[s0 + r0 : s0 + r1] = st._read((i * n + r0) * W * 3, (r1 - r0) * W * 3).reshape(r1 - r0, W, 3)
            return out
        if isinstance(key, tuple) and len(key) == 4 and key[0] == slice(None) and all(isinstance(s, slice) for s in key):
            ys = range(H)[key[1]]
            out = np.empty((k, len(ys), len(range(W)[key[2]]), len(range(3)[key[3]])), np.float32)
            for j, y in enumerate(ys):
                out[:, j] = self.read_rows(y, y + 1)[:, 0][:, key[2], key[3]]
            return out
        raise TypeError(f"MapFile takes m[i] or m[:, rows, cols, :], not {key!r}")

    def __len__(self):
        return self.shape[0]

    def max_abs(self, rows: int = 64) -> float:
        """max |value| over the maps (NaN if one is NaN): from what :meth:`write_rows`
        saw when every line was written through it, else read strip by strip."""
        k, H, W, _ = self.shape
        lm = self._line_max
        if lm.size and not (lm < 0).any():
            return float("nan") if np.isnan(lm).any() else float(lm.max())
        m = 0.0
        for y0 in range(0, H, rows):
            v = max_abs(self.read_rows(y0, min(H, y0 + rows)).reshape(1, -1))
            if not np.isfinite(v):
                return v
            m = max(m, v)
        return m

    def close(self) -> None:
        for st in self._strips.values():
            st.close()
        self._strips.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class PlaneFile(_Scratch):
    """Coefficient planes ``(N, H, W)`` float32 on disk that the rate search and the
    coder index like an array: ``p[i]``, ``p[i, rows, cols]`` and ``p[a:b]`` read plane(s)
    when asked; each thread keeps the last plane it read (the coder asks for one plane's
    subbands one after another), :meth:`forget` drops them.

    ``read_ahead``: planes read in the background past the last one asked for (the coder
    asks in increasing order, one pass per walk), so that a thread finds its next plane
    read when it is done with one — at 50 Mpx a plane is 200 MB, 0.06–0.12 s from disk
    direct against ~0.3 s to code it (3 walks of 149 planes in 75 s on 2 threads); each
    costs a plane of memory.

    ``direct``: O_DIRECT transfers (see :class:`_Scratch`); default when the planes are
    more than half the memory available (then no pass finds the last one's planes in the
    page cache anyway).  Each plane starts on an aligned offset (``stride`` floats)."""

    def __init__(self, N, H, W, directory=None, read_ahead: int = 0, direct: bool | None = None):
        stride = -(-H * W * 4 // _ALIGN) * _ALIGN // 4
        if direct is None:
            avail = _mem_available()
            direct = 0 < avail < 2 * N * stride * 4
        super().__init__((N, H, W), directory, "srbf-planes-", direct=direct, size=N * stride)
        self.stride = stride
        self._cache = {}
        self._lock = threading.Lock()
        self.read_ahead = int(read_ahead)
        self._ahead, self._taken, self._pool = {}, set(), None

    def _fetch(self, i: int) -> np.ndarray:
        _, H, W = self.shape
        return self._read(i * self.stride, H * W).reshape(H, W)

    def plane(self, i: int) -> np.ndarray:
        tid = threading.get_ident()
        hit = self._cache.get(tid)
        if hit is not None and hit[0] == i:
            return hit[1]
        with self._lock:
            fut = self._ahead.pop(i, None)
            if self.read_ahead > 0:
                if i == 0:  # a pass starts
                    self._taken.clear()
                self._taken.add(i)
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(1, thread_name_prefix="srbf-read-ahead")
                for j in range(i + 1, min(self.shape[0], i + 1 + self.read_ahead)):
                    if j not in self._taken and j not in self._ahead:
                        self._ahead[j] = self._pool.submit(self._fetch, j)
        a = fut.result() if fut is not None else self._fetch(i)
        with self._lock:
            self._cache[tid] = (i, a)
        return a

    def forget(self) -> None:
        with self._lock:
            self._cache.clear()
            for f in self._ahead.values():
                f.cancel()
            self._ahead.clear()

    def close(self) -> None:
        self.forget()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        super().close()

    def write_plane(self, i: int, a) -> None:
        _, H, W = self.shape
        with self._lock:
            f = self._ahead.pop(i, None)
        if f is not None:
            f.cancel()
            if not f.cancelled():
                f.exception()  # a read in flight finishes before the write
        self._write(i * self.stride, a)
        with self._lock:
            for t, (j, _) in list(self._cache.items()):
                if j == i:
                    del self._cache[t]

    def read_rows(self, i: int, y0: int, y1: int) -> np.ndarray:
        """Lines ``y0..y1`` of plane ``i`` ``(y1 - y0, W)``."""
        W = self.shape[2]
        return self._read(i * self.stride + y0 * W, (y1 - y0) * W).reshape(y1 - y0, W)

    def write_rows(self, y0: int, a) -> None:
        """Lines ``y0..`` of every plane from ``a`` ``(N, rows, W)``."""
        N, H, W = self.shape
        for i in range(N):
            self._write(i * self.stride + y0 * W, a[i])

    def __getitem__(self, key):
        if isinstance(key, (int, np.integer)):
            return self.plane(int(key))
        if isinstance(key, tuple) and isinstance(key[0], (int, np.integer)):
            return self.plane(int(key[0]))[key[1:]]
        if isinstance(key, slice):
            return np.stack([self.plane(i) for i in range(self.shape[0])[key]])
        raise TypeError(f"PlaneFile takes p[i], p[i, ...] or p[a:b], not {key!r}")
