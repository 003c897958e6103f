"""IK: exact recovery on noise-free synthetic hands, noise propagation, every degenerate case flagged."""

from __future__ import annotations

import numpy as np
import pytest
from hand_poses import random_dof
from scipy.spatial.transform import Rotation

from bighand_capture.hand.ik import HandIK, IKFlags, IKOptions, describe_flags
from bighand_capture.hand.kinematics import angles_from_joints, forward_kinematics, quat_to_matrix
from bighand_capture.hand.names import DIP_IDX, JOINT_NAMES, MCP_IDX, PIP_IDX, TIP_IDX, WRIST, dof_index
from bighand_capture.hand.shape import HandShape
from bighand_capture.hand.synthetic import add_tracker_noise, synthetic_dof


def _flags(res, joint: int) -> IKFlags:
    return IKFlags(int(res.joint_flags[joint]))


#: a slightly bent PIP's mirror solution is anatomically possible: flagged on well-posed poses too (the
#: prior still picks the truth there: the joints are compared exactly); other flags must not appear
_AMB = np.uint32(IKFlags.AMBIGUOUS)


@pytest.mark.parametrize("pip_plane", ["tdm", "sensor"])
@pytest.mark.parametrize("which", ["shape", "left_shape"])
def test_exact_recovery(request, which: str, pip_plane: str) -> None:
    shape: HandShape = request.getfixturevalue(which)
    dof = random_dof(3000, seed=1)
    fk = forward_kinematics(shape, dof)
    res = HandIK(shape, options=IKOptions(pip_plane=pip_plane)).solve_batch(fk.sensor_positions_mm,
                                                                             fk.sensor_quaternions_wxyz)
    assert np.all(res.joint_flags & ~_AMB == 0), describe_flags(int(np.bitwise_or.reduce(res.joint_flags.ravel())))
    assert np.abs(res.joints_mm - fk.joints_mm).max() < 1e-6  # mm
    assert np.abs(res.dof - dof).max() < 1e-6  # mm and deg
    # the angles-from-joints path alone (no sensor axes) agrees too
    a = angles_from_joints(shape, fk.joints_mm)
    assert np.abs(a.dof - dof).max() < 1e-6


def test_bone_lengths_and_planarity_hold(shape: HandShape) -> None:
    fk = forward_kinematics(shape, random_dof(200, seed=2))
    res = HandIK(shape).solve_batch(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    j = res.joints_mm
    for f in range(5):
        m, p, d, t = (j[:, i] for i in (MCP_IDX[f], PIP_IDX[f], DIP_IDX[f], TIP_IDX[f]))
        np.testing.assert_allclose(np.linalg.norm(p - m, axis=1), shape.bone_lengths_mm[f, 0], atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(d - p, axis=1), shape.bone_lengths_mm[f, 1], atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(t - d, axis=1), shape.bone_lengths_mm[f, 2], atol=1e-9)
        normal = np.cross(d - m, t - m)
        assert np.abs(np.einsum("ni,ni->n", p - m, normal)).max() < 1e-6 * np.linalg.norm(normal, axis=1).max()


def test_paper_equations(shape: HandShape) -> None:
    """TIP = L + l1 V1 + r V2 and DIP = L - l2 V1 + r V2 literally, for every finger."""
    fk = forward_kinematics(shape, random_dof(50, seed=3))
    res = HandIK(shape).solve_batch(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    r = quat_to_matrix(fk.sensor_quaternions_wxyz)
    for f, fs in enumerate(shape.fingers):
        v1 = r[:, f] @ fs.sensor_axis_along_finger
        v2 = r[:, f] @ fs.sensor_axis_into_finger
        loc = fk.sensor_positions_mm[:, f]
        np.testing.assert_allclose(res.joints_mm[:, TIP_IDX[f]], loc + fs.sensor_to_tip_mm * v1 + fs.half_thickness_mm * v2,
                                   atol=1e-9)
        np.testing.assert_allclose(res.joints_mm[:, DIP_IDX[f]], loc - fs.sensor_to_dip_mm * v1 + fs.half_thickness_mm * v2,
                                   atol=1e-9)


def test_per_frame_path_matches_batch(shape: HandShape) -> None:
    fk = forward_kinematics(shape, random_dof(20, seed=4))
    ik = HandIK(shape)
    batch = ik.solve_batch(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    for i in range(20):
        fr = ik.solve(fk.sensor_positions_mm[i], fk.sensor_quaternions_wxyz[i], np.ones(6, bool))
        np.testing.assert_allclose(fr.joints_mm, batch.joints_mm[i], atol=1e-9, rtol=0)
        np.testing.assert_allclose(fr.dof, batch.dof[i], atol=1e-9, rtol=0)
        np.testing.assert_array_equal(fr.joint_flags, batch.joint_flags[i])
        np.testing.assert_allclose(fr.pip_ambiguity_mm, batch.pip_ambiguity_mm[i], atol=1e-9, rtol=0)
        assert fr.ok and np.all(fr.joint_flags & ~_AMB == 0)


def test_camera_frame_with_calibration(shape: HandShape) -> None:
    from bighand_capture.calibration.file import Calibration
    from bighand_capture.calibration.intrinsics import SR300_DEPTH_640X480

    rot = Rotation.from_rotvec([0.1, -1.2, 0.3]).as_matrix()
    cal = Calibration(rotation=rot, translation_mm=np.array([5.0, 6.0, 700.0]), intrinsics=SR300_DEPTH_640X480)
    fk = forward_kinematics(shape, random_dof(10, seed=5))
    res = HandIK(shape, cal).solve_batch(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    np.testing.assert_allclose(res.joints_camera_mm, fk.joints_mm @ rot.T + [5.0, 6.0, 700.0], atol=1e-9)


def test_noise_propagation_is_reported(shape: HandShape, capsys) -> None:
    """trakSTAR-like noise (1.4 mm, 0.5 deg RMS): joint errors stay at the sensor-noise scale."""
    dof = synthetic_dof(5000, seed=6)
    fk = forward_kinematics(shape, dof)
    pos, quat = add_tracker_noise(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz, seed=7)
    res = HandIK(shape).solve_batch(pos, quat)
    err = np.linalg.norm(res.joints_mm - fk.joints_mm, axis=-1)
    valid = res.valid
    mean = float(np.nanmean(np.where(valid, err, np.nan)))
    per_joint = {JOINT_NAMES[j]: float(np.nanmean(np.where(valid[:, j], err[:, j], np.nan))) for j in range(21)}
    print(f"noise 1.4 mm / 0.5 deg RMS: mean joint error {mean:.2f} mm; {per_joint}")
    assert valid.mean() > 0.99
    assert 0.5 < mean < 4.0  # the order of the sensor noise, not amplified by an order of magnitude
    assert per_joint["Wrist"] < 3.0 and per_joint["ITIP"] < 3.0


# ---------------------------------------------------------------------------------------------------
# degenerate cases: each has its flag


def _pose(shape: HandShape, **finger_angles: float) -> tuple[np.ndarray, object]:
    dof = random_dof(1, seed=8)[0]
    for key, value in finger_angles.items():
        finger, k = key.split("__")
        dof[dof_index(int(finger), int(k))] = value
    return dof, forward_kinematics(shape, dof)


def test_missing_nail_sensor(shape: HandShape) -> None:
    _, fk = _pose(shape)
    valid = np.ones(6, bool)
    valid[1] = False  # S2 index
    fr = HandIK(shape).solve(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz, valid)
    for j in (PIP_IDX[1], DIP_IDX[1], TIP_IDX[1]):
        assert _flags(fr, j) == IKFlags.SENSOR_MISSING | IKFlags.NOT_COMPUTED
        assert np.all(np.isnan(fr.joints_mm[j]))
    others = [j for j in range(21) if j not in (PIP_IDX[1], DIP_IDX[1], TIP_IDX[1])]
    assert np.all(fr.joint_flags[others] & ~_AMB == 0)
    assert np.isnan(fr.pip_ambiguity_mm[1]) and not np.isnan(fr.pip_ambiguity_mm[[0, 2, 3, 4]]).any()
    assert np.all(np.isnan(fr.dof[dof_index(1, 0) : dof_index(1, 4) + 1]))
    assert np.all(fr.dof_flags[dof_index(1, 0) : dof_index(1, 4) + 1] & IKFlags.SENSOR_MISSING)
    assert "ITIP" in fr.reasons() and "missing" in fr.reasons()["ITIP"][0]


def test_missing_palm_sensor(shape: HandShape) -> None:
    _, fk = _pose(shape)
    valid = np.array([True] * 5 + [False])
    fr = HandIK(shape).solve(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz, valid)
    for j in (WRIST, *MCP_IDX, *PIP_IDX):
        assert _flags(fr, j) & IKFlags.SENSOR_MISSING and _flags(fr, j) & IKFlags.NOT_COMPUTED
    for j in (*DIP_IDX, *TIP_IDX):  # nail-only joints survive
        assert fr.joint_flags[j] == 0
        np.testing.assert_allclose(fr.joints_mm[j], fk.joints_mm[j], atol=1e-9)
    assert np.all(np.isnan(fr.dof))


@pytest.mark.parametrize("bad", ["nan_position", "nan_quaternion", "zero_quaternion", "unnormalised"])
def test_invalid_sensor_values(shape: HandShape, bad: str) -> None:
    _, fk = _pose(shape)
    pos, quat = fk.sensor_positions_mm.copy(), fk.sensor_quaternions_wxyz.copy()
    if bad == "nan_position":
        pos[3, 0] = np.nan
    elif bad == "nan_quaternion":
        quat[3, 2] = np.inf
    elif bad == "zero_quaternion":
        quat[3] = 0.0
    else:
        quat[3] *= 1.5
    fr = HandIK(shape).solve(pos, quat)
    assert _flags(fr, TIP_IDX[3]) == IKFlags.SENSOR_INVALID | IKFlags.NOT_COMPUTED
    assert fr.joint_flags[TIP_IDX[2]] == 0


def test_quantised_quaternion_is_accepted(shape: HandShape) -> None:
    """14-bit wire quaternions are not exactly unit: normalised, not rejected."""
    _, fk = _pose(shape)
    quat = np.round(fk.sensor_quaternions_wxyz * 8192) / 8192
    fr = HandIK(shape).solve(fk.sensor_positions_mm, quat)
    assert fr.ok


def test_straight_finger_collinear(shape: HandShape) -> None:
    _, fk = _pose(shape, **{"2__3": 0.0, "2__4": 0.0})  # middle finger straight: T, D, M collinear
    ik = HandIK(shape)
    fr = ik.solve(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    assert _flags(fr, PIP_IDX[2]) & IKFlags.COLLINEAR
    assert not _flags(fr, PIP_IDX[2]) & IKFlags.NOT_COMPUTED
    assert np.abs(fr.joints_mm - fk.joints_mm).max() < 1e-6  # the sensor plane gives the right answer
    assert fr.joint_flags[PIP_IDX[1]] == 0


def test_beyond_reach_clamped_then_refused(shape: HandShape) -> None:
    _, fk = _pose(shape, **{"1__3": 5.0, "1__4": 0.0})
    r = quat_to_matrix(fk.sensor_quaternions_wxyz[1])
    along = r @ shape.fingers[1].sensor_axis_along_finger
    ik = HandIK(shape)
    pos = fk.sensor_positions_mm.copy()
    pos[1] += 3.0 * along  # nail sensor 3 mm further out: |M - D| beyond the two bones by a few mm
    fr = ik.solve(pos, fk.sensor_quaternions_wxyz)
    f = _flags(fr, PIP_IDX[1])
    assert f & IKFlags.BEYOND_REACH and not f & IKFlags.NOT_COMPUTED
    assert 0 < fr.reach_excess_mm[1] <= 5.0
    m, p, d = fr.joints_mm[MCP_IDX[1]], fr.joints_mm[PIP_IDX[1]], fr.joints_mm[DIP_IDX[1]]
    assert np.linalg.norm(np.cross(p - m, d - m)) < 1e-6  # clamped onto segment MD
    pos[1] += 20.0 * along
    fr = ik.solve(pos, fk.sensor_quaternions_wxyz)
    f = _flags(fr, PIP_IDX[1])
    assert f & IKFlags.BEYOND_REACH and f & IKFlags.NOT_COMPUTED
    assert np.all(np.isnan(fr.joints_mm[PIP_IDX[1]]))
    assert fr.joint_flags[TIP_IDX[1]] == 0  # TIP and DIP are still measured


def test_too_close(shape: HandShape) -> None:
    _, fk = _pose(shape)
    pos = fk.sensor_positions_mm.copy()
    mcp = fk.joints_mm[MCP_IDX[4]]
    dip = fk.joints_mm[DIP_IDX[4]]
    pos[4] += (mcp - dip) * 0.95  # DIP almost onto the MCP
    fr = HandIK(shape).solve(pos, fk.sensor_quaternions_wxyz)
    assert _flags(fr, PIP_IDX[4]) == IKFlags.TOO_CLOSE | IKFlags.NOT_COMPUTED


def test_side_conflict(shape: HandShape) -> None:
    _, fk = _pose(shape, **{"3__3": 10.0, "3__4": -50.0})  # DIP hyperextended: T on P's side of MD
    fr = HandIK(shape).solve(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    assert _flags(fr, PIP_IDX[3]) & IKFlags.SIDE_CONFLICT
    # the sensor-plane option with the old side rule follows the sensor's flexion axis: the truth; DIP -50 deg
    # lies beyond the widened anatomical limit (-40), the mirror solution (PIP -10, DIP -37) within it:
    # flagged AMBIGUOUS with the distance to it
    opt = IKOptions(pip_plane="sensor", pip_choice="side_rule")
    fr2 = HandIK(shape, options=opt).solve(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    assert fr2.joint_flags[PIP_IDX[3]] == IKFlags.AMBIGUOUS
    np.testing.assert_allclose(fr2.joints_mm[PIP_IDX[3]], fk.joints_mm[PIP_IDX[3]], atol=1e-6)
    # the anatomical prior takes the possible one instead (a hand beyond the widened limits is outside its contract)
    fr3 = HandIK(shape, options=IKOptions(pip_plane="sensor")).solve(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    assert fr3.joint_flags[PIP_IDX[3]] == 0 and fr3.pip_ambiguity_mm[3] == 0.0
    err = np.linalg.norm(fr3.joints_mm[PIP_IDX[3]] - fk.joints_mm[PIP_IDX[3]])
    assert err == pytest.approx(fr2.pip_ambiguity_mm[3], abs=1e-6)
    assert fr3.dof[dof_index(3, 3)] == pytest.approx(-10.0, abs=1e-6)


def test_gimbal_flag(shape: HandShape) -> None:
    _, fk = _pose(shape, **{"1__1": 90.0})
    fr = HandIK(shape).solve(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    assert fr.dof_flags[dof_index(1, 2)] & IKFlags.GIMBAL and fr.dof_flags[dof_index(1, 0)] & IKFlags.GIMBAL
    assert not fr.dof_flags[dof_index(1, 1)] & IKFlags.GIMBAL
    assert fr.dof[dof_index(1, 1)] == pytest.approx(90.0, abs=1e-6)


def test_twist_undefined_from_joints_only(shape: HandShape) -> None:
    dof, fk = _pose(shape, **{"2__3": 0.0, "2__4": 0.0})
    a = angles_from_joints(shape, fk.joints_mm)
    assert a.twist_undefined[2] and np.isnan(a.dof[dof_index(2, 0)])
    assert a.dof[dof_index(2, 1)] == pytest.approx(dof[dof_index(2, 1)], abs=1e-9)
    # with the IK (sensor axes known) the twist is recovered
    fr = HandIK(shape).solve(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    assert fr.dof[dof_index(2, 0)] == pytest.approx(dof[dof_index(2, 0)], abs=1e-6)


def test_every_flag_has_text() -> None:
    for bit in IKFlags:
        if bit:
            assert describe_flags(int(bit)), bit
    assert describe_flags(0) == []


def test_input_shape_errors(shape: HandShape) -> None:
    ik = HandIK(shape)
    with pytest.raises(ValueError, match="positions_mm"):
        ik.solve(np.zeros((5, 3)), np.zeros((6, 4)))
    with pytest.raises(ValueError, match="quaternions_wxyz"):
        ik.solve_batch(np.zeros((2, 6, 3)), np.zeros((3, 6, 4)))
    with pytest.raises(ValueError, match="valid"):
        ik.solve_batch(np.zeros((2, 6, 3)), np.ones((2, 6, 4)), np.ones((2, 5), bool))
    with pytest.raises(ValueError, match="pip_plane"):
        HandIK(shape, options=IKOptions(pip_plane="best"))  # type: ignore[arg-type]


def _degenerate_frames(shape: HandShape) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """A mix of clean and degenerate frames (every flag), for comparing the two paths."""
    frames = []
    dofs = random_dof(40, seed=12)
    dofs[1, dof_index(2, 3)] = dofs[1, dof_index(2, 4)] = 0.0  # straight -> COLLINEAR
    dofs[2, dof_index(3, 3)], dofs[2, dof_index(3, 4)] = 10.0, -50.0  # SIDE_CONFLICT
    dofs[3, dof_index(1, 1)] = 90.0  # GIMBAL
    fk = forward_kinematics(shape, dofs)
    rng = np.random.default_rng(13)
    for i in range(len(dofs)):
        pos, quat = fk.sensor_positions_mm[i].copy(), fk.sensor_quaternions_wxyz[i].copy()
        valid = np.ones(6, bool)
        kind = i % 10
        if kind == 4:
            valid[rng.integers(0, 6)] = False
        elif kind == 5:
            pos[rng.integers(0, 6), 1] = np.nan
        elif kind == 6:
            quat[rng.integers(0, 6)] *= 0.5
        elif kind == 7:
            f = rng.integers(0, 5)
            pos[f] += 40.0 * (quat_to_matrix(quat[f]) @ shape.fingers[f].sensor_axis_along_finger)  # far beyond
        elif kind == 8:
            f = rng.integers(0, 5)
            pos[f] += 0.95 * (fk.joints_mm[i, MCP_IDX[f]] - fk.joints_mm[i, DIP_IDX[f]])  # too close
        elif kind == 9:
            valid[5] = False
            valid[0] = False
        frames.append((pos, quat, valid))
    return frames


@pytest.mark.parametrize("pip_plane", ["tdm", "sensor"])
def test_live_path_equals_vectorised_path(shape: HandShape, left_shape: HandShape, pip_plane: str) -> None:
    for s in (shape, left_shape):
        ik = HandIK(s, options=IKOptions(pip_plane=pip_plane))
        seen = 0
        for pos, quat, valid in _degenerate_frames(s):
            a = ik.solve(pos, quat, valid)
            b = ik.solve_vectorised_frame(pos, quat, valid)
            np.testing.assert_array_equal(a.joint_flags, b.joint_flags)
            np.testing.assert_array_equal(a.dof_flags, b.dof_flags)
            np.testing.assert_allclose(a.joints_mm, b.joints_mm, atol=1e-9, rtol=0)
            defined = (a.dof_flags & IKFlags.GIMBAL) == 0  # at gimbal lock abduction/twist are arbitrary
            np.testing.assert_allclose(a.dof[defined], b.dof[defined], atol=1e-9, rtol=0)
            np.testing.assert_allclose(a.reach_excess_mm, b.reach_excess_mm, atol=1e-9, rtol=0)
            seen |= int(np.bitwise_or.reduce(a.joint_flags)) | int(np.bitwise_or.reduce(a.dof_flags))
        expected = IKFlags.SENSOR_MISSING | IKFlags.SENSOR_INVALID | IKFlags.BEYOND_REACH | IKFlags.TOO_CLOSE
        expected |= IKFlags.GIMBAL | IKFlags.NOT_COMPUTED
        if pip_plane == "tdm":
            expected |= IKFlags.COLLINEAR | IKFlags.SIDE_CONFLICT
        assert seen & expected == expected, IKFlags(seen)


def test_sensor_valid_mask_from_driver_flags() -> None:
    from bighand_capture.hand.ik import sensor_valid_mask
    from drivers.trakstar.types import SensorFlags

    flags = [0, SensorFlags.NOT_ATTACHED, SensorFlags.RECORDS_LOST_BEFORE, SensorFlags.OUT_OF_MOTIONBOX,
             SensorFlags.SATURATED | SensorFlags.AFTER_RECONNECT, 0]  # fmt: skip
    np.testing.assert_array_equal(sensor_valid_mask(flags), [True, False, True, False, False, True])
    assert sensor_valid_mask(np.zeros((4, 6), int)).shape == (4, 6)


def test_large_batch_chunks_match_and_carry_camera(shape: HandShape) -> None:
    from bighand_capture.calibration.file import Calibration
    from bighand_capture.calibration.intrinsics import SR300_DEPTH_640X480

    cal = Calibration(rotation=np.eye(3), translation_mm=np.array([0.0, 0.0, 500.0]), intrinsics=SR300_DEPTH_640X480)
    dof = synthetic_dof(9000, seed=14)
    fk = forward_kinematics(shape, dof)
    valid = np.ones((9000, 6), bool)
    valid[8500, 2] = False
    res = HandIK(shape, cal).solve_batch(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz, valid)
    assert res.joints_mm.shape == (9000, 21, 3) and len(res) == 9000
    assert res.joints_camera_mm is not None and res.joints_camera_mm.shape == (9000, 21, 3)
    ok = res.valid
    assert ok.sum() == 9000 * 21 - 3 and not ok[8500, TIP_IDX[2]]
    np.testing.assert_allclose(res.joints_mm[ok], fk.joints_mm[ok], atol=1e-6)


@pytest.mark.parametrize("which", ["shape", "left_shape"])
def test_angle_sign_conventions(request, which: str) -> None:
    """Positive MCP/PIP/DIP flexion curls towards the palm; positive abduction moves radially (to the thumb)."""
    from bighand_capture.hand.kinematics import hand_frame

    shape: HandShape = request.getfixturevalue(which)
    base = np.zeros(31)
    base[0:3] = [300.0, 0.0, 100.0]
    base[3:6] = [10.0, -20.0, 30.0]
    j0 = forward_kinematics(shape, base).joints_mm
    palmar = hand_frame(j0[WRIST], j0[MCP_IDX[1]], j0[MCP_IDX[2]], j0[MCP_IDX[4]], shape.mirror)[:, 2]
    for k in (1, 3, 4):  # MCP flexion, PIP flexion, DIP flexion of the index finger
        d = base.copy()
        d[dof_index(1, k)] = 20.0
        j = forward_kinematics(shape, d).joints_mm
        assert (j[TIP_IDX[1]] - j0[TIP_IDX[1]]) @ palmar > 1.0
    d = base.copy()
    d[dof_index(1, 2)] = 15.0  # index abduction
    j = forward_kinematics(shape, d).joints_mm
    thumb = j0[MCP_IDX[0]]
    assert np.linalg.norm(j[TIP_IDX[1]] - thumb) < np.linalg.norm(j0[TIP_IDX[1]] - thumb) - 1.0
    # the nail sensor sits on the back of the finger: r above the joint axis, i.e. on the dorsal side
    pos = forward_kinematics(shape, base).sensor_positions_mm
    assert (pos[1] - j0[TIP_IDX[1]]) @ palmar < -shape.fingers[1].half_thickness_mm + 1e-6


@pytest.mark.parametrize("seed", range(5))
def test_exact_recovery_random_shapes_and_mountings(shape: HandShape, seed: int) -> None:
    """Any plausible hand size and any sensor mounting (random orthonormal V1, V2) is recovered exactly."""
    rng = np.random.default_rng(100 + seed)
    doc = shape.to_dict()
    k = rng.uniform(0.75, 1.25)
    doc["handedness"] = "right" if seed % 2 == 0 else "left"
    if doc["handedness"] == "left":  # mirror the palm across the hand axis (S6 y)
        doc["palm"]["wrist_mm"][1] *= -1
    for name, fd in doc["fingers"].items():
        if doc["handedness"] == "left":
            fd["mcp_mm"][1] *= -1
        fd["mcp_mm"] = [c * k for c in fd["mcp_mm"]]
        fd["bone_lengths_mm"] = [b * k * rng.uniform(0.9, 1.1) for b in fd["bone_lengths_mm"]]
        fd["sensor_to_tip_mm"] = fd["bone_lengths_mm"][2] * rng.uniform(0.2, 0.6)
        rot = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
        fd["sensor_axis_along_finger"] = list(rot[:, 0])
        fd["sensor_axis_into_finger"] = list(rot[:, 1])
        assert name
    doc["palm"]["wrist_mm"] = [c * k for c in doc["palm"]["wrist_mm"]]
    s = HandShape.from_dict(doc)
    dof = random_dof(500, seed=seed)
    fk = forward_kinematics(s, dof)
    ik = HandIK(s)
    res = ik.solve_batch(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    assert np.all(res.joint_flags & ~_AMB == 0)
    assert np.abs(res.joints_mm - fk.joints_mm).max() < 1e-6
    assert np.abs(res.dof - dof).max() < 1e-6
    fr = ik.solve(fk.sensor_positions_mm[0], fk.sensor_quaternions_wxyz[0])
    assert np.abs(fr.joints_mm - fk.joints_mm[0]).max() < 1e-6 and np.abs(fr.dof - dof[0]).max() < 1e-6
