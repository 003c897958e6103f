"""Pose classification, transition detection and viewpoint regions on scripted synthetic sessions.

The truth is the script (scripted_session): poses built by forward kinematics, tracker noise on the six
sensors, solved back by the IK, so the classifier sees what it would live.
"""

from __future__ import annotations

import numpy as np
import pytest

from bighand_capture.hand.names import N_DOF
from bighand_capture.protocol.poses import (
    CURL_DOF, N_PAIRS, PAIR_INDEX, PAIRS, FingerRanges, PoseClassifier, pose_instruction, pose_name,
)
from bighand_capture.protocol.script import SPEC_NOISE, precision_recall, scripted_session
from bighand_capture.protocol.viewpoint import egocentric_region, third_person_region, view_angles

from .helpers import detect


@pytest.fixture(scope="module")
def session():
    return scripted_session(300, seed=3)


def test_transitions_precision_recall_at_measured_jitter(session) -> None:
    assert len(session.transitions) >= 250 and session.excursions > 10 and session.slow_moves > 5
    detected, td = detect(session)
    precision, recall = precision_recall(detected, session.transitions)
    assert precision >= 0.99 and recall >= 0.99, (precision, recall)
    assert td.too_slow == session.slow_moves  # scripted slow moves are counted, not reported


def test_transitions_at_spec_noise() -> None:
    s = scripted_session(200, seed=11, noise=SPEC_NOISE)
    detected, _ = detect(s)
    precision, recall = precision_recall(detected, s.transitions)
    assert precision >= 0.99 and recall >= 0.99, (precision, recall)


def test_range_of_motion_sets_the_subjects_extremes() -> None:
    # a stiff hand reaching 60 % of the default range: never "near bent" by the anatomical defaults
    s = scripted_session(120, seed=7, reach=0.6)
    detected, _ = detect(s)
    assert precision_recall(detected, s.transitions)[1] < 0.5
    rom = scripted_session(8, seed=8, reach=0.6, pose_sequence=[0, 31, 0, 31, 0, 31, 0, 31, 0], distractors=False)
    ranges = FingerRanges.from_range_of_motion(np.array([a.angles_deg for a in rom.annotations]))
    detected, _ = detect(s, ranges)
    precision, recall = precision_recall(detected, s.transitions)
    assert precision >= 0.99 and recall >= 0.99, (precision, recall)


def _angles_with_curl(norm: list[float], ranges: FingerRanges) -> np.ndarray:
    """A 31-dof vector whose normalised curls are ``norm`` (all the curl on the MCP flexion)."""
    a = np.zeros(N_DOF)
    for f, s in enumerate(norm):
        a[CURL_DOF[f][0]] = ranges.extended[f] + s * (ranges.bent[f] - ranges.extended[f])
    return a


def test_hysteresis_keeps_state_between_thresholds() -> None:
    r = FingerRanges()
    pc = PoseClassifier(r)
    st = pc.update(_angles_with_curl([1.0, 0, 0, 0, 0], r))
    assert st is not None and st.extremal == 0b00001
    for s in (0.45, 0.55, 0.42, 0.58, 0.5):  # between the thresholds: still bent, but no longer near
        st = pc.update(_angles_with_curl([s, 0, 0, 0, 0], r))
        assert st is not None and st.bent[0] and st.extremal is None
    st = pc.update(_angles_with_curl([0.35, 0, 0, 0, 0], r))
    assert st is not None and not st.bent[0]
    st = pc.update(_angles_with_curl([0.25, 0, 0, 0, 0], r))  # within near_exit but not near_enter: not yet near
    assert st is not None and st.extremal is None
    st = pc.update(_angles_with_curl([0.15, 0, 0, 0, 0], r))
    assert st is not None and st.extremal == 0
    st = pc.update(_angles_with_curl([0.27, 0, 0, 0, 0], r))  # noise back up: stays near
    assert st is not None and st.extremal == 0


def test_non_finite_angles_reset_the_classifier() -> None:
    pc = PoseClassifier()
    a = np.zeros(N_DOF)
    a[CURL_DOF[2][1]] = np.nan
    assert pc.update(a) is None
    with pytest.raises(ValueError, match="31"):
        pc.update(np.zeros(30))


def test_finger_ranges_are_checked() -> None:
    with pytest.raises(ValueError, match="index bent curl"):
        FingerRanges(extended=(20, 100, 15, 15, 15), bent=(120, 110, 230, 230, 230))


def test_pairs_and_names() -> None:
    assert len(PAIRS) == N_PAIRS == len(set(PAIRS))
    assert all(PAIR_INDEX[a][b] == PAIR_INDEX[b][a] == i for i, (a, b) in enumerate(PAIRS))
    assert pose_name(0) == "open hand" and pose_name(31) == "fist" and pose_name(0b00011) == "T+I bent"
    assert pose_instruction(0b00010) == "index bent; thumb, middle, ring, little straight"
    with pytest.raises(ValueError, match="0..31"):
        pose_name(32)


def _independent_region(yaw: np.ndarray, pitch: np.ndarray, egocentric: bool) -> tuple[np.ndarray, np.ndarray]:
    """Truth regions from the scripted angles (np.digitize, written apart from the code under test) and a
    mask of the frames at least 4 deg from every bin edge."""
    if egocentric:
        ye, pe = np.array([-90, -45, 0, 45, 90.0]), np.array([-90, -67.5, -45, -22.5, 0.0])
        yb = np.digitize(yaw, ye) - 1
        pb = np.digitize(pitch, pe) - 1
        ok = (np.min(np.abs(yaw[:, None] - ye), axis=1) > 4) & (np.min(np.abs(pitch[:, None] - pe), axis=1) > 4)
        return 4 * yb + pb, ok
    wrapped = (yaw + 45.0) % 360.0
    yb = (wrapped // 90).astype(int)
    pe = np.array([-90, -45, 0, 45, 90.0])
    pb = np.digitize(pitch, pe) - 1
    ok = (np.min(np.abs(wrapped[:, None] - np.array([0, 90, 180, 270, 360.0])), axis=1) > 4) & \
         (np.min(np.abs(pitch[:, None] - pe), axis=1) > 4)
    return 4 * yb + pb, ok


@pytest.mark.parametrize("egocentric", [False, True])
def test_viewpoint_regions(session, egocentric: bool) -> None:
    s = session if not egocentric else scripted_session(80, seed=4, egocentric=True)
    truth, ok = _independent_region(s.yaw_deg, s.pitch_deg, egocentric)
    binning = egocentric_region if egocentric else third_person_region
    got = np.array([binning(*view_angles(a.joints_camera_mm, s.shape.mirror)) for a in s.annotations])
    assert ok.mean() > 0.7 and len(set(truth[ok].tolist())) == 16  # every region visited
    assert np.mean(got[ok] == truth[ok]) >= 0.99


def test_view_angles_mirror_and_errors() -> None:
    s = scripted_session(2, seed=9, distractors=False)
    j = s.annotations[0].joints_camera_mm
    yaw, pitch = view_angles(j, 1.0)
    yaw_l, pitch_l = view_angles(j, -1.0)  # the same points read as a left hand: palmar axis flips
    assert abs(pitch_l - pitch) < 1e-9 and abs(((yaw_l - yaw) % 360.0) - 180.0) < 1e-6  # x and z flip: the back and palm swap
    assert view_angles(np.full((21, 3), np.nan)) is None
    with pytest.raises(ValueError, match="21 joints"):
        view_angles(np.zeros((20, 3)))
    assert egocentric_region(0.0, 10.0) == -1


def test_frames_without_joints_are_bridged(session) -> None:
    # 10 % of the frames rejected by sync (no joints): they say nothing about the pose, holds bridge them
    from bighand_capture.protocol.coverage import SubjectCoverage
    from bighand_capture.protocol.live import ProtocolTracker
    from bighand_capture.recording.annotation import FrameAnnotation

    rng = np.random.default_rng(5)
    anns = [a if rng.uniform() > 0.1 else FrameAnnotation(a.depth_sequence, a.frame_capture_ns, "rejected", "tracker_gap")
            for a in session.annotations]
    tracker = ProtocolTracker(SubjectCoverage("s"), "x")
    detected = [t for t in map(tracker.observe, anns) if t is not None]
    precision, recall = precision_recall(detected, session.transitions)
    assert precision >= 0.99 and recall >= 0.99, (precision, recall)
    assert tracker.session.unannotated == sum(a.angles_deg is None for a in anns) > 0
