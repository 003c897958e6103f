"""Clock pre-roll: the last seconds of clock observations, carried into a new recording.

Timing, sync and IK restart at each recording's start so that a file alone determines its
annotations (replay reproduces them bit for bit). Restarting the clock models from nothing would cost
every recording its clocks' warm-up (tracker 2 s; a camera clock fitted from device timestamps 25 s,
see camera_clock.py). Instead the service keeps a log of the observations its clock models were fed
(tracker unit + report counter + arrival; camera device time + arrival) and, at a recording's start,
feeds the last ``span_ns`` of it into the fresh clock models and writes the same observations into the
recording (``/timing/clock_preroll``). Replay feeds that message before the recording's first item, so
it starts from the same clock state as the live service did. The log holds numbers only (no images,
no poses): 30 s at 2 x 720 reports/s + 60 frames/s is ~45k entries, ~0.5 MB in a recording
(bench/results/clock_preroll.json: 465 kB). A camera warm-up configured above 25 s lengthens the span
to the warm-up + 5 s (:func:`preroll_span_ns`).
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass

import numpy as np

__all__ = ["CAMERA_STREAM", "PREROLL_MARGIN_NS", "PREROLL_SPAN_NS", "ClockLog", "ClockPreroll", "preroll_span_ns",
           "resumed_mark", "resumed_unit"]

#: ``stream`` value of camera observations (tracker observations carry their unit index, >= 0)
CAMERA_STREAM = -1


def resumed_mark(unit: int) -> int:
    """``stream`` value of a mark: unit ``unit``'s next observation starts a resumed stream (its clock
    bridges the gap, TrackerClock.expect_resumed_stream); the mark's value is 0."""
    return -2 - int(unit)


def resumed_unit(stream: int) -> int | None:
    """The unit a ``stream`` value marks as resumed, or None for an observation."""
    return -2 - stream if stream <= -2 else None
#: default span of the pre-roll: the camera warm-up (25 s) plus margin
PREROLL_SPAN_NS = 30_000_000_000
#: how much longer than the camera warm-up a pre-roll spans (the margin of the default)
PREROLL_MARGIN_NS = 5_000_000_000


def preroll_span_ns(camera_warmup_ns: int) -> int:
    """Pre-roll span for a camera warm-up: the default 30 s, or longer for a longer warm-up, so that a
    recording started after the warm-up still starts locked (a shorter pre-roll could never lock it)."""
    return max(PREROLL_SPAN_NS, int(camera_warmup_ns) + PREROLL_MARGIN_NS)


@dataclass(frozen=True, slots=True)
class ClockPreroll:
    """Clock observations in the order the clock models were fed them.

    ``stream`` (n,) int64: tracker unit index, :data:`CAMERA_STREAM`, or a :func:`resumed_mark` (the
    unit's next observation starts a resumed stream); ``value`` (n,) int64: the unit's report counter,
    the camera's device time (ns), or 0 for a mark; ``host_ns`` (n,) int64 arrival time;
    ``camera_domain``: the camera clock's timestamp domain (drivers.depth.frame.TimestampDomain
    value), '' when there is no camera observation.
    """

    stream: np.ndarray
    value: np.ndarray
    host_ns: np.ndarray
    camera_domain: str = ""

    def __post_init__(self) -> None:
        n = len(self.stream)
        if len(self.value) != n or len(self.host_ns) != n:
            raise ValueError(
                f"ClockPreroll: stream, value and host_ns must have one length, got {n}, {len(self.value)}, "
                f"{len(self.host_ns)}"
            )
        if n and bool((self.stream == CAMERA_STREAM).any()) and not self.camera_domain:
            raise ValueError("ClockPreroll: camera observations need camera_domain")
        bad = self.stream[(self.stream <= -2) & (self.value != 0)] if n else self.stream[:0]
        if len(bad):
            raise ValueError(f"ClockPreroll: the resumed-stream mark of unit {-2 - int(bad[0])} has a value "
                             "other than 0")

    def __len__(self) -> int:
        return len(self.stream)

    @property
    def span_ns(self) -> int:
        """Host time from the first observation to the last (0 when empty)."""
        return int(self.host_ns[-1] - self.host_ns[0]) if len(self.host_ns) else 0

    def with_counters_restarted(self) -> ClockPreroll:
        """The same observations, each unit's counters shifted so that its newest is -1.

        The tracker sources restart their decoders at each recording's start (report counter 0, so that a
        fresh decoder in replay gives the same counters), and the first record of the new epoch is the one
        after the newest of the pre-roll. Shifted thus, the pre-roll and the recording form one continuous
        counter sequence: the clock carries on instead of seeing a counter reset (a lost record at the
        boundary is then found from arrival times, as anywhere in a stream).
        """
        value = self.value.copy()
        for unit in np.unique(self.stream[self.stream >= 0]).tolist():
            m = self.stream == unit
            value[m] -= int(value[m][-1]) + 1  # the newest (a restart in the pre-roll puts the largest earlier)
        return ClockPreroll(self.stream, value, self.host_ns, self.camera_domain)

    @classmethod
    def empty(cls) -> ClockPreroll:
        """No observations (a recording started with the service, or a file from before pre-rolls)."""
        z = np.zeros(0, np.int64)
        return cls(z, z, z, "")


class ClockLog:
    """A bounded log of the clock observations fed to the clock models (the source of a pre-roll).

    ``add`` is on the sync thread's per-record path: three list appends; trimming to ``span_ns`` of
    host time happens in amortised batches.
    """

    def __init__(self, span_ns: int = PREROLL_SPAN_NS) -> None:
        if span_ns < 0:
            raise ValueError(f"span_ns={span_ns} must be >= 0")
        self.span_ns = int(span_ns)
        self._stream: list[int] = []
        self._value: list[int] = []
        self._host: list[int] = []
        self._trim_at = 4096
        self.camera_domain = ""

    def add(self, stream: int, value: int, host_ns: int) -> None:
        """One observation (tracker: unit, counter; camera: CAMERA_STREAM, device ns) at its arrival."""
        self._stream.append(stream)
        self._value.append(value)
        self._host.append(host_ns)
        if len(self._host) >= self._trim_at:
            self._trim()

    def _trim(self) -> None:
        # arrival order is the merger's (non-decreasing host time), so the cut is a bisection
        cut = bisect_left(self._host, self._host[-1] - self.span_ns)
        if cut:
            del self._stream[:cut], self._value[:cut], self._host[:cut]
        self._trim_at = max(4096, 2 * len(self._host))

    def __len__(self) -> int:
        return len(self._host)

    def drop_stream(self, stream: int) -> None:
        """Forget every observation of ``stream`` (the camera's timestamps changed domain: its earlier
        device times are on another clock and must not reach the next camera clock's pre-roll)."""
        keep = [i for i, s in enumerate(self._stream) if s != stream]
        if len(keep) != len(self._stream):
            self._stream = [self._stream[i] for i in keep]
            self._value = [self._value[i] for i in keep]
            self._host = [self._host[i] for i in keep]

    def snapshot(self) -> ClockPreroll:
        """The observations of the last ``span_ns`` of host time, as arrays."""
        if not self._host:
            return ClockPreroll.empty()
        self._trim()
        has_camera = CAMERA_STREAM in self._stream
        return ClockPreroll(
            np.array(self._stream, np.int64),
            np.array(self._value, np.int64),
            np.array(self._host, np.int64),
            self.camera_domain if has_camera else "",
        )
