"""Reading recordings: a record scanner that survives truncation, and the dataset build step's API.

``scan_records`` walks a file record by record (the mcap library's stream reader stops at the first
incomplete record and cannot say where the whole part ends, so the framing loop is here; every record
is parsed by the mcap library's record classes). It yields what is whole and leaves an ``Integrity``
report saying what is not.

``RecordingReader`` reads one file or a rotated set:
  - ``iter_annotated_frames()``: depth image (numpy) + its metadata + the annotation, paired by sequence;
  - ``iter_raw()``: raw tracker reads (with arrival ns), commands sent, changes of the tracker units'
    health flags, and depth frames as ``drivers.depth.frame.DepthFrame``, in capture-time order — what
    the dataset build step and the mock devices use;
  - ``iter_messages(topics)``: decoded protobuf messages of any channel.
"""

from __future__ import annotations

import heapq
import io
import json
import mmap
import os
import struct
import zlib
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import MAGIC_SIZE, CRCValidationError

from bighand_capture.recording import schemas as S
from bighand_capture.recording.annotation import FrameAnnotation
from bighand_capture.recording.codecs import DepthCodecError, check_depth_size, decode_depth, depth_to_mm
from bighand_capture.recording.resync import Summary, chunk_framing_ok, next_chunk, read_summary
from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")


class RecordingError(Exception):
    """A file is not an MCAP recording, or is not one of this project."""


@dataclass(slots=True)
class Integrity:
    """What a scan of one file found."""

    path: Path
    size_bytes: int = 0
    valid_bytes: int = 0  # offset where the last whole record ends
    complete: bool = False  # footer and closing magic present
    has_summary: bool = False
    chunks_ok: int = 0
    chunks_bad: int = (
        0  # whole chunks whose data failed to decompress or failed the CRC
    )
    messages: int = 0
    truncated_record: str = (
        ""  # opcode name of the record cut by the end of file ('' if none)
    )
    lost_time_range_ns: tuple[int, int] | None = (
        None  # log-time range of a cut chunk, when readable
    )
    lost_uncompressed_bytes: int = 0  # declared size of a cut chunk
    salvaged_messages: int = (
        0  # whole messages read from the cut chunk (CRC not checkable)
    )
    # messages on a known topic that could not be decoded (invalid protobuf, another encoding, a depth
    # image that does not decode): flagged in errors, counted here, skipped by the readers
    messages_undecodable: int = 0
    resyncs: int = 0  # corrupt records skipped by resynchronising on the next whole chunk
    bytes_skipped: int = 0  # bytes between a corrupt record and the whole record found after it
    errors: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True for a complete file with nothing bad in it."""
        return self.complete and not self.chunks_bad and not self.errors

    def describe(self) -> str:
        """One line for humans."""
        if self.ok:
            return f"{self.path}: complete, {self.messages} messages, {self.chunks_ok} chunks"
        parts = [
            f"{self.path}: INCOMPLETE" if not self.complete else f"{self.path}: damaged"
        ]
        parts.append(
            f"whole records up to byte {self.valid_bytes} of {self.size_bytes}"
        )
        if self.truncated_record:
            parts.append(
                f"cut {self.truncated_record} record ({self.size_bytes - self.valid_bytes} bytes lost)"
            )
        if self.lost_time_range_ns:
            a, b = self.lost_time_range_ns
            parts.append(
                f"lost chunk covered {(b - a) / 1e6:.1f} ms of log time ({self.lost_uncompressed_bytes} bytes)"
            )
        if self.salvaged_messages:
            parts.append(
                f"{self.salvaged_messages} whole messages salvaged from the cut chunk"
            )
        if self.chunks_bad:
            parts.append(f"{self.chunks_bad} corrupt chunks skipped")
        if self.resyncs:
            parts.append(f"{self.resyncs} corrupt records skipped ({self.bytes_skipped} bytes)")
        if self.messages_undecodable:
            parts.append(f"{self.messages_undecodable} undecodable messages skipped")
        parts.extend(self.errors)
        return "; ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "ok": self.ok,
            "complete": self.complete,
            "has_summary": self.has_summary,
            "size_bytes": self.size_bytes,
            "valid_bytes": self.valid_bytes,
            "chunks_ok": self.chunks_ok,
            "chunks_bad": self.chunks_bad,
            "messages": self.messages,
            "truncated_record": self.truncated_record,
            "lost_time_range_ns": list(self.lost_time_range_ns)
            if self.lost_time_range_ns
            else None,
            "lost_uncompressed_bytes": self.lost_uncompressed_bytes,
            "salvaged_messages": self.salvaged_messages,
            "messages_undecodable": self.messages_undecodable,
            "resyncs": self.resyncs,
            "bytes_skipped": self.bytes_skipped,
            "errors": list(self.errors),
        }


def _opcode_name(op: int) -> str:
    try:
        return Opcode(op).name
    except ValueError:
        return f"opcode 0x{op:02x}"


def scan_records(
    path: Path | str, integrity: Integrity | None = None, salvage: bool = True
) -> Iterator[Any]:
    """Yield the whole records of an MCAP file in file order, chunks expanded into their records.

    Yields Header, Schema, Channel, Message, Metadata, Attachment records (index and summary records
    are skipped: they are rebuilt by the writer). Stops quietly at a truncated or corrupt tail, filling
    ``integrity`` with what was found. A chunk cut by the end of the file (a write interrupted by a full
    disk or a power cut) is decompressed as far as it goes and its whole records are yielded too
    (``salvage``; counted in ``integrity.salvaged_messages``: their CRC cannot be checked). Raises
    RecordingError when the file is not MCAP at all.
    """
    path = Path(path)
    integ = integrity if integrity is not None else Integrity(path)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size < MAGIC_SIZE:
            raise RecordingError(f"{path} is not an MCAP file ({size} bytes)")
        # mmap: files are many GB; pages are read on demand and dropped by the kernel behind us
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            yield from _scan(path, data, integ, salvage)


def head_records(path: Path | str) -> list[Any]:
    """The Metadata and Attachment records before the first chunk or message of an MCAP file: where the
    writer puts the session's, read without decompressing a chunk.

    Why not ``scan_records`` up to the first message: that decompresses and parses the whole first chunk
    (~50 ms of a 24 MB demo-sized file, a fifth of an export's per-frame overhead). Stops quietly at the
    first record whose framing is wrong (a damaged head): callers fall back to the summary, then to a
    full scan.
    """
    out: list[Any] = []
    with open(path, "rb") as f:
        if f.read(MAGIC_SIZE) != MCAP_MAGIC:
            raise RecordingError(f"{path} is not an MCAP file (bad magic)")
        size = os.fstat(f.fileno()).st_size
        pos = MAGIC_SIZE
        while pos + _RECORD_HEADER.size <= size:
            op, length = _RECORD_HEADER.unpack(f.read(_RECORD_HEADER.size))
            body_start = pos + _RECORD_HEADER.size
            if op in (Opcode.CHUNK, Opcode.MESSAGE, Opcode.DATA_END, Opcode.FOOTER) or body_start + length > size:
                break
            if op in (Opcode.METADATA, Opcode.ATTACHMENT):
                try:
                    out.append(_parse(op, ReadDataStream(io.BytesIO(f.read(length))), length))
                except Exception:  # noqa: BLE001 - a damaged head: the caller's fallbacks decide
                    break
            else:
                f.seek(body_start + length)
            pos = body_start + length
    return out


def _scan(path: Path, data: Any, integ: Integrity, salvage: bool) -> Iterator[Any]:
    view = memoryview(data)
    try:
        yield from _scan_view(path, data, view, integ, salvage)
    finally:
        view.release()


def _salvage_cut_chunk(body: bytes, integ: Integrity) -> Iterator[Any]:
    """Whole records at the start of a chunk whose end was never written (uncompressed, lz4 or zstd)."""
    if len(body) < 32:
        return
    (clen,) = struct.unpack_from("<I", body, 28)
    head = 32 + clen + 8
    if len(body) < head:
        return
    compression = body[32 : 32 + clen].decode("utf-8", "replace")
    payload = body[head:]
    # never more than the chunk declared, and never more than the cap (the declared size may be garbage)
    (declared,) = struct.unpack_from("<Q", body, 16)
    limit = min(declared, MAX_CHUNK_UNCOMPRESSED_BYTES)
    try:
        if compression == "":
            inner = payload[:limit]
        elif compression == "lz4":
            import lz4.frame

            inner = lz4.frame.LZ4FrameDecompressor().decompress(payload, max_length=limit)
        elif compression == "zstd":
            import zstandard

            reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(payload))
            parts, got = [], 0
            while got < limit and (part := reader.read(min(1 << 20, limit - got))):
                parts.append(part)
                got += len(part)
            inner = b"".join(parts)
        else:
            return
    except Exception as exc:  # noqa: BLE001 - partial streams may fail; then nothing is salvaged
        integ.errors.append(
            f"cut {compression or 'uncompressed'} chunk could not be decompressed: {exc}"
        )
        return
    pos = 0
    while pos + 9 <= len(inner):
        op, length = _RECORD_HEADER.unpack_from(inner, pos)
        if pos + 9 + length > len(inner):
            break
        stream = ReadDataStream(io.BytesIO(inner[pos + 9 : pos + 9 + length]))
        try:
            rec = _parse(op, stream, length)
        except Exception:  # noqa: BLE001 - the cut may leave garbage; stop at the first bad record
            break
        pos += 9 + length
        if isinstance(rec, (Schema, Channel, Message)):
            if isinstance(rec, Message):
                integ.salvaged_messages += 1
                integ.messages += 1
            yield rec


_MESSAGE_FIXED = struct.Struct("<HIQQ")  # Message record: channel id, sequence, log time, publish time

# The largest decompressed chunk this reader accepts (FORMAT.md "Limits"). The writer closes a chunk at
# chunk_max_bytes (at most MAX_CHUNK_UNCOMPRESSED_BYTES / 2) plus one message, so no file of ours comes near
# it; a chunk declaring more is refused before anything is allocated (a 33 KB zstd chunk can declare GBs).
MAX_CHUNK_UNCOMPRESSED_BYTES = 64 * 1024 * 1024


def _check_chunk_size(declared: int) -> None:
    if declared > MAX_CHUNK_UNCOMPRESSED_BYTES:
        raise RecordingError(f"chunk declares {declared} uncompressed bytes, more than the "
                             f"{MAX_CHUNK_UNCOMPRESSED_BYTES} this reader accepts (corrupt or hostile)")


def _decompress_chunk(chunk: Chunk) -> bytes:
    """A chunk's records, decompressed to exactly its declared size (capped) or a RecordingError.

    The declared size is checked against the cap before decompressing, the zstd frame's own declared
    size against the chunk's (zstandard allocates what the frame header says), and the output is
    limited to the declared size, so no chunk costs more than MAX_CHUNK_UNCOMPRESSED_BYTES of memory.
    """
    declared = chunk.uncompressed_size
    if chunk.compression == "":
        if declared != len(chunk.data):
            raise RecordingError(f"uncompressed chunk declares {declared} bytes but holds {len(chunk.data)}")
        return bytes(chunk.data)
    _check_chunk_size(declared)
    if chunk.compression == "zstd":
        import zstandard

        try:
            framed = zstandard.frame_content_size(chunk.data)
            if framed not in (-1, declared):
                raise RecordingError(f"zstd frame declares {framed} bytes, the chunk {declared}")
            data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=declared)
        except zstandard.ZstdError as exc:
            raise RecordingError(f"zstd chunk does not decompress within its declared {declared} bytes: "
                                 f"{exc}") from None
    elif chunk.compression == "lz4":
        import lz4.frame

        d = lz4.frame.LZ4FrameDecompressor()
        data = d.decompress(chunk.data, max_length=declared)
        if not d.eof:
            raise RecordingError(f"lz4 chunk decompresses to more than its declared {declared} bytes "
                                 f"(or is cut short)")
    else:
        raise RecordingError(f"chunk compression {chunk.compression!r} is not supported (zstd, lz4 or none)")
    if len(data) != declared:
        raise RecordingError(f"{chunk.compression} chunk decompresses to {len(data)} bytes, declares {declared}")
    return data


def _chunk_records(chunk: Chunk) -> list[Any]:
    """The Schema, Channel and Message records of a chunk (what mcap's ``breakup_chunk`` returns).

    Why not ``breakup_chunk``: it parses every message with six small stream reads (~10 us of
    Python each); a message's fixed fields are unpacked here with one ``struct.unpack_from`` on the
    decompressed chunk. Decompression and the CRC check are mcap's (``get_chunk_data_stream``-alike:
    zstd, lz4, none; a CRC of 0 means not computed). Raises on a bad CRC, an unknown compression or
    a record running past the chunk's end: nothing of such a chunk is returned.
    """
    data = _decompress_chunk(chunk)
    if chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
    records: list[Any] = []
    pos, end = 0, len(data)
    unpack_header, unpack_message = _RECORD_HEADER.unpack_from, _MESSAGE_FIXED.unpack_from
    while pos < end:
        if pos + 9 > end:
            raise RecordingError(f"chunk ends inside a record header at byte {pos} of {end}")
        op, length = unpack_header(data, pos)
        body, pos = pos + 9, pos + 9 + length
        if pos > end:
            raise RecordingError(f"{_opcode_name(op)} record of {length} bytes runs past the chunk's end")
        if op == Opcode.MESSAGE:
            if length < _MESSAGE_FIXED.size:
                raise RecordingError(f"message record of {length} bytes is shorter than its fixed fields")
            channel_id, sequence, log_time, publish_time = unpack_message(data, body)
            records.append(Message(channel_id=channel_id, log_time=log_time, data=data[body + 22: pos],
                                   publish_time=publish_time, sequence=sequence))
        elif op == Opcode.CHANNEL:
            records.append(Channel.read(ReadDataStream(io.BytesIO(data[body:pos]))))
        elif op == Opcode.SCHEMA:
            records.append(Schema.read(ReadDataStream(io.BytesIO(data[body:pos]))))
        # other records in a chunk: not defined by MCAP; skipped as mcap does
    return records


def _scan_view(
    path: Path, data: Any, view: memoryview, integ: Integrity, salvage: bool
) -> Iterator[Any]:
    integ.size_bytes = len(data)
    if data[:MAGIC_SIZE] != MCAP_MAGIC:
        raise RecordingError(
            f"{path} is not an MCAP file (bad magic {bytes(data[:8])!r})"
        )
    pos = MAGIC_SIZE
    integ.valid_bytes = pos
    summary: Summary | None = None  # read on the first corrupt record only (a long file's summary is large)
    summary_read = summary_channels_given = False

    def chunk_is_whole(off: int) -> bool:  # a resync candidate: parses, decompresses, CRC matches
        (n,) = struct.unpack_from("<Q", data, off + 1)
        try:
            _chunk_records(Chunk.read(ReadDataStream(io.BytesIO(view[off + 9: off + 9 + n]))))
        except Exception:  # noqa: BLE001 - not a chunk after all
            return False
        return True

    while True:
        if pos + _RECORD_HEADER.size > len(data):
            if pos < len(data):
                integ.truncated_record = "record header"
            break
        op, length = _RECORD_HEADER.unpack_from(data, pos)
        body_start = pos + _RECORD_HEADER.size
        bad = _framing_problem(data, pos, op, length)
        record = None
        if bad is None:
            stream = ReadDataStream(io.BytesIO(view[body_start: body_start + length]))  # copies one record
            try:
                record = _parse(op, stream, length)
            except Exception as exc:  # noqa: BLE001 - corrupt: resynchronise below
                bad = f"unparseable: {exc}"
        if bad is not None:
            if not summary_read:
                summary, summary_read = read_summary(data), True
            nxt = next_chunk(data, pos, summary, chunk_is_whole)
            if nxt is not None:  # a corrupt record, not the end of the file: skip to the next whole one
                integ.resyncs += 1
                integ.bytes_skipped += nxt - pos
                _add_error(integ, f"corrupt {_opcode_name(op)} record at byte {pos} ({bad}): skipped "
                                  f"{nxt - pos} bytes to the next whole record at byte {nxt}"
                                  + (" (from the summary's chunk index)" if summary is not None else ""))
                if summary is not None and not summary_channels_given:  # the lost part may have defined them
                    summary_channels_given = True
                    yield from summary.schemas
                    yield from summary.channels
                pos = nxt
                continue
        if bad is not None and body_start + length <= len(data):
            integ.errors.append(f"unparseable {_opcode_name(op)} record at byte {pos}: {bad}")
            break
        if bad is not None:
            integ.truncated_record = _opcode_name(op)
            if op == Opcode.CHUNK and body_start + 24 <= len(data):
                start, end, usize = struct.unpack_from("<QQQ", data, body_start)
                integ.lost_time_range_ns = (start, end)
                integ.lost_uncompressed_bytes = usize
                if salvage:
                    for r in _salvage_cut_chunk(bytes(view[body_start:]), integ):
                        yield r
            break
        pos = body_start + length
        if isinstance(record, Chunk):
            try:
                inner = _chunk_records(record)
            except Exception as exc:  # noqa: BLE001 - skip the chunk, count it, go on
                integ.chunks_bad += 1
                integ.errors.append(f"corrupt chunk at byte {body_start - 9}: {exc}")
                integ.valid_bytes = pos
                continue
            integ.chunks_ok += 1
            for r in inner:
                if isinstance(r, Message):
                    integ.messages += 1
                yield r
        elif isinstance(record, Footer):
            integ.valid_bytes = pos
            integ.complete = data[pos : pos + MAGIC_SIZE] == MCAP_MAGIC
            if not integ.complete:
                integ.errors.append("footer not followed by the closing magic")
            integ.has_summary = record.summary_start != 0
            return
        elif isinstance(record, DataEnd):
            pass
        elif record is not None:
            if isinstance(record, Message):
                integ.messages += 1
            yield record
        integ.valid_bytes = pos


def _framing_problem(data: Any, pos: int, op: int, length: int) -> str | None:
    """Why the record header at ``pos`` cannot be right (None when it can): past the end of the file, an
    opcode MCAP does not define (below the user range 0x80), or a chunk whose fields disagree with its length.
    """
    if pos + _RECORD_HEADER.size + length > len(data):
        return f"length {length} runs past the end of the file"
    if op < 0x80:
        try:
            Opcode(op)
        except ValueError:
            return f"opcode 0x{op:02x} is not an MCAP record"
    if op == Opcode.CHUNK and not chunk_framing_ok(data, pos):
        return f"chunk fields disagree with its length {length}"
    return None


def _parse(op: int, stream: ReadDataStream, length: int) -> Any:
    if op == Opcode.HEADER:
        return Header.read(stream)
    if op == Opcode.SCHEMA:
        return Schema.read(stream)
    if op == Opcode.CHANNEL:
        return Channel.read(stream)
    if op == Opcode.MESSAGE:
        return Message.read(stream, length)
    if op == Opcode.CHUNK:
        return Chunk.read(stream)
    if op == Opcode.METADATA:
        return Metadata.read(stream)
    if op == Opcode.ATTACHMENT:
        return Attachment.read(stream)
    if op == Opcode.DATA_END:
        return DataEnd.read(stream)
    if op == Opcode.FOOTER:
        return Footer.read(stream)
    return None  # index / summary records: not needed for reading in order


def rotated_set(path: Path | str) -> list[Path]:
    """The files of a rotated recording given its first file (``x.mcap`` -> x.mcap, x.0001.mcap, ...)."""
    first = Path(path)
    rest = sorted(first.parent.glob(f"{first.stem}.[0-9][0-9][0-9][0-9].mcap"))
    return [first, *rest]


MM_SCALE_M = 0.001  # depth_scale_m of an image in millimetres


@dataclass(slots=True)
class AnnotatedFrame:
    """One depth frame with its annotation, as the dataset build step consumes it."""

    depth: np.ndarray  # (height, width) uint16, device units (x depth_scale_m = metres)
    depth_scale_m: float
    meta: Any  # bighand.v1.DepthFrameMeta (sequence, capture_ns, device_time_ns, domain, flags, ...)
    annotation: FrameAnnotation
    source: Path  # the file the frame came from
    log_time_ns: int

    @property
    def depth_mm(self) -> np.ndarray:
        """Depth in millimetres as uint16 (rounded; 0 = no measurement): ``depth`` itself when the frame
        was read in mm (``iter_annotated_frames(in_mm=True)``)."""
        if self.depth_scale_m == MM_SCALE_M and self.depth.dtype == np.uint16:
            return self.depth  # rint(v * 0.001 * 1000.0) == v for every uint16 v: nothing to convert
        return depth_to_mm(self.depth, self.depth_scale_m)


@dataclass(slots=True, frozen=True)
class TrackerRead:
    """One transport read of one tracker unit, as recorded on /tracker/unitN/raw."""

    unit: int
    arrival_ns: int
    data: bytes
    transport: str


@dataclass(slots=True, frozen=True)
class TrackerCommandSent:
    """One command written to a tracker unit (/tracker/unitN/commands)."""

    unit: int
    sent_ns: int
    data: bytes
    text: str


@dataclass(slots=True, frozen=True)
class TrackerPortFlagsChange:
    """The health flags a tracker unit's records carry from its read arriving at ``before_read_ns`` on.

    Recorded on /tracker/unitN/port_flags when the flags a unit's decoder puts on its records changed:
    the driver's health probes (real hardware; see ``devices.hardware.HardwareTrackerSource``) or, in a
    session of the mock devices, the changes of the session they play and ``sensor_flags`` faults
    (``devices.mock``); and with a recording's first read of a unit that starts flagged. ``flags`` maps every port of the
    unit (0-based) to its ``SensorFlags`` bits (0: healthy); it replaces the flags in force before. A
    consumer decoding the raw reads sets them on its decoder (``RecordDecoder.set_port_flags``) before
    feeding that read, as replay does, to get the records the live service got.
    """

    unit: int
    before_read_ns: int
    flags: dict[int, int]
    stream_restarted: bool = False  # the read starts a new stream: restart the decoder (RecordDecoder.restart_stream)
    stream_resumed: bool = False  # and that stream continues the unit's measurement cycle (TrackerClock.expect_resumed_stream)


def port_flags_change(msg: Any, path: Path | str, topic: str) -> TrackerPortFlagsChange:
    """A /tracker/unitN/port_flags message as a change; RecordingError naming the file and topic when its
    ports and flags differ in number."""
    if len(msg.port) != len(msg.flags):
        raise RecordingError(
            f"{path}: a {topic} message is inconsistent (ports {len(msg.port)}, flags {len(msg.flags)}, "
            f"before read {msg.before_read_ns})"
        )
    return TrackerPortFlagsChange(msg.unit, msg.before_read_ns, {int(p): int(f) for p, f in zip(msg.port, msg.flags)},
                                  bool(msg.stream_restarted), bool(msg.stream_restarted and msg.stream_resumed))


@dataclass(slots=True)
class DepthEvent:
    """A depth frame from the recording with the capture time it was logged at."""

    frame: DepthFrame
    capture_ns: int


def _metadata_from_summary(path: Path) -> tuple[dict[str, dict[str, str]], dict[str, tuple[str, bytes]]]:
    """Metadata records and attachments of an MCAP file, found through its summary's indexes.

    Empty when the file has no readable summary (a file cut by a crash keeps its metadata at the head,
    where the writer puts it). Uses the mcap library's seeking reader, which reads only the indexed records.
    """
    from mcap.exceptions import McapError
    from mcap.reader import SeekingReader

    meta: dict[str, dict[str, str]] = {}
    attachments: dict[str, tuple[str, bytes]] = {}
    try:
        with open(path, "rb") as f:
            reader = SeekingReader(f)
            for m in reader.iter_metadata():
                meta.setdefault(m.name, dict(m.metadata))
            for a in reader.iter_attachments():
                attachments.setdefault(a.name, (a.media_type, bytes(a.data)))
    except (McapError, OSError, ValueError, EOFError):
        return {}, {}
    return meta, attachments


class RecordingReader:
    """Reads one file or a rotated set (pass the files, or one first file with ``rotated=True``).

    Tolerant of a truncated last file: whole records are read, and ``integrity`` lists, per file,
    what was not whole (check ``all(i.ok for i in reader.integrity)`` or call ``problems()``).
    """

    def __init__(
        self, paths: Path | str | Sequence[Path | str], rotated: bool = True
    ) -> None:
        if isinstance(paths, (str, Path)):
            paths = rotated_set(paths) if rotated else [Path(paths)]
        self.paths = [Path(p) for p in paths]
        for p in self.paths:
            if not p.is_file():
                raise FileNotFoundError(f"recording {p} does not exist")
        self.integrity: list[Integrity] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.pairing: Counter = Counter()  # filled by iter_annotated_frames
        self.depth_frames_per_file: Counter = (
            Counter()
        )  # depth frames seen, per file (idem)
        self.first_messages: dict[tuple[Path, str], Any] = {}  # idem, the topics asked for in first_of

    def read_session(self) -> Any:
        """The ``writer.SessionInfo`` of the recording (metadata + attachments of its first file).

        Reads only the records before the first chunk when the metadata comes first (as the writer puts it); a valid
        MCAP file whose metadata follows its messages is read through its summary's metadata and attachment
        indexes (FORMAT.md: a reader must not assume the order).
        """
        from bighand_capture.recording.writer import SessionInfo

        meta: dict[str, str] = {}
        attachments: dict[str, tuple[str, bytes]] = {}
        for rec in head_records(self.paths[0]):
            if isinstance(rec, Metadata) and rec.name == "session":
                meta = dict(rec.metadata)
            elif isinstance(rec, Attachment):
                attachments[rec.name] = (rec.media_type, rec.data)
        if not meta:
            indexed_meta, indexed_att = _metadata_from_summary(self.paths[0])
            meta = dict(indexed_meta.get("session", {}))
            for name, (media_type, data) in indexed_att.items():
                attachments.setdefault(name, (media_type, data))
        if not meta:  # no usable summary either (a cut or damaged file): look through the whole file
            for rec in scan_records(self.paths[0]):
                if isinstance(rec, Metadata) and rec.name == "session" and not meta:
                    meta = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    attachments.setdefault(rec.name, (rec.media_type, rec.data))
        if not meta:
            raise RecordingError(
                f"{self.paths[0]} has no 'session' metadata: not a bighand-capture recording"
            )
        return SessionInfo.from_metadata(meta, attachments)

    def load_head(self) -> None:
        """Fill ``metadata`` and ``attachments`` from the first file's head, without reading its messages.

        The writer puts the session metadata and the attachments right after the header, before the
        first chunk, so this reads the records before it (no chunk decompressed, where a pass of
        ``iter_encoded`` would decompress the whole file). Existing entries are kept (``setdefault``, as
        ``iter_encoded`` does); ``integrity`` is not touched (the head is not a check of the file).
        """
        for rec in head_records(self.paths[0]):
            if isinstance(rec, Metadata):
                self.metadata.setdefault(rec.name, rec.metadata)
            elif isinstance(rec, Attachment):
                self.attachments.setdefault(rec.name, rec.data)
        if "session" not in self.metadata:  # metadata after the messages: the summary indexes it
            indexed_meta, indexed_att = _metadata_from_summary(self.paths[0])
            for name, values in indexed_meta.items():
                self.metadata.setdefault(name, values)
            for name, (_media_type, data) in indexed_att.items():
                self.attachments.setdefault(name, data)

    def problems(self) -> list[str]:
        """Human descriptions of every file that was not whole (after an iteration)."""
        return [i.describe() for i in self.integrity if not i.ok]

    # ------------------------------------------------------------------ generic
    def iter_messages(
        self, topics: Iterable[str] | None = None
    ) -> Iterator[tuple[str, int, Any, Path]]:
        """(topic, log_time_ns, decoded protobuf message, file) in file order, for the given topics.

        Topics may end in ``*`` (prefix match, e.g. ``/tracker/*``); unknown topics are skipped. A message
        on a known topic that is not valid protobuf of its schema, or whose channel is not protobuf-encoded
        (e.g. JSON), is flagged and counted in its file's ``integrity`` (``messages_undecodable``) and
        skipped: one bad message costs that message, not the rest of the file.
        """
        for topic, log_time, data, path, encoding in self._iter_channel_messages(topics):
            try:
                cls = S.message_class_for(topic)
            except KeyError:
                continue
            integ = next(i for i in self.integrity if i.path == path)
            msg = decode_or_flag(integ, topic, log_time, data, encoding, cls)
            if msg is not None:
                yield topic, log_time, msg, path

    # ------------------------------------------------------------------ annotated frames
    def iter_annotated_frames(
        self, include_rejected: bool = False, first_of: Iterable[str] = (), in_mm: bool = False
    ) -> Iterator[AnnotatedFrame]:
        """Depth + annotation pairs (joined by depth sequence across the files), in annotation order.

        The join spans the files read: at a rotation, the annotations of the last frames of one file
        (sync + IK lag behind the frames) are written to the next file. Frames whose annotation is
        'rejected' are skipped unless ``include_rejected``. Nothing is dropped silently: after the
        iteration ``self.pairing`` counts ``frames`` yielded, ``rejected_skipped``,
        ``frames_without_annotation`` (e.g. the last frames before a stop or a truncation) and
        ``annotations_without_frame`` (depth frame dropped or cut off); ``pairing_problems()`` says
        it in words. ``first_of``: other topics whose first message in each file is kept in
        ``self.first_messages[(file, topic)]`` on the way (``export`` takes /camera/calibration from the
        same pass instead of a second read of the file); complete for a file once a frame of a later
        file has been yielded, or the iteration has ended. ``in_mm``: each frame's ``depth`` in mm
        (``depth_scale_m`` 0.001, the values ``depth_mm`` would give, converted while decoding: what
        ``export`` writes). Each image is decoded as its frame is yielded (one frame's image in memory at
        a time, still in the CPU's cache when the consumer takes it); images of frames not yielded are
        decoded when given up, so a bad one is counted (``frames_undecodable``) whatever became of it.
        """
        extra = set(first_of)
        first = self.first_messages = {}
        topics = {
            S.TOPIC_DEPTH_META,
            S.TOPIC_DEPTH_COMPRESSED,
            S.TOPIC_DEPTH,
            S.TOPIC_ANNOTATION,
        } | extra
        stats = self.pairing = Counter()
        per_file = self.depth_frames_per_file = Counter()
        pending_meta: dict[
            tuple[Path, int], Any
        ] = {}  # (file, log_time) -> DepthFrameMeta
        pending_img: dict[
            tuple[Path, int], tuple[str, Any]
        ] = {}  # (file, log_time) -> (topic, image message), decoded when its frame is yielded
        by_seq: dict[
            int, tuple[int, Any, tuple[str, Any], Path]
        ] = {}  # sequence -> (log_time, meta, (topic, image message), file)
        waiting_ann: dict[int, tuple[int, FrameAnnotation]] = {}
        rejected: set[int] = (
            set()
        )  # sequences whose rejected annotation came before the frame

        def decoded(img: tuple[str, Any], scale_m: float | None, path: Path, t: int) -> np.ndarray | None:
            """The image, or None when it does not decode (flagged and counted: a salvaged message, say)."""
            topic, msg = img
            try:
                return _depth_image(topic, msg, scale_m)
            except DepthCodecError as exc:
                stats["frames_undecodable"] += 1
                self._flag_undecodable(path, f"depth image on {topic} at log time {t} ns not decodable: {exc}")
                return None

        for topic, t, msg, path in self.iter_messages(topics):
            if topic in extra:
                first.setdefault((path, topic), msg)
                continue
            if topic == S.TOPIC_DEPTH_META:
                pending_meta[(path, t)] = msg
                per_file[path] += 1
            elif topic in (S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_DEPTH):
                # decoded when its frame is yielded, straight into the consumer's hands (the image of a frame
                # that is not yielded is decoded when it is given up, so a bad one is still counted)
                pending_img[(path, t)] = (topic, msg)
            elif topic == S.TOPIC_ANNOTATION:
                ann = S.annotation_from_proto(msg)
                if ann.sync_class == "rejected" and not include_rejected:
                    stats["rejected_skipped"] += 1
                    gone = by_seq.pop(ann.depth_sequence, None)
                    if gone is None:
                        rejected.add(ann.depth_sequence)
                    else:
                        decoded(gone[2], None, gone[3], gone[0])
                    continue
                if ann.depth_sequence in waiting_ann:
                    stats["annotations_without_frame"] += 1  # replaced by a newer one
                waiting_ann[ann.depth_sequence] = (t, ann)
            # join whatever is complete
            for key in [k for k in pending_meta if k in pending_img]:
                meta = pending_meta.pop(key)
                img = pending_img.pop(key)
                if meta.sequence in rejected:
                    rejected.discard(meta.sequence)
                    decoded(img, None, key[0], key[1])
                    continue
                if meta.sequence in by_seq:
                    stats["frames_without_annotation"] += (
                        1  # sequence restarted (reconnect)
                    )
                    old = by_seq[meta.sequence]
                    decoded(old[2], None, old[3], old[0])
                by_seq[meta.sequence] = (key[1], meta, img, key[0])
            for seq in [k for k in waiting_ann if k in by_seq]:
                _t_ann, ann = waiting_ann.pop(seq)
                log_t, meta, img, src = by_seq.pop(seq)
                depth = decoded(img, meta.depth_scale_m if in_mm else None, src, log_t)
                if depth is None:  # the annotation has no frame to go with, the frame no image
                    stats["annotations_without_frame"] += 1
                    stats["frames_without_annotation"] += 1
                    continue
                stats["frames"] += 1
                yield AnnotatedFrame(depth, MM_SCALE_M if in_mm else meta.depth_scale_m, meta, ann, src, log_t)
            if (
                len(by_seq) > 4096
            ):  # frames never annotated (service stopped sync): bound memory
                for key in sorted(by_seq, key=lambda k: by_seq[k][0])[:1024]:
                    log_t, _meta, img, src = by_seq.pop(key)
                    decoded(img, None, src, log_t)
                    stats["frames_without_annotation"] += 1
            if (
                len(waiting_ann) > 4096
            ):  # annotations whose depth frame was never written (dropped)
                for key in sorted(waiting_ann, key=lambda k: waiting_ann[k][0])[:1024]:
                    del waiting_ann[key]
                    stats["annotations_without_frame"] += 1
            if len(rejected) > 4096:
                rejected.clear()
        for log_t, _meta, img, src in by_seq.values():  # never annotated: still checked
            decoded(img, None, src, log_t)
        for (src, log_t), img in pending_img.items():  # never joined by a meta: still checked
            decoded(img, None, src, log_t)
        stats["frames_without_annotation"] += len(by_seq) + len(pending_meta)
        stats["annotations_without_frame"] += len(waiting_ann)

    def pairing_problems(self) -> list[str]:
        """Human descriptions of what ``iter_annotated_frames`` could not pair (after an iteration)."""
        p = self.pairing
        out = []
        if p["frames_without_annotation"]:
            out.append(
                f"{p['frames_without_annotation']} depth frames have no annotation "
                "(recording stopped before sync caught up, annotation dropped, or file cut)"
            )
        if p["annotations_without_frame"]:
            out.append(
                f"{p['annotations_without_frame']} annotations have no depth frame "
                "(frame dropped by the writer, or cut off)"
            )
        if p["frames_undecodable"]:
            out.append(f"{p['frames_undecodable']} depth frames could not be decoded")
        return out

    def _flag_undecodable(self, path: Path, message: str) -> None:
        """Count an undecodable message on the Integrity of ``path`` and say why (bounded after 100)."""
        for integ in self.integrity:
            if integ.path == path:
                flag_undecodable(integ, message)
                return

    # ------------------------------------------------------------------ raw channels
    def iter_encoded(
        self, topics: Iterable[str] | None = None
    ) -> Iterator[tuple[str, int, bytes, Path]]:
        """(topic, log_time_ns, serialised message bytes, file) in file order, without decoding."""
        for topic, log_time, data, path, _encoding in self._iter_channel_messages(topics):
            yield topic, log_time, data, path

    def _iter_channel_messages(
        self, topics: Iterable[str] | None
    ) -> Iterator[tuple[str, int, bytes, Path, str]]:
        """``iter_encoded`` plus each message's channel encoding (a known topic may come in another one)."""
        wanted = None if topics is None else set(topics)
        self.integrity = []
        for path in self.paths:
            integ = Integrity(path)
            self.integrity.append(integ)
            # channel id -> (topic, encoding, wanted): whether a topic is wanted is decided once per channel
            channels: dict[int, tuple[str, str, bool]] = {}
            for rec in scan_records(path, integ):
                if isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        _add_error(
                            integ, f"message on unknown channel id {rec.channel_id}"
                        )
                    elif ch[2]:
                        yield ch[0], rec.log_time, rec.data, path, ch[1]
                elif isinstance(rec, Channel):
                    topic = rec.topic
                    channels[rec.id] = (topic, rec.message_encoding,
                                        wanted is None or topic in wanted or _matches(topic, wanted))
                elif isinstance(rec, Metadata):
                    self.metadata.setdefault(rec.name, rec.metadata)
                elif isinstance(rec, Attachment):
                    self.attachments.setdefault(rec.name, rec.data)

    def iter_raw(
        self, reorder_window_ns: int = 2_000_000_000, decode_images: bool = True
    ) -> Iterator[TrackerRead | TrackerCommandSent | TrackerPortFlagsChange | DepthEvent]:
        """Raw tracker reads, commands, health-flag changes and depth frames in arrival order, as the
        devices delivered them.

        Order key: a read's ``arrival_ns``, a command's ``sent_ns``, a flag change's ``before_read_ns``, a
        depth frame's ``host_ns`` (when the reader received it; ``DepthEvent.capture_ns`` keeps the time
        it was logged at). A ``TrackerPortFlagsChange`` comes before the read of its unit it applies from
        (the same arrival ns) whatever the order of the two messages in the file, so a consumer feeding
        the reads to a decoder applies it first (as replay does). Messages are written batched, so a heap
        reorders them within ``reorder_window_ns``. With ``decode_images=False`` depth frames come with
        an empty (0, 0) image: timing and sync need only the metadata, and decoding is most of the cost.
        Raises RecordingError for a port-flags message whose ports and flags differ in number.
        """
        # (time ns, 0 for a flag change / 1 for the rest, file order, event): at equal times a flag change
        # sorts before the read it was recorded for
        heap: list[tuple[int, int, int, Any]] = []
        seq = 0
        pending_meta: dict[tuple[Path, int], Any] = {}
        pending_img: dict[tuple[Path, int], np.ndarray] = {}
        no_image = np.zeros((0, 0), np.uint16)

        def push(t: int, ev: Any, rank: int = 1) -> None:
            nonlocal seq
            heapq.heappush(heap, (t, rank, seq, ev))
            seq += 1

        topics = {S.TOPIC_DEPTH_META, "/tracker/*"}
        if decode_images:
            topics |= {S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_DEPTH}
        for topic, t, msg, path in self.iter_messages(topics):
            latest = None
            if topic.endswith("/raw"):
                offset = 0
                for arrival, n in zip(msg.arrival_ns, msg.read_length):
                    push(
                        arrival,
                        TrackerRead(
                            msg.unit,
                            arrival,
                            msg.data[offset : offset + n],
                            msg.transport,
                        ),
                    )
                    offset += n
                    latest = arrival
            elif topic.endswith("/commands"):
                push(
                    msg.sent_ns,
                    TrackerCommandSent(msg.unit, msg.sent_ns, msg.data, msg.text),
                )
                latest = msg.sent_ns
            elif topic.endswith("/port_flags"):
                push(msg.before_read_ns, port_flags_change(msg, path, topic), rank=0)
            elif topic == S.TOPIC_DEPTH_META:
                if decode_images:
                    pending_meta[(path, t)] = msg
                else:
                    push(
                        msg.host_ns,
                        DepthEvent(depth_frame_from(msg, no_image), msg.capture_ns),
                    )
                    latest = msg.host_ns
            elif topic in (S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_DEPTH):
                try:
                    pending_img[(path, t)] = _depth_image(topic, msg)
                except DepthCodecError as exc:  # its metadata stays unpaired: the frame is lost, and said so
                    self._flag_undecodable(path, f"depth image on {topic} at log time {t} ns not decodable: {exc}")
            for key in [k for k in pending_meta if k in pending_img]:
                meta = pending_meta.pop(key)
                push(
                    meta.host_ns,
                    DepthEvent(
                        depth_frame_from(meta, pending_img.pop(key)), meta.capture_ns
                    ),
                )
                latest = meta.host_ns
            if latest is not None:
                while heap and heap[0][0] < latest - reorder_window_ns:
                    yield heapq.heappop(heap)[3]
        while heap:
            yield heapq.heappop(heap)[3]


_MAX_ERRORS = 100


def _add_error(integ: Integrity, message: str) -> None:
    """Append to ``integ.errors``; after 100 entries only count (a damaged file can have millions)."""
    if len(integ.errors) < _MAX_ERRORS:
        integ.errors.append(message)
    elif len(integ.errors) == _MAX_ERRORS:
        integ.errors.append("... more errors not listed")


def flag_undecodable(integ: Integrity, message: str) -> None:
    """Count one message that cannot be decoded in ``integ`` and say why (the message is skipped)."""
    integ.messages_undecodable += 1
    _add_error(integ, message)


def decode_or_flag(integ: Integrity, topic: str, log_time_ns: int, data: bytes, encoding: str, cls: Any) -> Any:
    """``cls.FromString(data)``, or None after flagging a non-protobuf channel or an invalid message."""
    if encoding != "protobuf":
        flag_undecodable(integ, f"message on {topic} at log time {log_time_ns} ns has encoding {encoding!r}, "
                                f"expected protobuf: skipped")
        return None
    try:
        return cls.FromString(data)
    except DecodeError as exc:
        flag_undecodable(integ, f"message on {topic} at log time {log_time_ns} ns is not a valid "
                                f"{cls.DESCRIPTOR.full_name}: {exc}: skipped")
        return None


def _matches(topic: str, wanted: set[str]) -> bool:
    return any(w.endswith("*") and topic.startswith(w[:-1]) for w in wanted)


def _depth_image(topic: str, msg: Any, mm_scale_m: float | None = None) -> np.ndarray:
    """The depth image of a /camera/depth/compressed or /camera/depth message, in mm when ``mm_scale_m``
    (the frame's depth_scale_m) is given; DepthCodecError if bad."""
    if topic == S.TOPIC_DEPTH_COMPRESSED:
        return decode_depth(msg.data, msg.codec, msg.width, msg.height, mm_scale_m)
    raw = _raw_image_array(msg)
    return raw if mm_scale_m is None else depth_to_mm(raw, mm_scale_m)


def _raw_image_array(msg: Any) -> np.ndarray:
    """A /camera/depth RawImage as a (height, width) uint16 array; DepthCodecError if its sizes disagree."""
    if msg.encoding not in ("16UC1", "mono16"):
        raise DepthCodecError(
            f"/camera/depth RawImage has encoding {msg.encoding!r}, expected 16UC1"
        )
    check_depth_size(msg.width, msg.height)
    if msg.step < 2 * msg.width or msg.step % 2 or len(msg.data) != msg.height * msg.step:
        raise DepthCodecError(f"/camera/depth RawImage of {msg.width}x{msg.height}, step {msg.step} "
                              f"does not match its {len(msg.data)} bytes")
    return (
        np.frombuffer(msg.data, np.uint16)
        .reshape(msg.height, msg.step // 2)[:, : msg.width]
        .copy()
    )


def depth_frame_from(meta: Any, depth: np.ndarray) -> DepthFrame:
    """Rebuild the DepthFrame a reader delivered from its DepthFrameMeta and decoded image."""
    try:
        domain = TimestampDomain(meta.domain)
    except ValueError:
        domain = TimestampDomain.REPLAY
    return DepthFrame(
        depth=depth,
        depth_scale_m=meta.depth_scale_m,
        width=meta.width,
        height=meta.height,
        pixel_format=meta.pixel_format,
        device_time_ns=meta.device_time_ns if meta.has_device_time else None,
        domain=domain,
        sequence=meta.sequence,
        host_ns=meta.host_ns,
        flags=FrameFlags(meta.flags),
        dropped_before=meta.dropped_before,
        metadata=json.loads(meta.metadata_json) if meta.metadata_json else {},
    )


__all__ = [
    "AnnotatedFrame",
    "DepthEvent",
    "Integrity",
    "RecordingError",
    "RecordingReader",
    "TrackerCommandSent",
    "TrackerPortFlagsChange",
    "port_flags_change",
    "TrackerRead",
    "decode_or_flag",
    "depth_frame_from",
    "flag_undecodable",
    "rotated_set",
    "scan_records",
]
