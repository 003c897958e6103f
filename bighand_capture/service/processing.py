"""Timing + sync + IK: the work of the service's sync thread, shared with ``replay``.

``FrameProcessor`` is fed decoded tracker chunks and depth frames in arrival order and returns what the
recorder writes: ``SampleBatch`` (decoded records with their clock-model capture times) and
``FrameResult`` (one per depth frame: the ``recording.annotation.FrameAnnotation``, paired and annotated
or rejected with its reason). It is deterministic: time advances only with the arrival times in the
data (``now`` = newest arrival seen), never with the wall clock, so ``replay`` of a recording's raw
channels reproduces the live annotations bit for bit.

The parts it joins (their own modules document them): ``timing.CycleClock`` (tracker units on the sync
cable) and ``timing.CameraClock``, ``sync.Synchroniser``, ``hand.ik.HandIK`` (with the calibration, joints
in camera mm) and ``calibration.pnp.project_points``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bighand_capture.calibration.exposure import mid_exposure_shift_ns
from bighand_capture.calibration.file import Calibration
from bighand_capture.calibration.live_latency import LiveLatencyEstimator, LiveLatencySettings, tip_depth_samples
from bighand_capture.calibration.pnp import project_points
from bighand_capture.hand.ik import HandIK, PipContinuity, describe_flags
from bighand_capture.hand.names import SENSOR_NAMES, TIP_IDX
from bighand_capture.hand.shape import HandShape
from bighand_capture.recording.annotation import FrameAnnotation
from bighand_capture.devices.sources import TrackerChunk
from bighand_capture.service.status import Window
from bighand_capture.sync import NO_GAP, SyncResult, Synchroniser, SyncStatus
from bighand_capture.timing import CameraClock, CycleClock, report_period_ns
from bighand_capture.timing.polled import PolledTiming
from bighand_capture.timing.camera_clock import CAMERA_WARMUP_NS
from bighand_capture.timing.tracker_clock import TRACKER_WARMUP_NS
from bighand_capture.timing.preroll import CAMERA_STREAM, PREROLL_SPAN_NS, ClockLog, ClockPreroll, resumed_mark, resumed_unit
from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain
from drivers.trakstar.types import UNHEALTHY_FLAGS, SensorFlags, TrackerRecord

_UNHEALTHY = int(UNHEALTHY_FLAGS)

# SyncStatus -> the reason written in the annotation and counted in the status (DESIGN.md 5 wording)
REJECT_REASONS: dict[SyncStatus, str] = {
    SyncStatus.NO_RECORD_WITHIN_BOUND: "tracker_gap",
    SyncStatus.SENSOR_UNHEALTHY: "sensor_unhealthy",
    SyncStatus.TRACKER_STALLED: "tracker_stalled",
    SyncStatus.TOO_LATE: "too_late",
    SyncStatus.DUPLICATE_FRAME: "duplicate_frame",
}


_REASON_TEXT: dict[int, str] = {0: ""}  # IK flag word -> the annotation's joint reason (few distinct words)


def _reason_text(flags: int) -> str:
    text = "; ".join(describe_flags(flags)) if flags else ""
    if len(_REASON_TEXT) < 4096:  # bounded: 10 flag bits
        _REASON_TEXT[flags] = text
    return text


@dataclass(slots=True)
class SampleBatch:
    """Decoded records of one chunk and their capture times (for /tracker/samples)."""

    records: list[TrackerRecord]
    capture_ns: list[int]


@dataclass(slots=True)
class FrameResult:
    """The fate of one depth frame."""

    annotation: FrameAnnotation
    frame_host_ns: int  # arrival of the frame (latency = decision time - this)
    frame_flags: int
    ik_valid: bool  # every joint computed
    joints_tracker_mm: np.ndarray | None = None


@dataclass
class SensorHealth:
    """What the status shows per logical sensor."""

    name: str
    unit: int
    port: int
    records: int = 0
    unhealthy_records: int = 0
    last_flags: int = 0
    quality: int | None = None

    def to_dict(self) -> dict[str, Any]:
        f = SensorFlags(self.last_flags)
        return {
            "name": self.name, "unit": self.unit, "port": self.port, "records": self.records,
            "attached": None if not self.records else not bool(f & SensorFlags.NOT_ATTACHED),
            "saturated": bool(f & SensorFlags.SATURATED),
            "out_of_range": bool(f & SensorFlags.OUT_OF_MOTIONBOX),
            "quality": self.quality, "unhealthy_records": self.unhealthy_records,
            "flags": [m.name for m in SensorFlags if m and m in f and m.name],
        }


@dataclass(frozen=True)
class ProcessorSettings:
    """Everything the processor needs from the configuration (so replay can override parts)."""

    sensor_ports: Mapping[str, tuple[int, int]]  # "S1".."S6" -> (unit, port)
    units: tuple[int, ...] = (0, 1)
    measurement_rate_hz: float = 240.0
    tracker_latency_ns: int = 0
    camera_latency_ns: int | None = None  # None: the calibration's [timing] latency (config latency_us: override)
    camera_warmup_ns: int = CAMERA_WARMUP_NS  # fitted camera clocks: device time before "locked"
    tracker_warmup_ns: int = TRACKER_WARMUP_NS  # tracker clocks: device time per segment before "locked"
    clock_preroll_ns: int = PREROLL_SPAN_NS  # clock observations carried into a new recording (0: none)
    sync_mode: str = "nearest"
    bound_ns: int = 700_000
    deadline_ns: int = 150_000_000
    # the live residual-latency estimate from the fingertips' depth residuals (None: not computed)
    live_latency: LiveLatencySettings | None = field(default_factory=LiveLatencySettings)


def _projector(intrinsics: Any) -> Any:
    """A per-frame projection camera mm (21, 3) -> pixels (21, 2), the same model as ``project_points``.

    ``project_points`` goes through ``cv2.projectPoints`` when there is distortion: ~50 us of call
    overhead for 21 points, and OpenCV releases the GIL, so the sync thread then waits up to a switch
    interval (5 ms) to get it back from the writer: measured 175 us per frame in the live service, and
    the main source of its latency tail. The OpenCV model up to 8 coefficients (k1 k2 p1 p2 [k3 [k4 k5
    k6]]) is a few float operations per point in Python; other models (thin prism, tilt) keep the
    OpenCV path. Agrees with cv2 to ~1e-9 px (checked on 5-, 8-coefficient and no-distortion models).
    """
    dist = [float(v) for v in intrinsics.dist_coeffs()] if intrinsics.has_distortion else []
    if len(dist) not in (0, 4, 5, 8):
        return lambda pts: project_points(pts, intrinsics)
    k1, k2, p1, p2, k3, k4, k5, k6 = (dist + [0.0] * 8)[:8]
    fx, fy, cx, cy = float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy)
    rational = bool(k4 or k5 or k6)
    nan = float("nan")
    isfinite = math.isfinite

    def project(pts: np.ndarray) -> np.ndarray:
        out = []
        for x, y, z in pts.tolist():
            if not (z > 0.0 and isfinite(x) and isfinite(y) and isfinite(z)):
                out.append((nan, nan))
                continue
            if not dist:
                out.append((fx * x / z + cx, fy * y / z + cy))
                continue
            iz = 1.0 / z
            xp, yp = x * iz, y * iz
            r2 = xp * xp + yp * yp
            r4 = r2 * r2
            r6 = r4 * r2
            radial = 1.0 + k1 * r2 + k2 * r4 + k3 * r6
            if rational:
                radial /= 1.0 + k4 * r2 + k5 * r4 + k6 * r6
            a1 = 2.0 * xp * yp
            xd = xp * radial + p1 * a1 + p2 * (r2 + 2.0 * xp * xp)
            yd = yp * radial + p1 * (r2 + 2.0 * yp * yp) + p2 * a1
            out.append((fx * xd + cx, fy * yd + cy))
        return np.array(out, dtype=np.float64)

    return project


class FrameProcessor:
    """Clock models, synchroniser and IK for one stream of tracker chunks and depth frames."""

    def __init__(self, settings: ProcessorSettings, shape: HandShape, calibration: Calibration, *,
                 ik_batch: int = 1) -> None:
        self.settings = settings
        self.shape = shape
        self.calibration = calibration
        self.ik = HandIK(shape, calibration)
        self.pip_continuity = PipContinuity()  # the live IK's PIP choices (hand.ik), fresh per recording
        self.intrinsics = calibration.intrinsics
        self._project = _projector(calibration.intrinsics)
        self.clock = CycleClock(list(settings.units), period_ns=report_period_ns(settings.measurement_rate_hz),
                                latency_ns=settings.tracker_latency_ns, warmup_ns=settings.tracker_warmup_ns)
        self.camera_clock: CameraClock | None = None
        self.sync = Synchroniser(list(SENSOR_NAMES), bound_ns=settings.bound_ns, mode=settings.sync_mode,
                                 deadline_ns=settings.deadline_ns)
        self._sensor_of: dict[tuple[int, int], int] = {}
        self._port_sensor: dict[int, dict[int, int]] = {}
        self.health: list[SensorHealth] = []
        for i, name in enumerate(SENSOR_NAMES):
            unit, port = settings.sensor_ports[name]
            self._sensor_of[(unit, port)] = i
            self._port_sensor.setdefault(unit, {})[port] = i
            self.health.append(SensorHealth(name, unit, port))
        self.now_ns = 0
        self._next_frame_id = 0
        self._pending: dict[int, DepthFrame] = {}
        self.unmapped_records = 0
        self.unusable_records = 0  # records without position or quaternion (wrong record format)
        self.frames = 0
        self.paired = 0
        self.rejected: dict[str, int] = {r: 0 for r in REJECT_REASONS.values()}
        self.ik_frames = 0
        self.ik_valid_frames = 0
        self.ik_invalid: dict[str, int] = {}
        self.gap_us = Window(4096)
        self.residual_mm = Window(4096)
        self.max_gap_us = 0.0
        self.flagged_frames = 0  # frames with reader flags (drops, reconnect, corrupt)
        self.timing_unlocked_frames = 0  # frames decided while a clock model was not locked
        self.ik_batch = ik_batch
        self._decided: list[SyncResult] = []
        self._pending_caps: dict[int, int] = {}  # frame id -> capture ns of frames not yet decided
        # Per tracker unit, while it is timing-locked: (its segment key, the arrival ns of the read after
        # which it was): a record that arrived later was mapped by the locked clock (see _frame_lock)
        self._unit_lock: dict[int, tuple[tuple[int, int, int], int]] = {}
        # frame id -> the unit entries its lock relied on when it was mapped (None: not locked then)
        self._pending_lock: dict[int, tuple[tuple[int, tuple[tuple[int, int, int], int]], ...] | None] = {}
        # per sensor: capture ns, positions (flat x y z ...), quaternions (flat w x y z ...), healthy
        self._buf: list[tuple[list[int], list[float], list[float], list[bool]]] = [([], [], [], []) for _ in SENSOR_NAMES]
        self._buf_newest = 0
        self._buffered = 0
        self.polled: dict[int, PolledTiming] = {}  # units whose records are POINT answers (timing.polled)
        self.clock_log = ClockLog(settings.clock_preroll_ns)
        self.preroll_observations = 0  # observations fed by warm_clocks (the recording's pre-roll)
        self.preroll_span_ns = 0  # host-time span of that pre-roll
        ll = settings.live_latency
        self.live_latency = LiveLatencyEstimator(ll) if ll is not None else None

    def reset(self) -> None:
        """Start afresh (clock models, synchroniser, counters): called at a recording's first item, so the
        recording's annotations depend only on what the recording holds (replay reproduces them)."""
        self.__init__(self.settings, self.shape, self.calibration, ik_batch=self.ik_batch)  # type: ignore[misc]

    def clock_preroll(self) -> ClockPreroll:
        """The last ``clock_preroll_ns`` of observations fed to the clock models (for the next recording)."""
        if self.settings.clock_preroll_ns <= 0:
            return ClockPreroll.empty()
        return self.clock_log.snapshot()

    def warm_clocks(self, preroll: ClockPreroll) -> None:
        """Feed a pre-roll to the clock models, in its order (a recording's start, live and in replay).

        Only the clocks see it: no frame is paired and nothing is emitted. The observations join the
        log, so back-to-back recordings carry the same history on.
        """
        if not len(preroll):
            return
        units = {resumed_unit(s) if s <= -2 else s for s in set(preroll.stream.tolist())}
        unknown = sorted(units - set(self.clock.clocks) - {CAMERA_STREAM})
        if unknown:
            raise ValueError(f"clock pre-roll has observations of tracker unit(s) {unknown}; "
                             f"this configuration has units {sorted(self.clock.clocks)}")
        cam = None
        if preroll.camera_domain:
            cam = self._camera_clock_for(TimestampDomain(preroll.camera_domain))
        observe, log = self.clock.observe, self.clock_log
        for stream, value, host in zip(preroll.stream.tolist(), preroll.value.tolist(), preroll.host_ns.tolist()):
            if stream == CAMERA_STREAM:
                assert cam is not None  # ClockPreroll guarantees a domain with camera observations
                cam.observe(value, host)
            elif stream <= -2:
                self.clock.clocks[-2 - stream].expect_resumed_stream()
            else:
                observe(stream, value, host)
            log.add(stream, value, host)
        self.preroll_observations += len(preroll)
        self.preroll_span_ns = max(self.preroll_span_ns, preroll.span_ns)
        for unit, c in self.clock.clocks.items():
            # no record of the pre-roll reaches the synchroniser: every record paired from here on is
            # mapped by the clock as it is now
            if c.timing_locked:
                self._unit_lock[unit] = (c.segment_key, -(1 << 62))
            else:
                self._unit_lock.pop(unit, None)

    def camera_latency(self) -> tuple[int, str]:
        """The camera latency the camera clock subtracts (ns) and where it comes from (status, logs)."""
        if self.settings.camera_latency_ns is not None:
            return self.settings.camera_latency_ns, "config camera.latency_us (override)"
        if self.calibration.timing is None:
            return 0, "none: " + self.calibration.timing_note
        return self.calibration.camera_latency_ns(self.settings.tracker_latency_ns / 1000.0), "calibration [timing]"

    def _camera_clock_for(self, domain: TimestampDomain) -> CameraClock:
        """The camera clock for ``domain`` (a new one when the camera's timestamps changed domain)."""
        cam = self.camera_clock
        if cam is None or cam.domain is not domain:
            cam = self.camera_clock = CameraClock(domain, latency_ns=self.camera_latency()[0],
                                                  warmup_ns=self.settings.camera_warmup_ns)
            if self.clock_log.camera_domain != domain.value:
                # the earlier camera observations are on the old domain's clock: a pre-roll labels all its
                # camera observations with one domain, and the new clock never saw them
                self.clock_log.drop_stream(CAMERA_STREAM)
            self.clock_log.camera_domain = domain.value
        return cam

    def set_model(self, shape: HandShape, calibration: Calibration) -> None:
        """Use another hand shape / calibration from the next frame on (SIGHUP reload between sessions).

        The three attributes are replaced by single assignments of objects built first, so the sync thread
        sees either the old or the new model for a frame, never a mix of a half-built one.
        """
        ik = HandIK(shape, calibration)
        project = _projector(calibration.intrinsics)
        self.shape, self.calibration, self.intrinsics, self.ik, self._project = (
            shape, calibration, calibration.intrinsics, ik, project)
        if self.camera_clock is not None:  # a new calibration's latency applies from the next frame too
            self.camera_clock.latency_ns = self.camera_latency()[0]

    # -- input ------------------------------------------------------------------------------------------

    def add_tracker(self, chunk: TrackerChunk) -> list[Any]:
        """Map a chunk's records to capture time, store them per sensor, decide what became decidable."""
        recs = chunk.records
        if chunk.host_ns > self.now_ns:
            self.now_ns = chunk.host_ns
        out: list[Any] = []
        if chunk.stream_resumed:  # a health probe's restart: the unit kept measuring, its clock bridges the gap
            self.clock.clocks[chunk.unit].expect_resumed_stream()
            self.clock_log.add(resumed_mark(chunk.unit), 0, chunk.host_ns)
        if recs:
            caps: list[int] = []
            last_counter: int | None = None
            last_cap = 0
            unit = chunk.unit  # a chunk is one transport read of one unit
            sensor_of = self._port_sensor.get(unit, {})
            health, buf, observe = self.health, self._buf, self.clock.observe
            log_add = self.clock_log.add
            for r in recs:
                if r.request_ns is not None:  # a polled unit's POINT answer: timed by its round trip
                    last_cap = self._polled_timing(unit).observe(r)
                    last_counter = None
                elif r.counter != last_counter:
                    last_cap = observe(unit, r.counter, r.host_ns)
                    log_add(unit, r.counter, r.host_ns)
                    last_counter = r.counter
                caps.append(last_cap)
                s = sensor_of.get(r.port)
                if s is None:
                    self.unmapped_records += 1
                    continue
                h = health[s]
                h.records += 1
                flags = int(r.flags)  # plain int: IntFlag operators cost more than the rest of this loop
                h.last_flags = flags
                if r.quality is not None:
                    h.quality = r.quality
                healthy = not (flags & _UNHEALTHY)
                if not healthy:
                    h.unhealthy_records += 1
                if r.position_mm is None or r.quaternion_wxyz is None:
                    self.unusable_records += 1
                    continue
                b = buf[s]
                b[0].append(last_cap)
                b[1].extend(r.position_mm)  # flat: one array build per push (a list of tuples costs 3x)
                b[2].extend(r.quaternion_wxyz)
                b[3].append(healthy)
            if last_cap > self._buf_newest:
                self._buf_newest = last_cap
            self._buffered += len(recs)
            out.append(SampleBatch(recs, caps))
            self._note_unit_lock(unit, chunk.host_ns)
        # Push to the synchroniser (and decide) only when a pending frame could be decided: its coverage
        # (t + bound) or its deadline is reached; otherwise keep buffering (pushing per chunk costs more
        # than the pairing itself). Data-driven, so live and replay make the same calls.
        if self._pending_caps:
            oldest = min(self._pending_caps.values())
            if self._buf_newest >= oldest + self.settings.bound_ns or self.now_ns >= oldest + self.settings.deadline_ns:
                self._push_buffered()
                out.extend(self._poll())
        elif self._buffered >= 2048:
            self._push_buffered()
        return out

    def _polled_timing(self, unit: int) -> PolledTiming:
        """The round-trip timing of a unit whose records are POINT answers (created at its first one)."""
        pt = self.polled.get(unit)
        if pt is None:
            pt = self.polled[unit] = PolledTiming(self.settings.measurement_rate_hz,
                                                  max(1, len(self._port_sensor.get(unit, {}))))
        return pt

    def _note_unit_lock(self, unit: int, host_ns: int) -> None:
        """After a read of ``unit``: remember from which arrival on its clock maps records timing-locked."""
        c = self.clock.clocks.get(unit)
        if c is None or unit in self.polled:  # a polled unit's times never meet the figure: never locked
            return
        ent = self._unit_lock.get(unit)
        if c.timing_locked:
            key = c.segment_key
            if ent is None or ent[0] != key:
                self._unit_lock[unit] = (key, host_ns)
        elif ent is not None:
            del self._unit_lock[unit]

    def _frame_lock(self, cam: CameraClock, capture_ns: int) -> tuple[tuple[int, tuple[tuple[int, int, int], int]], ...] | None:
        """Whether a frame just mapped by ``cam`` to ``capture_ns`` gets timing the figure holds for: the
        camera clock locked now (it mapped the frame), and every tracker unit timing-locked since before
        any record the frame can be paired with arrived (a record within the bound of the frame has an
        estimated capture time >= capture_ns - bound, and it arrived after that). Returns the unit entries
        relied on (checked again at the decision: a reset in between unlocks the frame), or None."""
        if not cam.locked:
            return None
        first = capture_ns - self.settings.bound_ns
        ents = []
        for unit in self.clock.clocks:
            ent = self._unit_lock.get(unit)
            if ent is None or ent[1] >= first:
                return None
            ents.append((unit, ent))
        return tuple(ents)

    def _push_buffered(self) -> None:
        """Hand the buffered records to the synchroniser: one batch call per sensor."""
        for s, (t, p, q, ok) in enumerate(self._buf):
            if t:
                self.sync.add_records(SENSOR_NAMES[s], np.array(t, dtype=np.int64),
                                      np.array(p, dtype=np.float64).reshape(-1, 3),
                                      np.array(q, dtype=np.float64).reshape(-1, 4), np.array(ok, dtype=np.bool_))
                self._buf[s] = ([], [], [], [])
        self._buffered = 0

    def add_depth(self, frame: DepthFrame) -> list[Any]:
        """Map a frame to capture time and queue it for pairing."""
        cam = self.camera_clock
        if cam is None or cam.domain is not frame.domain:
            cam = self._camera_clock_for(frame.domain)
        # the clock maps the timestamp as delivered; then to mid-exposure where the metadata says how
        cap = cam.observe(frame.device_time_ns, frame.host_ns) + mid_exposure_shift_ns(frame.metadata)
        if frame.device_time_ns is not None:
            self.clock_log.add(CAMERA_STREAM, frame.device_time_ns, frame.host_ns)
        fid = self._next_frame_id
        self._next_frame_id += 1
        self._pending[fid] = frame
        self.frames += 1
        if frame.flags:
            self.flagged_frames += 1
        if frame.host_ns > self.now_ns:
            self.now_ns = frame.host_ns
        self._pending_caps[fid] = cap
        self._pending_lock[fid] = self._frame_lock(cam, cap)
        self.sync.add_frame(fid, cap)
        self._push_buffered()
        return self._poll()

    def flush(self) -> list[Any]:
        """Decide every pending frame with what is at hand (end of stream)."""
        self._push_buffered()
        self._take(self.sync.flush(self.now_ns))
        return self._drain(force=True)

    def _poll(self) -> list[Any]:
        self._take(self.sync.poll(self.now_ns))
        return self._drain(force=False)

    def _take(self, results: list[SyncResult]) -> None:
        for r in results:
            self._pending_caps.pop(r.frame_id, None)  # decided: no longer waits for coverage
        self._decided.extend(results)

    def _drain(self, force: bool) -> list[Any]:
        """Emit decided frames in decision order, with their IK.

        ``ik_batch`` <= 1 (the default): each paired frame goes through ``HandIK.solve``, the per-frame
        scalar path (~0.2 ms), as soon as it is decided. ``solve_batch`` costs ~3 ms per call whatever
        the batch size (hundreds of numpy calls), so it is used only when ``ik_batch`` > 1 asks for
        batches of that many paired frames (frames decided after a waiting paired frame wait with it,
        keeping the order; latency grows by the batch's span). Both paths agree to 1e-9 mm, but for the
        per-frame path's PIP continuity (hand.ik.PipContinuity) where the anatomy cannot choose.
        """
        decided = self._decided
        if not decided:
            return []
        if self.ik_batch <= 1:
            self._decided = []
            solve, project, res, cont = self.ik.solve, self._project, self._result, self.pip_continuity
            out: list[Any] = []
            for r in decided:
                if r.status is SyncStatus.PAIRED:
                    ikf = solve(r.positions_mm, r.quaternions_wxyz, continuity=cont)
                    out.append(res(r, ikf, project(ikf.joints_camera_mm)))
                else:
                    out.append(res(r, None, None))
            return out
        paired = [r for r in decided if r.status is SyncStatus.PAIRED]
        if paired and len(paired) < self.ik_batch and not force:
            return []
        self._decided = []
        ik = uv = None
        if paired:
            ik = self.ik.solve_batch(np.stack([r.positions_mm for r in paired]),
                                     np.stack([r.quaternions_wxyz for r in paired]))
            uv = project_points(ik.joints_camera_mm, self.intrinsics)  # one call for the batch
        out = []
        k = 0
        for r in decided:
            if r.status is SyncStatus.PAIRED:
                assert ik is not None and uv is not None
                out.append(self._result(r, ik.frame(k), uv[k]))
                k += 1
            else:
                out.append(self._result(r, None, None))
        return out

    # -- per frame ----------------------------------------------------------------------------------------

    def _decided_locked(self, frame_id: int) -> bool:
        """The frame was mapped timing-locked (``_frame_lock``) and no tracker unit's mapping restarted or
        shifted since (the records it was paired with were mapped by the same locked segments)."""
        ents = self._pending_lock.pop(frame_id, None)
        if ents is None:
            return False
        lock = self._unit_lock
        return all(lock.get(unit) is ent for unit, ent in ents)

    def timing_readiness(self) -> tuple[bool, float]:
        """(every clock timing-locked, seconds of warm-up still to go): what ``record start`` waits for.
        Before the camera's first frame its clock is unknown: the configured warm-up is still to go. A
        line not locked yet but past its warm-up span is at most a second or two away: 1 s is reported.
        A polled unit (``polled``) never gets ready and has no warm-up to wait for: with one, ready is False
        and the seconds are the other clocks' (0 when they are warm)."""
        cam = self.camera_clock
        cam_left = self.settings.camera_warmup_ns if cam is None else cam.warmup_remaining_ns
        streamed = [c for u, c in self.clock.clocks.items() if u not in self.polled]
        others = cam is not None and cam.locked and all(c.timing_locked for c in streamed)
        left_ns = 0 if others else max([cam_left, 1_000_000_000] + [c.warmup_remaining_ns for c in streamed])
        ready = others and not self.polled
        return ready, left_ns / 1e9

    def _result(self, r: SyncResult, ikf: Any, uv: np.ndarray | None) -> FrameResult:
        frame = self._pending.pop(r.frame_id)
        gaps = np.asarray(r.gaps_ns, dtype=np.int64)
        timing_locked = self._decided_locked(r.frame_id)
        if not timing_locked:
            self.timing_unlocked_frames += 1
        if r.status is not SyncStatus.PAIRED:
            reason = REJECT_REASONS[r.status]
            self.rejected[reason] += 1
            ann = FrameAnnotation(depth_sequence=frame.sequence, frame_capture_ns=r.frame_capture_ns,
                                  sync_class="rejected", sync_reason=reason, sensor_gap_ns=gaps,
                                  timing_locked=timing_locked)
            return FrameResult(ann, frame.host_ns, int(frame.flags), False)
        self.paired += 1
        # plain Python over the 6 gaps and 21 flags (numpy calls on arrays this small cost more)
        gl = [abs(v) for v in gaps.tolist() if v != NO_GAP]
        g = max(gl) / 1000.0 if gl else 0.0
        self.gap_us.add(float(g))
        if g > self.max_gap_us:
            self.max_gap_us = float(g)
        self.ik_frames += 1
        valid = ikf.valid
        all_valid = bool(valid.all())
        flags = ikf.joint_flags.tolist()
        cache = _REASON_TEXT
        reasons = tuple(cache[f] if f in cache else _reason_text(f) for f in flags)
        if all_valid:
            self.ik_valid_frames += 1
        else:
            for f in flags:
                for text in describe_flags(f):
                    self.ik_invalid[text] = self.ik_invalid.get(text, 0) + 1
        joints_cam = ikf.joints_camera_mm
        residuals = np.asarray(ikf.reach_excess_mm, dtype=np.float64)
        self.residual_mm.add(float(residuals.max()) if residuals.size else 0.0)
        interpolated = self.settings.sync_mode == "interpolate" and bool(np.all(np.asarray(r.method) == 2))
        ann = FrameAnnotation(
            depth_sequence=frame.sequence, frame_capture_ns=r.frame_capture_ns,
            sync_class="interpolated" if interpolated else "paired",
            sensor_gap_ns=gaps, joints_camera_mm=joints_cam, uv_px=uv, angles_deg=ikf.dof,
            joint_valid=valid, joint_reason=reasons, residuals_mm=residuals, timing_locked=timing_locked,
            pip_ambiguity_mm=ikf.pip_ambiguity_mm,
        )
        if self.live_latency is not None:
            self._live_latency_sample(r.frame_capture_ns, frame, joints_cam, uv, valid)
        return FrameResult(ann, frame.host_ns, int(frame.flags), all_valid, ikf.joints_mm)

    def _live_latency_sample(self, capture_ns: int, frame: DepthFrame, joints_cam: np.ndarray, uv: np.ndarray | None,
                             valid: np.ndarray) -> None:
        """Feed one annotated frame's fingertips to the live latency estimate (calibration/live_latency.py):
        5 window medians, ~40 us. Frames without an image (replay without images) count as such."""
        est = self.live_latency
        assert est is not None
        tips = list(TIP_IDX)
        dips = [i - 1 for i in tips]
        jok = np.asarray(valid, dtype=bool)
        jok = jok[tips] & jok[dips]
        d = frame.depth
        if uv is None or d.ndim != 2 or d.shape != (self.intrinsics.height, self.intrinsics.width):
            est.add_frame(capture_ns, joints_cam[tips], joints_cam[dips], jok, None, None)
            return
        res, ok = tip_depth_samples(joints_cam, uv, d, frame.depth_scale_m, est.settings)
        est.add_frame(capture_ns, joints_cam[tips], joints_cam[dips], jok, res, ok)

    # -- status -------------------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The ``sensors``, ``timing``, ``sync`` and ``ik`` sections of the service status."""
        streams = []
        for unit, st in self.clock.status().items():
            if unit in self.polled:
                streams.append(self.polled[unit].status(f"tracker{unit}"))
                continue
            c = self.clock.clocks[unit]
            streams.append({"name": f"tracker{unit}", "locked": st.locked, "drift_ppm": st.drift_ppm,
                            "uncertainty_us": st.uncertainty_ns / 1000.0, "segments": st.segments,
                            "lost": c.lost_records, "resets": c.resets,
                            "bridges": c.bridges, "bridges_refused": c.bridges_refused,
                            "warmup_remaining_s": c.warmup_remaining_ns / 1e9})
        if self.camera_clock is not None:
            st = self.camera_clock.status()
            streams.append({"name": "camera", "locked": st.locked, "drift_ppm": st.drift_ppm,
                            "uncertainty_us": st.uncertainty_ns / 1000.0, "segments": st.segments,
                            "lost": None, "resets": self.camera_clock.resets,
                            "warmup_remaining_s": self.camera_clock.warmup_remaining_ns / 1e9})
        offsets = self.clock.unit_offsets_ns()
        off = max((abs(v) for u, v in offsets.items() if u != self.settings.units[0]), default=None)
        gap = self.gap_us.summary()
        if self.paired:
            gap["max"] = self.max_gap_us
        ready, left_s = self.timing_readiness()
        return {
            "sensors": [h.to_dict() for h in self.health],
            "timing": {"ready": ready, "warmup_remaining_s": left_s, "streams": streams, "unit_offset_us": None if off is None else off / 1000.0,
                       "cycle_locked": self.clock.cycle_locked,
                       "polled_units": sorted(self.polled),
                       "frames_timing_unlocked": self.timing_unlocked_frames,
                       "camera_latency_us": self.camera_latency()[0] / 1000.0,
                       "camera_latency_source": self.camera_latency()[1],
                       "preroll_s": self.preroll_span_ns / 1e9,
                       "live_latency": None if self.live_latency is None else self.live_latency.snapshot()},
            "sync": {"frames": self.frames, "decided": self.paired + sum(self.rejected.values()),
                     "paired": self.paired, "rejected": dict(self.rejected), "gap_us": gap,
                     "pending": len(self._pending), "flagged_frames": self.flagged_frames,
                     "unmapped_records": self.unmapped_records, "unusable_records": self.unusable_records,
                     "mode": self.settings.sync_mode},
            "ik": {"frames": self.ik_frames, "valid": self.ik_valid_frames,
                   "valid_pct": 100.0 * self.ik_valid_frames / self.ik_frames if self.ik_frames else None,
                   "invalid": dict(self.ik_invalid), "residual_mm": self.residual_mm.summary()},
        }


def reader_flag_names(flags: int) -> list[str]:
    """Names of a depth frame's reader flags (for summaries)."""
    return [m.name for m in FrameFlags if m and m in FrameFlags(flags) and m.name]

