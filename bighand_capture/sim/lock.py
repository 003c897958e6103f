"""Does "locked" hold? The service's FrameProcessor on simulated streams, judged by the simulator's clocks.

A *scenario* is one clock source under one start condition (tests/timing/test_lock_truth.py has one test
per pair; bench/timing_accuracy.py reports the figures):

- sources: ``tracker`` (the units' report counters; the camera on V4L2 buffer times, so the tracker
  clocks alone decide), ``camera_v4l2`` (CLOCK_MONOTONIC buffer times: no fit), ``camera_device`` (a
  drifting, wrapping device clock the camera clock fits);
- conditions: ``cold`` (the service starts with the session), ``replug`` (the source's clock segment
  restarts mid-session: a tracker unit's counter restarts, the device clock restarts; V4L2 buffer times
  stay on CLOCK_MONOTONIC across the camera's replug), ``preroll`` (a recording started after 30 s: its
  fresh processor is warmed with the last 30 s of clock observations, as the service does).

Everything above the streams is production code (``service.processing.FrameProcessor``: CycleClock,
CameraClock, Synchroniser, IK, the lock decision). The truth is the simulator's: each record's and frame's
true time. A frame's *pose-time error* is the error of the time the annotation states for each
sensor's pose relative to the frame: ``(true record - true frame) - sensor_gap`` (nearest mode), the
largest over the sensors. The estimated record time (frame capture + gap) only identifies which record
was used; its true time comes from the simulator.

V4L2 buffer times are modelled as exact (the buffer time is the capture time plus the configured
latency): the buffer's own jitter is not simulated, so the V4L2 scenarios measure the tracker side.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from bighand_capture.calibration.file import Calibration
from bighand_capture.hand.shape import HandShape
from bighand_capture.devices.sources import TrackerChunk
from bighand_capture.service.processing import FrameProcessor, FrameResult, ProcessorSettings, SampleBatch
from bighand_capture.sim.streams import CameraStream, SimConfig, SimStreams, UnitStream, simulate, true_pose, with_jitter
from bighand_capture.sync import NO_GAP
from bighand_capture.timing.preroll import CAMERA_STREAM, PREROLL_SPAN_NS, ClockPreroll
from drivers.depth.frame import DepthFrame, TimestampDomain
from drivers.trakstar.types import TrackerRecord

__all__ = ["CONDITIONS", "SOURCES", "LockRun", "run_scenario", "scenario_streams"]

SOURCES = ("tracker", "camera_v4l2", "camera_device")
CONDITIONS = ("cold", "replug", "preroll")

#: seconds of the session (cold and replug), of a pre-rolled recording, and when a replug happens
COLD_S = 18.0
REPLUG_AT_S = 4.0
REPLUG_OUTAGE_S = 1.0
RECORDING_S = 8.0
TRACKER_FLOOR_NS = 1_000_000


@dataclass
class LockRun:
    """Per decided frame of one run: true time (s since the session's start), locked, pose-time error."""

    source: str
    condition: str
    frame_true_s: np.ndarray
    locked: np.ndarray  # bool
    paired: np.ndarray  # bool
    error_us: np.ndarray  # max |pose-time error| over the sensors (NaN when not paired)

    def locked_errors_us(self) -> np.ndarray:
        """Pose-time errors of the paired frames annotated timing-locked."""
        return self.error_us[self.locked & self.paired]

    def summary(self) -> dict[str, float | int]:
        """Frames, locked frames, and the p99 / max pose-time error of the locked ones (us)."""
        e = self.locked_errors_us()
        u = self.error_us[~self.locked & self.paired]
        first = self.frame_true_s[self.locked]
        return {"frames": int(len(self.locked)), "locked": int(self.locked.sum()),
                "first_locked_s": round(float(first.min()), 3) if first.size else None,
                "locked_error_us_p99": round(float(np.percentile(e, 99)), 3) if e.size else None,
                "locked_error_us_max": round(float(e.max()), 3) if e.size else None,
                "unlocked_error_us_max": round(float(np.nanmax(u)), 3) if np.isfinite(u).any() else None}


def _settings(cfg: SimConfig) -> ProcessorSettings:
    """The processor as an operator configures it for the simulated rig (latencies = the simulated floors)."""
    n = cfg.sensors_per_unit
    ports = {f"S{u * n + p + 1}": (u, p) for u in range(cfg.units) for p in range(n)}
    if len(ports) != 6:
        raise ValueError(f"the processor needs 6 sensors; the scenario has {cfg.units} x {n}")
    return ProcessorSettings(sensor_ports=ports, units=tuple(range(cfg.units)),
                             measurement_rate_hz=1e9 / (3.0 * cfg.period_ns),
                             tracker_latency_ns=int(cfg.tracker_floor_ns[0]), camera_latency_ns=int(cfg.camera_floor_ns))


def _outage(n_true: np.ndarray, t0: int) -> np.ndarray:
    """Mask of the samples outside the replug outage."""
    lo = t0 + int(REPLUG_AT_S * 1e9)
    return ~((n_true >= lo) & (n_true < lo + int(REPLUG_OUTAGE_S * 1e9)))


def scenario_streams(source: str, condition: str, *, seed: int = 1, jitter: str = "usb_bursty") -> SimStreams:
    """The simulated session of one scenario (the camera on V4L2 buffer times unless ``camera_device``)."""
    if source not in SOURCES or condition not in CONDITIONS:
        raise ValueError(f"scenario {source}/{condition}: sources are {SOURCES}, conditions {CONDITIONS}")
    warm_s = PREROLL_SPAN_NS / 1e9 if condition == "preroll" else 0.0
    body_s = RECORDING_S if condition == "preroll" else COLD_S
    if source == "camera_device" and condition != "preroll":
        body_s += 26.0  # the fitted camera clock's 25 s warm-up, and some locked frames after it
    if condition == "replug":
        body_s += REPLUG_AT_S + REPLUG_OUTAGE_S
    # the camera readers deliver unwrapped device ns (the processor's camera clock does not unwrap);
    # one latency floor for both units: the processor takes one configured tracker latency (a per-unit
    # difference is not observable from arrival times and not configurable; see the report of issue 12)
    s = simulate(with_jitter(SimConfig(duration_s=warm_s + body_s, seed=seed,
                                       tracker_floor_ns=(TRACKER_FLOOR_NS, TRACKER_FLOOR_NS),
                                       camera_wrap_ns=None), jitter))
    cfg, cam, t0 = s.config, s.camera, s.config.t0_ns
    units = list(s.units)
    dev = cam.device_time_ns
    if source != "camera_device":
        dev = cam.true_ns + cfg.camera_floor_ns  # V4L2 buffer time (CLOCK_MONOTONIC), see the module doc
    keep_f = np.ones(len(cam.true_ns), bool)
    if condition == "replug":
        if source == "tracker":
            # unit 1 unplugged and back: its counter restarts at 0 after the outage
            u = units[1]
            k = _outage(u.true_ns, t0)
            after = u.true_ns >= t0 + int((REPLUG_AT_S + REPLUG_OUTAGE_S) * 1e9)
            counter = u.counter.copy()
            counter[after] -= counter[after][0]
            units[1] = UnitStream(u.unit, counter[k], u.host_ns[k], u.true_ns[k], u.sensors)
        else:
            keep_f = _outage(cam.true_ns, t0)
            if source == "camera_device":
                # the device clock restarts from a new origin after the outage
                dev = dev.copy()
                after = cam.true_ns >= t0 + int((REPLUG_AT_S + REPLUG_OUTAGE_S) * 1e9)
                first = int(np.flatnonzero(after)[0])
                dev[after] = dev[after] - dev[first] + 1_000_000
    cam = CameraStream(cam.frame_id[keep_f], np.asarray(dev, np.int64)[keep_f], cam.host_ns[keep_f], cam.true_ns[keep_f])
    rows = [np.stack([u.host_ns, np.full(len(u.host_ns), u.unit), np.arange(len(u.host_ns))], axis=1) for u in units]
    rows.append(np.stack([cam.host_ns, np.full(len(cam.host_ns), -1), np.arange(len(cam.host_ns))], axis=1))
    ev = np.concatenate(rows).astype(np.int64)
    ev = ev[np.lexsort((ev[:, 2], ev[:, 1], ev[:, 0]))]
    return replace(s, units=units, camera=cam, events=ev)


def _items(streams: SimStreams, domain: TimestampDomain, start: int, stop: int) -> list[TrackerChunk | DepthFrame]:
    """Events ``start:stop`` as the sync thread sees them: a chunk per read (records sharing a unit and an
    arrival), imageless depth frames."""
    cam = streams.camera
    poses = {}
    for u in streams.units:
        for s in u.sensors:
            p, q = true_pose(s, u.true_ns)
            poses[s] = (p.tolist(), q.tolist())
    n = streams.config.sensors_per_unit
    blank = np.zeros((0, 0), np.uint16)
    out: list[TrackerChunk | DepthFrame] = []
    cur: TrackerChunk | None = None
    for host, kind, idx in streams.events[start:stop].tolist():
        if kind < 0:
            cur = None
            out.append(DepthFrame(blank, 0.000125, 640, 480, "Z16 ", int(cam.device_time_ns[idx]), domain,
                                  int(cam.frame_id[idx]), int(cam.host_ns[idx])))
            continue
        u = streams.units[kind]
        if cur is None or cur.unit != kind or cur.host_ns != host:
            cur = TrackerChunk(kind, host, b"", [])
            out.append(cur)
        c = int(u.counter[idx])
        for s in u.sensors:
            p, q = poses[s]
            cur.records.append(TrackerRecord(kind, s - kind * n, c, host, tuple(p[idx]), tuple(q[idx])))
    return out


def _preroll(streams: SimStreams, stop: int, domain: TimestampDomain) -> ClockPreroll:
    """The clock observations of events ``:stop``, the last PREROLL_SPAN_NS of them, counters restarted (what
    the service's ClockLog holds at a record start)."""
    ev = streams.events[:stop]
    ev = ev[ev[:, 0] >= ev[-1, 0] - PREROLL_SPAN_NS]
    stream = np.where(ev[:, 1] >= 0, ev[:, 1], CAMERA_STREAM).astype(np.int64)
    value = np.empty(len(ev), np.int64)
    for u in streams.units:
        m = ev[:, 1] == u.unit
        value[m] = u.counter[ev[m, 2]]
    m = ev[:, 1] < 0
    value[m] = streams.camera.device_time_ns[ev[m, 2]]
    return ClockPreroll(stream, value, ev[:, 0].copy(), domain.value if m.any() else "").with_counters_restarted()


def run_scenario(source: str, condition: str, shape: HandShape, calibration: Calibration, *, seed: int = 1,
                 jitter: str = "usb_bursty", **settings: int) -> LockRun:
    """Run one scenario through a FrameProcessor and measure every decided frame against the truth.
    ``settings`` override ProcessorSettings fields (e.g. ``tracker_warmup_ns``, to show why it is needed)."""
    streams = scenario_streams(source, condition, seed=seed, jitter=jitter)
    domain = TimestampDomain.HARDWARE if source == "camera_device" else TimestampDomain.V4L2_MONOTONIC
    cfg = streams.config
    proc = FrameProcessor(replace(_settings(cfg), **settings), shape, calibration)
    start = 0
    offsets = {u.unit: 0 for u in streams.units}
    if condition == "preroll":
        start = int(np.searchsorted(streams.events[:, 0], cfg.t0_ns + PREROLL_SPAN_NS))
        proc.warm_clocks(_preroll(streams, start, domain))
        # the recording's counters start at 0, continuing the pre-roll's (restarted) counters
        rest = streams.events[start:]
        for u in streams.units:
            offsets[u.unit] = int(u.counter[rest[rest[:, 1] == u.unit][0, 2]])
    items = _items(streams, domain, start, len(streams.events))
    if condition == "preroll":
        for it in items:
            if isinstance(it, TrackerChunk):
                it.records = [replace(r, counter=r.counter - offsets[it.unit]) for r in it.records]
    out: list = []
    for it in items:
        out += proc.add_tracker(it) if isinstance(it, TrackerChunk) else proc.add_depth(it)
    out += proc.flush()
    return _measure(source, condition, streams, out, offsets)


def _measure(source: str, condition: str, streams: SimStreams, out: list, offsets: dict[int, int]) -> LockRun:
    cfg, cam = streams.config, streams.camera
    n = cfg.sensors_per_unit
    # (unit, estimated capture ns) -> true ns of that record, from the batches the processor emitted
    true_of: dict[int, dict[int, int]] = {u.unit: {} for u in streams.units}
    ambiguous: dict[int, set[int]] = {u.unit: set() for u in streams.units}
    # a replugged unit's counter repeats: a record is its counter at its arrival
    index_of = {u.unit: {(int(c), int(h)): i for i, (c, h) in enumerate(zip(u.counter.tolist(), u.host_ns.tolist()))}
                for u in streams.units}
    for b in out:
        if not isinstance(b, SampleBatch):
            continue
        for r, cap in zip(b.records, b.capture_ns):
            u = streams.units[r.unit]
            t = int(u.true_ns[index_of[r.unit][(r.counter + offsets[r.unit], r.host_ns)]])
            prev = true_of[r.unit].setdefault(cap, t)
            if prev != t:
                ambiguous[r.unit].add(cap)
    frame_true = dict(zip(cam.frame_id.tolist(), cam.true_ns.tolist()))
    ts, locked, paired, err = [], [], [], []
    for r in out:
        if not isinstance(r, FrameResult):
            continue
        a = r.annotation
        tf = frame_true[a.depth_sequence]
        ts.append((tf - cfg.t0_ns) / 1e9)
        locked.append(bool(a.timing_locked))
        ok = a.sync_class != "rejected"
        paired.append(ok)
        if not ok:
            err.append(np.nan)
            continue
        worst = 0.0
        for s, g in enumerate(np.asarray(a.sensor_gap_ns).tolist()):
            if g == NO_GAP:
                continue
            unit = s // n
            est = a.frame_capture_ns + g
            if est in ambiguous[unit] or est not in true_of[unit]:
                if a.timing_locked:
                    raise AssertionError(f"locked frame {a.depth_sequence} sensor {s}: no unique record at {est} ns")
                # a segment's first records of one read map to one time (the line seeds on the first):
                # which of them was used cannot be told, and the frame is unlocked
                worst = np.nan
                break
            e = (true_of[unit][est] - tf) - g
            worst = max(worst, abs(e) / 1e3)
        err.append(worst)
    return LockRun(source, condition, np.array(ts), np.array(locked, bool), np.array(paired, bool), np.array(err))
