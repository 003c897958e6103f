"""Latency calibration (calibration/latency.py) against sessions with a known injected latency (sim/waving.py).

The truth is the generator's: frame capture time minus the true mid-exposure instant, less the tracker
clock's own error. The sessions are small (320x240, 12 s) and seeded; the bootstrap is shortened.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bighand_capture.calibration.exposure import mid_exposure_shift_ns
from bighand_capture.calibration.intrinsics import Intrinsics
from bighand_capture.calibration.latency import LatencyRefused, WavingData, estimate_latency, stage_a
from bighand_capture.calibration.pnp import project_points
from bighand_capture.sim.waving import WavingSession, WavingSpec, camera_pose, generate_waving, session_waving_data

INTR = Intrinsics(width=320, height=240, fx=237.5, fy=237.5, cx=158.0, cy=122.6, name="synthetic 320x240")
SPEC = WavingSpec(duration_s=12.0, intrinsics=INTR)


def waving_data(session: WavingSession) -> WavingData:
    """The estimator's input from a generated session (blobs found as the CLI finds them)."""
    return session_waving_data(session)


@pytest.fixture(scope="module")
def session12() -> tuple[WavingSession, WavingData]:
    s = generate_waving(replace(SPEC, seed=4))
    return s, waving_data(s)


def test_recovers_12ms_with_an_interval_covering_the_truth(session12: tuple[WavingSession, WavingData]) -> None:
    s, data = session12
    assert abs(s.true_offset_ns - 12e6) < 0.1e6  # the generator injects what it says
    r = estimate_latency(data, INTR, n_bootstrap=60)
    assert abs(r.offset_ns - s.true_offset_ns) < 400_000
    assert r.ci95_ns[0] <= s.true_offset_ns <= r.ci95_ns[1]
    assert r.ci95_ns[1] - r.ci95_ns[0] < 2e6
    assert abs(r.stage_a.offset_ns - s.true_offset_ns) < 5e6  # stage A alone (no extrinsics): a prior, few ms
    assert r.residual_after_px < r.residual_before_px  # the offset explains what the pose alone cannot
    rot_err = np.degrees(np.arccos(np.clip((np.trace(r.rotation @ s.r_cam.T) - 1) / 2, -1, 1)))
    assert rot_err < 1.0 and np.linalg.norm(r.translation_mm - s.t_cam_mm) < 15.0


def test_a_negative_latency_is_found_too() -> None:
    s = generate_waving(replace(SPEC, seed=2, injected_latency_ns=-7_000_000))
    r = estimate_latency(waving_data(s), INTR, n_bootstrap=40)
    assert abs(r.offset_ns - s.true_offset_ns) < 400_000


def test_without_the_mid_exposure_shift_the_exposure_changes_show(session12: tuple[WavingSession, WavingData]) -> None:
    """Frame times left at the start of exposure: the offset moves with the exposure (3-15 ms), the estimate
    is off by about half the mean exposure; with the shift it is not (the previous test)."""
    s, data = session12
    raw = data.frame_t_ns - np.rint(s.frame_exposure_us * 500.0).astype(np.int64)
    r = stage_a(WavingData(data.probe_t_ns, data.probe_mm, raw, data.blob_uv_px, data.blob_depth_mm), INTR)
    assert abs(r.offset_ns - (s.true_offset_ns - 500.0 * s.frame_exposure_us.mean())) < 1.5e6
    assert abs(r.offset_ns - s.true_offset_ns) > 2e6


def _projected(path_cam_mm, t_ns: np.ndarray, frame_ns: np.ndarray, offset_ns: int) -> WavingData:
    """WavingData without rendering: the blob is the projection of the path at frame time - offset."""
    r, t = camera_pose()
    tracker = (path_cam_mm(t_ns) - t) @ r
    cam = path_cam_mm(frame_ns - offset_ns)
    return WavingData(t_ns, tracker, frame_ns, project_points(cam, INTR), cam[:, 2])


T_REC = np.arange(0, 12_000_000_000, 1_388_889, dtype=np.int64)
T_FRAME = np.arange(50_000_000, 11_900_000_000, 16_666_667, dtype=np.int64)


def test_refuses_too_little_motion() -> None:
    def still(t_ns: np.ndarray) -> np.ndarray:  # a hand holding the probe nearly still: 2 mm of tremor
        s = t_ns * 1e-9
        return np.stack([2.0 * np.sin(7 * s), 1.0 * np.sin(5 * s + 1), 560 + 0 * s], axis=1)

    with pytest.raises(LatencyRefused, match="too little motion"):
        stage_a(_projected(still, T_REC, T_FRAME, 5_000_000), INTR)


def test_refuses_two_peaks_of_periodic_waving() -> None:
    """A steady 6 Hz back-and-forth: the speed repeats every 83 ms, within the +-100 ms search range."""

    def periodic(t_ns: np.ndarray) -> np.ndarray:
        s = t_ns * 1e-9
        return np.stack([120.0 * np.sin(2 * np.pi * 6.0 * s), 0 * s, 560 + 0 * s], axis=1)

    with pytest.raises(LatencyRefused, match="two peaks"):
        stage_a(_projected(periodic, T_REC, T_FRAME, 5_000_000), INTR)


def test_refuses_a_blob_lost_in_most_frames(session12: tuple[WavingSession, WavingData]) -> None:
    _, data = session12
    uv = data.blob_uv_px.copy()
    uv[np.arange(len(uv)) % 3 != 0] = np.nan
    with pytest.raises(LatencyRefused, match="blob lost: only"):
        estimate_latency(WavingData(data.probe_t_ns, data.probe_mm, data.frame_t_ns, uv, data.blob_depth_mm), INTR)


def test_refuses_when_the_blob_is_not_the_probe(session12: tuple[WavingSession, WavingData]) -> None:
    """Blobs of another session (the wrong sensor named): the motion does not follow, refused."""
    s, data = session12
    other = waving_data(generate_waving(replace(SPEC, seed=9, duration_s=12.0)))
    with pytest.raises(LatencyRefused, match="does not follow|two peaks|edge of the search range"):
        stage_a(WavingData(data.probe_t_ns, data.probe_mm, other.frame_t_ns, other.blob_uv_px, other.blob_depth_mm), INTR)


@pytest.mark.parametrize(
    ("metadata", "shift_ns"),
    [({}, 0),
     ({"timestamp_source": "soe"}, 0),  # no exposure time: nothing to convert
     ({"timestamp_source": "soe", "exposure_us": 8000.0}, 4_000_000),
     ({"timestamp_source": "eof", "exposure_us": 8000}, -4_000_000),
     ({"rs_frame_timestamp_us": 1_000_000, "rs_sensor_timestamp_us": 992_500, "rs_actual_exposure_us": 5000}, -7_500_000),
     ({"rs_frame_timestamp_us": 3, "rs_sensor_timestamp_us": 2**32 - 5, "rs_actual_exposure_us": 5000}, -8_000),  # wrap
     ({"rs_actual_exposure_us": 5000}, -2_500_000),
     ({"timestamp_source": "soe", "exposure_us": "8000"}, 0)],  # not a number: no shift
)  # fmt: skip
def test_mid_exposure_shift(metadata: dict, shift_ns: int) -> None:
    assert mid_exposure_shift_ns(metadata) == shift_ns
