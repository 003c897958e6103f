"""Synthetic latency-calibration sessions: one sensor with a small sphere waved through the depth view.

The ground truth for ``bighand_capture.calibration.latency`` (bench/latency.py, tests): a recording like
the one an operator makes on a capture day (docs/OPERATIONS.md), with a known camera latency injected and
the imperfections of a real one:

- motion: a sum of sinusoids per axis with seeded random frequencies (0.4-2.5 Hz) and phases under a
  random slow envelope (pauses, irregular), scaled so that the peak speed is ``max_speed_mm_s`` (2 m/s);
- tracker: 720 records/s of the probe through the simulated unit (``sim.streams``: drifting cycle clock,
  latency floor, jitter, bursty USB reads) and the real clock model (``timing.CycleClock``), 0.3 mm of
  position noise;
- camera (``camera_timing``): "v4l2_soe": V4L2 buffer times marking the exposure's start, but
  ``injected_latency_ns`` late, with 20 us of stamp noise, and the exposure time switching between
  ``exposures_us`` every ``exposure_change_s`` (in the frame metadata, as a reader that knows it gives
  it); "hardware": device timestamps through the fitted camera clock (``timing.CameraClock``) with an
  arrival floor ``camera_floor_ns + injected_latency_ns`` of which the configuration knows only
  ``camera_floor_ns`` (the demo camera's model), fixed exposure;
- depth: a sphere (radius ``sphere_radius_mm``) at the sensor, motion-blurred over the exposure (the
  union of the sphere at 5 instants), in front of a wall at 1 m; depth noise growing with depth squared
  (1 mm at 500 mm), holes (random pixels and grazing rim pixels), and in ``occlusion_probability`` of the
  frames part of the sphere lost behind a random chord (segmentation error of up to a few px).

The frame capture times are computed as the service computes them (the camera clock, then
``calibration.exposure.mid_exposure_shift_ns``); the truth is the capture time minus the true
mid-exposure instant, less the tracker clock's own error (``WavingSession.true_offset_ns``).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bighand_capture.calibration.exposure import mid_exposure_shift_ns
from bighand_capture.calibration.intrinsics import PRESETS, Intrinsics
from bighand_capture.calibration.latency import WavingData, probe_blob
from bighand_capture.sim.streams import SimConfig, simulate
from bighand_capture.timing.camera_clock import CameraClock
from bighand_capture.timing.tracker_clock import CycleClock
from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain
from drivers.trakstar.types import SensorFlags, TrackerRecord

__all__ = ["WavingSession", "WavingSpec", "generate_waving", "session_waving_data", "write_waving_recording"]

PROBE_UNIT, PROBE_PORT = 0, 1  # S2
DEPTH_SCALE_M = 0.000125  # SR300 units
WALL_MM = 1000.0
_SUB_INSTANTS = 5


@dataclass(frozen=True)
class WavingSpec:
    """Parameters of one synthetic waving session (times in ns unless the name says otherwise)."""

    duration_s: float = 20.0
    seed: int = 0
    injected_latency_ns: int = 12_000_000
    camera_timing: str = "v4l2_soe"  # "v4l2_soe" | "hardware"
    camera_floor_ns: int = 9_000_000  # hardware: the arrival floor the configuration knows
    config_camera_latency_us: float = 0.0  # what the recording's configuration applied
    tracker_floor_ns: int = 1_200_000
    fps: float = 60.0
    max_speed_mm_s: float = 2000.0
    exposures_us: tuple[float, ...] = (3000.0, 8000.0, 15000.0)
    exposure_change_s: float = 4.0
    fixed_exposure_us: float = 8000.0  # hardware timing
    depth_noise_mm_at_500: float = 1.0
    hole_fraction: float = 0.02
    occlusion_probability: float = 0.1
    sphere_radius_mm: float = 12.0
    position_noise_mm: float = 0.3
    intrinsics: Intrinsics = field(default_factory=lambda: PRESETS["sr300"])

    def __post_init__(self) -> None:
        if self.camera_timing not in ("v4l2_soe", "hardware"):
            raise ValueError(f"camera_timing {self.camera_timing!r}: expected 'v4l2_soe' or 'hardware'")
        if self.duration_s <= 1 or self.max_speed_mm_s <= 0:
            raise ValueError(f"duration_s {self.duration_s} must exceed 1 s and max_speed_mm_s be positive")


def camera_pose() -> tuple[np.ndarray, np.ndarray]:
    """Tracker -> camera (R, t mm) of the synthetic rig: the camera 600 mm above the transmitter, looking down."""
    r = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    t = np.array([20.0, 300.0, 650.0])
    return r, t


class _Path:
    """The sphere centre in the camera frame (mm) as a function of time (s from the session start)."""

    def __init__(self, spec: WavingSpec, rng: np.random.Generator) -> None:
        self.f = rng.uniform(0.4, 2.5, (3, 3))
        self.ph = rng.uniform(0, 2 * np.pi, (3, 3))
        self.a = rng.uniform(0.5, 1.0, (3, 3)) * np.array([[150.0], [110.0], [90.0]])
        self.env_f = rng.uniform(0.05, 0.2, 2)
        self.env_ph = rng.uniform(0, 2 * np.pi, 2)
        self.scale = 1.0
        t = np.arange(0.0, spec.duration_s + 0.5, 0.001)
        v = np.linalg.norm(np.diff(self(t), axis=0), axis=1) / 0.001
        self.scale = spec.max_speed_mm_s / float(v.max())

    def __call__(self, t_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_s, dtype=np.float64)[..., None, None]
        env = 0.55 + 0.45 * np.sin(2 * np.pi * self.env_f[0] * t[..., 0, 0] + self.env_ph[0]) * np.sin(
            2 * np.pi * self.env_f[1] * t[..., 0, 0] + self.env_ph[1])
        osc = (self.a * np.sin(2 * np.pi * self.f * t + self.ph)).sum(axis=-1)  # (..., 3)
        # the envelope scales the motion about the centre of the working volume: slow and fast passages
        return np.array([0.0, 0.0, 560.0]) + np.clip(self.scale, 0, 1.6) * env[..., None] * osc


@dataclass
class WavingSession:
    """A generated session: tracker records with capture times, frames with capture times, and the truth."""

    spec: WavingSpec
    r_cam: np.ndarray
    t_cam_mm: np.ndarray
    record_true_ns: np.ndarray
    record_cap_ns: np.ndarray
    record_host_ns: np.ndarray
    record_counter: np.ndarray
    record_mm: np.ndarray  # measured (noisy) tracker-frame positions
    frame_true_ns: np.ndarray  # true mid-exposure instants
    frame_cap_ns: np.ndarray  # what the service computes
    frame_device_ns: np.ndarray
    frame_host_ns: np.ndarray
    frame_exposure_us: np.ndarray
    path: _Path
    t0_ns: int

    @property
    def true_offset_ns(self) -> float:
        """The latency the calibration must find: frame capture - true instant, less the tracker's own error."""
        return float(np.mean(self.frame_cap_ns - self.frame_true_ns) - np.mean(self.record_cap_ns - self.record_true_ns))

    def frames(self) -> Iterator[tuple[DepthFrame, int]]:
        """(frame as delivered, capture ns) in order; rendered lazily, one seeded generator per frame."""
        spec = self.spec
        for i in range(len(self.frame_true_ns)):
            rng = np.random.default_rng([spec.seed, 7, i])
            e_ns = self.frame_exposure_us[i] * 1000.0
            sub = self.frame_true_ns[i] + np.linspace(-e_ns / 2, e_ns / 2, _SUB_INSTANTS)
            centres = self.path((sub - self.t0_ns) * 1e-9)
            depth = render_sphere(centres, spec, rng)
            md: dict[str, int | float | str] = {}
            if spec.camera_timing == "v4l2_soe":
                md = {"timestamp_source": "soe", "exposure_us": float(self.frame_exposure_us[i])}
            domain = TimestampDomain.V4L2_MONOTONIC if spec.camera_timing == "v4l2_soe" else TimestampDomain.HARDWARE
            frame = DepthFrame(depth=depth, depth_scale_m=DEPTH_SCALE_M, width=spec.intrinsics.width,
                               height=spec.intrinsics.height, pixel_format="Z16 ",
                               device_time_ns=int(self.frame_device_ns[i]), domain=domain, sequence=i,
                               host_ns=int(self.frame_host_ns[i]), flags=FrameFlags.NONE, metadata=md)  # fmt: skip
            yield frame, int(self.frame_cap_ns[i])


_WALL_BANK: dict[tuple[int, int, float, float], np.ndarray] = {}


def _wall(spec: WavingSpec, rng: np.random.Generator) -> np.ndarray:
    """The wall with its noise and holes: one of 8 noise images (made once per size and noise level),
    rolled by a random offset (drawing 300k normals per frame would be most of the rendering time)."""
    h, w = spec.intrinsics.height, spec.intrinsics.width
    key = (h, w, spec.depth_noise_mm_at_500, spec.hole_fraction)
    bank = _WALL_BANK.get(key)
    if bank is None:
        g = np.random.default_rng(list(key[:2]))
        sigma = spec.depth_noise_mm_at_500 * (WALL_MM / 500.0) ** 2
        bank = (WALL_MM + g.normal(0.0, sigma, (8, h, w))).astype(np.float32)
        bank[g.random((8, h, w)) < spec.hole_fraction] = 0.0
        _WALL_BANK[key] = bank
    k = int(rng.integers(0, len(bank)))
    return np.roll(bank[k], (int(rng.integers(0, h)), int(rng.integers(0, w))), axis=(0, 1))


def render_sphere(centres_cam_mm: np.ndarray, spec: WavingSpec, rng: np.random.Generator) -> np.ndarray:
    """Depth image (SR300 units) of the blurred sphere (union over ``centres_cam_mm``) before a wall at 1 m."""
    intr = spec.intrinsics
    h, w = intr.height, intr.width
    scale_mm = DEPTH_SCALE_M * 1000.0
    img = _wall(spec, rng)
    c = np.asarray(centres_cam_mm, dtype=np.float64)
    front = c[:, 2] > spec.sphere_radius_mm + 50
    if front.any():
        cz = c[front]
        u = intr.fx * cz[:, 0] / cz[:, 2] + intr.cx
        v = intr.fy * cz[:, 1] / cz[:, 2] + intr.cy
        r_px = intr.fx * spec.sphere_radius_mm / cz[:, 2] * 1.3 + 2
        u0, u1 = int(max(0, np.floor((u - r_px).min()))), int(min(w, np.ceil((u + r_px).max()) + 1))
        v0, v1 = int(max(0, np.floor((v - r_px).min()))), int(min(h, np.ceil((v + r_px).max()) + 1))
        if u1 > u0 and v1 > v0:
            vv, uu = np.mgrid[v0:v1, u0:u1].astype(np.float64)
            d = np.stack([(uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, np.ones_like(uu)], axis=-1)
            dd = np.einsum("ijk,ijk->ij", d, d)
            z = np.full(uu.shape, np.inf)
            grazing = np.zeros(uu.shape, dtype=bool)
            r2 = spec.sphere_radius_mm**2
            for cc in cz:
                dc = d @ cc
                disc = dc**2 - dd * (cc @ cc - r2)
                hit = disc >= 0
                s = (dc - np.sqrt(np.where(hit, disc, 0.0))) / dd
                nearer = hit & (s < z)
                z = np.where(nearer, s, z)
                grazing = np.where(nearer, disc < 0.15 * dd * r2, grazing)  # the outer rim of the disc
            hit = np.isfinite(z)
            sigma = spec.depth_noise_mm_at_500 * (np.where(hit, z, WALL_MM) / 500.0) ** 2
            zz = z + rng.normal(0.0, 1.0, z.shape) * sigma
            lost = (grazing & (rng.random(z.shape) < 0.5)) | (rng.random(z.shape) < spec.hole_fraction)
            if rng.random() < spec.occlusion_probability:  # part of the sphere hidden: a random chord
                ang = rng.uniform(0, 2 * np.pi)
                k = int(np.argmin(np.abs(np.arange(len(cz)) - len(cz) // 2)))
                uc, vc = u[k], v[k]
                off = rng.uniform(0.2, 0.7) * intr.fx * spec.sphere_radius_mm / cz[k, 2]
                lost |= ((uu - uc) * np.cos(ang) + (vv - vc) * np.sin(ang)) > off
            roi = img[v0:v1, u0:u1]
            roi[hit] = np.where(lost[hit], 0.0, zz[hit])
    out = np.rint(np.clip(img, 0, 8000.0) / scale_mm)
    return out.astype(np.uint16)


def generate_waving(spec: WavingSpec = WavingSpec()) -> WavingSession:
    """Timing, motion and measurements of a waving session (frames are rendered lazily by ``frames()``)."""
    rng = np.random.default_rng([spec.seed, 11])
    path = _Path(spec, rng)
    r_cam, t_cam = camera_pose()
    floor = spec.camera_floor_ns + spec.injected_latency_ns
    sim = simulate(SimConfig(duration_s=spec.duration_s, seed=spec.seed, units=1, sensors_per_unit=1,
                             start_cycle=(0,), tracker_floor_ns=(spec.tracker_floor_ns,), camera_fps=spec.fps,
                             camera_floor_ns=floor, camera_wrap_ns=None))  # fmt: skip
    t0 = sim.config.t0_ns
    us = sim.units[0]
    clock = CycleClock([0], period_ns=sim.config.period_ns, latency_ns={0: spec.tracker_floor_ns})
    rec_cap = np.array([clock.observe(0, int(c), int(h)) for c, h in zip(us.counter, us.host_ns, strict=True)],
                       dtype=np.int64)  # fmt: skip
    centre_cam = path((us.true_ns - t0) * 1e-9)
    rec_mm = (centre_cam - t_cam) @ r_cam + rng.normal(0.0, spec.position_noise_mm, centre_cam.shape)
    cam = sim.camera
    f_true = cam.true_ns.astype(np.int64)
    n = len(f_true)
    lat_cfg_ns = int(round(spec.config_camera_latency_us * 1000))
    if spec.camera_timing == "v4l2_soe":
        k = np.floor((f_true - t0) * 1e-9 / spec.exposure_change_s).astype(np.int64)
        exposure_us = np.asarray(spec.exposures_us, dtype=np.float64)[k % len(spec.exposures_us)]
        stamp = f_true - np.rint(exposure_us * 500.0).astype(np.int64) + spec.injected_latency_ns
        stamp = stamp + np.rint(rng.normal(0.0, 20_000.0, n)).astype(np.int64)
        host = np.maximum(stamp + 4_000_000, cam.host_ns)  # arrives after its stamp
        cclock = CameraClock(TimestampDomain.V4L2_MONOTONIC, latency_ns=lat_cfg_ns)
        f_cap = np.array([cclock.observe(int(s), int(h)) + mid_exposure_shift_ns({"timestamp_source": "soe",
                          "exposure_us": float(e)}) for s, h, e in zip(stamp, host, exposure_us, strict=True)],
                         dtype=np.int64)  # fmt: skip
        device = stamp
    else:
        exposure_us = np.full(n, spec.fixed_exposure_us)
        host = cam.host_ns
        device = cam.device_time_ns
        cclock = CameraClock(TimestampDomain.HARDWARE, latency_ns=lat_cfg_ns)
        f_cap = np.array([cclock.observe(int(d), int(h)) for d, h in zip(device, host, strict=True)], dtype=np.int64)
    return WavingSession(spec=spec, r_cam=r_cam, t_cam_mm=t_cam, record_true_ns=us.true_ns, record_cap_ns=rec_cap,
                         record_host_ns=us.host_ns, record_counter=us.counter, record_mm=rec_mm, frame_true_ns=f_true,
                         frame_cap_ns=f_cap, frame_device_ns=np.asarray(device, dtype=np.int64),
                         frame_host_ns=np.asarray(host, dtype=np.int64), frame_exposure_us=exposure_us, path=path,
                         t0_ns=int(t0))  # fmt: skip


def session_waving_data(session: WavingSession) -> WavingData:
    """The latency estimator's input straight from a session (what ``read_waving_data`` reads from its file:
    the same blobs, ``latency.probe_blob``, without the MCAP round trip, which is lossless)."""
    uv = np.full((len(session.frame_cap_ns), 2), np.nan)
    depth = np.full(len(session.frame_cap_ns), np.nan)
    for i, (frame, _cap) in enumerate(session.frames()):
        b = probe_blob(frame.depth, frame.depth_scale_m)
        if not isinstance(b, str):
            uv[i], depth[i] = b[:2], b[2]
    return WavingData(session.record_cap_ns, session.record_mm, session.frame_cap_ns, uv, depth)


def write_waving_recording(session: WavingSession, path: Path) -> Path:
    """Write the session as a recording (tracker samples, depth frames, intrinsics) with the probe as S2."""
    from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig

    spec = session.spec
    intr = spec.intrinsics
    config = {f"tracker.sensors.S{i + 1}.{k}": str(v) for i in range(6)
              for k, v in (("unit", 0 if i < 4 else 1), ("port", i % 4))}  # fmt: skip
    config["camera.latency_us"] = str(spec.config_camera_latency_us)
    config["tracker.latency_us"] = str(spec.tracker_floor_ns / 1000.0)
    info = SessionInfo(1_700_000_000_000_000_000, subject="calib", session=f"waving-{spec.seed}", mode="calibration",
                       software_version="sim.waving", devices={"camera.model": "synthetic SR300"}, config=config)  # fmt: skip
    w = RecordingWriter(WriterConfig(Path(path), min_free_bytes=0), info)
    w.start()
    try:
        w.put_calibration(int(session.frame_cap_ns[0]) - 1, intr.width, intr.height,
                          [intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1], d=list(intr.distortion))  # fmt: skip
        hosts = session.record_host_ns
        r = 0
        for frame, cap in session.frames():
            batch: list[TrackerRecord] = []
            caps: list[int] = []
            while r < len(hosts) and hosts[r] <= frame.host_ns:
                batch.append(TrackerRecord(unit=PROBE_UNIT, port=PROBE_PORT, counter=int(session.record_counter[r]),
                                           host_ns=int(hosts[r]), position_mm=tuple(float(x) for x in session.record_mm[r]),
                                           quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), flags=SensorFlags.NONE, quality=5))  # fmt: skip
                caps.append(int(session.record_cap_ns[r]))
                r += 1
            if batch:
                w.put_tracker_records(batch, caps)
            w.put_depth(frame, cap)
        if r < len(hosts):
            rest = range(r, len(hosts))
            w.put_tracker_records([TrackerRecord(unit=PROBE_UNIT, port=PROBE_PORT, counter=int(session.record_counter[i]),
                                                 host_ns=int(hosts[i]), position_mm=tuple(float(x) for x in session.record_mm[i]),
                                                 quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), flags=SensorFlags.NONE, quality=5)
                                   for i in rest], [int(session.record_cap_ns[i]) for i in rest])  # fmt: skip
    finally:
        w.close()
    return Path(path)
