"""The PIP ambiguity (issue 12 item 5): a joint more than 1 mm from the truth always carries a flag.

Truth: hands posed by forward kinematics (not by the IK), with hyperextended PIPs, fingers whose TIP lies
on line MCP-DIP (the collinear fallback) and slightly bent ones, all within the anatomical limits widened
by ``prior_margin_deg`` (the contract: a hand beyond those may be mis-solved without a flag).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hand_poses import random_dof

from bighand_capture.hand import checks
from bighand_capture.hand.ik import HandIK, IKFlags, IKOptions, PipContinuity
from bighand_capture.hand.kinematics import forward_kinematics
from bighand_capture.hand.limits import ANATOMICAL_LIMITS_DEG, flexion_limits
from bighand_capture.hand.names import PIP_IDX, dof_index
from bighand_capture.hand.shape import HandShape
from bighand_capture.hand.synthetic import collinear_dip_deg, synthetic_dof

AMB = np.uint32(IKFlags.AMBIGUOUS)
MARGIN = IKOptions().prior_margin_deg


def _within_widened_limits(dof: np.ndarray) -> np.ndarray:
    """(N,) True where every finger's MCP, PIP and DIP flexion lies within the limits widened by MARGIN."""
    lim = flexion_limits()
    ok = np.ones(len(dof), bool)
    for f in range(5):
        for j, k in enumerate((1, 3, 4)):
            a = dof[:, dof_index(f, k)]
            ok &= (a >= lim[f, 2 * j] - MARGIN) & (a <= lim[f, 2 * j + 1] + MARGIN)
    return ok


def _sweep(shape: HandShape, n: int, seed: int) -> np.ndarray:
    """(M, 31) seeded poses: per finger a hyperextended PIP (to the widened limit) with DIP -10..+30 deg, a
    TIP within 0.8 mm of line MCP-DIP (PIP -15..+15 deg), a slightly bent PIP, or random_dof's."""
    rng = np.random.default_rng(seed)
    dof = random_dof(n, seed=seed)
    lim = flexion_limits()
    for f in range(5):
        b = shape.bone_lengths_mm[f]
        kind = rng.integers(0, 4, n)
        hyper = kind == 0
        dof[hyper, dof_index(f, 3)] = rng.uniform(lim[f, 2] - MARGIN, 0.0, hyper.sum())
        dof[hyper, dof_index(f, 4)] = rng.uniform(-10.0, 30.0, hyper.sum())
        col = kind == 1
        p = rng.uniform(-15.0, 15.0, col.sum())
        jitter = np.rad2deg(rng.uniform(-0.8, 0.8, col.sum()) / b[2])  # TIP within 0.8 mm of the line
        dof[col, dof_index(f, 3)] = p
        dof[col, dof_index(f, 4)] = collinear_dip_deg(b, p) + jitter
        bent = kind == 2
        dof[bent, dof_index(f, 3)] = rng.uniform(0.0, 30.0, bent.sum())
        dof[bent, dof_index(f, 4)] = rng.uniform(-30.0, 40.0, bent.sum())
    return dof[_within_widened_limits(dof)]


@pytest.mark.parametrize("pip_choice", ["prior", "side_rule"])
@pytest.mark.parametrize("pip_plane", ["tdm", "sensor"])
@pytest.mark.parametrize("which", ["shape", "left_shape"])
def test_every_joint_more_than_1mm_off_is_flagged(request, which: str, pip_plane: str, pip_choice: str) -> None:
    """Batched and live paths: a joint > 1 mm from the FK truth carries a flag; only PIPs can be off, then
    AMBIGUOUS with pip_ambiguity_mm equal to the error (the mirror solution is the truth)."""
    shape: HandShape = request.getfixturevalue(which)
    dof = _sweep(shape, 4000, seed=21 if which == "shape" else 22)
    assert len(dof) > 3000
    fk = forward_kinematics(shape, dof)
    ik = HandIK(shape, options=IKOptions(pip_plane=pip_plane, pip_choice=pip_choice))
    res = ik.solve_batch(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    err = np.linalg.norm(res.joints_mm - fk.joints_mm, axis=-1)
    off = err > 1.0
    assert np.all(res.joint_flags[off] != 0)
    others = np.ones(21, bool)
    others[list(PIP_IDX)] = False
    assert err[:, others].max() < 1e-6
    pip_err = err[:, list(PIP_IDX)]
    pip_off = pip_err > 1.0
    assert np.all(res.joint_flags[:, list(PIP_IDX)][pip_off] & AMB)
    np.testing.assert_allclose(res.pip_ambiguity_mm[pip_off], pip_err[pip_off], atol=1e-6)
    # not vacuous: PIPs were chosen wrong (each rule errs somewhere in this sweep), and the collinear
    # fallback ran
    assert pip_off.sum() > 20
    if pip_plane == "tdm":
        assert np.count_nonzero(res.joint_flags[:, list(PIP_IDX)] & IKFlags.COLLINEAR) > 100
    # the live path reports the same, frame by frame
    for i in range(0, len(dof), 10):
        fr = ik.solve(fk.sensor_positions_mm[i], fk.sensor_quaternions_wxyz[i])
        np.testing.assert_array_equal(fr.joint_flags, res.joint_flags[i])
        np.testing.assert_allclose(fr.joints_mm, res.joints_mm[i], atol=1e-9, rtol=0)
        np.testing.assert_allclose(fr.pip_ambiguity_mm, res.pip_ambiguity_mm[i], atol=1e-9, rtol=0)


def _one_finger(shape: HandShape, finger: int, pip: float, dip: float) -> tuple[np.ndarray, object]:
    dof = random_dof(1, seed=8)[0]
    dof[dof_index(finger, 1)] = 30.0
    dof[dof_index(finger, 3)], dof[dof_index(finger, 4)] = pip, dip
    return dof, forward_kinematics(shape, dof)


def _pip_error(shape: HandShape, fk, finger: int, **options) -> tuple[float, int, float]:  # type: ignore[no-untyped-def]
    fr = HandIK(shape, options=IKOptions(**options)).solve(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    j = PIP_IDX[finger]
    return float(np.linalg.norm(fr.joints_mm[j] - fk.joints_mm[j])), int(fr.joint_flags[j]), float(fr.pip_ambiguity_mm[finger])


def test_issue_cases_are_flagged(shape: HandShape) -> None:
    """PIP -5 / DIP +20 deg: the paper's rule is ~3 mm off (was unflagged); a hyperextended PIP with the TIP
    on line MCP-DIP: the collinear fallback's flexed side is off (was flagged only COLLINEAR)."""
    _, fk = _one_finger(shape, 1, -5.0, 20.0)
    err, flags, amb = _pip_error(shape, fk, 1, pip_choice="side_rule")
    assert 2.0 < err < 4.0
    assert flags == IKFlags.AMBIGUOUS and amb == pytest.approx(err, abs=1e-6)
    p = -6.0
    _, fk = _one_finger(shape, 2, p, float(collinear_dip_deg(shape.bone_lengths_mm[2], p)))
    err, flags, amb = _pip_error(shape, fk, 2, pip_choice="side_rule")
    assert err > 1.0 and flags == IKFlags.COLLINEAR | IKFlags.AMBIGUOUS and amb == pytest.approx(err, abs=1e-6)


def test_prior_uses_the_limits(shape: HandShape) -> None:
    """Where the paper's rule picks a PIP beyond the limits the prior picks the truth: PIP 15 / DIP -20 (the
    mirror, PIP -15, is only within the widened limits: still flagged), PIP 30 / DIP -30 (the mirror,
    PIP -30, is impossible: no flag)."""
    _, fk = _one_finger(shape, 3, 15.0, -20.0)
    err, flags, _ = _pip_error(shape, fk, 3)
    assert err < 1e-6 and flags == IKFlags.SIDE_CONFLICT | IKFlags.AMBIGUOUS
    err, flags, _ = _pip_error(shape, fk, 3, pip_choice="side_rule")
    assert err > 5.0 and flags == IKFlags.SIDE_CONFLICT | IKFlags.AMBIGUOUS
    _, fk = _one_finger(shape, 3, 30.0, -30.0)
    err, flags, amb = _pip_error(shape, fk, 3)
    assert err < 1e-6 and flags == IKFlags.SIDE_CONFLICT and amb == 0.0
    err, flags, amb = _pip_error(shape, fk, 3, pip_choice="side_rule")
    assert err > 5.0 and flags == IKFlags.SIDE_CONFLICT | IKFlags.AMBIGUOUS and amb == pytest.approx(err, abs=1e-6)


def _into_hyperextension(shape: HandShape, n: int = 480) -> tuple[np.ndarray, object]:
    """60 fps: every finger's PIP goes from +25 deg through 0 to -18 deg (thumb -35) and back, DIP -5..+25."""
    dof = synthetic_dof(n, rate_hz=60.0, seed=5)
    t = np.arange(n) / 60.0
    for f in range(5):
        low = -35.0 if f == 0 else -18.0
        dof[:, dof_index(f, 3)] = (25.0 + low) / 2 + (25.0 - low) / 2 * np.cos(2 * np.pi * t / (4.0 + f))
        dof[:, dof_index(f, 4)] = 10.0 + 15.0 * np.sin(2 * np.pi * t / (3.0 + f))
    assert _within_widened_limits(dof).all()
    return dof, forward_kinematics(shape, dof)


def test_continuity_follows_a_finger_into_hyperextension(shape: HandShape) -> None:
    """With a PipContinuity the live path stays on the true branch through 0 deg; frame by frame (and the
    batch) it does not; the flags and the ambiguity distance are the same either way."""
    dof, fk = _into_hyperextension(shape)
    ik = HandIK(shape)
    batch = ik.solve_batch(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    state = PipContinuity()
    pips = list(PIP_IDX)
    wrong_alone = 0
    for i in range(len(dof)):
        fr = ik.solve(fk.sensor_positions_mm[i], fk.sensor_quaternions_wxyz[i], continuity=state)
        assert np.abs(fr.joints_mm - fk.joints_mm[i]).max() < 1e-6, i
        np.testing.assert_array_equal(fr.joint_flags, batch.joint_flags[i])
        np.testing.assert_allclose(fr.pip_ambiguity_mm, batch.pip_ambiguity_mm[i], atol=1e-9, rtol=0)
        np.testing.assert_allclose(state.tracked[:, 0], dof[i, [dof_index(f, 3) for f in range(5)]], atol=1.0)  # lag
        wrong_alone += int(np.count_nonzero(np.linalg.norm(batch.joints_mm[i, pips] - fk.joints_mm[i, pips], axis=-1) > 1.0))
    assert wrong_alone > 100
    assert np.count_nonzero(batch.joint_flags[:, pips] & AMB) > 500
    # the choice rule alone is used with continuity=None, and after a reset
    i = int(np.argmax(np.linalg.norm(batch.joints_mm[:, pips] - fk.joints_mm[:, pips], axis=-1).max(axis=1)))
    alone = ik.solve(fk.sensor_positions_mm[i], fk.sensor_quaternions_wxyz[i])
    np.testing.assert_allclose(alone.joints_mm, batch.joints_mm[i], atol=1e-9, rtol=0)
    state.reset()
    assert np.isnan(state.tracked).all()
    fresh = ik.solve(fk.sensor_positions_mm[i], fk.sensor_quaternions_wxyz[i], continuity=state)
    np.testing.assert_allclose(fresh.joints_mm, batch.joints_mm[i], atol=1e-9, rtol=0)


def test_continuity_forgets_a_finger_whose_pip_is_not_computed(shape: HandShape) -> None:
    dof, fk = _into_hyperextension(shape, 10)
    ik = HandIK(shape)
    state = PipContinuity()
    ik.solve(fk.sensor_positions_mm[0], fk.sensor_quaternions_wxyz[0], continuity=state)
    ik.solve(fk.sensor_positions_mm[1], fk.sensor_quaternions_wxyz[1], continuity=state)
    assert np.isfinite(state.tracked).all()
    valid = np.ones(6, bool)
    valid[2] = False
    fr = ik.solve(fk.sensor_positions_mm[2], fk.sensor_quaternions_wxyz[2], valid, continuity=state)
    assert np.isnan(fr.pip_ambiguity_mm[2]) and np.isnan(state.tracked[2]).all()
    assert np.isfinite(np.delete(state.tracked, 2, axis=0)).all()
    # side_rule ignores the state (its choice is the rule)
    ik2 = HandIK(shape, options=IKOptions(pip_choice="side_rule"))
    before = state.tracked.copy()
    a = ik2.solve(fk.sensor_positions_mm[3], fk.sensor_quaternions_wxyz[3], continuity=state)
    b = ik2.solve(fk.sensor_positions_mm[3], fk.sensor_quaternions_wxyz[3])
    np.testing.assert_array_equal(a.joints_mm, b.joints_mm)
    assert not np.array_equal(before, state.tracked, equal_nan=True)  # still kept up to date


def test_compiled_kernel_with_continuity_bit_identical_to_its_python_source(shape: HandShape) -> None:
    """The continuity branch too: compiled kernel and its source run as Python give the same bits."""
    sk = HandIK(shape)._scalar
    py = getattr(sk._kernel, "py_func", None)
    if py is None:
        pytest.skip("numba JIT disabled (NUMBA_DISABLE_JIT): the kernel already runs as Python")
    py_sk = copy.copy(sk)
    py_sk._kernel = py
    _, fk = _into_hyperextension(shape, 300)
    sc, sp = np.full((5, 2), np.nan), np.full((5, 2), np.nan)
    for i in range(300):
        a = sk.solve(fk.sensor_positions_mm[i], fk.sensor_quaternions_wxyz[i], None, sc)
        b = py_sk.solve(fk.sensor_positions_mm[i], fk.sensor_quaternions_wxyz[i], None, sp)
        for x, y in zip(a, b, strict=True):
            assert x.dtype == y.dtype
            np.testing.assert_array_equal(np.ascontiguousarray(x).view(np.uint8), np.ascontiguousarray(y).view(np.uint8))
        np.testing.assert_array_equal(sc.view(np.uint64), sp.view(np.uint64))


def test_options_are_checked(shape: HandShape) -> None:
    with pytest.raises(ValueError, match="pip_choice"):
        HandIK(shape, options=IKOptions(pip_choice="best"))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="prior_margin_deg"):
        HandIK(shape, options=IKOptions(prior_margin_deg=-1.0))
    with pytest.raises(ValueError, match="ambiguity_tol_mm"):
        HandIK(shape, options=IKOptions(ambiguity_tol_mm=float("nan")))
    bad = {f: dict(v) for f, v in ANATOMICAL_LIMITS_DEG.items()}
    bad["ring"]["pip_flexion"] = (20.0, -10.0)
    with pytest.raises(ValueError, match="angle_limits_deg.*lo > hi"):
        HandIK(shape, options=IKOptions(angle_limits_deg=bad))
    with pytest.raises(ValueError, match="angle_limits_deg"):
        HandIK(shape, options=IKOptions(angle_limits_deg={"ring": {"pip_flexion": "x"}}))  # type: ignore[dict-item]


def test_custom_limits_change_the_choice(shape: HandShape) -> None:
    """A hypermobile subject's limits (PIP to -30 deg): the mirror of PIP 25 / DIP -25 becomes possible."""
    _, fk = _one_finger(shape, 3, 25.0, -25.0)
    err, flags, amb = _pip_error(shape, fk, 3)
    assert err < 1e-6 and amb == 0.0
    loose = {f: dict(v) for f, v in ANATOMICAL_LIMITS_DEG.items()}
    loose["ring"]["pip_flexion"] = (-30.0, 125.0)
    err, flags, amb = _pip_error(shape, fk, 3, angle_limits_deg=loose)
    assert flags & IKFlags.AMBIGUOUS and amb > 10.0


def test_checks_share_the_limits() -> None:
    assert checks.ANATOMICAL_LIMITS_DEG is ANATOMICAL_LIMITS_DEG
