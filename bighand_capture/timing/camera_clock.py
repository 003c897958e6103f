"""Camera clock: a depth frame's device timestamp -> capture time (host CLOCK_MONOTONIC ns).

Two cases (DESIGN.md sections 4-5):

- ``TimestampDomain.V4L2_MONOTONIC``: the V4L2 buffer timestamp already is CLOCK_MONOTONIC (start of
  exposure with TSTAMP_SRC_SOE); capture time = that - ``latency_ns`` (use a negative latency to move
  to mid-exposure). No fit is needed; the model still measures the arrival delay for reporting.
- any other domain (hardware / global / system / replay): the timestamp is on a foreign clock, possibly
  wrapping (``wrap_ns``: UVC PTS is a 32-bit counter); it is unwrapped and mapped with the same
  lower-bound line as the tracker (arrival = capture + floor + jitter), minus ``latency_ns``.

Frames without a device timestamp fall back to ``host_ns - latency_ns`` and are counted
(``fallbacks``): the caller should flag them ``TIMESTAMP_UNTRUSTED``.

Warm-up of a fitted camera clock (``warmup_ns``, default :data:`CAMERA_WARMUP_NS` = 25 s): ``locked``
says when the capture-time error is expected within the DESIGN figure (p99 <= 20 us), not merely when
the line exists. A 60 frames/s stream carries 12x fewer observations than the tracker's 720 Hz, and
under gamma-like jitter (few arrivals near the floor) the lower bound converges slowly. Over 40 seeded
runs (bench/camera_clock_limit.py: 60 fps, gamma shape 2, mean 400 us; results in bench/results/)
the per-run p99 exceeds 20 us in 6 of 40 runs after 10 s, 3 after 15 s, none after 20 or 25 s (worst
17.3 / 17.4 us); an oracle given the true jitter shape still fails 5 of 40 after 10 s, so it is the
data, not the fit. A second experiment on other streams gave 1 of 40 after 20 s (20.1 us) and none
after 25 s (worst 15.6 us): hence 25 s. The frames before that are still mapped and paired; the
service marks them (annotation ``timing_locked`` false) so a dataset build can tell. The warm-up is
paid once per service start or camera replug, not per recording: a recording's clocks start from a
pre-roll of the last 30 s of observations (bighand_capture/timing/preroll.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from bighand_capture.timing.lower_bound import ClockStatus, LeastSquaresLine, LowerBoundLine
from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain

__all__ = ["CAMERA_WARMUP_NS", "CameraClock", "CameraClockStats"]

#: device-time span a fitted camera clock needs (per segment) before it reports ``locked``; see the
#: module doc for the evidence (bench/results/camera_clock_limit.json)
CAMERA_WARMUP_NS = 25_000_000_000


@dataclass(frozen=True, slots=True)
class CameraClockStats:
    """Counters of one camera clock."""

    frames: int
    fallbacks: int  # frames without a device timestamp (mapped from arrival time)
    wraps: int  # device timestamp wraps unwrapped
    resets: int  # device timestamp went backwards beyond a wrap (device reset): new segment
    jumps: int  # clock jumps found by the line
    reordered: int  # timestamps slightly behind the newest (mapped, not fed)


class CameraClock:
    """Clock model of one depth camera: ``observe(device_time_ns, host_ns) -> capture_ns``.

    ``domain``: which clock the frames' ``device_time_ns`` is on. ``latency_ns``: constant one-way
    latency (configuration). ``wrap_ns``: modulus of a wrapping device timestamp (None: no wrap).
    ``reorder_tolerance_ns``: a timestamp this much behind the newest is reordered, more is a reset.
    ``warmup_ns``: device-time span of the current segment before a fitted clock reports ``locked``
    (every segment: a device reset or a clock jump restarts the warm-up). Remaining keyword arguments go to :class:`LowerBoundLine` (defaults here: 60 s window, 500 ms bins,
    ``fit="envelope_mle"``: 60 frames/s are too few for the plain hull fit, see lower_bound.py).
    """

    def __init__(
        self,
        domain: TimestampDomain,
        *,
        latency_ns: int = 0,
        wrap_ns: int | None = None,
        reorder_tolerance_ns: int = 50_000_000,
        warmup_ns: int = CAMERA_WARMUP_NS,
        line_factory: Callable[[], LowerBoundLine | LeastSquaresLine] | None = None,
        **line_kwargs: float,
    ) -> None:
        if not isinstance(domain, TimestampDomain):
            raise TypeError(f"domain={domain!r} must be a drivers.depth.frame.TimestampDomain")
        if wrap_ns is not None and wrap_ns <= 4 * reorder_tolerance_ns:
            raise ValueError(f"wrap_ns={wrap_ns} must exceed 4 x reorder_tolerance_ns={reorder_tolerance_ns}")
        if warmup_ns < 0:
            raise ValueError(f"warmup_ns={warmup_ns} must be >= 0")
        self.warmup_ns = int(warmup_ns)
        self.domain = domain
        self.latency_ns = int(latency_ns)
        self.wrap_ns = wrap_ns
        self.reorder_tolerance_ns = int(reorder_tolerance_ns)
        self.passthrough = domain is TimestampDomain.V4L2_MONOTONIC
        # line_factory: only for comparisons (bench baseline); production uses the lower-bound line
        # 60 fps gives few observations per bin: longer bins and window than the tracker's by default
        kw: dict[str, int | float | str] = {"bin_ns": 500_000_000, "window_ns": 60_000_000_000, "fit": "envelope_mle"}
        kw.update(line_kwargs)
        self.line = line_factory() if line_factory is not None else LowerBoundLine(**kw)  # type: ignore[arg-type]
        self._last_raw: int | None = None
        self._unwrapped = 0
        self._seg0 = 0
        self.frames = 0
        self.fallbacks = 0
        self.wraps = 0
        self.resets = 0
        self.reordered = 0
        self._min_delay_ns: int | None = None  # passthrough: smallest arrival - timestamp seen

    def observe(self, device_time_ns: int | None, host_ns: int) -> int:
        """Feed one frame; returns its capture time (int ns, CLOCK_MONOTONIC)."""
        self.frames += 1
        if device_time_ns is None:
            self.fallbacks += 1
            return int(host_ns) - self.latency_ns
        t = int(device_time_ns)
        if self.passthrough:
            d = int(host_ns) - t
            if self._min_delay_ns is None or d < self._min_delay_ns:
                self._min_delay_ns = d
            return t - self.latency_ns
        if self._last_raw is None:
            self._last_raw = t
            self._unwrapped = t
            self._seg0 = t
        else:
            step = t - self._last_raw
            if self.wrap_ns is not None:
                m = self.wrap_ns
                s = step % m
                if s > m // 2:
                    s -= m
                if step < -m // 2:
                    self.wraps += 1
                step = s
            if step < 0:
                if -step <= self.reorder_tolerance_ns:
                    self.reordered += 1
                    return self._map(self._unwrapped + step)
                self.resets += 1
                self.line.reset(keep_drift=True)
                self._unwrapped = t
                self._seg0 = t
                step = 0
            self._unwrapped += step
            self._last_raw = t
        self.line.add(float(self._unwrapped - self._seg0), int(host_ns))
        return self._map(self._unwrapped)

    def observe_frame(self, frame: DepthFrame) -> int:
        """:meth:`observe` for a reader's frame; a frame flagged TIMESTAMP_UNTRUSTED uses the fallback."""
        if frame.domain is not self.domain:
            raise ValueError(f"frame {frame.sequence} is on {frame.domain}, this clock models {self.domain}")
        dev = None if frame.flags & FrameFlags.TIMESTAMP_UNTRUSTED else frame.device_time_ns
        return self.observe(dev, frame.host_ns)

    def _map(self, unwrapped: int) -> int:
        return self.line.y0_ns + round(self.line.predict_offset_ns(float(unwrapped - self._seg0))) - self.latency_ns

    @property
    def warmup_remaining_ns(self) -> int:
        """Device time the current segment still needs before ``locked`` (0 when warm or passthrough)."""
        if self.passthrough:
            return 0
        return max(0, self.warmup_ns - int(self.line.segment_span_ns))

    @property
    def locked(self) -> bool:
        """Passthrough domains are always locked; fitted ones once the line is locked and warmed up."""
        if self.passthrough:
            return True
        return self.line.locked and self.line.segment_span_ns >= self.warmup_ns

    def status(self) -> ClockStatus:
        """Offset (capture - device time, ns), drift (ppm), uncertainty (ns), locked."""
        if self.passthrough:
            return ClockStatus(-self.latency_ns, 0.0, 0.0, True, self.frames, 1, 0)
        return replace(self.line.status(self.latency_ns), locked=self.locked)

    def stats(self) -> CameraClockStats:
        """Frame, fallback, wrap, reset, jump and reorder counters."""
        return CameraClockStats(self.frames, self.fallbacks, self.wraps, self.resets, self.line.jumps, self.reordered)

    @property
    def min_arrival_delay_ns(self) -> int | None:
        """Passthrough domains: the smallest arrival - timestamp delay seen (a latency sanity check)."""
        return self._min_delay_ns
