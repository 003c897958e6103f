"""The MCAP writer: its own thread, a bounded queue, crash-safe small chunks, rotation, disk checks.

Producers (device readers, sync+IK, the service) call the non-blocking ``put_*`` methods; everything
costly (depth coding, protobuf, chunk compression, file I/O) runs in the writer thread. A full queue
drops the item and counts it per kind (``stats.dropped``), never blocks a reader.

Crash safety: the open chunk is closed and flushed to the kernel once it holds ``chunk_max_duration_ms``
(default 40 ms) of wall time, of device data's capture time, or (with the producers' clock) of the age of
its oldest device data (``chunk_bound.ChunkBound``), or ``chunk_max_bytes``; tracker batches are closed with it. A kill -9 loses
at most the open chunk, and ``recover`` rebuilds the index of everything before it. Optional periodic
fsync protects against power loss too.

Times: every message's log_time = capture time (CLOCK_MONOTONIC ns) + the session's realtime offset,
recorded once at session start (DESIGN.md 2); publish_time = log_time.
"""

from __future__ import annotations

import io
import logging
import os
import queue
import shutil
import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from itertools import chain, repeat
from operator import attrgetter, is_
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from mcap._chunk_builder import ChunkBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from bighand_capture.recording import messages as M
from bighand_capture.recording import proto
from bighand_capture.recording import schemas as S
from bighand_capture.recording.annotation import FrameAnnotation
from bighand_capture.recording.chunk_bound import ChunkBound
from bighand_capture.recording.codecs import (
    CODECS,
    DEFAULT_CODEC,
    DepthEncoder,
)
from bighand_capture.recording.codecs import warm_up as warm_up_codecs
from bighand_capture.recording.reader import MAX_CHUNK_UNCOMPRESSED_BYTES
from bighand_capture.recording.messages import Transform  # noqa: F401 - part of the writer's API
from bighand_capture.timing.preroll import ClockPreroll
from drivers.depth.frame import DepthFrame
from drivers.trakstar.types import TrackerRecord

log = logging.getLogger(__name__)

COMPRESSIONS = {
    "lz4": CompressionType.LZ4,
    "zstd": CompressionType.ZSTD,
    "none": CompressionType.NONE,
}
DEFAULT_COMPRESSION = (
    "none"  # depth (~95% of the bytes) is already coded; see docs/FORMAT.md
)


class DiskSpaceError(OSError):
    """Not enough free disk space to start (or go on) recording."""


class MessageTap(Protocol):
    """A second sink for depth and annotation messages the writer has just serialised (the live view).

    ``wanted`` is the set of topics the tap wants now (read per message: one set lookup, nothing more
    while nobody watches); ``publish`` is called in the writer thread with the bytes just written (a view
    valid only during the call) and must neither block nor raise. So a frame is encoded once, for both.
    """

    wanted: frozenset[str]

    def publish(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None: ...


@dataclass(slots=True)
class WriterConfig:
    """How and where to write. ``path`` is the first file; rotated files are ``<stem>.0001.mcap``, ..."""

    path: Path
    chunk_compression: str = DEFAULT_COMPRESSION  # 'lz4' | 'zstd' | 'none'
    depth_codec: str = DEFAULT_CODEC  # 'rvl' | 'delta-zstd' | 'raw' (raw = foxglove.RawImage full rate)
    preview_every_n: int = (
        4  # /camera/depth/preview: every n-th frame (0 = no preview); not with 'raw'
    )
    preview_downsample: int = (
        4  # preview keeps every k-th row and column, converted to mm
    )
    skeleton: bool = True  # /hand/skeleton SceneUpdate per annotated frame
    chunk_max_duration_ms: float = (
        40.0  # how long data may stay in the open chunk (crash loss bound; see chunk_bound.py)
    )
    chunk_max_bytes: int = (
        8 * 1024 * 1024
    )  # uncompressed bytes that close a chunk early
    tracker_batch_ms: float = (
        10.0  # capture-time span of one TrackerSampleBatch / TrackerRawBatch
    )
    rotate_duration_s: float | None = (
        None  # start a new file after this much capture time
    )
    rotate_size_bytes: int | None = None  # ... or once the file reaches this size
    fsync_interval_s: float | None = (
        None  # fsync the file at most this often (None: never)
    )
    min_free_bytes: int = (
        512 * 1024 * 1024
    )  # stop cleanly when free space drops below this
    disk_check_interval_s: float = 1.0
    queue_max_items: int = 4096
    poll_ms: float = 5.0  # the writer drains its queue this often (adds at most this to the crash-loss bound)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if self.chunk_compression not in COMPRESSIONS:
            raise ValueError(
                f"chunk_compression {self.chunk_compression!r}: choose one of {', '.join(COMPRESSIONS)}"
            )
        if self.depth_codec not in CODECS:
            raise ValueError(
                f"depth_codec {self.depth_codec!r}: choose one of {', '.join(CODECS)}"
            )
        if self.path.suffix != ".mcap":
            raise ValueError(f"recording path {self.path} must end in .mcap")
        if not 0 < self.chunk_max_bytes <= MAX_CHUNK_UNCOMPRESSED_BYTES // 2:
            raise ValueError(f"chunk_max_bytes {self.chunk_max_bytes} must be in 1..{MAX_CHUNK_UNCOMPRESSED_BYTES // 2} "
                             f"(readers refuse chunks past {MAX_CHUNK_UNCOMPRESSED_BYTES} bytes)")


@dataclass(slots=True)
class SessionInfo:
    """Session metadata written to every file (MCAP metadata record 'session') plus attachments."""

    realtime_offset_ns: int  # CLOCK_REALTIME - CLOCK_MONOTONIC at session start, ns
    subject: str = ""
    session: str = ""
    mode: str = ""  # schemed | random | egocentric
    software_version: str = ""
    devices: dict[str, str] = field(
        default_factory=dict
    )  # e.g. {"trakstar0.serial": "1234", "camera.model": ...}
    config: dict[str, str] = field(
        default_factory=dict
    )  # flattened configuration values
    attachments: list[tuple[str, str, bytes]] = field(
        default_factory=list
    )  # (name, media type, data)

    @staticmethod
    def current_offset_ns() -> int:
        """CLOCK_REALTIME - CLOCK_MONOTONIC now (call once per session)."""
        return time.time_ns() - time.monotonic_ns()

    @classmethod
    def from_metadata(
        cls,
        meta: dict[str, str],
        attachments: dict[str, tuple[str, bytes]] | None = None,
    ) -> SessionInfo:
        """Rebuild the SessionInfo a file was written with (inverse of ``metadata()``; for replay)."""
        return cls(
            realtime_offset_ns=int(meta.get("realtime_offset_ns", "0")),
            subject=meta.get("subject", ""),
            session=meta.get("session", ""),
            mode=meta.get("mode", ""),
            software_version=meta.get("software_version", ""),
            devices={
                k[len("device.") :]: v
                for k, v in meta.items()
                if k.startswith("device.")
            },
            config={
                k[len("config.") :]: v
                for k, v in meta.items()
                if k.startswith("config.")
            },
            attachments=[
                (name, mt, data) for name, (mt, data) in (attachments or {}).items()
            ],
        )

    def metadata(self) -> dict[str, str]:
        """The flat string map stored as MCAP metadata."""
        out = {
            "format_version": S.FORMAT_VERSION,
            "realtime_offset_ns": str(self.realtime_offset_ns),
            "subject": self.subject,
            "session": self.session,
            "mode": self.mode,
            "software_version": self.software_version,
        }
        out.update({f"device.{k}": str(v) for k, v in self.devices.items()})
        out.update({f"config.{k}": str(v) for k, v in self.config.items()})
        return out


@dataclass(slots=True)
class WriterStats:
    """Counters of the writer (all cumulative over the session)."""

    messages: Counter = field(default_factory=Counter)  # per topic, written
    dropped: Counter = field(
        default_factory=Counter
    )  # per item kind: queue full / after stop / bad input
    files: list[Path] = field(default_factory=list)
    chunks_flushed: int = 0
    durable_messages: int = 0  # messages in chunks handed to the kernel
    durable_annotations: int = 0  # /hand/annotation messages among them
    bytes_written: int = 0  # over all files
    depth_frames: int = 0
    depth_raw_bytes: int = 0  # uncompressed depth bytes received
    queue_high_water: int = 0
    log_time_regressions: Counter = field(
        default_factory=Counter
    )  # per topic: log_time below the previous one
    stop_reason: str = ""  # why the writer stopped before close() ('' when it did not)


class _CountingFile(io.RawIOBase):
    """Write-through wrapper counting bytes (file size without stat calls); exposes fileno for fsync."""

    def __init__(self, raw: Any) -> None:
        self._raw = raw
        self.count = 0
        self._abandoned = False

    def abandon(self) -> None:
        """After a failed write (already recorded as the stop reason): later buffered bytes go nowhere,
        so that garbage collection of the buffer cannot append a torn record to the file."""
        self._abandoned = True

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        if self._abandoned:
            return len(b)
        n = self._raw.write(b)
        n = len(b) if n is None else n
        self.count += n
        return n

    def tell(self) -> int:
        return self.count

    def flush(self) -> None:
        if not self.closed and not self._abandoned:
            self._raw.flush()

    def fileno(self) -> int:
        return self._raw.fileno()

    def close(self) -> None:
        if self.closed:
            return
        try:
            super().close()
        finally:
            self._raw.close()


_STOP = object()


class _WriterStopped(Exception):
    """Raised inside the writer thread when a write failure stopped it in the middle of an item."""


class _ItemQueue:
    """Bounded FIFO the producers append to without waking the writer (no Condition per item).

    Why not queue.Queue: its put/get pair costs a lock, a notify and a thread wake-up per item; at
    ~1000 items/s that was a measurable part of the writer's CPU. Producers append (atomic under the
    GIL); the writer drains everything every ``poll_s``. ``put_nowait`` raises ``queue.Full`` like
    queue.Queue so callers count the overflow.
    """

    def __init__(self, maxsize: int) -> None:
        self.maxsize = maxsize
        self._items: deque = deque()

    def put_nowait(self, item: Any) -> None:
        if len(self._items) >= self.maxsize:
            raise queue.Full
        self._items.append(item)

    def put(self, item: Any) -> None:
        """Append ignoring the bound (the stop sentinel must never be lost)."""
        self._items.append(item)

    def get_nowait(self) -> Any:
        try:
            return self._items.popleft()
        except IndexError:
            raise queue.Empty from None

    def qsize(self) -> int:
        return len(self._items)


_NAN = float("nan")
_NAN3 = (_NAN,) * 3
_NAN4 = (_NAN,) * 4
# the TrackerRecord fields of /tracker/samples, in the order _flush_samples unpacks them
_SAMPLE_FIELDS = attrgetter("unit", "port", "counter", "host_ns", "position_mm", "quaternion_wxyz", "flags", "quality")


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # MCAP Message record: opcode, length, channel, sequence, times
_MESSAGE_FIXED_BYTES = 2 + 4 + 8 + 8


class _FastMcapWriter(McapWriter):
    """mcap's Writer with a cheaper ``add_message`` (same bytes, same index and statistics).

    Why: mcap 1.x builds a Message dataclass and writes it with six small writes and a seek-back per
    message (~20 us of Python each; ~1000 messages/s live, ~2000 per 4 s session in replay). This
    packs the record header in one ``struct.pack``. It reaches into the Writer's private chunk builder
    and statistics (layout of mcap 1.6, checked at construction); on any other layout, or without
    chunking, it is the library's own ``add_message``. tests/recording compare the files byte for byte.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        cb = getattr(self, "_Writer__chunk_builder", None)
        stats = getattr(self, "_Writer__statistics", None)
        self._fast = (
            isinstance(cb, ChunkBuilder)
            and isinstance(getattr(cb.record_writer, "_buffer", None), io.BytesIO)
            and all(hasattr(cb, a) for a in ("message_indices", "num_messages", "message_start_time", "message_end_time"))
            and all(hasattr(stats, a) for a in ("message_count", "message_start_time", "message_end_time",
                                                 "channel_message_counts"))
            and callable(getattr(self, "_Writer__maybe_finalize_chunk", None))
        )

    def add_message(self, channel_id: int, log_time: int, data: Any, publish_time: int, sequence: int = 0) -> None:
        if not self._fast:
            super().add_message(channel_id=channel_id, log_time=log_time, data=data,
                                publish_time=publish_time, sequence=sequence)
            return
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:  # noqa: PLR1730 - cheaper than a max() call
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        cb = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:  # noqa: PLR1730
            cb.message_end_time = log_time
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        buf = cb.record_writer._buffer  # replaced at every chunk end: looked up each time
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        n = len(data) if isinstance(data, (bytes, bytearray)) else memoryview(data).nbytes
        buf.write(_MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIXED_BYTES + n, channel_id, sequence, log_time,
                                     publish_time))
        buf.write(data)
        self._Writer__maybe_finalize_chunk()  # type: ignore[attr-defined]


def rotated_path(first: Path, index: int) -> Path:
    """Path of file ``index`` of a rotated set whose first file is ``first`` (index 0 is ``first``)."""
    return first if index == 0 else first.with_name(f"{first.stem}.{index:04d}.mcap")


class RecordingWriter:
    """Writes one recording session to MCAP (possibly several rotated files) from its own thread.

    Usage::

        w = RecordingWriter(WriterConfig(path), SessionInfo(SessionInfo.current_offset_ns(), subject="s1"))
        w.start()
        w.put_depth(frame, capture_ns)          # from any thread, non-blocking
        ...
        stats = w.close()

    ``open_file`` is a test hook: a callable(path) -> binary file object (default ``open(path, 'wb')``).
    ``on_chunk_flushed(stats)`` is called in the writer thread after each chunk reaches the kernel.
    ``clock_ns`` is the clock the producers' capture times are in (the pipeline's): with it a chunk closes
    once its oldest device data was captured ``chunk_max_duration_ms`` ago, however late it reached the writer.
    Arrays passed to ``put_*`` must not be modified by the caller afterwards (they are queued, not copied).
    """

    def __init__(
        self,
        config: WriterConfig,
        session: SessionInfo,
        *,
        open_file: Callable[[Path], Any] | None = None,
        on_chunk_flushed: Callable[[WriterStats], None] | None = None,
        disk_free_bytes: Callable[[Path], int] | None = None,
        tap: MessageTap | None = None,
        clock_ns: Callable[[], int] | None = None,
    ) -> None:
        self.config = config
        self.session = session
        self._tap = tap
        self.stats = WriterStats()
        self._open_file = open_file or (lambda p: open(p, "wb", buffering=0))  # noqa: SIM115 - closed in _finish_file
        self._on_chunk_flushed = on_chunk_flushed
        self._disk_free = disk_free_bytes or (lambda d: shutil.disk_usage(d).free)
        self._queue = _ItemQueue(config.queue_max_items)
        self._wake = threading.Event()  # set by close(): stop waiting for the next poll
        self._thread: threading.Thread | None = None
        self._stopped = threading.Event()  # no more items accepted
        self._encoder = DepthEncoder(config.depth_codec)
        self._last_log_time: dict[str, int] = {}
        self._latched: dict[
            str, tuple[int, bytes]
        ] = {}  # topic -> (log_time, data) re-sent in each new file
        # per-file state
        self._mcap: McapWriter | None = None
        self._file: _CountingFile | None = None
        self._channels: dict[str, int] = {}
        self._file_index = -1
        self._file_start_capture_ns: int | None = None
        self._bound = ChunkBound(config.chunk_max_duration_ms, config.poll_ms, clock_ns)
        self._chunk_bytes = 0
        self._chunk_messages = 0
        self._last_fsync = time.monotonic()
        self._last_disk_check = time.monotonic()
        # batches being filled (writer thread only)
        self._samples: list[tuple[tuple[TrackerRecord, ...], tuple[int, ...]]] = []
        self._samples_first_ns: int | None = None
        self._raw: dict[
            int, tuple[list[int], list[int], bytearray, list[int]]
        ] = {}  # unit -> batch
        self._raw_transport: dict[int, str] = {}
        self._depth_count = 0
        self._handlers: dict[str, Callable[..., None]] = {}  # item kind -> bound _on_<kind>

    # ------------------------------------------------------------------------------------ lifecycle
    def start_bytes(self) -> int:
        """Free bytes a recording needs to start on top of ``min_free_bytes``: its file's start (header,
        session metadata, attachments) and one whole chunk (``chunk_max_bytes``), so that at least its
        first chunk is written."""
        attachments = sum(len(name) + len(media) + len(data) + 64 for name, media, data in self.session.attachments)
        return 64 * 1024 + attachments + self.config.chunk_max_bytes

    def start(self) -> None:
        """Check free space, open the first file, start the writer thread.

        Refused (DiskSpaceError) when the disk lacks ``min_free_bytes`` plus ``start_bytes()``, also with a
        minimum of 0; the file's start is written through at once, and a start that cannot be written
        (ENOSPC, EIO) raises with no file left behind."""
        directory = self.config.path.parent
        directory.mkdir(parents=True, exist_ok=True)
        free = self._disk_free(directory)
        need = self.start_bytes()
        if free < self.config.min_free_bytes + need:
            raise DiskSpaceError(
                f"not starting the recording: {free / 1e6:.1f} MB free on {directory}; it needs the "
                f"configured minimum {self.config.min_free_bytes / 1e6:.1f} MB (recording.min_free_disk_mb) "
                f"plus {need / 1e6:.1f} MB for the file's start and its first chunk"
            )
        warm_up_codecs()  # JIT before the first live frame, not during it
        self._open_next_file(first_capture_ns=None)
        try:
            self._buffered.flush()  # the header and metadata reach the disk now: a full disk says so here
        except OSError as exc:
            self._abandon_first_file()
            raise OSError(exc.errno, f"not starting the recording: cannot write {self.config.path}: "
                                     f"{exc.strerror or exc}") from None
        self._thread = threading.Thread(
            target=self._run, name="mcap-writer", daemon=True
        )
        self._thread.start()

    def close(self, timeout_s: float | None = 30.0) -> WriterStats:
        """Write everything queued, finish the file (summary + index), stop the thread; returns stats."""
        self._stopped.set()
        if self._thread is not None:
            self._queue.put(_STOP)
            self._wake.set()
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise TimeoutError(
                    f"MCAP writer thread did not finish within {timeout_s} s"
                )
            self._thread = None
        return self.stats

    @property
    def running(self) -> bool:
        """True while items are accepted."""
        return not self._stopped.is_set()

    @property
    def realtime_offset_ns(self) -> int:
        return self.session.realtime_offset_ns

    @property
    def tap_topics(self) -> frozenset[str]:
        """The topics this writer hands its ``tap`` (the full-resolution depth in its codec, the
        annotations, the skeletons when it writes them): what the tap need not encode itself."""
        if self._tap is None:
            return frozenset()
        depth = S.TOPIC_DEPTH if self.config.depth_codec == "raw" else S.TOPIC_DEPTH_COMPRESSED
        return frozenset((depth, S.TOPIC_ANNOTATION, *((S.TOPIC_SKELETON,) if self.config.skeleton else ())))

    # ------------------------------------------------------------------------------------ producers
    def _put(self, kind: str, payload: tuple) -> bool:
        if self._stopped.is_set():
            self.stats.dropped[f"{kind}:after_stop"] += 1
            return False
        try:
            self._queue.put_nowait((kind, payload))
        except queue.Full:
            self.stats.dropped[f"{kind}:queue_full"] += 1
            return False
        return True

    def put_tracker_raw(
        self, unit: int, data: bytes, arrival_ns: int, transport: str = ""
    ) -> bool:
        """One transport read of a tracker unit, as read (arrival = CLOCK_MONOTONIC ns of the read)."""
        return self._put("raw", (unit, bytes(data), int(arrival_ns), transport))

    def put_tracker_command(
        self, unit: int, data: bytes, sent_ns: int, text: str = ""
    ) -> bool:
        """One command written to a tracker unit."""
        return self._put("command", (unit, bytes(data), int(sent_ns), text))

    def put_tracker_port_flags(
        self, unit: int, before_read_ns: int, port_flags: Sequence[tuple[int, int]], stream_restarted: bool = False,
        stream_resumed: bool = False,
    ) -> bool:
        """The health flags put on a tracker unit's records from its read arriving at ``before_read_ns``
        on: ``(port, SensorFlags bits)`` of every port of the unit (put before that read); with
        ``stream_restarted``, that read is the first of a new stream (the decoder restarted before it), and
        with ``stream_resumed`` too, of one that continues the unit's measurement cycle."""
        return self._put(
            "port_flags",
            (int(unit), int(before_read_ns), tuple((int(p), int(f)) for p, f in port_flags), bool(stream_restarted),
             bool(stream_resumed)),
        )

    def put_tracker_records(
        self, records: Sequence[TrackerRecord], capture_ns: Sequence[int] | None = None
    ) -> bool:
        """Decoded records with their clock-model capture times (default: arrival ``host_ns``)."""
        if capture_ns is not None and len(capture_ns) != len(records):
            raise ValueError(
                f"put_tracker_records: {len(records)} records but {len(capture_ns)} capture times"
            )
        return self._put(
            "samples",
            (
                tuple(records),
                None if capture_ns is None else tuple(map(int, capture_ns)),
            ),
        )

    def put_depth(self, frame: DepthFrame, capture_ns: int | None = None) -> bool:
        """One depth frame, logged at ``capture_ns`` (default ``frame.host_ns``)."""
        return self._put(
            "depth", (frame, int(frame.host_ns if capture_ns is None else capture_ns))
        )

    def put_calibration(
        self,
        capture_ns: int,
        width: int,
        height: int,
        k: Sequence[float],
        d: Sequence[float] = (),
        distortion_model: str = "plumb_bob",
        frame_id: str = S.CAMERA_FRAME_ID,
    ) -> bool:
        """Camera intrinsics (K row-major 3x3, distortion D); latched: repeated at the start of each file."""
        msg = M.calibration(width, height, k, d, distortion_model, frame_id)
        return self._put("calibration", (int(capture_ns), msg))

    def put_transforms(
        self, capture_ns: int, transforms: Iterable[Transform], latched: bool = False
    ) -> bool:
        """Frame transforms for /tf (e.g. camera <- transmitter from the calibration; latched = static)."""
        return self._put("tf", (int(capture_ns), tuple(transforms), latched))

    def put_annotation(self, annotation: FrameAnnotation) -> bool:
        """The sync + IK result of one depth frame; logged at the frame's capture time."""
        annotation.validate()
        return self._put("annotation", (annotation,))

    def put_status(self, capture_ns: int, state: str, values: dict[str, Any]) -> bool:
        """Service status (once a second)."""
        return self._put("status", (int(capture_ns), state, dict(values)))

    def put_clock_preroll(self, capture_ns: int, preroll: ClockPreroll) -> bool:
        """The clock observations fed to the clock models before the recording's first item (once)."""
        return self._put("clock_preroll", (int(capture_ns), preroll))

    def put_log(self, capture_ns: int, level: str, name: str, message: str) -> bool:
        """A log event for /log; level is DEBUG|INFO|WARNING|ERROR|FATAL."""
        return self._put("log", (int(capture_ns), level, name, message))

    def put_marker(self, capture_ns: int, kind: str, text: str = "") -> bool:
        """A session marker (start, stop, mark, ...)."""
        return self._put("marker", (int(capture_ns), kind, text))

    def put_encoded(
        self, topic: str, log_time_ns: int, data: bytes, latch: bool = False
    ) -> bool:
        """An already-serialised message of a known topic, copied verbatim (replay's passthrough).

        ``log_time_ns`` is epoch ns as in the source file (no offset is added). ``latch`` repeats it at
        the start of each rotated file (calibration, static transforms).
        """
        S.message_class_for(topic)  # KeyError naming the topic when unknown
        return self._put("encoded", (topic, int(log_time_ns), bytes(data), latch))

    # ------------------------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        try:
            stop = False
            while not stop:
                depth = self._queue.qsize()
                self.stats.queue_high_water = max(self.stats.queue_high_water, depth)
                for _ in range(depth):
                    item = self._queue.get_nowait()
                    if item is _STOP:
                        stop = True
                        break
                    if self._mcap is not None:
                        self._handle(*item)
                    else:
                        self.stats.dropped[f"{item[0]}:after_stop"] += 1
                    if self._mcap is not None:
                        # per item: the wall and size rules (the capture span: _hold); the age rule once the
                        # backlog is in (below), or a backlog of old items would become one chunk each
                        self._maintenance(by_age=False)
                if stop:
                    break
                if self._mcap is not None:
                    self._maintenance()
                self._wake.wait(
                    min(self.config.poll_ms / 1000.0, self._bound.seconds_left(time.monotonic()))
                )
        except (
            BaseException
        ) as exc:  # the thread must leave a reason, never die silently
            log.exception("MCAP writer thread failed")
            self._fail(f"writer thread failed: {exc!r}")
        finally:
            self._stopped.set()
            if self._mcap is not None:
                self._finish_file()
            self._drain_after_stop()

    @property
    def queue_depth(self) -> int:
        """Items waiting for the writer thread (for status)."""
        return self._queue.qsize()

    def _drain_after_stop(self) -> None:
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item is not _STOP:
                self.stats.dropped[f"{item[0]}:after_stop"] += 1

    def _hold(self, capture_ns: int) -> None:
        """Device data captured at ``capture_ns`` is about to be held: close the chunk first when it would
        take the held capture span past chunk_max_duration_ms (a backlog becomes chunks of that span)."""
        if self._bound.exceeds_span(capture_ns):
            self._flush_chunk()
        self._bound.hold(capture_ns)

    def _maintenance(self, by_age: bool = True) -> None:
        now = time.monotonic()
        if self._bound.due(now, by_age) or self._chunk_bytes >= self.config.chunk_max_bytes:
            try:
                self._flush_chunk()
            except OSError as exc:
                # disk full, I/O error: stop and say why (not a thread crash); the chunks stay
                self._fail(
                    f"write to {rotated_path(self.config.path, self._file_index)} failed: {exc}"
                )
                return
        if now - self._last_disk_check >= self.config.disk_check_interval_s:
            self._last_disk_check = now
            free = self._disk_free(self.config.path.parent)
            if free < self.config.min_free_bytes:
                reason = (
                    f"recording stopped: only {free / 1e9:.2f} GB free on {self.config.path.parent} "
                    f"(minimum {self.config.min_free_bytes / 1e9:.2f} GB); the files so far are complete"
                )
                log.error(reason)
                t = self._last_capture_ns or 0
                self._write_log(t, "ERROR", "recording.writer", reason)
                self._write_marker(t, "disk_low", reason)
                self.stats.stop_reason = reason
                self._stopped.set()
                self._finish_file()

    _last_capture_ns: int | None = None

    def _handle(self, kind: str, payload: tuple) -> None:
        handler = self._handlers.get(kind)
        if handler is None:  # bound once per kind: the f-string + getattr per item was measurable
            handler = self._handlers[kind] = getattr(self, f"_on_{kind}")
        try:
            handler(*payload)
        except _WriterStopped:
            self.stats.dropped[f"{kind}:after_stop"] += 1
        except OSError as exc:
            self._fail(
                f"write to {rotated_path(self.config.path, self._file_index)} failed: {exc}"
            )
        except (
            ValueError,
            TypeError,
        ) as exc:  # bad input from a producer: flag and count, keep recording
            self.stats.dropped[f"{kind}:invalid"] += 1
            log.warning("MCAP writer: invalid %s item dropped: %s", kind, exc)

    def _fail(self, reason: str) -> None:
        """A write failed (disk full, I/O error): stop; the file keeps every chunk written before."""
        log.error("recording stopped: %s", reason)
        self.stats.stop_reason = reason
        self._stopped.set()
        self._drop_file()

    def _drop_file(self) -> None:
        """Close the open file after a failed write, discarding what its buffer still holds."""
        if self._file is not None:
            self._file.abandon()
            try:
                self._file.close()
            except OSError:
                pass
        self._mcap = None
        self._file = None

    def _abandon_first_file(self) -> None:
        """The first file could not even be started: close it and remove it (it holds no data)."""
        path = rotated_path(self.config.path, self._file_index)
        self._drop_file()
        self.stats.files.remove(path)
        path.unlink(missing_ok=True)

    # ------------------------------------------------------------------------------------ file handling
    def _open_next_file(self, first_capture_ns: int | None) -> None:
        self._file_index += 1
        path = rotated_path(self.config.path, self._file_index)
        self._file = _CountingFile(self._open_file(path))
        self._buffered = io.BufferedWriter(self._file, buffer_size=1 << 16)
        self._mcap = _FastMcapWriter(
            self._buffered,
            chunk_size=1
            << 40,  # chunks are closed by _maintenance (time and size), not by mcap
            compression=COMPRESSIONS[self.config.chunk_compression],
            index_types=IndexType.ALL,
        )
        self._mcap.start(
            profile=S.PROFILE,
            library=f"bighand-capture {self.session.software_version}".strip(),
        )
        self._channels = {}
        self._schemas: dict[str, int] = {}
        self._file_start_capture_ns = first_capture_ns
        self.stats.files.append(path)
        meta = self.session.metadata()
        meta["file_index"] = str(self._file_index)
        meta["first_file"] = self.config.path.name
        meta["depth_codec"] = self.config.depth_codec
        meta["chunk_compression"] = self.config.chunk_compression
        self._mcap.add_metadata("session", meta)
        for name, media_type, data in self.session.attachments:
            t = self.session.realtime_offset_ns + (
                first_capture_ns or time.monotonic_ns()
            )
            self._mcap.add_attachment(
                create_time=t, log_time=t, name=name, media_type=media_type, data=data
            )
        # the latched messages again, logged at this file's start (not when they were first put): a file's
        # span (inspect's duration, the summary's message_start_time) is its own data's; the payload keeps
        # its own timestamp (when the calibration or transform was taken)
        t_file = None if first_capture_ns is None else self._epoch(first_capture_ns)
        for topic, (log_time, data) in self._latched.items():
            self._add(topic, log_time if t_file is None else max(log_time, t_file), data, latch=False)

    def _finish_file(self) -> None:
        if self._mcap is None:
            return
        try:
            self._flush_batches()
            self._mcap.finish()
            assert self._file is not None
            self._buffered.flush()
            if self.config.fsync_interval_s is not None:
                os.fsync(self._file.fileno())
            self.stats.bytes_written += self._file.count
            self._file.close()
            self.stats.durable_messages += self._chunk_messages
            self._chunk_messages = 0
        except OSError as exc:
            self._fail(
                f"finishing {rotated_path(self.config.path, self._file_index)} failed: {exc}"
            )
            return
        self._mcap = None
        self._file = None
        self._bound.reset()
        self._chunk_bytes = 0

    def _maybe_rotate(self, capture_ns: int) -> None:
        if self._file_start_capture_ns is None:
            self._file_start_capture_ns = capture_ns
            return
        c = self.config
        by_time = (
            c.rotate_duration_s is not None
            and capture_ns - self._file_start_capture_ns >= c.rotate_duration_s * 1e9
        )
        by_size = (
            c.rotate_size_bytes is not None
            and self._file is not None
            and self._file.count >= c.rotate_size_bytes
        )
        if by_time or by_size:
            self._write_marker(
                capture_ns,
                "rotate",
                f"next file {rotated_path(c.path, self._file_index + 1).name}",
            )
            self._finish_file()
            # finishing failed (disk full): _fail recorded why; do not open the next file
            if (
                self.stats.stop_reason
            ):  # (not _stopped: close() sets that before the drain)
                raise _WriterStopped
            self._open_next_file(first_capture_ns=capture_ns)
            self._write_marker(
                capture_ns,
                "rotate",
                f"continues {rotated_path(c.path, self._file_index - 1).name}",
            )

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            assert self._mcap is not None
            cls = S.message_class_for(topic)
            name = cls.DESCRIPTOR.full_name
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._mcap.register_schema(
                    name=name,
                    encoding=SchemaEncoding.Protobuf,
                    data=S.schema_bytes(cls),
                )
                self._schemas[name] = sid
            cid = self._mcap.register_channel(
                topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=sid
            )
            self._channels[topic] = cid
        return cid

    def _add(self, topic: str, log_time: int, data: bytes, latch: bool = False) -> None:
        assert self._mcap is not None
        if log_time < self._last_log_time.get(topic, log_time):
            self.stats.log_time_regressions[topic] += (
                1  # a producer handed a time out of order: flag it
            )
        self._last_log_time[topic] = log_time
        self._mcap.add_message(
            channel_id=self._channel(topic),
            log_time=log_time,
            data=data,
            publish_time=log_time,
        )
        if latch:
            self._latched[topic] = (log_time, data)
        self._bound.started()
        self._chunk_bytes += len(data) + 31
        self._chunk_messages += 1
        self.stats.messages[topic] += 1

    def _flush_chunk(self) -> None:
        """Close the open chunk and hand it to the kernel (the crash-loss bound)."""
        assert self._mcap is not None and self._file is not None
        self._flush_batches()
        self._mcap.flush()
        self._bound.reset()
        self._chunk_bytes = 0
        self.stats.durable_messages += self._chunk_messages
        self.stats.durable_annotations = self.stats.messages.get(S.TOPIC_ANNOTATION, 0)
        self._chunk_messages = 0
        self.stats.chunks_flushed += 1
        if (
            self.config.fsync_interval_s is not None
            and time.monotonic() - self._last_fsync >= self.config.fsync_interval_s
        ):
            os.fsync(self._file.fileno())
            self._last_fsync = time.monotonic()
        if self._on_chunk_flushed is not None:
            self._on_chunk_flushed(self.stats)

    def _epoch(self, capture_ns: int) -> int:
        return capture_ns + self.session.realtime_offset_ns

    # ------------------------------------------------------------------------------------ item handlers
    def _on_raw(self, unit: int, data: bytes, arrival_ns: int, transport: str) -> None:
        self._maybe_rotate(arrival_ns)
        self._last_capture_ns = arrival_ns
        self._hold(arrival_ns)
        batch = self._raw.get(unit)
        if batch is None:
            batch = self._raw[unit] = ([], [], bytearray(), [arrival_ns])
            self._raw_transport[unit] = transport
        batch[0].append(arrival_ns)
        batch[1].append(len(data))
        batch[2].extend(data)
        if arrival_ns - batch[3][0] >= self.config.tracker_batch_ms * 1e6:
            self._flush_raw(unit)

    def _flush_raw(self, unit: int) -> None:
        arrivals, lengths, data, first = self._raw.pop(unit)
        msg = proto.TrackerRawBatch(
            unit=unit, data=bytes(data), transport=self._raw_transport.get(unit, "")
        )
        msg.arrival_ns.extend(arrivals)
        msg.read_length.extend(lengths)
        self._add(
            S.TOPIC_TRACKER_RAW.format(unit=unit),
            self._epoch(first[0]),
            msg.SerializeToString(),
        )

    def _on_command(self, unit: int, data: bytes, sent_ns: int, text: str) -> None:
        self._last_capture_ns = sent_ns
        msg = proto.TrackerCommand(unit=unit, sent_ns=sent_ns, data=data, text=text)
        self._add(
            S.TOPIC_TRACKER_COMMANDS.format(unit=unit),
            self._epoch(sent_ns),
            msg.SerializeToString(),
        )

    def _on_port_flags(
        self, unit: int, before_read_ns: int, port_flags: tuple[tuple[int, int], ...], stream_restarted: bool = False,
        stream_resumed: bool = False,
    ) -> None:
        self._maybe_rotate(before_read_ns)  # in the file of the read it precedes
        self._last_capture_ns = before_read_ns
        self._hold(before_read_ns)
        msg = proto.TrackerPortFlags(unit=unit, before_read_ns=before_read_ns, stream_restarted=stream_restarted,
                                     stream_resumed=stream_resumed)
        msg.port.extend(p for p, _ in port_flags)
        msg.flags.extend(f for _, f in port_flags)
        self._add(
            S.TOPIC_TRACKER_PORT_FLAGS.format(unit=unit),
            self._epoch(before_read_ns),
            msg.SerializeToString(),
        )

    def _on_samples(
        self, records: tuple[TrackerRecord, ...], capture_ns: tuple[int, ...] | None
    ) -> None:
        if not records:
            return
        times = (
            capture_ns if capture_ns is not None else tuple(r.host_ns for r in records)
        )
        self._maybe_rotate(times[0])
        self._last_capture_ns = times[-1]
        if self._samples_first_ns is None:
            self._samples_first_ns = times[0]
        self._samples.append(
            (records, times)
        )  # columns are built once per batch, not per record
        if times[-1] - self._samples_first_ns >= self.config.tracker_batch_ms * 1e6:
            self._flush_samples()

    def _flush_samples(self) -> None:
        """One TrackerSampleBatch of everything queued since the last one.

        Built column-wise in one pass (a C-level attrgetter + zip transposes the records; every
        repeated field is filled with one ``extend``): per-record Python loops were most of the
        writer thread's CPU at 4320 samples/s.
        """
        if self._samples_first_ns is None:
            return
        chunks = self._samples
        if len(chunks) == 1:
            recs, times = chunks[0]
        else:
            recs = tuple(chain.from_iterable(c for c, _ in chunks))
            times = tuple(chain.from_iterable(ts for _, ts in chunks))
        units, ports, counters, arrivals, positions, quats, flags, quality = zip(*map(_SAMPLE_FIELDS, recs))
        msg = proto.TrackerSampleBatch()
        msg.unit.extend(units)
        msg.port.extend(ports)
        msg.counter.extend(counters)
        msg.arrival_ns.extend(arrivals)
        msg.capture_ns.extend(times)
        if any(map(is_, positions, repeat(None))):  # identity: arrays must not be compared
            positions = [_NAN3 if p is None else p for p in positions]
        msg.position_mm.extend(list(chain.from_iterable(positions)))  # upb extends a list ~4x faster than an iterator
        if any(map(is_, quats, repeat(None))):
            quats = [_NAN4 if q is None else q for q in quats]
        msg.quaternion_wxyz.extend(list(chain.from_iterable(quats)))
        msg.flags.extend(list(map(int, flags)))
        if any(map(is_, quality, repeat(None))):
            quality = [-1 if q is None else q for q in quality]
        msg.quality.extend(quality)
        self._add(
            S.TOPIC_TRACKER_SAMPLES,
            self._epoch(self._samples_first_ns),
            msg.SerializeToString(),
        )
        self._samples = []
        self._samples_first_ns = None

    def _flush_batches(self) -> None:
        if self._mcap is None:
            return
        self._flush_samples()
        for unit in list(self._raw):
            self._flush_raw(unit)

    def _on_depth(self, frame: DepthFrame, capture_ns: int) -> None:
        depth = frame.depth
        if depth.dtype != np.uint16 or depth.shape != (frame.height, frame.width):
            raise ValueError(
                f"depth frame {frame.sequence}: image {depth.dtype} {depth.shape} does not match "
                f"uint16 ({frame.height}, {frame.width})"
            )
        self._maybe_rotate(capture_ns)
        self._last_capture_ns = capture_ns
        self._hold(capture_ns)
        t = self._epoch(capture_ns)
        codec = self.config.depth_codec
        meta = proto.DepthFrameMeta(
            sequence=frame.sequence,
            capture_ns=capture_ns,
            host_ns=frame.host_ns,
            device_time_ns=frame.device_time_ns or 0,
            has_device_time=frame.device_time_ns is not None,
            domain=frame.domain.value,
            flags=int(frame.flags),
            dropped_before=frame.dropped_before,
            width=frame.width,
            height=frame.height,
            pixel_format=frame.pixel_format,
            depth_scale_m=frame.depth_scale_m,
            codec=codec,
            metadata_json=S.dumps_json(frame.metadata) if frame.metadata else "",
        )
        self._add(S.TOPIC_DEPTH_META, t, meta.SerializeToString())
        if codec == "raw":
            self._add_and_tap(S.TOPIC_DEPTH, t, M.raw_depth(self._encoder, frame, t))
        else:
            # the payload is copied once, by mcap into the chunk (the view is not kept: not latched)
            self._add_and_tap(S.TOPIC_DEPTH_COMPRESSED, t, M.compressed_depth(self._encoder, frame, capture_ns))
            n = self.config.preview_every_n
            if n and self._depth_count % n == 0:
                self._add(S.TOPIC_DEPTH_PREVIEW, t, M.depth_preview(frame, t, self.config.preview_downsample))
        self._depth_count += 1
        self.stats.depth_frames += 1
        self.stats.depth_raw_bytes += depth.nbytes

    def _on_encoded(
        self, topic: str, log_time_ns: int, data: bytes, latch: bool
    ) -> None:
        self._add(topic, log_time_ns, data, latch=latch)
        if (
            topic == S.TOPIC_CALIBRATION
        ):  # replay's passthrough: the preview's follows it
            self._write_preview_calibration(
                log_time_ns, CameraCalibration.FromString(data)
            )

    def _on_calibration(self, capture_ns: int, msg: Any) -> None:
        t = self._epoch(capture_ns)
        msg.timestamp.CopyFrom(S.timestamp(t))
        self._add(S.TOPIC_CALIBRATION, t, msg.SerializeToString(), latch=True)
        self._write_preview_calibration(t, msg)

    def _write_preview_calibration(self, log_time: int, full: Any) -> None:
        """/camera/depth/preview/calibration (latched) whenever /camera/calibration is written and this
        writer makes a preview: Foxglove's image panel needs the preview's own intrinsics to place
        the skeleton overlay on the 160x120 preview."""
        c = self.config
        if not c.preview_every_n or c.depth_codec == "raw":
            return
        msg = S.downsampled_calibration(full, c.preview_downsample, S.CAMERA_FRAME_ID)
        self._add(
            S.TOPIC_DEPTH_PREVIEW_CALIBRATION,
            log_time,
            msg.SerializeToString(),
            latch=True,
        )

    def _on_tf(
        self, capture_ns: int, transforms: tuple[Transform, ...], latched: bool
    ) -> None:
        t = self._epoch(capture_ns)
        self._add(S.TOPIC_TF, t, M.transforms(t, transforms), latch=latched)

    def _on_annotation(self, ann: FrameAnnotation) -> None:
        t = self._epoch(ann.frame_capture_ns)
        self._last_capture_ns = ann.frame_capture_ns
        self._add_and_tap(S.TOPIC_ANNOTATION, t, S.annotation_to_proto(ann).SerializeToString())
        if self.config.skeleton and ann.annotated:
            self._add_and_tap(S.TOPIC_SKELETON, t, S.skeleton_scene_bytes(ann, t))

    def _add_and_tap(self, topic: str, log_time: int, data: bytes | memoryview) -> None:
        """Write ``data`` and hand the same bytes to the tap when it wants ``topic`` (encode once)."""
        self._add(topic, log_time, data)
        tap = self._tap
        if tap is not None and topic in tap.wanted:
            tap.publish(topic, log_time, data)

    def _on_clock_preroll(self, capture_ns: int, preroll: ClockPreroll) -> None:
        msg = S.preroll_to_proto(preroll)
        self._add(S.TOPIC_CLOCK_PREROLL, self._epoch(capture_ns), msg.SerializeToString())

    def _on_status(self, capture_ns: int, state: str, values: dict[str, Any]) -> None:
        self._add(S.TOPIC_STATUS, self._epoch(capture_ns), M.status(capture_ns, state, values))

    def _write_log(self, capture_ns: int, level: str, name: str, message: str) -> None:
        t = self._epoch(capture_ns)
        self._add(S.TOPIC_LOG, t, M.log(t, level, name, message))

    def _on_log(self, capture_ns: int, level: str, name: str, message: str) -> None:
        self._write_log(capture_ns, level, name, message)

    def _write_marker(self, capture_ns: int, kind: str, text: str) -> None:
        self._add(S.TOPIC_MARKERS, self._epoch(capture_ns), M.marker(capture_ns, kind, text, max(self._file_index, 0)))

    def _on_marker(self, capture_ns: int, kind: str, text: str) -> None:
        self._write_marker(capture_ns, kind, text)
