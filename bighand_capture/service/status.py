"""The status model: the counters the pipeline keeps, the snapshot the control socket serves, and the
red/amber thresholds a capture lab works to.

The snapshot is a plain JSON-friendly dict (``status --json`` prints it as is; the dashboard renders it;
the writer records it once a second). Its sections:

``service``   state, uptime, pid, version, device mode
``devices``   one entry per device: state, measured vs expected rate, drops, reconnects
``sensors``   S1..S6: attached, saturated, out of range, quality, unhealthy record count
``timing``    per stream clock lock, drift (ppm), fit residual; offset between the two tracker units;
              the live residual-latency estimate (``live_latency``, calibration/live_latency.py)
``sync``      frames, paired, rejected by reason, gap p50/p99/max (us)
``ik``        valid %, invalid by reason, residual p50/p99/max (mm), error vs truth when known (demo)
``queues``    capacity, depth, overflow per bounded queue
``recording`` active, subject/session/mode, file, duration, bytes, MB/s, free disk, time left
``alerts``    [{level: "red"|"amber", key, message}] from ``assess``
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

OK, AMBER, RED = "ok", "amber", "red"


@dataclass(frozen=True)
class Thresholds:
    """Alert thresholds (defaults are what a capture lab would set for 60 fps + 6 x 720 Hz capture)."""

    rate_amber_ratio: float = 0.98  # measured/expected below this: amber
    rate_red_ratio: float = 0.90
    quality_amber: int = 150  # NDI quality word (higher = more metal distortion)
    quality_red: int = 400
    drift_amber_ppm: float = 200.0
    unit_offset_amber_us: float = 100.0  # two synced units should agree within a fraction of a period
    unit_offset_red_us: float = 350.0
    # Nearest-record gaps at 720 records/s are spread evenly over [0, 694] us (half the record period), so a
    # healthy rig shows p99 ~ 687 us; a p99 above half the period means records are missing or late.
    gap_p99_amber_us: float = 695.0
    paired_amber_pct: float = 99.0
    paired_red_pct: float = 90.0
    ik_valid_amber_pct: float = 95.0
    ik_valid_red_pct: float = 80.0
    residual_p99_amber_mm: float = 2.0
    residual_p99_red_mm: float = 5.0
    time_left_amber_s: float = 1800.0
    time_left_red_s: float = 300.0
    min_frames: int = 120  # percentages are judged once this many frames were seen (2 s at 60 fps)


class RateMeter:
    """Events per second over a sliding window (thread-safe enough: one writer, readers copy).

    The rate is counted up to the newest event, not up to the moment of asking, while that event is
    recent (``quiet_ns``): a reader thread that the scheduler kept off the CPU for a few tens of ms when the
    status was taken had delivered on time, and counting the wait made a 720 Hz unit read 698 Hz (amber in
    the soak on a loaded machine). A device silent for longer is counted up to now, so its rate falls.
    """

    def __init__(self, window_s: float = 2.0, quiet_ns: int = 250_000_000) -> None:
        self.window_ns = int(window_s * 1e9)
        self.quiet_ns = int(quiet_ns)
        self._times: deque[tuple[int, int]] = deque()
        self._lock = threading.Lock()

    def add(self, now_ns: int, n: int = 1) -> None:
        with self._lock:
            self._times.append((now_ns, n))
            cutoff = now_ns - self.window_ns
            while self._times and self._times[0][0] < cutoff:
                self._times.popleft()

    def rate_hz(self, now_ns: int | None = None) -> float:
        now = time.monotonic_ns() if now_ns is None else now_ns
        with self._lock:
            cutoff = now - self.window_ns
            while self._times and self._times[0][0] < cutoff:
                self._times.popleft()
            if len(self._times) < 2:
                return 0.0
            newest = self._times[-1][0]
            end = newest if now - newest <= self.quiet_ns else now
            span = max(end - self._times[0][0], 1)
            total = sum(n for _, n in self._times) - self._times[0][1]
        return total * 1e9 / span


class Window:
    """The last N values of a quantity, for percentiles (bounded memory)."""

    def __init__(self, size: int = 4096) -> None:
        self._values: deque[float] = deque(maxlen=size)

    def add(self, value: float) -> None:
        self._values.append(value)

    def extend(self, values: Any) -> None:
        self._values.extend(values)

    def summary(self) -> dict[str, float | None]:
        if not self._values:
            return {"p50": None, "p99": None, "max": None}
        a = np.fromiter(self._values, dtype=np.float64)
        p50, p99 = np.percentile(a, [50, 99])
        return {"p50": float(p50), "p99": float(p99), "max": float(a.max())}


def _level(value: float | None, amber: float, red: float, *, higher_is_worse: bool = True) -> str:
    if value is None:
        return OK
    if higher_is_worse:
        return RED if value > red else AMBER if value > amber else OK
    return RED if value < red else AMBER if value < amber else OK


def assess(status: dict[str, Any], th: Thresholds = Thresholds()) -> list[dict[str, str]]:
    """Alerts for a status snapshot: a list of {level, key, message}, red first."""
    alerts: list[dict[str, str]] = []

    def add(level: str, key: str, message: str) -> None:
        if level != OK:
            alerts.append({"level": level, "key": key, "message": message})

    for dev in status.get("devices", []):
        name = dev.get("name", "?")
        state = dev.get("state")
        if state not in ("streaming", "idle"):
            add(RED, f"devices.{name}.state", f"{name} is {state}")
        exp, got = dev.get("expected_hz"), dev.get("rate_hz")
        if state == "streaming" and exp and got is not None:
            add(_level(got / exp, th.rate_amber_ratio, th.rate_red_ratio, higher_is_worse=False),
                f"devices.{name}.rate", f"{name} at {got:.1f} Hz, expected {exp:.1f} Hz")
        if dev.get("reconnects"):
            add(AMBER, f"devices.{name}.reconnects", f"{name} reconnected {dev['reconnects']} time(s)")
        for u in range(8):  # a hardware tracker's units: the first-contact self-test (docs/HARDWARE.md)
            if dev.get(f"unit{u}_conventions_unknown"):
                add(RED, f"devices.{name}.unit{u}.conventions",
                    f"{name} unit {u}: the self-test could not tell how it sends orientations; its records get "
                    "no annotation (hold the sensors still and replug, or pin tracker.quaternion_convention)")
            if dev.get(f"unit{u}_selftest") == "problems":
                add(AMBER, f"devices.{name}.unit{u}.selftest",
                    f"{name} unit {u}: the self-test found problems (`bighand-capture devices --selftest`)")
        recent = dev.get("drops_recent", dev.get("drops"))
        if recent:
            add(AMBER, f"devices.{name}.drops", f"{name} lost {recent} record(s)/frame(s) in the last 10 s "
                                                f"({dev.get('drops')} in all)")
        if dev.get("gaps_recent"):
            add(AMBER, f"devices.{name}.gaps", f"{name} delivered nothing for a while: {dev['gaps_recent']} gap(s) in "
                                               f"the last 10 s ({dev.get('gaps')} in all, the longest "
                                               f"{dev.get('longest_gap_ms')} ms)")
    for s in status.get("sensors", []):
        name = s.get("name", "?")
        if s.get("attached") is False:
            add(RED, f"sensors.{name}.attached", f"{name} not attached")
        if s.get("saturated"):
            add(RED, f"sensors.{name}.saturated", f"{name} saturated")
        if s.get("out_of_range"):
            add(AMBER, f"sensors.{name}.out_of_range", f"{name} out of the motion box")
        q = s.get("quality")
        if q is not None:
            add(_level(q, th.quality_amber, th.quality_red), f"sensors.{name}.quality",
                f"{name} quality {q} (metal distortion?)")
    timing = status.get("timing", {})
    for st in timing.get("streams", []):
        name = st.get("name", "?")
        if st.get("polled"):
            u = st.get("uncertainty_us")
            add(AMBER, f"timing.{name}.locked", f"{name} is polled (POINT round trips, "
                f"+-{'?' if u is None else f'{u:.0f}'} us): its times never meet the timing figure")
        elif st.get("locked") is False:
            left = st.get("warmup_remaining_s")
            why = f" (warming up, {math.ceil(left)} s to go)" if left else ""
            add(AMBER, f"timing.{name}.locked", f"{name} clock model not locked{why}")
        d = st.get("drift_ppm")
        if st.get("locked") and d is not None and abs(d) > th.drift_amber_ppm:  # unlocked: not yet meaningful
            add(AMBER, f"timing.{name}.drift", f"{name} clock drift {d:.0f} ppm")
    live = timing.get("live_latency") or {}
    if live.get("disagrees"):
        lo, hi = live.get("ci95_us") or (None, None)
        add(AMBER, "timing.live_latency",
            f"live latency estimate {live.get('residual_latency_us'):+.0f} us (95% {lo:+.0f}..{hi:+.0f}): the applied "
            f"camera latency is off by more than {live.get('threshold_us'):.0f} us (recalibrate: OPERATIONS.md)")
    off = timing.get("unit_offset_us")
    if off is not None:
        add(_level(abs(off), th.unit_offset_amber_us, th.unit_offset_red_us), "timing.unit_offset",
            f"tracker units disagree by {off:.0f} us (sync cable?)")
    sync = status.get("sync", {})
    gap = (sync.get("gap_us") or {}).get("p99")
    if gap is not None and gap > th.gap_p99_amber_us:
        add(AMBER, "sync.gap", f"gap p99 {gap:.0f} us")
    if (sync.get("frames") or 0) >= th.min_frames:
        pct = 100.0 * sync.get("paired", 0) / sync["frames"]
        add(_level(pct, th.paired_amber_pct, th.paired_red_pct, higher_is_worse=False), "sync.paired",
            f"only {pct:.1f}% of frames paired")
    ik = status.get("ik", {})
    if (ik.get("frames") or 0) >= th.min_frames:
        add(_level(ik.get("valid_pct"), th.ik_valid_amber_pct, th.ik_valid_red_pct, higher_is_worse=False),
            "ik.valid", f"IK valid on {ik.get('valid_pct', 0):.1f}% of frames")
    res = (ik.get("residual_mm") or {}).get("p99") if (ik.get("frames") or 0) >= th.min_frames else None
    add(_level(res, th.residual_p99_amber_mm, th.residual_p99_red_mm), "ik.residual",
        f"IK residual p99 {res} mm")
    for qname, q in status.get("queues", {}).items():
        if q.get("overflow"):
            add(RED if qname == "writer" else AMBER, f"queues.{qname}.overflow",
                f"queue {qname} overflowed {q['overflow']} time(s)")
    rec = status.get("recording", {})
    left = rec.get("time_left_s")
    if rec.get("active") and left is not None:
        add(_level(left, th.time_left_amber_s, th.time_left_red_s, higher_is_worse=False),
            "recording.time_left", f"disk full in {left / 60:.0f} min")
    if rec.get("error"):
        add(RED, "recording.error", str(rec["error"]))
    last = rec.get("last_session") or {}
    if not rec.get("active") and last.get("error"):  # sticky: said until the next record start
        add(RED, "recording.stopped_on_error",
            f"recording {last.get('subject')}/{last.get('session')} stopped on an error: {last['error']}")
    # red first, and among the reds the recording's own (a take that failed or stopped is what to act on
    # first: the compact dashboard shows only the first few)
    alerts.sort(key=lambda a: (a["level"] != RED, not a["key"].startswith("recording.")))
    return alerts


def level_of(alerts: list[dict[str, str]], prefix: str) -> str:
    """The worst alert level among alerts whose key starts with ``prefix``."""
    levels = {a["level"] for a in alerts if a["key"].startswith(prefix)}
    return RED if RED in levels else AMBER if AMBER in levels else OK
