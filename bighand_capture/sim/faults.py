"""Fault injection for the abuse tests and bench/faults.py (issue 14).

- hostile MCAP files: bombs and bad messages spliced into a real recording. ``splice_after_header``
  inserts whole records right after a file's Header record: every reader of this project scans records
  in file order, so the rest of the file stays readable and must still be read;
- ``run_tool``: a ``bighand-capture`` command in a child process with its peak resident memory;
- ``GatedHandler``: a control-socket handler that holds the server thread on request, to order events.
"""

from __future__ import annotations

import io
import os
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, McapRecord, Message

from bighand_capture.recording import proto
from bighand_capture.recording import schemas as S
from bighand_capture.recording.reader import _chunk_records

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


def lying_zstd_chunk(frame_bytes: int) -> Chunk:
    """A chunk declaring 1000 bytes whose zstd frame header declares ``frame_bytes`` (honestly, zeros)."""
    cobj = zstandard.ZstdCompressor(write_content_size=True).compressobj(size=frame_bytes)
    block = bytes(1 << 20)
    data = b"".join(cobj.compress(block) for _ in range(frame_bytes >> 20)) + cobj.flush()
    return Chunk(compression="zstd", data=data, message_start_time=0, message_end_time=0, uncompressed_crc=0,
                 uncompressed_size=1000)


def chunk_message_counts(path: Path) -> list[tuple[int, int]]:
    """(byte offset, messages) of every chunk of a finished file, from its own summary's chunk index."""
    data = path.read_bytes()
    with open(path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    out = []
    for ci in sorted(indexes, key=lambda c: c.chunk_start_offset):
        body = data[ci.chunk_start_offset + 9: ci.chunk_start_offset + ci.chunk_length]
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        out.append((ci.chunk_start_offset, sum(isinstance(r, Message) for r in _chunk_records(chunk))))
    return out


# The child reports its own peak from /proc/self/status VmHWM, the high-water mark of the memory it
# mapped after exec. Not ru_maxrss: Linux carries the parent's high-water mark across fork/vfork + exec
# into the child's ru_maxrss, so a child of a large test process would report the parent's size.
_PEAK_WRAPPER = """
import atexit, os, runpy, sys
def _peak():
    with open('/proc/self/status') as f:
        kb = next(int(line.split()[1]) for line in f if line.startswith('VmHWM:'))
    with open(os.environ['BIGHAND_PEAK_FILE'], 'w') as out:
        out.write(str(kb * 1024))
atexit.register(_peak)
sys.argv[0] = 'bighand-capture'
runpy.run_module('bighand_capture.cli.main', run_name='__main__')
"""


def run_tool(tmp: Path, *args: str, cwd: Path | None = None) -> tuple[int, int, str, str]:
    """(exit code, peak RSS bytes, stdout, stderr) of ``bighand-capture ARGS`` run in a child process.

    The peak is the child's own resident high-water mark (VmHWM), so nothing of this process counts.
    """
    so, se, peak = tmp / "stdout", tmp / "stderr", tmp / "peak_rss_bytes"
    peak.unlink(missing_ok=True)
    env = {**os.environ, "BIGHAND_PEAK_FILE": str(peak)}
    with open(so, "wb") as fo, open(se, "wb") as fe:
        code = subprocess.call([sys.executable, "-c", _PEAK_WRAPPER, *args], stdout=fo, stderr=fe, cwd=cwd,
                               env=env)
    if not peak.exists():
        raise RuntimeError(f"bighand-capture {' '.join(args)} exited {code} without reporting its peak memory "
                           f"(killed?): {se.read_text()[-2000:]}")
    return code, int(peak.read_text()), so.read_text(), se.read_text()


class GatedHandler:
    """Control handler recording request ids in order; a request with id "gate" holds the server thread
    until ``release`` is set (``entered`` says it is held). Answers status and record.stop."""

    def __init__(self) -> None:
        self.order: list[Any] = []
        self.entered = threading.Event()
        self.release = threading.Event()

    def __call__(self, req: dict[str, Any]) -> dict[str, Any]:
        from bighand_capture.control.socket_protocol import ControlError

        self.order.append(req.get("id"))
        if req.get("id") == "gate":
            self.entered.set()
            if not self.release.wait(60):
                raise ControlError("internal", "the gate was never released")
        if req["cmd"] in ("status", "record.stop"):
            return {"cmd": req["cmd"]}
        raise ControlError("unknown_command", req["cmd"])


def connect_burst(path: Path, n: int, socks: list[socket.socket]) -> int:
    """Start ``n`` non-blocking connects to a Unix socket at once (kept in ``socks`` for the caller to
    close); returns how many were refused because the listen backlog was full (EAGAIN)."""
    refused = 0
    for _ in range(n):
        s = socket.socket(socket.AF_UNIX)
        socks.append(s)
        s.setblocking(False)
        try:
            s.connect(str(path))
        except BlockingIOError:
            refused += 1
    return refused
