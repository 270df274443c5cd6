"""A fast path for reading the EXR files srbf writes: single-part scanline images with
NONE, ZIPS or ZIP compression and HALF or FLOAT channels.

Decompressing the reference images dominates an end-to-end fit (1200 ZIP files of
512×512 RGB take ~5 s on two cores through OpenEXR's Python binding).  Here the zlib
streams go to libdeflate (the ``deflate`` package, which releases the GIL) and the ZIP
predictor and byte de-interleaving run compiled (numba, ``nogil``), straight into the
caller's buffer, bit for bit the same values as OpenEXR (``tests/test_exr.py``).

Anything else — tiles, multi-part or deep files, other compressions, subsampled or UINT
channels, a file that fails any consistency check — returns ``None`` and the caller
reads it through OpenEXR, which also reports the errors.  The format follows the OpenEXR
file layout document (magic, version flags, attribute header, offset table, chunks of
``y``, ``size``, data; ZIP: a zlib stream of the bytes split into even and odd halves
with a delta predictor biased by 128; a chunk whose compressed size is not smaller than
its raw size is stored raw).
"""
from __future__ import annotations

import struct
import sys

import numpy as np
from numba import njit

try:  # libdeflate; without it (or on a big-endian machine) every file goes through OpenEXR
    import deflate as _deflate
except ImportError:  # pragma: no cover - deflate is a core dependency
    _deflate = None
if sys.byteorder != "little":  # pragma: no cover - the words below are EXR's little-endian ones
    _deflate = None

__all__ = ["read_channels_fast", "read_rgb_fast", "read_planar_fast", "read_rows_fast", "max_abs"]

_MAGIC = 20000630
_CHUNK = struct.Struct("<ii")  # a scanline chunk's first line and data size
_MAX_RATIO = 1040  # deflate expands at most ~1032:1, so a header claiming more is corrupt
_LINES = {0: 1, 2: 1, 3: 16}  # NONE, ZIPS, ZIP: scanlines per chunk
_SIZE = {1: 2, 2: 4}  # HALF, FLOAT
_DTYPE = {1: np.dtype("<f2"), 2: np.dtype("<f4")}


_HI = np.uint64(0x8080808080808080)
_LO = np.uint64(0x7F7F7F7F7F7F7F7F)
_ONES = np.uint64(0x0101010101010101)
_M16 = np.uint64(0x0000FFFF0000FFFF)
_M8 = np.uint64(0x00FF00FF00FF00FF)
_M32 = np.uint64(0xFFFFFFFF)
_S8, _S16, _S32, _S56 = np.uint64(8), np.uint64(16), np.uint64(32), np.uint64(56)


@njit(cache=True, inline="always")
def _badd(a, b):
    """Byte-wise sum mod 256 of eight bytes packed in a uint64 (no carries between bytes)."""
    return ((a & _LO) + (b & _LO)) ^ ((a ^ b) & _HI)


@njit(cache=True, inline="always")
def _spread(x):
    """The four low bytes of ``x`` moved to the even bytes of a uint64."""
    x = x & _M32
    x = (x | (x << _S16)) & _M16
    return (x | (x << _S8)) & _M8


@njit(cache=True, inline="always")
def _predict(t):
    """Undo the ZIP predictor, ``d[i] = d[i-1] + t[i] - 128`` (``d[0] = t[0]``).

    Eight bytes at a time: the predictor is a running byte sum.  A first pass (independent
    per word, so it vectorizes) takes each uint64's prefix sum without carries between
    bytes; a second adds the running byte of the words before.  Biasing every byte by
    128 (its top bit) and starting from 128 leaves the first byte as it is."""
    n = t.shape[0]
    d = np.empty(n, np.uint8)
    nw = n // 8
    prev = np.uint64(128)
    if nw:
        tw = t[: nw * 8].view(np.uint64)
        dw = d[: nw * 8].view(np.uint64)
        for i in range(nw):
            s = tw[i] ^ _HI
            s = _badd(s, s << _S8)
            s = _badd(s, s << _S16)
            dw[i] = _badd(s, s << _S32)
        # the carries: a running sum of the words' top bytes (one add per word in the
        # dependency chain), then added to every byte of each word (vectorizes again)
        carry = np.empty(nw, np.uint64)
        run = np.int64(128)
        for i in range(nw):
            carry[i] = np.uint64(run & 255)
            run += np.int64(dw[i] >> _S56)
        for i in range(nw):
            dw[i] = _badd(dw[i], carry[i] * _ONES)
        prev = np.uint64(run & 255)
    p = np.int64(prev)
    for i in range(nw * 8, n):
        p = (p + np.int64(t[i]) - 128) & 255
        d[i] = np.uint8(p)
    return d


@njit(cache=True, inline="always")
def _interleave(d, out, o0):
    """``out[o0 + 2i] = d[i]``, ``out[o0 + 2i + 1] = d[half + i]`` (ZIP's two halves)."""
    n = d.shape[0]
    half = (n + 1) // 2
    if n % 16 == 0 and o0 % 8 == 0:  # whole words: 8 bytes of each half make 16 of the output
        hw = half // 8
        dw = d.view(np.uint64)
        ow = out[o0 : o0 + n].view(np.uint64)
        for w in range(hw):
            a = dw[w]
            b = dw[hw + w]
            ow[2 * w] = _spread(a) | (_spread(b) << _S8)
            ow[2 * w + 1] = _spread(a >> _S32) | (_spread(b >> _S32) << _S8)
    else:
        for i in range(half):
            out[o0 + 2 * i] = d[i]
        for i in range(n - half):
            out[o0 + 2 * i + 1] = d[half + i]


@njit(cache=True, nogil=True)
def _unzip_post(t, out, o0):
    """The raw bytes of a ZIP chunk ``t`` into ``out[o0:]``: undo the predictor, then
    interleave the two halves."""
    _interleave(_predict(t), out, o0)


@njit(cache=True, nogil=True)
def _gather_rgb(r32, out, y0, line, offs):
    """Raw FLOAT scanlines ``r32`` (uint32) of channels at byte offsets ``offs`` (R, G, B)
    within a line of ``line`` bytes into the uint32 view ``out[y0:, :, :]``.  Returns the
    largest ``bits & 0x7FFFFFFF``: the bits of the largest |value| (non-negative floats
    order as their bits do; above 0x7F800000 is a NaN, equal is an infinity)."""
    W = out.shape[1]
    top = np.uint32(0)
    mag = np.uint32(0x7FFFFFFF)
    for l in range(r32.shape[0] * 4 // line):
        row = out[y0 + l]
        for c in range(3):
            b = (l * line + offs[c]) // 4
            for x in range(W):
                u = r32[b + x]
                row[x, c] = u
                top = max(top, u & mag)
    return top


@njit(cache=True, nogil=True)
def _unzip_rgb(t, out, y0, line, offs):
    """A ZIP chunk of FLOAT channels straight into the (H, W, 3) uint32 view ``out``."""
    raw = np.empty(t.shape[0], np.uint8)
    _interleave(_predict(t), raw, 0)
    return _gather_rgb(raw.view(np.uint32), out, y0, line, offs)


@njit(cache=True, nogil=True)
def _max_mag(u):
    """The largest ``u & 0x7FFFFFFF`` of float32 bits ``u`` (see :func:`_gather_rgb`)."""
    top = np.uint32(0)
    mag = np.uint32(0x7FFFFFFF)
    for i in range(u.shape[0]):
        top = max(top, u[i] & mag)
    return top


@njit(cache=True, nogil=True)
def _unzip_lines(t, flat, y0, stride, per):
    """A ZIP chunk of FLOAT channels into lines ``y0…`` of an image whose line ``y`` is the
    ``per`` uint64 words ``flat[y·stride:]`` (lines anywhere in memory): predictor,
    interleave and scatter in one pass (output word ``g`` interleaves the bytes of the
    two halves' uint32 words ``g``).  Returns the bits of the largest |value|."""
    n = t.shape[0]
    d32 = _predict(t).view(np.uint32)
    h32 = n // 8  # the second half's first uint32 word
    mag = np.uint64(0x7FFFFFFF)
    top = np.uint64(0)
    for l in range(n // (8 * per)):
        row = flat[(y0 + l) * stride : (y0 + l) * stride + per]
        lo = d32[l * per : (l + 1) * per]
        hi = d32[h32 + l * per : h32 + (l + 1) * per]
        for q in range(per):
            w = _spread(np.uint64(lo[q])) | (_spread(np.uint64(hi[q])) << _S8)
            row[q] = w
            top = max(top, max(w & mag, (w >> _S32) & mag))
    return np.uint32(top)


def _bits_float(bits) -> float:
    """The float32 whose bits are ``bits`` (a :func:`_max_mag` result) as a Python float."""
    return float(np.array([bits], np.uint32).view(np.float32)[0])


def max_abs(a) -> float:
    """The largest |value| of a float32 array in one pass: NaN if a value is NaN, inf if
    one is infinite (the check the readers make as they decode)."""
    a = np.ascontiguousarray(a, np.float32)
    return _bits_float(_max_mag(a.reshape(-1).view(np.uint32))) if a.size else 0.0


def _parse_header(buf: bytes):
    """``(compression, (x0, y0, x1, y1), channels [(name, type)], end of header)`` or None."""
    if len(buf) < 8:
        return None
    magic, version = struct.unpack_from("<ii", buf, 0)
    # version 2, no tiles (0x200), long names allowed (0x400), no deep (0x800) or multi-part (0x1000)
    if magic != _MAGIC or version & 0xFF != 2 or version & 0x1A00:
        return None
    p, n = 8, len(buf)
    attrs = {}
    while True:
        if p >= n:
            return None
        if buf[p] == 0:
            p += 1
            break
        e = buf.find(b"\0", p)
        e2 = buf.find(b"\0", e + 1) if e >= 0 else -1
        if e < 0 or e2 < 0 or e2 + 5 > n:
            return None
        name, typ = buf[p:e], buf[e + 1 : e2]
        (size,) = struct.unpack_from("<i", buf, e2 + 1)
        p = e2 + 5
        if size < 0 or p + size > n:
            return None
        attrs[name] = (typ, buf[p : p + size])
        p += size
    try:
        typ, comp = attrs[b"compression"]
        typ_dw, dw = attrs[b"dataWindow"]
        typ_ch, cl = attrs[b"channels"]
        typ_lo, lo = attrs.get(b"lineOrder", (b"lineOrder", b"\0"))
    except KeyError:
        return None
    if typ != b"compression" or len(comp) != 1 or typ_dw != b"box2i" or len(dw) != 16 or typ_ch != b"chlist" or len(lo) != 1:
        return None
    if lo[0] not in (0, 1):  # increasing or decreasing Y (both write the offset table in y order); 2 is random
        return None
    box = struct.unpack("<4i", dw)
    channels = []
    q = 0
    while q < len(cl) and cl[q] != 0:
        e = cl.find(b"\0", q)
        if e < 0 or e + 17 > len(cl):
            return None
        name = cl[q:e].decode("utf-8", "replace")
        ptype, _lin, xs, ys = struct.unpack_from("<iB3xii", cl, e + 1)
        if ptype not in _SIZE or xs != 1 or ys != 1:
            return None
        channels.append((name, ptype))
        q = e + 17
    if not channels:
        return None
    return comp[0], box, channels, p


#: the channel list of srbf's own RGB files (OpenEXR stores channels sorted by name)
_BGR = [("B", 2), ("G", 2), ("R", 2)]


def _decode(path, mode: str = "channels", out=None):
    """Decode a file this module handles, else ``None``.

    ``"channels"``: ``(channels [(name, type)], rows (H, line bytes) uint8, W)``.
    ``"rgb"``: ``(image, amax)``, the ``(H, W, 3)`` float32 image of FLOAT channels R, G, B
    (``None`` for other channel sets), written into ``out`` when given, and its largest
    |value| (NaN if a value is NaN, inf if one is infinite).
    ``"planar"``: ``(image, amax)`` with ``image`` ``(H, 3, W)`` float32 in the file's own
    scanline layout, channels B, G, R (only files whose channels are exactly those, FLOAT);
    ``out`` may have lines apart (``out[y]`` contiguous, any stride between them).
    ``out`` of another shape than the file's gives ``None``."""
    if _deflate is None:
        return None
    try:
        with open(path, "rb") as f:
            buf = f.read()
    except OSError:
        return None
    hdr = _parse_header(buf)
    if hdr is None:
        return None
    comp, (x0, y0, x1, y1), channels, p = hdr
    if comp not in _LINES:
        return None
    W, H = x1 - x0 + 1, y1 - y0 + 1
    if W <= 0 or H <= 0 or W * H > 1 << 31:
        return None
    line = W * sum(_SIZE[t] for _, t in channels)
    if H * line > _MAX_RATIO * len(buf):  # more pixels than the file could hold: let OpenEXR judge
        return None
    lpc = _LINES[comp]
    nchunks = (H + lpc - 1) // lpc
    if p + 8 * nchunks > len(buf):
        return None
    top = 0
    if mode == "rgb":
        pos, b = {}, 0
        for name, ptype in channels:
            pos[name] = b
            b += W * _SIZE[ptype]
        if any(t != 2 for _, t in channels) or not all(c in pos for c in "RGB"):
            return None
        offs = np.array([pos[c] for c in "RGB"], np.int64)
        shape = (H, W, 3)
    elif mode == "planar":
        if channels != _BGR:
            return None
        shape = (H, 3, W)
    if mode == "channels":
        raw = np.empty(H * line, np.uint8)
    else:
        if out is None:
            img = np.empty(shape, np.float32)
        elif out.shape != shape or out.dtype != np.float32:
            return None
        else:
            img = out
        if mode == "rgb":
            if not img.flags.c_contiguous:
                return None
            out32 = img.view(np.uint32)
        elif not img[0].flags.c_contiguous:  # planar: each line contiguous, any stride between lines
            return None
        elif line % 8 == 0 and img.strides[0] % 8 == 0 and img.ctypes.data % 8 == 0 and img.strides[0] >= line:
            # the memory from the first line to the end of the last, as contiguous words
            span = ((H - 1) * img.strides[0] + line) // 8
            rows64 = np.lib.stride_tricks.as_strided(img.reshape(H, 3 * W)[0].view(np.uint64), (span,), (8,))
            stride64, per = img.strides[0] // 8, line // 8
        else:  # lines not a whole number of words: each chunk through a scratch
            rows64 = None
            scratch = np.empty(lpc * line, np.uint8)
    offsets = np.frombuffer(buf, "<u8", nchunks, p)
    seen = bytearray(nchunks)
    size = len(buf)
    view = memoryview(buf)
    for off in offsets.tolist():
        if off + 8 > size:
            return None
        y, n = _CHUNK.unpack_from(buf, off)
        c, r = divmod(y - y0, lpc)
        if r or not 0 <= c < nchunks or seen[c] or n < 0 or off + 8 + n > size:
            return None
        seen[c] = 1
        lines = min(lpc, H - c * lpc)
        expect = lines * line
        o0 = c * lpc * line
        data = view[off + 8 : off + 8 + n]
        if comp == 0 or n == expect:  # uncompressed, or stored raw because ZIP did not help
            if n != expect:
                return None
            chunk = np.frombuffer(data, np.uint8)
            if mode == "channels":
                raw[o0 : o0 + expect] = chunk
                continue
            chunk = chunk.copy()  # aligned
            if mode == "rgb":
                top = max(top, int(_gather_rgb(chunk.view(np.uint32), out32, c * lpc, line, offs)))
            else:
                top = max(top, int(_max_mag(chunk.view(np.uint32))))
                img[c * lpc : c * lpc + lines] = chunk.view(np.float32).reshape(lines, 3, W)
            continue
        try:
            t = _deflate.zlib_decompress(data, expect)
        except Exception:  # corrupt stream: OpenEXR reports it
            return None
        if len(t) != expect:
            return None
        t = np.frombuffer(t, np.uint8)
        if mode == "rgb":
            top = max(top, int(_unzip_rgb(t, out32, c * lpc, line, offs)))
        elif mode == "channels":
            _unzip_post(t, raw, o0)
        elif rows64 is not None:
            top = max(top, int(_unzip_lines(t, rows64, c * lpc, stride64, per)))
        else:
            _unzip_post(t, scratch, 0)
            top = max(top, int(_max_mag(scratch[:expect].view(np.uint32))))
            img[c * lpc : c * lpc + lines] = scratch[:expect].view(np.float32).reshape(lines, 3, W)
    if mode == "channels":
        return channels, raw.reshape(H, line), W
    return img, _bits_float(top)


def read_channels_fast(path):
    """``{channel name: (H, W) float32}`` of an EXR this module decodes, else ``None``."""
    r = _decode(path)
    if r is None:
        return None
    channels, rows, W = r
    out, b = {}, 0
    for name, ptype in channels:
        nb = W * _SIZE[ptype]
        out[name] = np.ascontiguousarray(rows[:, b : b + nb]).view(_DTYPE[ptype]).astype(np.float32, copy=False)
        b += nb
    return out


def read_rgb_fast(path, out=None):
    """``(image (H, W, 3) float32, max |value|)`` of an EXR whose channels are all FLOAT and
    include R, G, B, that this module decodes (into ``out`` when given and of that shape),
    else ``None`` (other layouts: :func:`read_channels_fast`).  The maximum is NaN where a
    value is NaN, inf where one is infinite: the finiteness check comes free."""
    return _decode(path, "rgb", out)


def read_planar_fast(path, out=None):
    """``(image (H, 3, W) float32, max |value|)`` in the file's scanline layout (channels
    B, G, R: each line holds W blue values, then W green, then W red) of an EXR whose
    channels are exactly B, G, R in FLOAT, decoded with no reordering at all; else
    ``None``.  For consumers to whom the order of pixel-channels does not matter."""
    return _decode(path, "planar", out)


def read_rows_fast(path, y0: int, y1: int):
    """``(lines y0 <= y < y1 as (y1 - y0, W, 3) float32, max |value|)`` of an EXR this
    module decodes whose channels are all FLOAT and include R, G, B, reading from disk only
    the header, the offset table and the chunks that hold those lines; else ``None`` (the
    caller then goes through OpenEXR, which also reports the errors)."""
    if _deflate is None:
        return None
    try:
        with open(path, "rb") as f:
            size = f.seek(0, 2)
            f.seek(0)
            head = f.read(1 << 16)
            hdr = _parse_header(head)
            if hdr is None and len(head) < size:  # a long header (many attributes)
                head += f.read(min(size, 1 << 24) - len(head))
                hdr = _parse_header(head)
            if hdr is None:
                return None
            comp, (x0, ya, x1, yb), channels, p = hdr
            if comp not in _LINES:
                return None
            W, H = x1 - x0 + 1, yb - ya + 1
            if W <= 0 or H <= 0 or W * H > 1 << 31 or not 0 <= y0 < y1 <= H:
                return None
            lpc = _LINES[comp]
            nchunks = (H + lpc - 1) // lpc
            f.seek(p)
            table = f.read(8 * nchunks)
            if len(table) != 8 * nchunks:
                return None
            offsets = np.frombuffer(table, "<u8").astype(np.int64)
            pos, b = {}, 0
            for name, ptype in channels:
                pos[name] = b
                b += W * _SIZE[ptype]
            line = b
            if any(t != 2 for _, t in channels) or not all(c in pos for c in "RGB"):
                return None
            offs = np.array([pos[c] for c in "RGB"], np.int64)
            c0, c1 = y0 // lpc, (y1 - 1) // lpc + 1  # chunks c0 .. c1 - 1
            want = offsets[c0:c1]
            if want.min() < p + 8 * nchunks or want.max() + 8 > size:
                return None
            later = offsets[offsets > want.max()]
            lo, hi = int(want.min()), int(later.min()) if later.size else size  # chunks never overlap
            f.seek(lo)
            buf = f.read(hi - lo)
    except OSError:
        return None
    if len(buf) != hi - lo:
        return None
    base = c0 * lpc
    img = np.empty((min(H, c1 * lpc) - base, W, 3), np.float32)
    out32 = img.view(np.uint32)
    view = memoryview(buf)
    top = 0
    for c, off in zip(range(c0, c1), (want - lo).tolist()):
        if off + 8 > len(buf):
            return None
        y, n = _CHUNK.unpack_from(buf, off)
        lines = min(lpc, H - c * lpc)
        expect = lines * line
        if y - ya != c * lpc or n < 0 or off + 8 + n > len(buf):
            return None
        data = view[off + 8 : off + 8 + n]
        if comp == 0 or n == expect:
            if n != expect:
                return None
            chunk = np.frombuffer(data, np.uint8).copy()
            top = max(top, int(_gather_rgb(chunk.view(np.uint32), out32, c * lpc - base, line, offs)))
            continue
        try:
            t = _deflate.zlib_decompress(data, expect)
        except Exception:
            return None
        if len(t) != expect:
            return None
        top = max(top, int(_unzip_rgb(np.frombuffer(t, np.uint8), out32, c * lpc - base, line, offs)))
    if y0 != base or y1 != base + img.shape[0]:
        img = img[y0 - base : y1 - base].copy()
        top = _max_mag(img.reshape(-1).view(np.uint32))  # only the lines asked for
    return img, _bits_float(top)
