"""The measured latency in the calibration file, applied to every frame (processor, replay), and the CLI.

Truths: the demo session generator's true exposure instants (a camera with 12 ms more latency than the
configuration knows) and the waving generator's injected latency.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bighand_capture.calibration.file import Calibration, CalibrationFileError, TimingCalibration
from bighand_capture.calibration.intrinsics import Intrinsics
from bighand_capture.cli.main import main
from bighand_capture.recording import schemas as S
from bighand_capture.recording.reader import RecordingReader
from bighand_capture.sim.demo_fixture import demo_calibration
from bighand_capture.sim.demo_session import SENSOR_PORTS, DemoSpec, generate
from bighand_capture.service.processing import FrameProcessor, FrameResult, ProcessorSettings
from bighand_capture.sim.waving import WavingSpec, generate_waving, write_waving_recording
from drivers.depth.frame import DepthFrame, TimestampDomain

REPO = Path(__file__).resolve().parents[2]
INJECTED_NS = 12_000_000
SPEC = DemoSpec(duration_s=1.5, seed=5, injected_latency_ns=INJECTED_NS)
PORTS = {f"S{i + 1}": p for i, p in enumerate(SENSOR_PORTS)}


def test_calibration_file_timing_round_trip_and_old_files(tmp_path: Path) -> None:
    base = Calibration.load(REPO / "fixtures/demo/calibration.toml")
    assert base.timing is None and "no [timing]" in base.timing_note
    assert base.camera_latency_ns(1200.0) == 0  # an older file reads as no latency, with the note
    t = TimingCalibration(camera_latency_us=21000.5, tracker_latency_us=1200.0, ci95_us=(20900.0, 21100.0),
                          offset_us=12000.5, recorded_camera_latency_us=9000.0, sensor="S2 (unit 0, port 1)")
    cal = replace(base, timing=t)
    cal.save(tmp_path / "c.toml")
    back = Calibration.load(tmp_path / "c.toml")
    assert back.timing == t and back.timing_note == ""
    # only the difference of the two latencies is observable: another tracker latency moves the camera's
    assert back.camera_latency_ns(1200.0) == 21_000_500
    assert back.camera_latency_ns(1500.0) == 21_300_500
    text = (tmp_path / "c.toml").read_text()
    (tmp_path / "bad.toml").write_text(text.replace("camera_latency_us = 21000.5", "camera_latency_us = \"21 ms\""))
    with pytest.raises(CalibrationFileError, match=r"timing.camera_latency_us: expected a number"):
        Calibration.load(tmp_path / "bad.toml")
    (tmp_path / "bad2.toml").write_text(text.replace("offset_us =", "offset_ms ="))
    with pytest.raises(CalibrationFileError, match=r"timing.offset_ms: unknown key"):
        Calibration.load(tmp_path / "bad2.toml")


def _frame_errors_ns(camera_latency_ns: int | None, timing: TimingCalibration | None) -> np.ndarray:
    """frame capture time - true exposure instant of every annotated frame of the demo session."""
    from tests.service.test_processing import feed, merged_items

    session = generate(SPEC)
    cal = replace(demo_calibration(session), timing=timing)
    proc = FrameProcessor(ProcessorSettings(sensor_ports=PORTS, tracker_latency_ns=SPEC.tracker_floor_ns[0],
                                            camera_latency_ns=camera_latency_ns), session.shape, cal)  # fmt: skip
    out = feed(proc, merged_items(session)) + proc.flush()
    true = dict(zip(session.frame_sequence.tolist(), session.frame_true_ns.tolist(), strict=True))
    res = [r for r in out if isinstance(r, FrameResult)]
    assert len(res) > 50
    return np.array([r.annotation.frame_capture_ns - true[r.annotation.depth_sequence] for r in res])


def test_the_processor_applies_the_calibration_latency_and_the_config_overrides_it() -> None:
    floor = SPEC.camera_floor_ns
    timing = TimingCalibration(camera_latency_us=(floor + INJECTED_NS) / 1000.0,
                               tracker_latency_us=SPEC.tracker_floor_ns[0] / 1000.0)  # fmt: skip
    uncalibrated = _frame_errors_ns(floor, None)  # the config knows only the floor
    assert abs(np.median(uncalibrated) - INJECTED_NS) < 200_000
    calibrated = _frame_errors_ns(None, timing)  # unset in the config: the calibration's
    assert np.abs(np.median(calibrated)) < 200_000
    overridden = _frame_errors_ns(floor, timing)  # set in the config: an explicit override wins
    np.testing.assert_array_equal(overridden, uncalibrated)
    none = _frame_errors_ns(None, None)  # neither: 0 latency (an older calibration file)
    assert abs(np.median(none) - (INJECTED_NS + floor)) < 200_000


def test_frame_times_are_moved_to_mid_exposure() -> None:
    """V4L2 start-of-exposure stamps with the exposure time in the metadata: capture = stamp + exposure/2."""
    cal = Calibration.load(REPO / "fixtures/demo/calibration.toml")
    proc = FrameProcessor(ProcessorSettings(sensor_ports=PORTS, camera_latency_ns=1_000_000), generate(
        DemoSpec(duration_s=0.2)).shape, cal)  # fmt: skip
    stamps = [5_000_000_000 + k * 16_666_667 for k in range(4)]
    exposures = [3000.0, 3000.0, 15000.0, None]
    for k, (ts, e) in enumerate(zip(stamps, exposures, strict=True)):
        md = {"timestamp_source": "soe", **({"exposure_us": e} if e is not None else {})}
        proc.add_depth(DepthFrame(np.zeros((0, 0), np.uint16), 0.000125, 640, 480, "Z16 ", ts,
                                  TimestampDomain.V4L2_MONOTONIC, k, ts + 5_000_000, metadata=md))  # fmt: skip
    got = {r.annotation.depth_sequence: r.annotation.frame_capture_ns for r in proc.flush() if isinstance(r, FrameResult)}
    assert got == {0: stamps[0] - 1_000_000 + 1_500_000, 1: stamps[1] - 1_000_000 + 1_500_000,
                   2: stamps[2] - 1_000_000 + 7_500_000, 3: stamps[3] - 1_000_000}  # fmt: skip


def _annotation_times(path: Path) -> dict[int, int]:
    return {int(m.depth_sequence): int(m.frame_capture_ns)
            for _t, _l, m, _p in RecordingReader(path).iter_messages({S.TOPIC_ANNOTATION})}  # fmt: skip


def test_replay_with_a_calibration_re_annotates_with_its_latency(tmp_path: Path) -> None:
    demo = REPO / "fixtures/demo"
    cfg = tmp_path / "config.toml"
    text = (demo / "config.toml").read_text()
    cfg.write_text(re.sub(r"(?m)^(\[camera\][^\[]*?)^latency_us = .*\n", r"\1", text))
    assert "latency_us = 9000" in text and cfg.read_text().count("latency_us") == text.count("latency_us") - 1
    for name in ("session.mcap", "hand.toml", "calibration.toml"):
        (tmp_path / name).symlink_to(demo / name)
    cal = Calibration.load(demo / "calibration.toml")
    replace(cal, timing=TimingCalibration(camera_latency_us=9000.0 + 2500.0, tracker_latency_us=1200.0)).save(
        tmp_path / "cal-latency.toml")
    assert main(["replay", str(demo / "session.mcap"), "--out", str(tmp_path / "a.mcap"), "--config",
                 str(demo / "config.toml")]) == 0  # fmt: skip
    assert main(["replay", str(demo / "session.mcap"), "--out", str(tmp_path / "b.mcap"), "--config", str(cfg),
                 "--calibration", str(tmp_path / "cal-latency.toml")]) == 0  # fmt: skip
    a, b = _annotation_times(tmp_path / "a.mcap"), _annotation_times(tmp_path / "b.mcap")
    common = sorted(set(a) & set(b))
    assert len(common) > 200
    shift = np.array([a[k] - b[k] for k in common])
    assert np.all(np.abs(shift - 2_500_000) <= 1)  # every frame 2.5 ms earlier (rounding of the mapping: 1 ns)


INTR = Intrinsics(width=320, height=240, fx=237.5, fy=237.5, cx=158.0, cy=122.6, name="synthetic 320x240")


@pytest.fixture(scope="module")
def waving_mcap(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float, Path]:
    """A 12-s waving recording with 12.3 ms injected (320x240), its truth and an intrinsics file."""
    d = tmp_path_factory.mktemp("waving")
    s = generate_waving(WavingSpec(duration_s=12.0, seed=7, injected_latency_ns=12_300_000, intrinsics=INTR))
    path = write_waving_recording(s, d / "waving.mcap")
    INTR.save(d / "intrinsics.toml")
    return path, s.true_offset_ns, d / "intrinsics.toml"


def test_from_recording_succeeds_with_the_latency_estimated_first(waving_mcap: tuple[Path, float, Path],
                                                                   tmp_path: Path, capsys) -> None:  # fmt: skip
    path, truth_ns, intr = waving_mcap
    out = tmp_path / "cal.toml"
    args = ["calibrate", "--from-recording", str(path), "--sensor", "S2", "--intrinsics", str(intr), "-o", str(out),
            "--no-progress", "--bootstrap", "40"]  # fmt: skip
    # pairing at the recorded times: refused (as at 640x480), or at 320x240 a pose with 12 ms of motion in
    # its residuals
    rc = main([*args, "--no-latency", "--json"])
    printed = capsys.readouterr()
    if rc == 0:
        no_latency = json.loads(printed.out)
        assert Calibration.load(out).timing is None
    else:
        assert rc == 1 and "correspondences agree within 5 px" in printed.err, printed.err
    assert main([*args, "--json", "--force"]) == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out)
    if rc == 0:
        assert no_latency["rms_px"] > 2 * summary["rms_px"] and no_latency["n_inliers"] < summary["n_inliers"]
    cal = Calibration.load(out)
    assert cal.timing is not None and abs(cal.timing.camera_latency_us * 1000 - truth_ns) < 500_000
    assert cal.timing.ci95_us[0] < cal.timing.camera_latency_us < cal.timing.ci95_us[1]
    assert summary["rms_px"] < 2.0 and summary["latency"]["residual_after_px"] < summary["latency"]["residual_before_px"]
    assert cal.timing.recording == str(path) and len(cal.timing.recording_sha256) == 64
    assert "--bootstrap 40" in cal.provenance.command


def test_calibrate_latency_writes_the_timing_into_a_copy(waving_mcap: tuple[Path, float, Path], tmp_path: Path,
                                                          capsys) -> None:  # fmt: skip
    path, truth_ns, _ = waving_mcap
    base = tmp_path / "base.toml"
    shutil.copy(REPO / "fixtures/demo/calibration.toml", base)
    replace(Calibration.load(base), intrinsics=INTR).save(base)
    out = tmp_path / "with-latency.toml"
    rc = main(["calibrate", "latency", str(path), "--sensor", "S2", "--calibration", str(base), "-o", str(out),
               "--bootstrap", "40", "--no-progress"])  # fmt: skip
    printed = capsys.readouterr()
    assert rc == 0, printed.err
    assert "camera latency offset" in printed.out and "wrote" in printed.out
    new, old = Calibration.load(out), Calibration.load(base)
    np.testing.assert_array_equal(new.rotation, old.rotation)  # the extrinsics are kept
    assert new.timing is not None and abs(new.timing.offset_us * 1000 - truth_ns) < 500_000
    assert main(["calibrate", "latency", str(path), "--sensor", "S2", "-o", str(out)]) == 2  # -o needs --calibration
    assert "-o needs --calibration" in capsys.readouterr().err


def test_the_offset_is_added_to_the_latency_the_recording_was_mapped_with() -> None:
    """calibrate latency measures against the recorded frame times: the base is the recording's own latency."""
    from bighand_capture.calibration.from_recording import RecordingCollectionError, recorded_latencies_us
    from bighand_capture.recording.writer import SessionInfo

    cal = Calibration.load(REPO / "fixtures/demo/calibration.toml")
    timed = replace(cal, timing=TimingCalibration(camera_latency_us=20000.0, tracker_latency_us=1000.0))
    att = [("calibration.toml", "application/toml", timed.to_toml().encode())]
    explicit = SessionInfo(0, config={"camera.latency_us": "9000.0", "tracker.latency_us": "1200.0"}, attachments=att)
    assert recorded_latencies_us(explicit)[:2] == (9000.0, 1200.0)  # the config's override was applied
    unset = SessionInfo(0, config={"camera.latency_us": "None", "tracker.latency_us": "1200.0"}, attachments=att)
    cam, trk, source = recorded_latencies_us(unset)
    assert (cam, trk) == (20200.0, 1200.0) and "[timing]" in source  # the calibration's, at the tracker's 1200 us
    old = SessionInfo(0, config={"tracker.latency_us": "1200.0"},
                      attachments=[("calibration.toml", "application/toml", cal.to_toml().encode())])
    assert recorded_latencies_us(old)[0] == 0.0
    with pytest.raises(RecordingCollectionError, match=r"config.camera.latency_us = 'fast' is not a number"):
        recorded_latencies_us(SessionInfo(0, config={"camera.latency_us": "fast"}))
