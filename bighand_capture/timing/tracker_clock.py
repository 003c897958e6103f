"""Tracker clocks: per-unit report counter -> capture time (host CLOCK_MONOTONIC ns).

trakSTAR records carry no timestamp. The unit measures at a fixed rate and reports three records per
measurement cycle (DESIGN.md section 3), so the report counter times the nominal period is a device
clock; it only drifts against the host (the crystal, +-100 ppm). Each record's host arrival time is
that device time + a latency >= a floor + jitter (USB reads come in bursts of several records), so the
mapping is a lower-bound line (:class:`~bighand_capture.timing.lower_bound.LowerBoundLine`), and a
record's capture time is read off the line at its own counter: records delivered together by one read
keep their own, evenly spaced times (a burst does not smear them). A counter gap of k reports is k-1
lost records (counted), not a slower clock. A counter going backwards (beyond a small reorder
tolerance) or an arrival far from the line is a device reset / clock jump: a new segment is started,
keeping the drift, and counted.

Two units joined by the sync cable measure in locked cycles: :class:`CycleClock` aligns their counters
by an integer number of reports, measures the residual offset between the units (ns; ~0 when the cable
does its job) and gives records of the same cycle the same capture time.

"Locked" (:attr:`TrackerClock.timing_locked`) means the DESIGN figure (capture-time error p99 <= 20 us)
holds, not merely that the line exists: the line locks after 2 s of device time, but its error is
24-77 us (max per 2 s) from 2 to 4 s and still up to 30 us from 4 to 6 s under USB-like bursty
reads (bench/results/timing_accuracy.json, ``lock``). Each segment (device reset, clock jump: a replug)
needs :data:`TRACKER_WARMUP_NS` (10 s, the span after which the tracker figure is measured) before it
reports timing-locked; a recording's pre-roll (timing/preroll.py) carries the warm-up over.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from bighand_capture.timing.lower_bound import ClockStatus, LeastSquaresLine, LowerBoundLine
from bighand_capture.timing.stream_bridge import StreamBridge, bridge_tolerance_ns
from drivers.trakstar.types import TrackerRecord

LineFactory = Callable[[], "LowerBoundLine | LeastSquaresLine"]

__all__ = ["NOMINAL_PERIOD_NS", "TRACKER_WARMUP_NS", "CycleClock", "TrackerClock", "TrackerClockStats", "report_period_ns"]


def report_period_ns(measurement_rate_hz: float, reports_per_cycle: int = 3) -> float:
    """Nominal time between reports (ns): 1 / (measurement rate x reports per cycle)."""
    if not (20.0 <= measurement_rate_hz <= 255.0):
        raise ValueError(f"measurement_rate_hz={measurement_rate_hz}: the trakSTAR measures at 20-255 Hz")
    if reports_per_cycle <= 0:
        raise ValueError(f"reports_per_cycle={reports_per_cycle} must be > 0")
    return 1e9 / (measurement_rate_hz * reports_per_cycle)


NOMINAL_PERIOD_NS: float = report_period_ns(240.0)  # 1/720 s: the paper's 720 records/s per sensor

#: device-time span a tracker clock's segment needs before it reports timing-locked (see the module doc;
#: the lock-conditioned error per clock source is in bench/results/timing_accuracy.json, ``lock``)
TRACKER_WARMUP_NS = 10_000_000_000


@dataclass(frozen=True, slots=True)
class TrackerClockStats:
    """Counters of one tracker clock (all since creation)."""

    records: int  # observe calls
    lost_records: int  # sum over counter gaps of (gap - 1)
    resets: int  # device resets: counter went backwards beyond the reorder tolerance
    jumps: int  # clock jumps found by the line (arrival inconsistent with the counter)
    reordered: int  # counters that went backwards within the tolerance (mapped, not fed as news)


class TrackerClock:
    """Clock model of one trakSTAR unit: ``observe(counter, host_ns) -> capture_ns``.

    Records lost without a counter gap (whole records gone, the byte stream still in phase) show as
    every arrival of a stretch lying about k periods above the line: the smallest arrival excess over
    ``LOSS_WINDOW_NS`` of device time is watched and, once locked, a rise of ``LOSS_MIN_PERIODS`` to
    below the line's jump threshold that lies within ``LOSS_PERIOD_TOLERANCE`` of a whole number k of
    periods is taken as k lost records (a rise in latency is not quantised to periods): the counter
    is advanced by k (counted in ``lost_records`` and ``inferred_losses``). Without this the line, a
    lower bound, ignores the late arrivals and maps records k periods early for up to a whole window.

    ``period_ns``: nominal report period (default 1/720 s). ``latency_ns``: constant one-way latency
    from measurement to the floor of the arrival delay (configuration; it cannot be seen from arrival
    times). ``counter_modulus``: when the counter wraps (e.g. 2**16), its modulus; None when it does not.
    ``reorder_tolerance``: a counter this many reports (or fewer) behind the newest is a reordered
    record, more is a device reset. ``warmup_ns``: device-time span of the current segment before
    :attr:`timing_locked` (every segment: a reset or jump restarts it). Remaining keyword arguments go to
    :class:`LowerBoundLine`.

    Deterministic: the same calls give bit-identical capture times (replay relies on it).
    """

    LOSS_WINDOW_NS: float = 1e9  # device-time span of the smallest-excess watch (see the class doc)
    LOSS_MIN_PERIODS: float = 0.75  # smallest persistent rise (in periods) taken as lost records
    LOSS_PERIOD_TOLERANCE: float = 0.15  # the rise must be this close (in periods) to a whole number

    def __init__(
        self,
        *,
        period_ns: float = NOMINAL_PERIOD_NS,
        latency_ns: int = 0,
        counter_modulus: int | None = None,
        reorder_tolerance: int = 16,
        warmup_ns: int = TRACKER_WARMUP_NS,
        line_factory: LineFactory | None = None,
        **line_kwargs: float,
    ) -> None:
        if not period_ns > 0:
            raise ValueError(f"period_ns={period_ns} must be > 0")
        if counter_modulus is not None and counter_modulus < 4 * (reorder_tolerance + 1):
            raise ValueError(f"counter_modulus={counter_modulus} is too small for reorder_tolerance")
        if warmup_ns < 0:
            raise ValueError(f"warmup_ns={warmup_ns} must be >= 0")
        self.warmup_ns = int(warmup_ns)
        self.period_ns = float(period_ns)
        self.latency_ns = int(latency_ns)
        self.counter_modulus = counter_modulus
        self.reorder_tolerance = int(reorder_tolerance)
        # line_factory: only for comparisons (bench baseline); production uses the lower-bound line
        self.line = line_factory() if line_factory is not None else LowerBoundLine(**line_kwargs)  # type: ignore[arg-type]
        self._line_is_lower_bound = isinstance(self.line, LowerBoundLine)
        self._last_raw: int | None = None
        self._unwrapped = 0  # unwrapped counter of the newest record
        self._seg_c0 = 0  # unwrapped counter at the start of the current segment
        self._last_host = -1
        self._last_capture = 0
        # bit k set: the counter k reports behind the newest has been seen (or was never booked as lost);
        # a reordered record filling a booked gap un-books it, so a swap of two records is not a loss
        self._window_mask = (1 << (self.reorder_tolerance + 1)) - 1
        self._seen_mask = self._window_mask
        self._loss_x0: float | None = None  # device x where the current smallest-excess window began
        self._loss_min_ns = float("inf")
        self.inferred_losses = 0  # events: losses found from arrival times, not from the counter
        self.records = 0
        self.lost_records = 0
        self.resets = 0
        self.reordered = 0
        self._resume_expected = False  # the next record starts a new stream of the same measurement cycle
        self._bridge: StreamBridge | None = None  # a stream restart being bridged (timing/stream_bridge.py)
        self._window_minima: deque[float] = deque(maxlen=4)  # the loss watch's last smallest excesses (ns)
        self.bridges = 0  # stream restarts bridged onto the current segment (no warm-up)
        self.bridges_refused = 0  # stream restarts whose new stream did not sit on the old floor (a new segment)
        self.bridged_reports = 0  # reports the unit measured but did not stream while it was stopped

    # ------------------------------------------------------------------ core
    def expect_resumed_stream(self) -> None:
        """The unit's next record starts a new stream after a stop that left it measuring (a health
        probe's stop, examine, stream): its counter restarts, and the clock tries to bridge the gap onto
        the current segment instead of starting a new one (timing/stream_bridge.py)."""
        self._resume_expected = True

    def observe(self, counter: int, host_ns: int) -> int:
        """Feed one record (its unit's report counter, the host ns of the read that delivered it).

        Returns the record's capture time (int ns, CLOCK_MONOTONIC). All ports of one report share the
        counter: the repeated (counter, host_ns) pair is answered from a cache.
        """
        self.records += 1
        if counter == self._last_raw and host_ns == self._last_host:
            return self._last_capture
        if self._resume_expected or self._bridge is not None:
            return self._observe_resumed(int(counter), host_ns)
        if self._last_raw is None:
            u = int(counter)
            self._unwrapped = u
            self._seg_c0 = u
            self._last_raw = int(counter)
        else:
            if self.counter_modulus is not None:
                m = self.counter_modulus
                d = (int(counter) - self._last_raw) % m
                if d > m // 2:
                    d -= m
            else:
                d = int(counter) - self._last_raw
            if d < 0:
                if -d <= self.reorder_tolerance:
                    # a reordered record: map it on the current line, do not move the newest counter
                    self.reordered += 1
                    bit = 1 << -d
                    if not self._seen_mask & bit:
                        self._seen_mask |= bit
                        self.lost_records -= 1  # it was booked lost when the counter skipped it
                    cap = self._map(self._unwrapped + d)
                    return cap
                # counter restarted: device reset; a new segment keeps the drift
                self.resets += 1
                self.line.reset(keep_drift=True)
                self._unwrapped += d
                self._seg_c0 = self._unwrapped
                self._seen_mask = self._window_mask  # nothing before a reset was booked lost
                d = 0
            # the per-report path (~1440 calls/s in the sync thread): _feed, the common case of
            # _watch_losses and _map inlined, the same float operations in the same order (bit-identical)
            gap_lost = d - 1 if d > 1 else 0
            u = self._unwrapped + d
            self._unwrapped = u
            self._last_raw = int(counter)
            line = self.line
            jumps_before = line.jumps
            x = (u - self._seg_c0) * self.period_ns
            excess = line.add(x, host_ns)
            if line.jumps != jumps_before:
                # the arrival contradicted the counter: the line re-seeded here (its origin is this
                # record), so the gap was a jump of the time base, not a loss
                gap_lost = 0
                self._seen_mask = self._window_mask  # nothing skipped was booked lost
                self._loss_x0 = None
            else:
                self._seen_mask = ((self._seen_mask << d) | 1) & self._window_mask
                x0 = self._loss_x0
                if x0 is not None and x - x0 < self.LOSS_WINDOW_NS and self._line_is_lower_bound and line.locked:
                    if excess < self._loss_min_ns:  # noqa: PLR1730 (== min(self._loss_min_ns, excess), without the call)
                        self._loss_min_ns = excess
                else:
                    self._watch_losses(excess)
                    u = self._unwrapped  # an inferred loss advances the counter
            self.lost_records += gap_lost
            xs = (u - self._seg_c0) * self.period_ns - line._x0
            cap = line._y0 + round(xs + line._c + line._b * xs) - self.latency_ns  # == self._map(u)
            self._last_host = host_ns
            self._last_capture = cap
            return cap
        self._feed(host_ns)
        cap = self._map(self._unwrapped)
        self._last_host = host_ns
        self._last_capture = cap
        return cap

    def _observe_resumed(self, counter: int, host_ns: int) -> int:
        """A record of a resumed stream: mapped on the old line, k reports on, until the bridge is decided."""
        bridge = self._bridge
        if bridge is None:
            self._resume_expected = False
            if self._last_raw is None or not self.line.locked or not self._line_is_lower_bound:
                return self._restart_segment(counter, host_ns)
            line, seg_c0, period = self.line, self._seg_c0, self.period_ns

            def floor_host_ns(u: float) -> float:
                return line.y0_ns + line.predict_offset_ns((u - seg_c0) * period)

            bridge = self._bridge = StreamBridge(self._unwrapped, counter, period, floor_host_ns,
                                                 tolerance_ns=bridge_tolerance_ns(self._window_minima))
        j = counter - bridge.first_counter
        if self.counter_modulus is not None:
            j %= self.counter_modulus
        if bridge.held and j <= bridge.held[-1][0]:
            # the new stream went backwards: not one stream; give up the bridge and start afresh
            self._finish_bridge(accept=False)
            return self._restart_segment(counter, host_ns)
        u = bridge.add(j, host_ns)
        self._last_raw = counter
        self._unwrapped = u
        cap = self._map(u)
        self._last_host = host_ns
        self._last_capture = cap
        if bridge.decidable:
            self._finish_bridge(accept=bridge.holds())
        return cap

    def _finish_bridge(self, *, accept: bool) -> None:
        """Decide the bridge: feed its records to the old segment k reports on, or to a new segment."""
        bridge = self._bridge
        assert bridge is not None
        self._bridge = None
        held = bridge.held
        if accept:
            self.bridges += 1
            self.bridged_reports += bridge.k - 1
            u0 = bridge.u_last + bridge.k
        else:
            self.bridges_refused += 1
            self.resets += 1
            self.line.reset(keep_drift=True)
            u0 = bridge.u_last + 1  # the new segment's counters: any base will do, it has its own origin
            self._seg_c0 = u0
        period, line, seg_c0 = self.period_ns, self.line, self._seg_c0
        for j, h in held:
            line.add((u0 + j - seg_c0) * period, h)
        self._unwrapped = u0 + held[-1][0]
        self._seen_mask = self._window_mask
        self._loss_x0 = None

    def _restart_segment(self, counter: int, host_ns: int) -> int:
        """A new stream that cannot be bridged: a new segment (as a reset), this record its first."""
        if self._last_raw is not None:
            self.resets += 1
            self.line.reset(keep_drift=True)
            self._unwrapped += 1
        self._seg_c0 = self._unwrapped
        self._last_raw = counter
        self._seen_mask = self._window_mask
        self._loss_x0 = None
        self._feed(host_ns)
        cap = self._map(self._unwrapped)
        self._last_host = host_ns
        self._last_capture = cap
        return cap

    def _feed(self, host_ns: int) -> float:
        x = (self._unwrapped - self._seg_c0) * self.period_ns
        return self.line.add(x, host_ns)

    def _watch_losses(self, excess_ns: float) -> None:
        """Smallest arrival excess over a window; a persistent rise of ~k periods is k lost records."""
        x = (self._unwrapped - self._seg_c0) * self.period_ns
        line = self.line
        if self._loss_x0 is None or not line.locked or not isinstance(line, LowerBoundLine):
            self._loss_x0 = x
            self._loss_min_ns = excess_ns
            return
        self._loss_min_ns = min(self._loss_min_ns, excess_ns)
        if x - self._loss_x0 < self.LOSS_WINDOW_NS:
            return
        m = self._loss_min_ns
        self._window_minima.append(m)
        self._loss_x0 = x
        self._loss_min_ns = float("inf")
        k = round(m / self.period_ns)
        if (self.LOSS_MIN_PERIODS * self.period_ns <= m < line.jump_threshold_ns
                and abs(m - k * self.period_ns) <= self.LOSS_PERIOD_TOLERANCE * self.period_ns):  # fmt: skip
            # a whole number of periods late: records lost (a latency rise would be any amount)
            self._unwrapped += k
            self.lost_records += k
            self.inferred_losses += 1
            self._seen_mask = (((self._seen_mask & ~1) << k) | 1) & self._window_mask  # k unseen counters

    def _map(self, unwrapped: int) -> int:
        x = (unwrapped - self._seg_c0) * self.period_ns
        return self.line.y0_ns + round(self.line.predict_offset_ns(x)) - self.latency_ns

    def observe_batch(self, counters: np.ndarray | Sequence[int], host_ns: np.ndarray | Sequence[int]) -> np.ndarray:
        """Batch form of :meth:`observe` (identical results, in order): int64 capture ns per record."""
        c = np.asarray(counters, dtype=np.int64)
        h = np.asarray(host_ns, dtype=np.int64)
        if c.shape != h.shape or c.ndim != 1:
            raise ValueError(f"counters {c.shape} and host_ns {h.shape} must be 1-D and of equal length")
        out = np.empty(len(c), dtype=np.int64)
        obs = self.observe
        for i, (ci, hi) in enumerate(zip(c.tolist(), h.tolist())):
            out[i] = obs(ci, hi)
        return out

    def capture_ns_of(self, counter: int) -> int:
        """Capture time of a counter in the current segment on the current line (no feeding)."""
        if self._last_raw is None:
            raise RuntimeError("capture_ns_of: the clock has seen no record yet")
        d = int(counter) - self._last_raw
        if self.counter_modulus is not None:
            m = self.counter_modulus
            d %= m
            if d > m // 2:
                d -= m
        return self._map(self._unwrapped + d)

    # ------------------------------------------------------------------ reporting
    @property
    def locked(self) -> bool:
        """True when the line's window spans enough time for a trusted drift (the line's own lock: what the
        loss watch and the units' alignment need; the timing figure needs :attr:`timing_locked`)."""
        return self.line.locked

    @property
    def warmup_remaining_ns(self) -> int:
        """Device time the current segment still needs before :attr:`timing_locked` (0 when warm)."""
        return max(0, self.warmup_ns - int(self.line.segment_span_ns))

    @property
    def timing_locked(self) -> bool:
        """True when the capture-time figure holds: the line locked and the segment warmed up."""
        return self.line.locked and self.line.segment_span_ns >= self.warmup_ns and self._bridge is None

    @property
    def bridging(self) -> bool:
        """A resumed stream's bridge is being decided: its records are mapped provisionally."""
        return self._bridge is not None

    @property
    def segment_key(self) -> tuple[int, int, int]:
        """Changes whenever the mapping restarts or shifts (re-seed, reset, inferred loss, bridge): a record
        mapped under another key was not mapped by the current segment."""
        return (self.line.segments, self.resets, self.inferred_losses + self.bridges)

    def status(self) -> ClockStatus:
        """Offset (capture - device time, ns), drift (ppm), uncertainty (ns), locked (= timing-locked)."""
        return replace(self.line.status(self.latency_ns), locked=self.timing_locked)

    def stats(self) -> TrackerClockStats:
        """Record, loss, reset, jump and reorder counters."""
        return TrackerClockStats(self.records, self.lost_records, self.resets, self.line.jumps, self.reordered)

    # used by CycleClock
    def _device_x(self, counter_unwrapped: int) -> float:
        return (counter_unwrapped - self._seg_c0) * self.period_ns


class CycleClock:
    """Several trakSTAR units on the sync cable: one cycle time base, merged by cycle, not arrival.

    Each unit keeps its own :class:`TrackerClock` (counter unwrapping, resets, losses, its own line).
    Once every unit is locked, each unit's counter is aligned to the first unit's by a whole number of
    reports (the units started streaming at different moments), and the residual offset between the
    units is measured (:meth:`unit_offsets_ns`; it should be ~0, up to a difference of configured
    latencies). While every residual is within ``cycle_tolerance_ns`` the units are cycle-locked and a
    record's capture time is the lowest of all units' (latency-corrected) lines at its cycle: each line
    is a lower envelope of arrivals and so lies on or above the true floor line, the lowest is the
    tightest. Records of the same cycle get the same capture time. (Measured on the simulator against
    the mean of the lines and against one shared line fed by both units: p99 11 vs 14 vs 13 us.) Otherwise (no cable, a unit reset and not yet re-locked) each unit uses its
    own line and the condition is reported.
    """

    def __init__(
        self,
        units: Sequence[int],
        *,
        period_ns: float = NOMINAL_PERIOD_NS,
        latency_ns: int | Mapping[int, int] = 0,
        counter_modulus: int | None = None,
        cycle_tolerance_ns: int = 100_000,
        warmup_ns: int = TRACKER_WARMUP_NS,
        line_factory: LineFactory | None = None,
        **line_kwargs: float,
    ) -> None:
        if not units:
            raise ValueError("CycleClock needs at least one unit")
        if len(set(units)) != len(units):
            raise ValueError(f"units {list(units)} contain duplicates")
        self.units = list(units)
        lat = {u: (latency_ns[u] if isinstance(latency_ns, Mapping) else latency_ns) for u in self.units}
        self.clocks = {
            u: TrackerClock(
                period_ns=period_ns, latency_ns=int(lat[u]), counter_modulus=counter_modulus,
                warmup_ns=warmup_ns, line_factory=line_factory, **line_kwargs,
            )
            for u in self.units
        }
        self.period_ns = float(period_ns)
        self.cycle_tolerance_ns = int(cycle_tolerance_ns)
        self._align: dict[int, int] = {}  # unit -> counter shift (reports) onto the reference unit
        self._offset_ns: dict[int, float] = {}
        self._segments_seen: tuple[tuple[int, int], ...] = ()
        self._index = {u: i for i, u in enumerate(self.units)}  # unit -> its place in _segments_seen
        self._cycle_locked = False
        self.realignments = 0
        self._shift_of: dict[int, int] = {}
        self._terms: list[tuple[TrackerClock, int]] = []
        self._set_terms()

    def _unit(self, unit: int) -> TrackerClock:
        try:
            return self.clocks[unit]
        except KeyError:
            raise KeyError(f"unit {unit} is not one of the configured units {self.units}") from None

    def _update_alignment(self) -> None:
        ref = self.clocks[self.units[0]]
        segs = tuple((c.line.segments, c.inferred_losses) for c in self.clocks.values())
        if segs != self._segments_seen:
            self._offset_ns.clear()
        self._segments_seen = segs
        if not all(c.locked for c in self.clocks.values()):
            self._cycle_locked = False
            return
        for u in self.units[1:]:
            cu = self.clocks[u]
            # host time (before latency) of the unit's newest report, then the reference counter there
            xu = cu._device_x(cu._unwrapped)
            hu = cu.line.predict_offset_ns(xu) + (cu.line.y0_ns - ref.line.y0_ns) - cu.latency_ns + ref.latency_ns
            # invert the reference line: x_ref with predict_offset(x_ref) = hu
            xs = (hu - ref.line._c) / (1.0 + ref.line._b)
            ref_x = ref.line.x0_ns + xs
            ref_counter = ref._seg_c0 + ref_x / ref.period_ns
            shift_f = ref_counter - cu._unwrapped
            shift = round(shift_f)
            if self._align.get(u) != shift and u in self._align:
                self.realignments += 1
            self._align[u] = shift
            self._offset_ns[u] = (shift_f - shift) * self.period_ns
        self._cycle_locked = all(abs(v) <= self.cycle_tolerance_ns for v in self._offset_ns.values())
        self._set_terms()

    def _set_terms(self) -> None:
        """Per unit (in order, reference first) its clock and counter shift (0 for the reference): what
        :meth:`observe`'s lowest-line search reads, rebuilt whenever the alignment may have changed."""
        ref = self.units[0]
        self._shift_of = {u: (self._align.get(u, 0) if u != ref else 0) for u in self.units}
        self._terms = [(self.clocks[u], self._shift_of[u]) for u in self.units]

    def observe(self, unit: int, counter: int, host_ns: int) -> int:
        """Feed one record of ``unit``; returns its capture time (int ns).

        The sync thread calls this ~1440 times a second, so the per-call path is kept lean: only the fed
        unit's (segments, inferred losses) can have changed (the others were checked when they were
        fed), and the lowest-line search is inlined (the same float operations, in the same order, as
        ``predict_offset_ns(_device_x(.))``: bit-identical results).
        """
        clock = self.clocks.get(unit)
        if clock is None:
            clock = self._unit(unit)
        own = clock.observe(counter, host_ns)
        units = self.units
        if len(units) == 1:
            return own
        seen = self._segments_seen
        line = clock.line
        if (clock.records % 64 == 0 or not seen
                or seen[self._index[unit]] != (line.segments, clock.inferred_losses)):  # fmt: skip
            self._update_alignment()
        if not self._cycle_locked or clock._last_raw != counter:
            return own  # not cycle-locked, or a reordered record: keep the unit's own mapping
        terms = self._terms
        ref_counter = clock._unwrapped + self._shift_of[unit]
        # every unit's own line at this record's cycle; each lies above the true floor line (a lower
        # envelope of arrivals can only sit on or above it), so the lowest is the tightest estimate
        best = None
        y_base = terms[0][0].line._y0
        for cu, shift in terms:
            ln = cu.line
            uc = ref_counter - shift
            xs = (uc - cu._seg_c0) * cu.period_ns - ln._x0
            v = (xs + ln._c + ln._b * xs) + (ln._y0 - y_base) - cu.latency_ns
            if best is None or v < best:
                best = v
        return y_base + round(best)  # type: ignore[arg-type]

    def observe_record(self, record: TrackerRecord) -> int:
        """:meth:`observe` for a driver record (its ``unit``, ``counter``, ``host_ns``)."""
        return self.observe(record.unit, record.counter, record.host_ns)

    def observe_batch(self, unit: int, counters: np.ndarray | Sequence[int], host_ns: np.ndarray | Sequence[int]) -> np.ndarray:
        """Batch form of :meth:`observe` for one unit (identical results): int64 capture ns."""
        c = np.asarray(counters, dtype=np.int64)
        h = np.asarray(host_ns, dtype=np.int64)
        if c.shape != h.shape or c.ndim != 1:
            raise ValueError(f"counters {c.shape} and host_ns {h.shape} must be 1-D and of equal length")
        out = np.empty(len(c), dtype=np.int64)
        for i, (ci, hi) in enumerate(zip(c.tolist(), h.tolist())):
            out[i] = self.observe(unit, ci, hi)
        return out

    @property
    def cycle_locked(self) -> bool:
        """True when all units are locked and their measured offsets are within the tolerance."""
        return self._cycle_locked

    @property
    def locked(self) -> bool:
        """True when every unit's line is locked (see :attr:`timing_locked` for the timing figure)."""
        return all(c.locked for c in self.clocks.values())

    @property
    def timing_locked(self) -> bool:
        """True when every unit's clock is timing-locked (warmed up)."""
        return all(c.timing_locked for c in self.clocks.values())

    @property
    def warmup_remaining_ns(self) -> int:
        """Device time until every unit is timing-locked (the longest of the units' remainders)."""
        return max(c.warmup_remaining_ns for c in self.clocks.values())

    def unit_offsets_ns(self) -> dict[int, float]:
        """Measured offset of each unit's cycle against the first unit's (ns, after whole-report alignment)."""
        out = {self.units[0]: 0.0}
        out.update(self._offset_ns)
        return out

    def counter_alignment(self) -> dict[int, int]:
        """Whole-report shift that maps each unit's counter onto the first unit's."""
        out = {self.units[0]: 0}
        out.update(self._align)
        return out

    def status(self) -> dict[int, ClockStatus]:
        """Per-unit clock status."""
        return {u: c.status() for u, c in self.clocks.items()}
