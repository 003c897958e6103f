"""Finding the next whole record after a corrupt one (issue 14 item 5), for the scanner in reader.py.

An MCAP record is opcode (1 byte) + length (8) + body. One corrupt length field would otherwise end the
readable part of a file: the scanner cannot know where the next record starts. Two ways back in:

- an intact summary (footer + closing magic at the end, summary CRC matching) lists every chunk's offset
  (ChunkIndex records) and repeats every Schema and Channel: the next chunk after the damage is taken
  from there, and the channels come from there too when the chunk that defined them is lost;
- without one, the bytes after the damage are searched for a Chunk record whose own framing is
  consistent (its length equals the sum of its fields, a known compression) and which the caller's
  check accepts (its CRC: see reader._scan_view), so a stray 0x06 inside a payload is not taken for one.

Hand-written: the mcap library's readers stop at the first bad record and its summary reader needs a
seekable, whole footer; neither resynchronises.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Schema
from mcap.stream_reader import MAGIC_SIZE

_HEADER = struct.Struct("<BQ")
_FOOTER = struct.Struct("<BQQQI")  # opcode, length 20, summary_start, summary_offset_start, summary_crc
_CHUNK_FIXED = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
_COMPRESSIONS = (b"", b"lz4", b"zstd")


@dataclass(slots=True)
class Summary:
    """What an intact summary section says: chunk offsets (ascending), schemas and channels, its start."""

    start: int
    chunk_offsets: list[int] = field(default_factory=list)
    schemas: list[Schema] = field(default_factory=list)
    channels: list[Channel] = field(default_factory=list)


def read_summary(data: Any) -> Summary | None:
    """The summary of a file whose footer, closing magic and summary CRC are intact; else None."""
    size = len(data)
    at = size - MAGIC_SIZE - _FOOTER.size
    if at < MAGIC_SIZE or data[size - MAGIC_SIZE:] != data[:MAGIC_SIZE]:
        return None
    op, length, start, _offsets, crc = _FOOTER.unpack_from(data, at)
    if op != Opcode.FOOTER or length != _FOOTER.size - _HEADER.size or not MAGIC_SIZE <= start <= at:
        return None
    if start == 0:
        return None  # a file written without a summary
    if crc != 0 and zlib.crc32(data[start: at + _FOOTER.size - 4]) != crc:
        return None
    summary = Summary(start)
    pos = start
    while pos + _HEADER.size <= at:
        rop, rlen = _HEADER.unpack_from(data, pos)
        body = pos + _HEADER.size
        if body + rlen > at:
            return None
        stream = ReadDataStream(io.BytesIO(data[body: body + rlen]))
        try:
            if rop == Opcode.CHUNK_INDEX:
                summary.chunk_offsets.append(ChunkIndex.read(stream).chunk_start_offset)
            elif rop == Opcode.SCHEMA:
                summary.schemas.append(Schema.read(stream))
            elif rop == Opcode.CHANNEL:
                summary.channels.append(Channel.read(stream))
        except Exception:  # noqa: BLE001 - a summary that does not parse is not intact
            return None
        pos = body + rlen
    summary.chunk_offsets.sort()
    return summary


def chunk_framing_ok(data: Any, pos: int) -> bool:
    """True when the bytes at ``pos`` frame a whole Chunk record: opcode, length = its fields, compression."""
    if pos + _HEADER.size + _CHUNK_FIXED.size > len(data):
        return False
    op, length = _HEADER.unpack_from(data, pos)
    body = pos + _HEADER.size
    if op != Opcode.CHUNK or body + length > len(data) or length < _CHUNK_FIXED.size + 8:
        return False
    start, end, _usize, _crc, clen = _CHUNK_FIXED.unpack_from(data, body)
    if clen > 4 or start > end or length < _CHUNK_FIXED.size + clen + 8:
        return False
    name_at = body + _CHUNK_FIXED.size
    if bytes(data[name_at: name_at + clen]) not in _COMPRESSIONS:
        return False
    (dlen,) = struct.unpack_from("<Q", data, name_at + clen)
    return length == _CHUNK_FIXED.size + clen + 8 + dlen


def next_chunk(data: Any, after: int, summary: Summary | None, accept: Callable[[int], bool]) -> int | None:
    """Offset of the first whole chunk starting after byte ``after`` that ``accept`` confirms, or None.

    With an intact summary its chunk index is used (and its start, where the data section ends, when no
    chunk follows); otherwise the bytes are searched for a consistently framed chunk.
    """
    if summary is not None:
        for off in summary.chunk_offsets:
            if off > after and chunk_framing_ok(data, off) and accept(off):
                return off
        return summary.start if summary.start > after else None
    pos = after
    limit = len(data)
    while True:
        pos = data.find(b"\x06", pos + 1, limit)
        if pos < 0:
            return None
        if chunk_framing_ok(data, pos) and accept(pos):
            return pos
