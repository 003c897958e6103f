"""The interface every depth reader implements, its statistics, and sequence-gap bookkeeping.

Life cycle: ``open()`` (claims the device, negotiates the format) -> ``start()`` (streaming on) ->
``read()`` repeatedly (or iterate) -> ``stop()`` (streaming off) -> ``close()``. ``with reader:`` opens and
starts on entry, stops and closes on exit. ``read()`` never returns a frame twice and never hides a
problem: lost frames are counted (``stats.drops``) and flagged on the next frame
(``FrameFlags.DROPPED_BEFORE`` + ``dropped_before``); a stall (no frame for a long time, no frame lost: a
camera that stopped sending) is flagged on the frame that ends it (``FrameFlags.STALLED_BEFORE``).
"""

from __future__ import annotations

import abc
import threading
from collections.abc import Iterator
from dataclasses import asdict, dataclass

from drivers.depth.errors import EndOfStream
from drivers.depth.frame import DepthFrame, FrameFlags

__all__ = ["DepthReader", "ReaderStats", "SequenceTracker", "StallDetector"]


@dataclass(slots=True)
class ReaderStats:
    """Counters a reader keeps; ``as_dict()`` is what the service reports in its status."""

    frames: int = 0  # frames delivered by read()
    drops: int = 0  # frames known lost (sequence gaps, estimated gaps across a reconnect)
    corrupt: int = 0  # frames delivered with FrameFlags.CORRUPT
    reconnects: int = 0  # successful re-opens after an unplug
    unplugs: int = 0  # times the device went away mid-stream
    timeouts: int = 0  # read() calls that returned None because no frame came in time
    eagain: int = 0  # dequeue attempts that found no buffer ready (spurious wake-ups)
    metadata_missing: int = 0  # frames for which the optional metadata stream had no entry
    queue_overflows: int = 0  # frames the reader's own queue had no room for (also seen as drops)
    stalls: int = 0  # frames flagged STALLED_BEFORE (the camera sent nothing for a while, lost nothing)

    def as_dict(self) -> dict[str, int]:
        """Plain dict of the counters (JSON-ready)."""
        return asdict(self)


class SequenceTracker:
    """Turns a stream of device sequence numbers into per-frame drop counts.

    Handles the counter width (V4L2: 32 bit; librealsense: 64 bit) so a wrap is not a drop, and a counter
    that goes backwards (device reset) is reported as a reset, not as ~2**32 lost frames.
    """

    def __init__(self, bits: int = 32) -> None:
        self._mod = 1 << bits
        self._last: int | None = None
        self.resets = 0

    def reset(self) -> None:
        """Forget the last sequence (after a reconnect the driver restarts its count)."""
        self._last = None

    def update(self, sequence: int) -> int:
        """Record ``sequence``; return how many frames were lost just before it (0 when none)."""
        last = self._last
        self._last = sequence
        if last is None:
            return 0
        delta = (sequence - last) % self._mod
        if delta == 0:
            self.resets += 1  # repeated number: the device restarted or misbehaves; not a drop
            return 0
        if delta > self._mod // 2:
            self.resets += 1  # went backwards: device reset
            return 0
        return delta - 1


class StallDetector:
    """Flags the frame that ends a stall: a time since the previous frame that the frames lost before it do
    not explain (a camera that stopped sending keeps its sequence count, so no sequence gap shows it).

    Measured on the device clock when both frames carry a trusted timestamp on the same clock (precise: a
    stall is more than ``device_limit_intervals`` frame intervals beyond the lost frames' time), else on
    host arrival, where scheduling delays reach hundreds of ms on a loaded machine (then more than
    ``host_limit_ns``). The first frame after a reconnect is not checked (its gap is the reconnect's).
    """

    def __init__(self, device_limit_intervals: float = 2.0, host_limit_ns: int = 250_000_000) -> None:
        self.device_limit_intervals = device_limit_intervals
        self.host_limit_ns = host_limit_ns
        self._last: DepthFrame | None = None

    def reset(self) -> None:
        """Forget the previous frame (a restart of the stream)."""
        self._last = None

    def check(self, frame: DepthFrame, fps: float) -> int:
        """Flag ``frame`` STALLED_BEFORE (gap in ``metadata["stall_ns"]``) when a stall ends at it; return
        the gap in ns, 0 when none."""
        last, self._last = self._last, frame
        if last is None or frame.flags & FrameFlags.AFTER_RECONNECT or fps <= 0:
            return 0
        interval_ns = 1e9 / fps
        explained_ns = (frame.dropped_before + 1) * interval_ns
        untrusted = FrameFlags.TIMESTAMP_UNTRUSTED
        if (frame.device_time_ns is not None and last.device_time_ns is not None and frame.domain == last.domain
                and not (frame.flags | last.flags) & untrusted):
            gap_ns = frame.device_time_ns - last.device_time_ns
            limit_ns = self.device_limit_intervals * interval_ns
        else:
            gap_ns = frame.host_ns - last.host_ns
            limit_ns = max(self.host_limit_ns, self.device_limit_intervals * interval_ns)
        if gap_ns - explained_ns <= limit_ns:
            return 0
        frame.flags |= FrameFlags.STALLED_BEFORE
        frame.metadata["stall_ns"] = int(gap_ns)
        return int(gap_ns)


class DepthReader(abc.ABC):
    """Common interface of the V4L2, librealsense and replay readers."""

    def __init__(self) -> None:
        self.stats = ReaderStats()
        self._stop_event = threading.Event()
        self._opened = False
        self._started = False

    # -- life cycle -------------------------------------------------------------------------------
    @abc.abstractmethod
    def open(self) -> None:
        """Claim the device/source and negotiate format, size and rate. Idempotent."""

    @abc.abstractmethod
    def start(self) -> None:
        """Start streaming. Opens first if needed."""

    @abc.abstractmethod
    def read(self, timeout_s: float | None = 1.0) -> DepthFrame | None:
        """Return the next frame; None if none arrived within ``timeout_s`` (counted in ``stats.timeouts``).

        ``timeout_s=None`` waits indefinitely. Raises :class:`EndOfStream` when a finite source is done.
        """

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop streaming. Idempotent. Call it from the reading thread; from another thread use
        :meth:`request_stop`, which ends an iteration or a reconnect wait after the current read."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the device/source. Idempotent; stops first if needed."""

    @property
    @abc.abstractmethod
    def description(self) -> str:
        """Human-readable name of the source (for status lines and error messages)."""

    # -- conveniences -----------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask a running iteration to end after the current read (thread-safe)."""
        self._stop_event.set()

    def __iter__(self) -> Iterator[DepthFrame]:
        """Yield frames until the source ends or :meth:`request_stop`/``stop`` is called."""
        if not self._started:
            self.start()
        self._stop_event.clear()
        while not self._stop_event.is_set():
            try:
                frame = self.read(timeout_s=0.5)
            except EndOfStream:
                return
            if frame is not None:
                yield frame

    def __enter__(self) -> DepthReader:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
