"""One open recording as the pipeline sees it: the MCAP writer (recording.writer) behind non-blocking puts.

``SessionRecorder`` adapts ``recording.writer.RecordingWriter`` to the pipeline's ``Recorder`` protocol:
it writes the session metadata and attachments (hand shape, calibration, config), the camera intrinsics
and the tracker->camera transform at start, turns processor output into writer items, and reports the
recording section of the status (file, size, MB/s, free disk, time left, dropped items).
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from scipy.spatial.transform import Rotation

from bighand_capture import __version__
from bighand_capture.calibration.file import Calibration
from bighand_capture.recording import schemas as S
from bighand_capture.recording.codecs import DEFAULT_CODEC
from bighand_capture.recording.proto import ProtocolCoverage
from bighand_capture.recording.writer import MessageTap, RecordingWriter, SessionInfo as WriterSession, Transform, WriterConfig
from bighand_capture.devices.sources import TrackerChunk
from bighand_capture.service.processing import FrameResult, SampleBatch
from bighand_capture.service.sessions import SessionInfo
from bighand_capture.timing.preroll import ClockPreroll
from drivers.depth.frame import DepthFrame

log = logging.getLogger(__name__)


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested dict -> {"a.b": "value"} (the writer stores config as flat string metadata)."""
    out: dict[str, str] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = str(v)
    return out


def intrinsics_k(calibration: Calibration) -> list[float]:
    """The depth camera's K (row-major 3x3, pixels) of ``calibration``: /camera/calibration's K."""
    intr = calibration.intrinsics
    return [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]


def tracker_transform(calibration: Calibration) -> Transform:
    """camera_depth <- tracker of ``calibration`` for /tf (the tracker's axes in the camera frame, mm)."""
    q = Rotation.from_matrix(calibration.rotation).as_quat()  # x, y, z, w
    return Transform("camera_depth", "tracker", tuple(float(v) for v in calibration.translation_mm),
                     (float(q[3]), float(q[0]), float(q[1]), float(q[2])))


def status_state(status: dict[str, Any]) -> str:
    """The /status message's state of a service status snapshot: ``recording`` or ``running``."""
    return "recording" if status.get("recording", {}).get("active") else "running"


class SessionRecorder:
    """The writer of one session plus the bookkeeping the status needs."""

    def __init__(self, session: SessionInfo, *, compression: str, rotate_duration_s: float | None,
                 rotate_size_mb: float | None, min_free_disk_mb: float, fsync_interval_s: float,
                 chunk_max_duration_ms: float = 40.0,
                 queue_capacity: int, calibration: Calibration, attachments: list[tuple[str, str, bytes]],
                 devices: dict[str, str], config: dict[str, Any], clock_ns: Callable[[], int] = time.monotonic_ns,
                 realtime_offset_ns: int | None = None, disk_free_bytes: Callable[[Path], int] | None = None,
                 open_file: Callable[[Path], Any] | None = None, depth_codec: str = DEFAULT_CODEC,
                 live_tap: MessageTap | None = None) -> None:
        self.session = session
        self.clock_ns = clock_ns
        session.directory.mkdir(parents=True, exist_ok=True)
        first = session.directory / f"{session.session}.mcap"
        self.first_path = first
        self._disk_free = disk_free_bytes or (lambda d: shutil.disk_usage(d).free)
        wcfg = WriterConfig(
            path=first, chunk_compression=compression, depth_codec=depth_codec, rotate_duration_s=rotate_duration_s,
            rotate_size_bytes=int(rotate_size_mb * 1e6) if rotate_size_mb else None,
            fsync_interval_s=fsync_interval_s or None, min_free_bytes=int(min_free_disk_mb * 1e6),
            queue_max_items=queue_capacity, chunk_max_duration_ms=chunk_max_duration_ms,
        )
        offset = realtime_offset_ns if realtime_offset_ns is not None else WriterSession.current_offset_ns()
        wsess = WriterSession(realtime_offset_ns=offset, subject=session.subject, session=session.session,
                              mode=session.mode, software_version=__version__, devices=devices,
                              config=flatten(config), attachments=attachments)
        # the pipeline's clock: the chunk deadline counts from capture, not from when data reached the writer
        self.writer = RecordingWriter(wcfg, wsess, disk_free_bytes=disk_free_bytes, open_file=open_file, tap=live_tap,
                                      clock_ns=clock_ns)
        # the live view's topics this recording publishes for it (the bytes it writes): the live view skips them
        self.live_topics: frozenset[str] = self.writer.tap_topics
        self.writer.start()  # raises DiskSpaceError / OSError: the caller reports it to the operator
        now = clock_ns()
        session.files = [first]
        intr = calibration.intrinsics
        self.writer.put_calibration(now, intr.width, intr.height, intrinsics_k(calibration), list(intr.distortion))
        self.writer.put_transforms(now, [tracker_transform(calibration)], latched=True)
        self.writer.put_marker(now, "start", f"{session.subject}/{session.session} ({session.mode})")
        self._t0_wall = time.monotonic()
        self._bytes_at: list[tuple[float, int]] = []
        self.puts_refused = 0

    # -- producers (any thread, non-blocking) ---------------------------------------------------------------

    def _count(self, ok: bool) -> bool:
        if not ok:
            self.puts_refused += 1
        return ok

    def put_tracker_raw(self, chunk: TrackerChunk) -> bool:
        """The raw read behind a chunk: the commands written before it, the health flags set on the
        decoder before it was decoded (``TrackerChunk.port_flags``, when they changed: hardware and mock
        sources), its bytes. Recorded with the chunk, so exactly the chunks of the recording's epoch bring theirs."""
        for sent_ns, data in chunk.sent:
            self.writer.put_tracker_command(chunk.unit, data, sent_ns)
        ok = True
        flags = chunk.port_flags
        if flags is None and chunk.stream_restarted:
            raise ValueError("a chunk that restarts the stream carries its unit's port flags (all ports)")
        if flags is not None:  # refused: counted like a lost read (the replay of the unit would differ)
            ok = self.put_tracker_port_flags(chunk.unit, chunk.host_ns, flags, chunk.stream_restarted,
                                             chunk.stream_resumed)
        if not chunk.data:
            return ok
        return self._count(self.writer.put_tracker_raw(chunk.unit, chunk.data, chunk.host_ns, "usb")) and ok

    def put_tracker_port_flags(self, unit: int, before_read_ns: int, port_flags: dict[int, int],
                               stream_restarted: bool = False, stream_resumed: bool = False) -> bool:
        """The health flags (per port, all ports of ``unit``) its records carry from the read arriving at
        ``before_read_ns`` on (/tracker/unitN/port_flags), and whether that read starts a new stream (and
        resumes the unit's measurement cycle): what replay needs to decode and time them the same."""
        return self._count(self.writer.put_tracker_port_flags(unit, before_read_ns, list(port_flags.items()),
                                                              stream_restarted, stream_resumed))

    def put_depth(self, frame: DepthFrame) -> bool:
        return self._count(self.writer.put_depth(frame))

    def put_results(self, results: list[Any]) -> bool:
        ok = True
        for r in results:
            if isinstance(r, SampleBatch):
                ok &= self._count(self.writer.put_tracker_records(r.records, r.capture_ns))
            elif isinstance(r, FrameResult):
                ok &= self._count(self.writer.put_annotation(r.annotation))
        return ok

    def put_clock_preroll(self, capture_ns: int, preroll: ClockPreroll) -> bool:
        """The clock pre-roll the sync thread fed the recording's fresh clock models (once, at its start)."""
        return self._count(self.writer.put_clock_preroll(capture_ns, preroll))

    def put_status(self, status: dict[str, Any]) -> bool:
        return self._count(self.writer.put_status(self.clock_ns(), status_state(status), status))

    def put_marker(self, capture_ns: int, text: str) -> bool:
        return self._count(self.writer.put_marker(capture_ns, "mark", text))

    def put_log(self, capture_ns: int, level: str, text: str, name: str = "service") -> bool:
        """A log line for /log; ``name`` is the logger's (e.g. ``drivers.trakstar.tracker``)."""
        return self._count(self.writer.put_log(capture_ns, level.upper(), name, text))

    def put_protocol_marker(self, capture_ns: int, kind: str, text: str) -> bool:
        """An event of ``kind`` on /session/markers: a capture-protocol ``transition`` (text its JSON), a
        device ``gap`` (a camera stall, a restarted tracker stream)."""
        return self._count(self.writer.put_marker(capture_ns, kind, text))

    def put_protocol_coverage(self, capture_ns: int, snapshot: dict[str, Any]) -> bool:
        """The protocol's coverage snapshot on /protocol/coverage (docs/FORMAT.md)."""
        msg = ProtocolCoverage(capture_ns=capture_ns, subject=str(snapshot.get("subject") or ""),
                               session=str(snapshot.get("session") or ""), mode=str(snapshot.get("mode") or ""),
                               values_json=S.dumps_json(snapshot))
        return self._count(self.writer.put_encoded(S.TOPIC_PROTOCOL_COVERAGE, capture_ns + self.writer.realtime_offset_ns,
                                                   msg.SerializeToString()))

    # -- lifecycle -------------------------------------------------------------------------------------------

    def close(self, reason: str) -> dict[str, Any]:
        """Finish the files (summary + index) and return the writer's counters."""
        if self.writer.running:
            self.writer.put_marker(self.clock_ns(), "stop", reason)
        stats = self.writer.close()
        self.session.files = list(stats.files)
        return {
            "files": [str(p) for p in stats.files],
            "bytes": stats.bytes_written,
            "messages": int(sum(stats.messages.values())),
            "depth_frames": stats.depth_frames,
            "annotations": int(stats.messages.get("/hand/annotation", 0)),
            "dropped": dict(stats.dropped),
            "stop_reason": stats.stop_reason or reason,
        }

    @property
    def error(self) -> str | None:
        """Why the writer stopped on its own (disk nearly full, write error), else None."""
        return self.writer.stats.stop_reason or None

    def status(self) -> dict[str, Any]:
        st = self.writer.stats
        now = time.monotonic()
        size = 0
        for f in list(st.files):  # the writer counts bytes when a file is finished; the live size is on disk
            try:
                size += os.path.getsize(f)
            except OSError:
                pass
        size = max(size, st.bytes_written)
        self._bytes_at.append((now, size))
        while len(self._bytes_at) > 2 and now - self._bytes_at[0][0] > 10.0:
            self._bytes_at.pop(0)
        t0, b0 = self._bytes_at[0]
        mbps = (size - b0) / 1e6 / (now - t0) if now - t0 > 0.5 else None
        if mbps is None and now - self._t0_wall > 0.5:
            mbps = size / 1e6 / (now - self._t0_wall)
        try:
            free = self._disk_free(self.session.directory)
        except OSError:
            free = None
        usable_mb = None if free is None else free / 1e6 - self.writer.config.min_free_bytes / 1e6
        dropped = int(sum(st.dropped.values()))
        return {
            "file": str(st.files[-1]) if st.files else None,
            "files": [str(p) for p in st.files],
            "bytes": size,
            "mb_per_s": mbps,
            "free_disk_mb": None if free is None else free / 1e6,
            "time_left_s": None if (usable_mb is None or not mbps) else max(0.0, usable_mb / mbps),
            "overflow": dropped,
            "dropped": dict(st.dropped),
            "depth_frames": st.depth_frames,
            "durable_messages": st.durable_messages,  # in chunks handed to the kernel: what a kill -9 keeps
            "durable_annotations": st.durable_annotations,
            "queue": {"capacity": self.writer.config.queue_max_items, "depth": self.writer._queue.qsize(),
                      "high_water": st.queue_high_water, "overflow": dropped},
            "error": self.error,
        }

