"""`bighand-capture calibrate --from-recording`: end to end on small synthetic MCAP recordings.

A probe sensor (S2) moves through the camera's view on a smooth path; the depth images show a small
sphere at its position under a known tracker -> camera pose in front of a wall at 1 m; the tracker
samples (720 Hz, another sensor too) carry the probe's tracker-frame position. The command must pair,
collect, solve and write a calibration that recovers the pose, and refuse a recording where the probe
never appears. Seeded and small (48 frames of 320x240).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bighand_capture.calibration.correspondences import read_correspondences
from bighand_capture.calibration.file import Calibration
from bighand_capture.calibration.from_recording import (
    ProbeSensor,
    RecordingCollectionError,
    collect_from_recording,
    resolve_sensor,
)
from bighand_capture.calibration.intrinsics import Intrinsics
from bighand_capture.cli.main import main
from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig
from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain
from drivers.trakstar.types import SensorFlags, TrackerRecord

OFFSET_NS = 1_700_000_000_000_000_000
T0 = 5_000_000_000
FRAME_NS = 33_333_333  # 30 fps
RECORD_NS = 1_388_889  # 720 Hz
N_FRAMES = 48
SCALE_M = 0.000125  # SR300 depth units
WALL_MM = 1000.0
PROBE_RADIUS_MM = 6.0
INTR = Intrinsics(width=320, height=240, fx=260.0, fy=262.0, cx=161.3, cy=118.7, name="synthetic 320x240")
R_TRUE = Rotation.from_rotvec([0.4, -0.6, 2.1]).as_matrix()  # tracker -> camera
T_TRUE_MM = np.array([45.0, -70.0, 380.0])
SENSORS = {f"S{i + 1}": (i // 4, i % 4) for i in range(6)}  # S2 = unit 0 port 1, S6 = unit 1 port 1
GAP_FRAME = 10  # the tracker drops the records around this frame: no record within 0.7 ms
HIDDEN_FRAMES = (20, 21)  # the probe is not rendered: the nearest blob is the wall


def probe_camera_mm(t_ns: np.ndarray) -> np.ndarray:
    """The probe's path in the camera frame (mm): a Lissajous over the image at 350..650 mm."""
    s = (np.asarray(t_ns, dtype=np.float64) - T0) / (FRAME_NS * (N_FRAMES - 1))
    u = INTR.cx + 115.0 * np.sin(2 * np.pi * 1.5 * s + 0.3)
    v = INTR.cy + 85.0 * np.sin(2 * np.pi * 2.0 * s)
    z = 500.0 + 150.0 * np.sin(2 * np.pi * 1.0 * s + 1.0)
    return np.stack([(u - INTR.cx) / INTR.fx * z, (v - INTR.cy) / INTR.fy * z, z], axis=-1)


def render_depth(center_cam_mm: np.ndarray | None) -> np.ndarray:
    """Depth image (SR300 units) of a wall at 1 m and, optionally, a sphere (the probe) in front of it."""
    vv, uu = np.mgrid[0 : INTR.height, 0 : INTR.width].astype(np.float64)
    z = np.full(uu.shape, WALL_MM)
    if center_cam_mm is not None:
        d = np.stack([(uu - INTR.cx) / INTR.fx, (vv - INTR.cy) / INTR.fy, np.ones_like(uu)], axis=-1)
        c = np.asarray(center_cam_mm)
        dd = np.einsum("ijk,ijk->ij", d, d)
        dc = d @ c
        disc = dc**2 - dd * (c @ c - PROBE_RADIUS_MM**2)
        hit = disc >= 0
        s = (dc - np.sqrt(np.where(hit, disc, 0.0))) / dd  # nearer intersection; ray z component is 1
        z = np.where(hit & (s < z), s, z)
    return np.rint(z / (SCALE_M * 1000.0)).astype(np.uint16)


def write_calibration_recording(path: Path, *, probe_visible: bool = True, with_depth: bool = True,
                                probe_flags: SensorFlags = SensorFlags.NONE, seed: int = 0) -> None:  # fmt: skip
    rng = np.random.default_rng(seed)
    config = {f"tracker.sensors.{n}.{k}": str(v) for n, (u, p) in SENSORS.items() for k, v in (("unit", u), ("port", p))}
    session = SessionInfo(OFFSET_NS, subject="calib", session="probe", mode="calibration", software_version="test",
                          devices={"camera.model": "synthetic"}, config=config)  # fmt: skip
    w = RecordingWriter(WriterConfig(path, min_free_bytes=0), session)
    w.start()
    try:
        w.put_calibration(T0, INTR.width, INTR.height, [INTR.fx, 0, INTR.cx, 0, INTR.fy, INTR.cy, 0, 0, 1], d=[0.0] * 5)
        rec_t = np.arange(T0 - 20_000_000, T0 + N_FRAMES * FRAME_NS, RECORD_NS, dtype=np.int64)
        rec_t += 137_000  # records not aligned with frames (gaps spread over +-0.69 ms)
        gap_centre = T0 + GAP_FRAME * FRAME_NS
        rec_t = rec_t[np.abs(rec_t - gap_centre) > 3_000_000]
        cam = probe_camera_mm(rec_t)
        tracker = (cam - T_TRUE_MM) @ R_TRUE + rng.normal(0.0, 0.3, cam.shape)  # R^T (X_cam - t), 0.3 mm noise
        static = np.array([80.0, 20.0, -150.0])  # S6 somewhere else (must not be taken for the probe)
        k_rec = 0
        for k in range(N_FRAMES):
            t_frame = T0 + k * FRAME_NS
            recs, caps = [], []
            while k_rec < len(rec_t) and rec_t[k_rec] <= t_frame + FRAME_NS // 2:
                for name, pos in (("S2", tracker[k_rec]), ("S6", static)):
                    unit, port = SENSORS[name]
                    recs.append(TrackerRecord(unit=unit, port=port, counter=k_rec, host_ns=int(rec_t[k_rec]) + 2_000_000,
                                              position_mm=tuple(float(x) for x in pos),
                                              quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
                                              flags=probe_flags if name == "S2" else SensorFlags.NONE,
                                              quality=5))  # fmt: skip
                    caps.append(int(rec_t[k_rec]))
                k_rec += 1
            w.put_tracker_records(recs, caps)
            if not with_depth:
                continue
            visible = probe_visible and k not in HIDDEN_FRAMES
            depth = render_depth(probe_camera_mm(np.array([t_frame]))[0] if visible else None)
            frame = DepthFrame(depth=depth, depth_scale_m=SCALE_M, width=INTR.width, height=INTR.height,
                               pixel_format="Z16 ", device_time_ns=k * FRAME_NS, domain=TimestampDomain.V4L2_MONOTONIC,
                               sequence=1000 + k, host_ns=t_frame + 3_000_000, flags=FrameFlags.NONE,
                               dropped_before=0, metadata={})  # fmt: skip
            w.put_depth(frame, t_frame)
    finally:
        w.close()


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("calib-rec")
    out = {"good": d / "good.mcap", "hidden": d / "hidden.mcap", "nodepth": d / "nodepth.mcap"}
    write_calibration_recording(out["good"])
    write_calibration_recording(out["hidden"], probe_visible=False)
    write_calibration_recording(out["nodepth"], with_depth=False)
    intr = d / "intrinsics.toml"
    INTR.save(intr)
    out["intrinsics"] = intr
    return out


def test_recovers_the_pose_and_writes_provenance(recordings: dict[str, Path], tmp_path: Path, capsys) -> None:
    out = tmp_path / "calibration.toml"
    csv = tmp_path / "points.csv"
    rc = main(["calibrate", "--from-recording", str(recordings["good"]), "--sensor", "S2", "--intrinsics",
               str(recordings["intrinsics"]), "-o", str(out), "--save-correspondences", str(csv), "--json",
               "--no-progress", "--no-latency"])  # fmt: skip
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "warning" not in captured.err  # the recorded /camera/calibration matches the intrinsics given
    summary = json.loads(captured.out)
    cal = Calibration.load(out)
    rot_err_deg = np.degrees(Rotation.from_matrix(cal.rotation @ R_TRUE.T).magnitude())
    assert rot_err_deg < 1.0
    assert np.linalg.norm(cal.translation_mm - T_TRUE_MM) < 5.0
    # every frame is accounted for: used + rejected by reason
    n_used = N_FRAMES - 1 - len(HIDDEN_FRAMES)
    assert summary["recording"]["frames_total"] == N_FRAMES
    assert summary["recording"]["frames_used"] == n_used
    assert summary["recording"]["rejected"] == {"sync: no_record_within_bound": 1,
                                                "nearest blob touches the image border": len(HIDDEN_FRAMES)}  # fmt: skip
    prov = cal.provenance
    assert prov.recording == str(recordings["good"]) and len(prov.recording_sha256) == 64
    assert prov.sensor == "S2 (unit 0, port 1)"
    assert (prov.frames_total, prov.frames_used) == (str(N_FRAMES), str(n_used))
    assert "sync: no_record_within_bound: 1" in prov.frames_rejected
    assert "--from-recording" in prov.command and prov.correspondences == str(csv)
    saved = read_correspondences(csv)
    assert len(saved) == n_used and saved.labels[0] == "frame 1000 S2"


def test_explicit_port_gives_the_same_correspondences(recordings: dict[str, Path]) -> None:
    a = collect_from_recording(recordings["good"], "S2")
    b = collect_from_recording(recordings["good"], "0:1")
    np.testing.assert_array_equal(a.correspondences.object_points_mm, b.correspondences.object_points_mm)
    np.testing.assert_array_equal(a.correspondences.image_points_px, b.correspondences.image_points_px)
    # without the border check the hidden frames' wall centroid would be taken as the probe
    assert a.frames_used == N_FRAMES - 1
    # each point is the probe's position at its frame's capture time (nearest record within 0.7 ms; pairing
    # by arrival time instead, 2 ms later, would be off by up to ~3.5 mm)
    seq = np.array([int(label.split()[1]) for label in a.correspondences.labels]) - 1000
    truth = (probe_camera_mm(T0 + seq * FRAME_NS) - T_TRUE_MM) @ R_TRUE
    err_mm = np.linalg.norm(a.correspondences.object_points_mm - truth, axis=1)
    assert np.median(err_mm) < 1.0 and err_mm.max() < 2.0
    assert GAP_FRAME not in seq.tolist()


def test_unhealthy_probe_records_are_not_paired(tmp_path: Path) -> None:
    """Saturated probe records: every frame is rejected by the synchroniser as sensor_unhealthy."""
    path = tmp_path / "sat.mcap"
    write_calibration_recording(path, probe_flags=SensorFlags.SATURATED)
    c = collect_from_recording(path, "S2")
    assert c.frames_used == 0
    assert c.rejected["sync: sensor_unhealthy"] == N_FRAMES - 1


def test_refuses_a_recording_where_the_probe_never_appears(recordings: dict[str, Path], tmp_path: Path,
                                                           capsys) -> None:  # fmt: skip
    out = tmp_path / "calibration.toml"
    rc = main(["calibrate", "--from-recording", str(recordings["hidden"]), "--sensor", "S2", "--intrinsics",
               str(recordings["intrinsics"]), "-o", str(out), "--no-progress", "--no-latency"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1 and not out.exists()
    assert f"0 of {N_FRAMES} depth frames" in err
    assert f"nearest blob touches the image border: {N_FRAMES - 1}" in err
    assert "sync: no_record_within_bound: 1" in err


@pytest.mark.parametrize(
    ("recording", "sensor", "code", "message"),
    [("good", "1:3", 1, "no tracker samples"),  # a port with nothing plugged in
     ("good", "S7", 2, "--sensor"),
     ("nodepth", "S2", 1, "no depth channel")],
)  # fmt: skip
def test_clear_errors(recordings: dict[str, Path], tmp_path: Path, capsys, recording: str, sensor: str, code: int,
                      message: str) -> None:  # fmt: skip
    out = tmp_path / "calibration.toml"
    rc = main(["calibrate", "--from-recording", str(recordings[recording]), "--sensor", sensor, "--intrinsics",
               str(recordings["intrinsics"]), "-o", str(out), "--no-progress"])  # fmt: skip
    assert rc == code
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_intrinsics_of_another_resolution_are_refused(recordings: dict[str, Path], tmp_path: Path, capsys) -> None:
    """640x480 intrinsics on 320x240 frames: every paired frame is refused, and the mismatch is said."""
    rc = main(["calibrate", "--from-recording", str(recordings["good"]), "--sensor", "S2", "--intrinsics", "sr300",
               "-o", str(tmp_path / "c.toml"), "--no-progress", "--no-latency"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1
    assert "warning: the recording's /camera/calibration (320x240" in err
    assert f"depth frame 320x240, intrinsics 640x480: {N_FRAMES - 1}" in err


def test_latency_first_refuses_a_recording_too_short_to_tell(recordings: dict[str, Path], tmp_path: Path,
                                                              capsys) -> None:  # fmt: skip
    """By default --from-recording estimates the latency first; 1.6 s of frames cannot tell it: refused, said why."""
    out = tmp_path / "calibration.toml"
    rc = main(["calibrate", "--from-recording", str(recordings["good"]), "--sensor", "S2", "--intrinsics",
               str(recordings["intrinsics"]), "-o", str(out), "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1 and not out.exists()
    assert "latency calibration refused for S2 (unit 0, port 1)" in err and "blob speed samples" in err
    assert "--no-latency" in err


def test_usage_errors(recordings: dict[str, Path], tmp_path: Path, capsys) -> None:
    base = ["calibrate", "--intrinsics", str(recordings["intrinsics"]), "-o", str(tmp_path / "c.toml")]
    assert main([*base, "--from-recording", str(recordings["good"])]) == 2
    assert "needs --sensor" in capsys.readouterr().err
    assert main([*base, "--from-recording", str(tmp_path / "missing.mcap"), "--sensor", "S2"]) == 2  # a missing input: bad usage, as every command
    assert "does not exist" in capsys.readouterr().err


def test_resolve_sensor() -> None:
    config = {"tracker.sensors.S2.unit": "1", "tracker.sensors.S2.port": "3"}
    assert resolve_sensor("s2", config) == ProbeSensor("S2", 1, 3)
    assert resolve_sensor("0:2", {}) == ProbeSensor("0:2", 0, 2)
    with pytest.raises(RecordingCollectionError, match=r"S3: the recording's configuration does not map it.*mapped: S2"):
        resolve_sensor("S3", config)
    with pytest.raises(RecordingCollectionError, match="port 0..3"):
        resolve_sensor("0:4", {})
