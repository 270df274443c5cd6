"""The ``.srbf`` file (docs/design.md §5): one self-describing file, random access per map.

Layout (all integers little-endian)::

    magic      8 bytes   b"\\x89SRBF\\r\\n\\x1a"
    major      u16       format major version (readers reject an unknown major)
    minor      u16       minor version (additions readers may ignore)
    hlen       u32       length of the compressed header
    hcrc       u32       CRC-32 of the compressed header
    header     hlen      zlib-compressed UTF-8 JSON: basis, k, size, colour transform,
                         codec and quantizer parameters, light frame, irradiance, ...
    nchunks    u32
    table      nchunks × 12 bytes: map u16, channel u8, codec u8, length u32, crc32 u32
    tcrc       u32       CRC-32 of nchunks + table
    payload    the chunks, back to back in table order

A chunk's offset is the payload start plus the lengths before it, so
:func:`read_chunks` seeks straight to the chunks it is asked for.  Only this module
reads or writes the bytes of the file (docs/bitstream.md §2–3 describes them); every failure to parse raises
:class:`~srbf.FormatError` naming what is wrong.
"""
from __future__ import annotations

import json
import os
import struct
import zlib
from dataclasses import dataclass

from .._errors import FormatError
from ..io.exr import atomic_path

__all__ = ["MAGIC", "MAJOR", "MINOR", "Chunk", "SrbfFile", "write_file", "file_size", "read_header", "read_chunks", "CODEC_NAMES"]

MAGIC = b"\x89SRBF\r\n\x1a"
MAJOR = 1
MINOR = 0
_PRE = struct.Struct("<8sHHII")
_ENT = struct.Struct("<HBBII")
CODEC_NAMES = {0: "raw-f32", 1: "raw-f16", 2: "wavelet-v1"}
MAX_HEADER = 64 << 20  # compressed header bytes
MAX_HEADER_JSON = 16 << 20  # the header's JSON once inflated


@dataclass(frozen=True)
class Chunk:
    """One entry of the chunk table."""

    map: int
    channel: int
    codec: int
    length: int
    crc32: int
    offset: int = 0


@dataclass
class SrbfFile:
    """Parsed header and chunk table of a ``.srbf`` file."""

    path: str
    major: int
    minor: int
    header: dict
    chunks: list
    file_bytes: int
    header_bytes: int

    def chunk(self, m: int, c: int) -> Chunk:
        for ch in self.chunks:
            if ch.map == m and ch.channel == c:
                return ch
        raise FormatError(f"{self.path}: no chunk for map {m} channel {c}")


def _header_bytes(header: dict) -> bytes:
    return zlib.compress(json.dumps(header, separators=(",", ":"), sort_keys=True).encode(), 9)


def file_size(header: dict, payload_lengths) -> int:
    """The size in bytes of the file :func:`write_file` would write for ``header`` and
    chunks of these payload lengths (computed, nothing is written)."""
    lengths = list(payload_lengths)
    return _PRE.size + len(_header_bytes(header)) + 4 + _ENT.size * len(lengths) + 4 + sum(lengths)


def write_file(path, header: dict, chunks) -> int:
    """Write ``header`` and ``chunks`` (iterable of ``(map, channel, codec, bytes)``) atomically.

    Returns the file size in bytes.
    """
    hbytes = _header_bytes(header)
    chunks = list(chunks)
    table = struct.pack("<I", len(chunks))
    for m, c, codec, data in chunks:
        if not (0 <= m < 65536 and 0 <= c < 256 and codec in CODEC_NAMES):
            raise FormatError(f"bad chunk id ({m}, {c}, {codec})")
        table += _ENT.pack(m, c, codec, len(data), zlib.crc32(data))
    with atomic_path(path, ".srbf") as tmp:
        with open(tmp, "wb") as f:
            f.write(_PRE.pack(MAGIC, MAJOR, MINOR, len(hbytes), zlib.crc32(hbytes)))
            f.write(hbytes)
            f.write(table)
            f.write(struct.pack("<I", zlib.crc32(table)))
            for *_, data in chunks:
                f.write(data)
    return os.path.getsize(path)


def _read_exact(f, n: int, what: str, path: str) -> bytes:
    b = f.read(n)
    if len(b) != n:
        raise FormatError(f"{path}: file is truncated (in the {what})")
    return b


def read_header(path) -> SrbfFile:
    """Parse and verify magic, version, header and chunk table (no chunk payloads)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FormatError(f"{path}: no such file")
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        pre = f.read(_PRE.size)
        if len(pre) < 8 or pre[:8] != MAGIC:
            raise FormatError(f"{path}: not an .srbf file (wrong magic bytes)")
        if len(pre) < _PRE.size:
            raise FormatError(f"{path}: file is truncated (in the preamble)")
        _, major, minor, hlen, hcrc = _PRE.unpack(pre)
        if major != MAJOR:
            raise FormatError(f"{path}: .srbf format version {major}.{minor} is not supported (this reader knows {MAJOR}.x)")
        if hlen > min(MAX_HEADER, size):
            raise FormatError(f"{path}: header length {hlen} exceeds the file (truncated or corrupt)")
        hbytes = _read_exact(f, hlen, "header", path)
        if zlib.crc32(hbytes) != hcrc:
            raise FormatError(f"{path}: header checksum mismatch (corrupt file)")
        try:
            z = zlib.decompressobj()
            raw = z.decompress(hbytes, MAX_HEADER_JSON)
            if z.unconsumed_tail or not z.eof:
                raise FormatError(f"{path}: header inflates beyond {MAX_HEADER_JSON >> 20} MiB (corrupt or hostile file)")
            header = json.loads(raw.decode())
        except FormatError:
            raise
        except Exception:
            raise FormatError(f"{path}: header does not decode (corrupt file)") from None
        if not isinstance(header, dict):
            raise FormatError(f"{path}: header is not a JSON object")
        nb = _read_exact(f, 4, "chunk table", path)
        (n,) = struct.unpack("<I", nb)
        if n > 1 << 20 or n * _ENT.size > size:
            raise FormatError(f"{path}: chunk table size {n} is impossible (corrupt file)")
        tb = _read_exact(f, n * _ENT.size, "chunk table", path)
        (tcrc,) = struct.unpack("<I", _read_exact(f, 4, "chunk table", path))
        if zlib.crc32(nb + tb) != tcrc:
            raise FormatError(f"{path}: chunk table checksum mismatch (corrupt file)")
        off = f.tell()
        chunks = []
        for i in range(n):
            m, c, codec, length, crc = _ENT.unpack_from(tb, i * _ENT.size)
            if codec not in CODEC_NAMES:
                raise FormatError(f"{path}: chunk {i} has unknown codec {codec}")
            chunks.append(Chunk(m, c, codec, length, crc, off))
            off += length
        if off > size:
            raise FormatError(f"{path}: file is truncated ({size} bytes, the chunk table needs {off})")
        if off < size:
            raise FormatError(f"{path}: {size - off} bytes after the last chunk (corrupt file, or another file appended)")
    return SrbfFile(path, major, minor, header, chunks, size, _PRE.size + hlen)


def read_chunks(info: SrbfFile, wanted) -> dict:
    """Payloads of the chunks ``wanted`` (iterable of ``(map, channel)``), checksums verified.

    Only those byte ranges are read from the file.
    """
    out = {}
    with open(info.path, "rb") as f:
        for m, c in wanted:
            ch = info.chunk(m, c)
            f.seek(ch.offset)
            data = f.read(ch.length)
            if len(data) != ch.length:
                raise FormatError(f"{info.path}: file is truncated (in map {m} channel {c})")
            if zlib.crc32(data) != ch.crc32:
                raise FormatError(f"{info.path}: checksum mismatch in map {m} channel {c} (corrupt chunk)")
            out[(m, c)] = data
    return out
