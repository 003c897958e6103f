"""Capture times of a polled trakSTAR unit: the round trip of each POINT, not a report-counter clock.

A unit read by POINT polling (``drivers.trakstar.polled``: the first-contact self-test found that
group-mode streaming does not deliver) answers when the host asks, not at its measurement cadence, so
the report-counter model of ``tracker_clock`` (counter x period on a fitted line) has nothing to fit.
Each answer is bracketed instead: its POINT's write returned at ``request_ns`` and its last byte arrived
at ``host_ns``; the capture time given is the midpoint, with half the round trip as its half-width. What
no public source settles is *when* in that bracket the unit measured: if it answers with its latest
completed measurement, the pose may be up to one measurement cycle older than the request, so the
uncertainty reported adds one cycle (1 / measurement rate). That is milliseconds, far outside the
tracker's 20 us timing figure: a polled unit never reports timing-locked, and frames paired with its
records are annotated ``timing_locked = false`` (docs/FORMAT.md, docs/HARDWARE.md).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from drivers.trakstar.types import TrackerRecord

__all__ = ["PolledTiming"]

RATE_WINDOW_NS = 2_000_000_000  # records/s over the last 2 s of arrivals


class PolledTiming:
    """One polled unit: ``observe(record) -> capture_ns`` and what its status shows.

    ``measurement_rate_hz``: the unit's configured measurement rate (the cycle added to the uncertainty).
    ``ports``: the unit's sensor count, to give records/s per sensor (what the devices' ``rate_hz`` is)."""

    def __init__(self, measurement_rate_hz: float, ports: int, window: int = 4096) -> None:
        if measurement_rate_hz <= 0 or ports <= 0:
            raise ValueError(f"measurement_rate_hz={measurement_rate_hz} and ports={ports} must be > 0")
        self.cycle_ns = 1e9 / measurement_rate_hz
        self.ports = ports
        self.records = 0
        self._half_rtt_ns: deque[int] = deque(maxlen=window)
        self._arrivals: deque[int] = deque()

    def observe(self, record: TrackerRecord) -> int:
        """The capture ns of a polled record (flag POLLED, ``request_ns`` set): its round trip's midpoint."""
        req = record.request_ns
        if req is None or req > record.host_ns:
            raise ValueError(f"unit {record.unit} port {record.port}: a polled record needs request_ns <= host_ns "
                             f"(got {req} and {record.host_ns})")
        self.records += 1
        self._half_rtt_ns.append((record.host_ns - req + 1) // 2)
        arrivals = self._arrivals
        arrivals.append(record.host_ns)
        while arrivals and arrivals[0] < record.host_ns - RATE_WINDOW_NS:
            arrivals.popleft()
        return (req + record.host_ns) // 2

    def records_per_s(self) -> float | None:
        """Records/s per sensor over the last ``RATE_WINDOW_NS`` of arrivals (None before two records)."""
        a = self._arrivals
        if len(a) < 2 or a[-1] <= a[0]:
            return None
        return (len(a) - 1) * 1e9 / (a[-1] - a[0]) / self.ports

    def uncertainty_ns(self) -> float | None:
        """p99 of the half round trips plus one measurement cycle (None before the first record)."""
        if not self._half_rtt_ns:
            return None
        return float(np.percentile(np.fromiter(self._half_rtt_ns, dtype=np.float64), 99)) + self.cycle_ns

    def status(self, name: str) -> dict[str, Any]:
        """The timing stream entry of the service status: never locked, no warm-up, its real rate."""
        u = self.uncertainty_ns()
        half = (float(np.median(np.fromiter(self._half_rtt_ns, dtype=np.float64))) if self._half_rtt_ns else None)
        rate = self.records_per_s()
        return {"name": name, "polled": True, "locked": False, "drift_ppm": None,
                "uncertainty_us": None if u is None else u / 1000.0,
                "half_round_trip_us": None if half is None else half / 1000.0,
                "records_per_s": None if rate is None else round(rate, 2),
                "segments": None, "lost": None, "resets": None, "warmup_remaining_s": 0.0}
