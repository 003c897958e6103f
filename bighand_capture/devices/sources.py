"""The device layer of the service: what a reader thread reads from, for real hardware and for mocks.

Two source kinds, each a tiny interface so the pipeline does not care what is behind it:

- ``TrackerSource``: one trakSTAR unit. ``read`` returns a ``TrackerChunk``: the raw bytes of one
  transport read (with their arrival ns; recorded verbatim so the session is replayable) and the records
  the driver's decoder made of them.
- ``DepthSource``: one depth camera. ``read`` returns a ``drivers.depth.frame.DepthFrame``.

Both raise ``DeviceDisconnected`` when the device goes away; the reader thread then marks the gap and
re-opens (see ``pipeline.DeviceThread``). ``read`` returns None on a timeout; ``EndOfSession`` ends a mock
that does not loop.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

from drivers.depth.frame import DepthFrame
from drivers.trakstar.types import SensorFlags, TrackerRecord


class DeviceError(Exception):
    """A device could not be opened or used; the message says which device and what to check."""


class DeviceNotFound(DeviceError):
    """The configured device is not present (unplugged, wrong serial/path, no permission)."""


class DeviceDisconnected(DeviceError):
    """The device went away while streaming; re-opening may bring it back."""


class EndOfSession(DeviceError):
    """A mock source reached the end of its recorded session (and does not loop)."""


@dataclass(slots=True)
class TrackerChunk:
    """One transport read of one unit: raw bytes as read, their arrival time, the decoded records."""

    unit: int
    host_ns: int
    data: bytes
    records: list[TrackerRecord]
    sent: list[tuple[int, bytes]] = field(default_factory=list)  # commands written since the last read
    # the health flags set on the unit's decoder right before this read was decoded, every port of the unit,
    # when they changed (None otherwise): the recorder writes them before the read (/tracker/unitN/port_flags)
    # and replay sets them on its decoder before feeding it, so flagged records replay the same
    port_flags: dict[int, SensorFlags] | None = None
    # the read is the first of a new stream of the unit (a reconnect or a restart after a stop): the decoder
    # restarted before it (counter 0, first report AFTER_RECONNECT); recorded with the port flags, so replay
    # restarts its decoder at the same read
    stream_restarted: bool = False
    # with stream_restarted: only commands that leave the unit measuring were sent since its last record (a
    # health probe's stop, examine, stream): the clock bridges the gap instead of starting a new segment
    stream_resumed: bool = False


class DeviceSource(abc.ABC):
    """What every device reader thread drives: open, read until told to stop, close."""

    name: str = "device"
    expected_hz: float = 0.0

    @abc.abstractmethod
    def open(self) -> None:
        """Open and start streaming; raises DeviceNotFound with what to fix."""

    @abc.abstractmethod
    def read(self, timeout_s: float) -> Any:
        """Next item, None on timeout; raises DeviceDisconnected / EndOfSession."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop streaming and release the device (idempotent)."""

    def info(self) -> dict[str, Any]:
        """Model/serial/firmware as far as known (session metadata)."""
        return {"name": self.name}

    def counters(self) -> dict[str, int]:
        """Driver-side counters (lost records, resyncs, drops) merged into the status."""
        return {}


class TrackerSource(DeviceSource):
    """One trakSTAR unit as seen by its reader thread; ``read`` gives a TrackerChunk."""

    unit: int = 0
    name: str = "tracker"
    expected_hz: float = 720.0  # records per second per sensor when streaming
    sensors_per_record_cycle: int = 1

    @abc.abstractmethod
    def read(self, timeout_s: float) -> TrackerChunk | None:
        """Next chunk, None on timeout; raises DeviceDisconnected / EndOfSession."""


class DepthSource(DeviceSource):
    """One depth camera as seen by its reader thread; ``read`` gives a DepthFrame."""

    name: str = "camera"
    expected_hz: float = 60.0

    @abc.abstractmethod
    def read(self, timeout_s: float) -> DepthFrame | None:
        """Next frame, None on timeout; raises DeviceDisconnected / EndOfSession."""

    def intrinsics(self) -> Any:
        """Camera intrinsics as the calibration module expects them, or None if unknown."""
        return None
