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
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor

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
from .ratecontrol import _log2_hist
from .transform import fwd97

__all__ = ["MapFile", "PlaneFile", "fit_to_file", "fit_strip", "strip_rows", "encode_planes_v2", "decode_bytes", "DEFAULT_STRIP_BYTES"]

#: bytes of images read per strip while fitting (all lights' lines of the strip)
DEFAULT_STRIP_BYTES = 256 << 20
#: planes the rate search's walks read ahead of the coder (:class:`PlaneFile`)
READ_AHEAD = 1


#: the alignment of O_DIRECT transfers (offset, length and buffer address)
_ALIGN = 4096
#: bytes copied at a time into an aligned buffer for a direct write of unaligned memory
_COPY_BYTES = 16 << 20


def _aligned_empty(count: int) -> np.ndarray:
    """``count`` float32, the first at an address aligned for O_DIRECT."""
    raw = np.empty(count * 4 + _ALIGN, np.uint8)
    off = (-raw.ctypes.data) % _ALIGN
    return raw[off : off + count * 4].view(np.float32)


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
        self._dfd = None
        try:
            fd, self.path = tempfile.mkstemp(prefix=prefix, suffix=".f32", dir=directory)
        except OSError as e:
            raise SrbfError(f"{directory or tempfile.gettempdir()}: cannot make scratch space there ({e.strerror or e})") from None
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
        if self._dfd is None or (offset * 4) % _ALIGN or (address is not None and address % _ALIGN):
            return 0
        return nbytes // _ALIGN * _ALIGN

    def _read(self, offset: int, count: int) -> np.ndarray:
        out = np.empty(count, np.float32) if self._dfd is None else _aligned_empty(count)
        mv = memoryview(out).cast("B")
        nd = self._direct_span(offset, mv.nbytes, out.ctypes.data)
        done = 0
        while done < mv.nbytes:
            fd = self._dfd if done < nd else self._fd
            n = os.preadv(fd, [mv[done:nd] if done < nd else mv[done:]], offset * 4 + done)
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
                raise SrbfError(f"{self.path}: cannot write scratch data ({e.strerror or e})") from None
            done += n

    def _write(self, offset: int, a: np.ndarray) -> None:
        a = np.ascontiguousarray(a, np.float32)
        mv = memoryview(a.reshape(-1)).cast("B")
        nd = self._direct_span(offset, mv.nbytes, None)
        if nd and a.ctypes.data % _ALIGN == 0:
            self._pwrite(self._dfd, mv[:nd], offset * 4)
        elif nd:  # unaligned memory: through an aligned buffer, a few MB at a time
            buf = memoryview(_aligned_empty(min(nd, _COPY_BYTES) // 4)).cast("B")
            for b0 in range(0, nd, buf.nbytes):
                n = min(buf.nbytes, nd - b0)
                buf[:n] = mv[b0 : b0 + n]
                self._pwrite(self._dfd, buf[:n], offset * 4 + b0)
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
    read when it is done with one — at 50 Mpx a plane is 200 MB, 0.1 s from disk
    against ~0.5 s to code it; each costs a plane of memory.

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
                     strip_bytes: int | None = None, hist_stride: int = 2):
    """The planes of :func:`srbf.codec.wavelet.encode_maps_v2` — frame and colour, then
    the wavelet — in a :class:`PlaneFile`, strip by strip and plane by plane.  Returns
    ``(PlaneFile, max |coefficient|, hist)``: ``hist`` the rate model's histograms of the
    planes (:func:`srbf.codec.ratecontrol._log2_hist` at ``hist_stride``), taken while each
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
            hist[i] = _log2_hist(p, L, 1, 2, hist_stride)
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

