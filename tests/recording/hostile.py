"""Hostile MCAP files for the abuse tests (issue 14): bombs and bad messages spliced into a real recording.

``splice_after_header`` inserts whole records right after a file's Header record: every reader of this
project scans records in file order, so the rest of the file stays readable and must still be read.
"""

from __future__ import annotations

import struct
from pathlib import Path

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Chunk, McapRecord, Message

from bighand_capture.recording import proto
from bighand_capture.recording import schemas as S

_HEADER_AT = 8  # after the opening magic


def records_bytes(records: list[McapRecord]) -> bytes:
    """The serialised records (opcode, length, body each), via the mcap library's own writers."""
    b = RecordBuilder()
    for r in records:
        r.write(b)
    return bytes(b.end())


def splice_after_header(src: Path, dst: Path, records: list[McapRecord]) -> int:
    """Copy ``src`` to ``dst`` with ``records`` inserted after its Header; returns their byte offset."""
    data = src.read_bytes()
    (length,) = struct.unpack_from("<Q", data, _HEADER_AT + 1)
    at = _HEADER_AT + 9 + length
    dst.write_bytes(data[:at] + records_bytes(records) + data[at:])
    return at


def zstd_bomb_chunk(declared_bytes: int) -> Chunk:
    """A chunk of ~``declared_bytes / 30000`` bytes that honestly decompresses to ``declared_bytes``.

    Its content is one record of an unknown opcode (readers skip those) padded with zeros, compressed as a
    stream so building it never holds the decompressed bytes.
    """
    cobj = zstandard.ZstdCompressor(level=3).compressobj()
    parts = [cobj.compress(struct.pack("<BQ", 0x7F, declared_bytes - 9))]
    left, block = declared_bytes - 9, bytes(1 << 20)
    while left > 0:
        parts.append(cobj.compress(block[: min(left, len(block))]))
        left -= len(block)
    parts.append(cobj.flush())
    return Chunk(compression="zstd", data=b"".join(parts), message_start_time=0, message_end_time=0,
                 uncompressed_crc=0, uncompressed_size=declared_bytes)


def bad_messages(channel_base: int = 60000) -> list[McapRecord]:
    """Channels on known topics with: a depth image declaring 30000x30000, invalid protobuf, a JSON channel."""
    depth = proto.CompressedDepth(width=30000, height=30000, codec="rvl", data=b"\x00" * 16, sequence=7)
    return [
        Channel(id=channel_base, topic=S.TOPIC_DEPTH_COMPRESSED, message_encoding="protobuf", schema_id=0,
                metadata={}),
        Message(channel_id=channel_base, sequence=0, log_time=1, publish_time=1, data=depth.SerializeToString()),
        Channel(id=channel_base + 1, topic=S.TOPIC_DEPTH_META, message_encoding="protobuf", schema_id=0,
                metadata={}),
        Message(channel_id=channel_base + 1, sequence=0, log_time=1, publish_time=1, data=b"\x0a\xff\x01"),
        Channel(id=channel_base + 2, topic=S.TOPIC_ANNOTATION, message_encoding="json", schema_id=0, metadata={}),
        Message(channel_id=channel_base + 2, sequence=0, log_time=1, publish_time=1,
                data=b'{"depth_sequence": 1, "sync_class": "matched"}'),
    ]
