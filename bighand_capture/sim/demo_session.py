"""Generator of the bundled demo session (fixtures/demo/): a synthetic hand, recorded like a real one.

What it makes, and from what (so the demo exercises every stage on data with a known truth):

- a hand shape (H5's ``shape_from_measurements`` on the measurement template: an adult right hand);
- motion: the hand goes through a few of the paper's *extremal poses* (each finger maximally bent or
  extended; section 3.2) with smooth transitions between pairs of them, while the whole hand turns
  through viewpoint changes (rotations about two axes, the paper's viewpoint regions) and drifts in
  front of the camera;
- the six sensor poses by forward kinematics (``hand.kinematics.forward_kinematics``);
- timing from the simulation harness (``sim.streams.simulate``): two units on the sync cable with a
  drifting cycle clock, their latency floor and jitter and bursty USB reads, a camera at 60 fps on its
  own drifting clock with transfer latency, a lost frame now and then;
- raw tracker bytes: each unit's reports encoded with the driver's own record encoder
  (``drivers.trakstar.decoder.encode_record``, group mode, POSITION/QUATERNION) and cut into the reads
  the simulation delivered, a few single records lost on the wire (the decoder counts them);
- depth frames rendered from the same hand (``sim.render``: capsules, noise, invalid pixels) with
  device timestamps on the camera's own clock;
- the truth: joints in camera mm at each frame's true exposure time, kept in ``truth.npz`` so the demo
  can state the annotation error;
- a clock pre-roll (``DemoSpec.preroll_s``, the bundled fixture 30 s): the same rig simulated for that
  long before the session, its clock observations (tracker counters and arrivals, camera device times
  and arrivals) written as the session's ``/timing/clock_preroll``, as a recording started after the
  clocks' warm-up carries it. Mock devices playing the session start the clocks from it, so the demo and
  ``run`` on the fixture are locked from their first frame (a cold start is ``demo --cold``).

``python -m bighand_capture.sim.demo_session --out fixtures/demo`` rewrites the fixture (4 s);
``--duration-s 600 --out /tmp/soak`` makes a long session for benchmarks and soaks.
"""

from __future__ import annotations

import argparse
import heapq
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from bighand_capture.hand.kinematics import forward_kinematics, shape_frames
from bighand_capture.hand.names import N_DOF
from bighand_capture.hand.shape import HandMeasurements, HandShape, measurements_template, shape_from_measurements
from bighand_capture.calibration.intrinsics import PRESETS, Intrinsics
from bighand_capture.sim.render import SensorModel, render_frame
from bighand_capture.sim.streams import JITTER_MODELS, CameraStream, SimConfig, SimStreams, UnitStream, simulate
from bighand_capture.timing.preroll import CAMERA_STREAM, ClockPreroll
from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain
from drivers.trakstar.decoder import encode_record
from drivers.trakstar.types import DEFAULT_QUATERNION_CONVENTION, RecordFormat

# Sensor wiring of the demo rig (as in the real two-unit recordings of ../shared/data): S1..S4 on unit 0
# ports 0..3, S5 and S6 on unit 1 ports 0..1.
SENSOR_PORTS: tuple[tuple[int, int], ...] = ((0, 0), (0, 1), (0, 2), (0, 3), (1, 0), (1, 1))
RECORD_FORMAT = RecordFormat.POSITION_QUATERNION
QUATERNION_CONVENTION = DEFAULT_QUATERNION_CONVENTION  # how the synthetic units send quaternions (stated in
# the generated config and session metadata, so that the session is read back as it was made)

# Extremal poses: bit f set = finger f (thumb..little) maximally bent. A few of the 32, chosen so that
# the transitions cover all-open <-> fist, single fingers and mixed pairs (the paper's schemed protocol).
EXTREMAL_SEQUENCE: tuple[int, ...] = (0b00000, 0b11111, 0b00010, 0b11101, 0b00001, 0b10110, 0b00000)

# per finger (thumb..little): dof when extended / bent: (twist, MCP flexion, abduction, PIP, DIP), deg
EXTENDED = np.array([
    [0.0, 10.0, 10.0, 10.0, 5.0],
    [0.0, 5.0, 8.0, 8.0, 5.0],
    [0.0, 5.0, 0.0, 8.0, 5.0],
    [0.0, 5.0, -6.0, 8.0, 5.0],
    [0.0, 5.0, -14.0, 8.0, 5.0],
])  # fmt: skip
BENT = np.array([
    [0.0, 45.0, 0.0, 45.0, 35.0],
    [0.0, 80.0, 0.0, 95.0, 60.0],
    [0.0, 80.0, 0.0, 95.0, 60.0],
    [0.0, 80.0, 0.0, 95.0, 60.0],
    [0.0, 80.0, 0.0, 95.0, 60.0],
])  # fmt: skip


@dataclass(frozen=True)
class DemoSpec:
    """Parameters of a synthetic session (times in s unless the name says otherwise)."""

    duration_s: float = 4.0
    seed: int = 2017
    transition_s: float = 0.6  # per extremal-pose transition (then a short hold)
    hold_s: float = 0.15
    hand_distance_mm: float = 420.0  # camera to wrist
    measurement_rate_hz: float = 240.0
    tracker_floor_ns: tuple[int, int] = (1_200_000, 1_250_000)  # USB latency floors of the two units
    camera_floor_ns: int = 9_000_000  # exposure to arrival (readout + USB) floor
    # more camera latency than the configuration knows (its camera.latency_us is camera_floor_ns): the
    # latency a `calibrate latency` measures (bench/latency.py); 0 for the bundled fixture
    injected_latency_ns: int = 0
    # a step of the camera latency the clocks cannot see (the live estimate's truth, bench/latency.py): from
    # ``latency_step_s`` into the session each frame is exposed ``latency_step_ns`` earlier than its
    # timestamp implies (as when the exposure grows and the device stamps the end of it)
    latency_step_ns: int = 0
    latency_step_s: float = 0.0
    lost_records: int = 4  # single records dropped on the wire
    frame_loss_probability: float = 0.004
    intrinsics: Intrinsics = field(default_factory=lambda: PRESETS["sr300"])  # the SR300 the paper used
    sensor: SensorModel = field(default_factory=lambda: SensorModel(wall_mm=None))
    preroll_s: float = 0.0  # clock pre-roll simulated before the session (0: a cold start)


#: the bundled fixture (fixtures/demo): locked from the first frame (a 30 s clock pre-roll), and nothing lost
#: on the wire, so that `run` on it loops without a loss per pass (the dashboard can be green)
FIXTURE_SPEC = DemoSpec(preroll_s=30.0, lost_records=0, frame_loss_probability=0.0)


def demo_hand_shape() -> HandShape:
    """The demo subject's hand: H5's measurement template (a typical adult right hand)."""
    m = HandMeasurements.from_dict(tomllib.loads(measurements_template()))
    shape = shape_from_measurements(m, source="bighand-capture demo: measurement template")
    return shape


def camera_extrinsics(distance_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Tracker -> camera rigid transform (R, t_mm): camera above the transmitter, looking down at the hand.

    The transmitter sits on the table; the hand moves about 300 mm in front of it (+x) and 100 mm up
    (+z); the camera looks straight down (-z of the tracker) from ``distance_mm`` above the wrist.
    """
    r = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # x_cam = -y_tr, y_cam = -x_tr, z_cam = -z_tr
    wrist0 = np.array([300.0, 0.0, 100.0])
    t = np.array([0.0, 40.0, distance_mm]) - r @ wrist0
    return r, t


def dof_at(spec: DemoSpec, t_s: np.ndarray, r_cam: np.ndarray) -> np.ndarray:
    """The 31 dof (mm, deg) of the demo hand at times ``t_s`` (seconds from the session start)."""
    t = np.asarray(t_s, dtype=np.float64)
    n = t.shape[0]
    step = spec.transition_s + spec.hold_s
    seq = EXTREMAL_SEQUENCE
    k = np.floor(t / step).astype(np.int64)
    frac = np.clip((t - k * step) / spec.transition_s, 0.0, 1.0)
    ease = 0.5 - 0.5 * np.cos(np.pi * frac)
    a = np.array([seq[i % (len(seq) - 1)] for i in k])
    b = np.array([seq[i % (len(seq) - 1) + 1] for i in k])
    bits_a = ((a[:, None] >> np.arange(5)[None, :]) & 1).astype(np.float64)
    bits_b = ((b[:, None] >> np.arange(5)[None, :]) & 1).astype(np.float64)
    bits = bits_a + (bits_b - bits_a) * ease[:, None]  # (n,5): 0 extended .. 1 bent
    fingers = EXTENDED[None] + (BENT - EXTENDED)[None] * bits[:, :, None]  # (n,5,5)
    dof = np.zeros((n, N_DOF))
    # wrist position (tracker mm): a slow drift in front of the camera
    dof[:, 0] = 300.0 + 25.0 * np.sin(2 * np.pi * 0.23 * t)
    dof[:, 1] = 0.0 + 30.0 * np.sin(2 * np.pi * 0.17 * t + 1.0)
    dof[:, 2] = 100.0 + 15.0 * np.sin(2 * np.pi * 0.11 * t)
    # orientation: back of the hand towards the camera, fingers "up" in the image, then viewpoint changes
    cam_fwd_tr = r_cam.T @ np.array([0.0, 0.0, 1.0])
    img_up_tr = r_cam.T @ np.array([0.0, -1.0, 0.0])
    z_h = cam_fwd_tr  # palmar axis points away from the camera: the camera sees the back of the hand
    y_h = img_up_tr
    x_h = np.cross(y_h, z_h)
    base = Rotation.from_matrix(np.stack([x_h, y_h, z_h], axis=1))
    yaw = 35.0 * np.sin(2 * np.pi * 0.19 * t)  # about the hand's long axis
    pitch = 25.0 * np.sin(2 * np.pi * 0.13 * t + 0.5)  # tilting towards / away from the camera
    roll = 20.0 * np.sin(2 * np.pi * 0.07 * t)  # in the image plane
    view = Rotation.from_euler("yxz", np.stack([yaw, pitch, roll], axis=1), degrees=True)
    dof[:, 3:6] = (base * view).as_rotvec(degrees=True)
    dof[:, 6:] = fingers.reshape(n, 25)
    return dof


@dataclass
class TrackerRead:
    """One transport read of one unit: arrival ns and the bytes."""

    unit: int
    host_ns: int
    data: bytes


@dataclass
class SyntheticSession:
    """Everything a session file holds, plus the truth (see ``generate``)."""

    spec: DemoSpec
    shape: HandShape
    r_cam: np.ndarray
    t_cam_mm: np.ndarray
    reads: list[TrackerRead]
    frame_true_ns: np.ndarray
    frame_host_ns: np.ndarray
    frame_device_ns: np.ndarray
    frame_sequence: np.ndarray
    truth_joints_cam_mm: np.ndarray  # (F, 21, 3) at each frame's true exposure time
    lost_records: list[tuple[int, int, int]]  # (unit, report index, port) dropped on the wire
    t0_ns: int
    loop: dict[str, float] = field(default_factory=dict)  # how to play the session in a seamless loop
    clock_preroll: ClockPreroll = field(default_factory=ClockPreroll.empty)  # clock observations before t0_ns


    def frames(self) -> Iterator[DepthFrame]:
        """Render the depth frames lazily, in order (deterministic: one seeded generator per frame)."""
        intr, sensor = self.spec.intrinsics, self.spec.sensor
        prev = None
        for i in range(len(self.frame_true_ns)):
            rng = np.random.default_rng([self.spec.seed, 1, i])
            depth = render_frame(self.truth_joints_cam_mm[i], intr, sensor, rng)
            seq = int(self.frame_sequence[i])
            dropped = 0 if prev is None else seq - prev - 1
            prev = seq
            yield DepthFrame(
                depth=depth, depth_scale_m=sensor.depth_scale_m, width=intr.width, height=intr.height,
                pixel_format="Z16 ", device_time_ns=int(self.frame_device_ns[i]), domain=TimestampDomain.HARDWARE,
                sequence=seq, host_ns=int(self.frame_host_ns[i]),
                flags=FrameFlags.DROPPED_BEFORE if dropped else FrameFlags.NONE, dropped_before=dropped,
            )

    def events(self) -> Iterator[TrackerRead | DepthFrame]:
        """Tracker reads and depth frames merged in arrival order (how a live service sees them)."""
        return heapq.merge(iter(self.reads), self.frames(), key=lambda e: e.host_ns)

    @property
    def duration_ns(self) -> int:
        return int(self.spec.duration_s * 1e9)


def _periods(sim: Any) -> tuple[float, float]:
    cfg = sim.config
    return (cfg.period_ns * (1.0 + cfg.tracker_drift_ppm * 1e-6),
            1e9 / cfg.camera_fps * (1.0 + cfg.camera_drift_ppm * 1e-6))


def _loop_reports(sim: Any) -> int:
    """Reports per unit whose span matches the camera's frames best (both units start together)."""
    p_t, fp = _periods(sim)
    nf = int(sim.camera.frame_id[-1]) + 1
    return min(int(round(nf * fp / p_t)), min(int(us.counter[-1]) + 1 for us in sim.units))


def loop_parameters(sim: Any) -> dict[str, float]:
    """Per-device loop shifts that keep each device's clock continuous when the session is replayed in a
    loop (mock devices): a whole number of the device's own true periods (reports, frames). The tracker
    and the camera shifts differ by less than half a report period per loop."""
    cfg = sim.config
    p_t, fp = _periods(sim)
    out: dict[str, float] = {}
    n = _loop_reports(sim)
    for us in sim.units:
        out[f"tracker{us.unit}.shift_ns"] = n * p_t
    nf = int(sim.camera.frame_id[-1]) + 1
    out["camera.shift_ns"] = nf * fp
    out["camera.device_shift_ns"] = nf * (1e9 / cfg.camera_fps)  # the device clock counts its own periods
    out["camera.sequence_shift"] = nf
    return out


def split_preroll(sim: SimStreams, split_ns: int) -> tuple[SimStreams, ClockPreroll]:
    """The observations arriving before ``split_ns`` as a clock pre-roll (arrival order, the tracker counters
    restarted: the session's decoders count from 0), and the session from ``split_ns`` on (counters and frame
    sequence from 0)."""
    ev = sim.events[sim.events[:, 0] < split_ns]
    stream = np.where(ev[:, 1] >= 0, ev[:, 1], CAMERA_STREAM).astype(np.int64)
    value = np.empty(len(ev), np.int64)
    units = []
    for us in sim.units:
        m = ev[:, 1] == us.unit
        value[m] = us.counter[ev[m, 2]]
        keep = us.host_ns >= split_ns
        c = us.counter[keep]
        units.append(UnitStream(us.unit, c - c[0], us.host_ns[keep], us.true_ns[keep], us.sensors))
    cam = sim.camera
    m = ev[:, 1] < 0
    value[m] = cam.device_time_ns[ev[m, 2]]
    keep = cam.host_ns >= split_ns
    fid = cam.frame_id[keep]
    camera = CameraStream(fid - fid[0], cam.device_time_ns[keep], cam.host_ns[keep], cam.true_ns[keep])
    pre = ClockPreroll(stream, value, ev[:, 0].copy(), TimestampDomain.HARDWARE.value if m.any() else "")
    return SimStreams(sim.config, units, camera), pre.with_counters_restarted()


def frame_true_instants(spec: DemoSpec, camera_true_ns: np.ndarray, t0_ns: int) -> np.ndarray:
    """The frames' true exposure instants: the simulated camera's, less ``latency_step_ns`` from the step on."""
    true = np.asarray(camera_true_ns, dtype=np.int64).copy()
    if spec.latency_step_ns:
        true[true - t0_ns >= int(spec.latency_step_s * 1e9)] -= int(spec.latency_step_ns)
    return true


def generate(spec: DemoSpec = DemoSpec(), shape: HandShape | None = None) -> SyntheticSession:
    """Make a synthetic session (deterministic for a given spec)."""
    shape = shape or demo_hand_shape()
    sf = shape_frames(shape)
    r_cam, t_cam = camera_extrinsics(spec.hand_distance_mm)
    period_ns = 1e9 / (3.0 * spec.measurement_rate_hz)
    sim = simulate(SimConfig(
        duration_s=spec.duration_s + spec.preroll_s, seed=spec.seed, jitter=JITTER_MODELS["usb_bursty"], units=2,
        sensors_per_unit=3, period_ns=period_ns, tracker_floor_ns=spec.tracker_floor_ns, start_cycle=(0, 0),
        camera_floor_ns=spec.camera_floor_ns + spec.injected_latency_ns, camera_wrap_ns=None, frame_loss_probability=spec.frame_loss_probability,
    ))
    t0 = sim.config.t0_ns
    preroll = ClockPreroll.empty()
    if spec.preroll_s > 0:
        t0 += int(spec.preroll_s * 1e9)
        sim, preroll = split_preroll(sim, t0)
    # Trim the tracker streams to the whole number of reports nearest to the camera's span, so that the
    # session loops seamlessly (mock devices): every device then shifts by (almost) the same time per loop
    # and by a whole number of its own periods (see loop_parameters).
    n_reports = _loop_reports(sim)
    for us in sim.units:
        keep = us.counter < n_reports
        us.counter, us.host_ns, us.true_ns = us.counter[keep], us.host_ns[keep], us.true_ns[keep]
    rng = np.random.default_rng([spec.seed, 2])
    reads: list[TrackerRead] = []
    lost: list[tuple[int, int, int]] = []
    for us in sim.units:
        ports = [p for (u, p) in SENSOR_PORTS if u == us.unit]
        sensors = [i for i, (u, _) in enumerate(SENSOR_PORTS) if u == us.unit]
        fk = forward_kinematics(sf, dof_at(spec, (us.true_ns - t0) / 1e9, r_cam))
        n = len(us.true_ns)
        drop = set()
        if spec.lost_records and n > 100:
            for k in rng.choice(np.arange(50, n - 50), size=spec.lost_records // 2 + (us.unit == 0) * (spec.lost_records % 2),
                                replace=False):
                p = int(rng.integers(0, len(ports)))
                drop.add((int(k), p))
                lost.append((us.unit, int(k), ports[p]))
        chunks: list[bytes] = []
        host = us.host_ns
        start = 0
        for k in range(n):
            for j, (s, p) in enumerate(zip(sensors, ports, strict=True)):
                if (k, j) in drop:
                    continue
                chunks.append(encode_record(RECORD_FORMAT, position_mm=fk.sensor_positions_mm[k, s],
                                            quaternion_wxyz=fk.sensor_quaternions_wxyz[k, s], port=p,
                                            quaternion_convention=QUATERNION_CONVENTION))
            if k + 1 == n or host[k + 1] != host[k]:
                reads.append(TrackerRead(us.unit, int(host[k]), b"".join(chunks)))
                chunks = []
                start = k + 1
        del start
    reads.sort(key=lambda r: (r.host_ns, r.unit))
    cam = sim.camera
    frame_true = frame_true_instants(spec, cam.true_ns, t0)
    fk_cam = forward_kinematics(sf, dof_at(spec, (frame_true - t0) / 1e9, r_cam))
    joints_cam = fk_cam.joints_mm @ r_cam.T + t_cam
    return SyntheticSession(spec=spec, shape=shape, r_cam=r_cam, t_cam_mm=t_cam, reads=reads,
                            frame_true_ns=frame_true, frame_host_ns=cam.host_ns.copy(),
                            frame_device_ns=cam.device_time_ns.copy(), frame_sequence=cam.frame_id.copy(),
                            truth_joints_cam_mm=joints_cam, lost_records=sorted(lost), t0_ns=int(t0),
                            loop=loop_parameters(sim), clock_preroll=preroll)


def _main() -> None:  # pragma: no cover - thin CLI; the writer part is in write_demo_fixture
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("fixtures/demo"))
    p.add_argument("--duration-s", type=float, default=FIXTURE_SPEC.duration_s)
    p.add_argument("--seed", type=int, default=FIXTURE_SPEC.seed)
    p.add_argument("--preroll-s", type=float, default=FIXTURE_SPEC.preroll_s,
                   help="clock pre-roll simulated before the session (0: the session starts cold)")
    args = p.parse_args()
    from dataclasses import replace

    from bighand_capture.sim.demo_fixture import write_demo_fixture

    summary = write_demo_fixture(args.out, replace(FIXTURE_SPEC, duration_s=args.duration_s, seed=args.seed,
                                                   preroll_s=args.preroll_s))
    print(summary)


if __name__ == "__main__":  # pragma: no cover
    _main()
