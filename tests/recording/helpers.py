"""Synthetic session data for the recording tests (seeded, small)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bighand_capture.recording.annotation import FrameAnnotation
from bighand_capture.recording.writer import (
    RecordingWriter,
    SessionInfo,
    Transform,
    WriterConfig,
)
from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain
from drivers.trakstar.types import SensorFlags, TrackerRecord

OFFSET_NS = 1_700_000_000_000_000_000
T0 = 5_000_000_000
FRAME_NS = 16_666_667
W, H = 64, 48


def depth_image(rng: np.random.Generator, k: int) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    img = (4000 + 20 * xx + 10 * yy + 50 * k + rng.integers(-2, 3, (H, W))).astype(
        np.uint16
    )
    img[rng.random((H, W)) < 0.1] = 0
    return img


def make_frame(rng: np.random.Generator, k: int) -> DepthFrame:
    return DepthFrame(
        depth=depth_image(rng, k),
        depth_scale_m=0.000125,
        width=W,
        height=H,
        pixel_format="Z16 ",
        device_time_ns=None if k == 1 else 1_000_000 + k * FRAME_NS,
        domain=TimestampDomain.V4L2_MONOTONIC,
        sequence=100 + k,
        host_ns=T0 + k * FRAME_NS + 3_000_000,
        flags=FrameFlags.DROPPED_BEFORE if k == 2 else FrameFlags.NONE,
        dropped_before=1 if k == 2 else 0,
        metadata={"exposure_us": 500} if k == 0 else {},
    )


TIMING_LOCKED_FROM_FRAME = 6  # the first frames are annotated while the clocks still warm up


def make_annotation(
    rng: np.random.Generator, frame: DepthFrame, k: int
) -> FrameAnnotation:
    if k % 5 == 4:
        return FrameAnnotation(
            frame.sequence,
            frame.host_ns,
            "rejected",
            "tracker_gap",
            sensor_gap_ns=rng.integers(-2_000_000, 2_000_000, 6),
            timing_locked=k >= TIMING_LOCKED_FROM_FRAME,
        )
    valid = np.ones(21, bool)
    valid[7] = k % 3 != 0
    return FrameAnnotation(
        depth_sequence=frame.sequence,
        frame_capture_ns=frame.host_ns,
        sync_class="paired",
        sensor_gap_ns=rng.integers(-600_000, 600_000, 6),
        joints_camera_mm=rng.normal(0, 50, (21, 3)) + [0, 0, 500],
        uv_px=rng.uniform(0, 64, (21, 2)),
        angles_deg=rng.normal(0, 20, 31),
        joint_valid=valid,
        joint_reason=tuple("" if v else "pip_degenerate" for v in valid),
        residuals_mm=rng.random(6),
        timing_locked=k >= TIMING_LOCKED_FROM_FRAME,
    )


def make_records(k: int) -> list[TrackerRecord]:
    out = []
    for j in range(12):  # 12 records per frame ~ 6 sensors x 720 Hz / 60 fps
        port = j % 6
        out.append(
            TrackerRecord(
                unit=port // 4,
                port=port % 4,
                counter=k * 2 + j // 6,
                host_ns=T0 + k * FRAME_NS + j * 1_388_889,
                position_mm=None
                if (k == 3 and port == 2)
                else (float(k), float(j), 100.0 + port),
                quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
                flags=SensorFlags.SATURATED if j == 5 else SensorFlags.NONE,
                quality=None if j == 0 else 7,
            )
        )
    return out


def write_session(
    path: Path,
    n_frames: int = 20,
    seed: int = 0,
    *,
    subject: str = "s01",
    session_name: str = "t",
    **config,
) -> tuple[RecordingWriter, dict]:
    """Write a synthetic session; returns the writer (closed) and what was put, for comparison."""
    rng = np.random.default_rng(seed)
    session = SessionInfo(
        OFFSET_NS,
        subject=subject,
        session=session_name,
        mode="random",
        software_version="0.1.0",
        devices={"camera.model": "SR300"},
        config={"sync.mode": "nearest"},
        attachments=[("hand.json", "application/json", b'{"shape": 1}')],
    )
    w = RecordingWriter(WriterConfig(path, **config), session)
    w.start()
    put = {"frames": [], "annotations": [], "records": [], "raw": [], "commands": []}
    w.put_calibration(
        T0, W, H, [50.0, 0, 32, 0, 50.0, 24, 0, 0, 1], d=[0.1, 0, 0, 0, 0]
    )
    w.put_transforms(
        T0,
        [Transform("camera_depth", "transmitter", (10.0, 0, 500.0), (1.0, 0, 0, 0))],
        latched=True,
    )
    cmd = bytes([0x40])
    w.put_tracker_command(0, cmd, T0 - 1000, "STREAM")
    put["commands"].append((0, cmd, T0 - 1000))
    w.put_marker(T0, "start", "go")
    for k in range(n_frames):
        recs = make_records(k)
        for unit in (0, 1):
            raw = bytes(rng.integers(0, 256, 14 + k % 3, dtype=np.uint8))
            t = T0 + k * FRAME_NS + unit * 1000
            w.put_tracker_raw(unit, raw, t, "usb")
            put["raw"].append((unit, raw, t))
        w.put_tracker_records(recs, [r.host_ns - 500_000 for r in recs])
        put["records"].extend(recs)
        frame = make_frame(rng, k)
        w.put_depth(frame, frame.host_ns)
        put["frames"].append(frame)
        ann = make_annotation(rng, frame, k)
        w.put_annotation(ann)
        put["annotations"].append(ann)
        if k % 10 == 0:
            w.put_status(frame.host_ns, "recording", {"fps": 60.0, "k": k})
            w.put_log(frame.host_ns, "INFO", "test", f"frame {k}")
    w.put_marker(T0 + n_frames * FRAME_NS, "stop", "")
    w.close()
    return w, put
