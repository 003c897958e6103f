"""The live per-frame IK (numba kernel + Python angles) is bit-identical to the helper-based version it replaced.

Replay re-annotates recordings made by the previous per-frame code and must reproduce them bit for bit, so
on seeded clean, noisy and degenerate frames (every float by its bit pattern, every flag word exactly):
- ``HandIK.solve``, and the same path with the kernel's own source run as Python (the numba dispatcher's
  ``py_func``, what NUMBA_DISABLE_JIT=1 runs), are compared with a frozen copy of that code
  (hand_scalar_reference.py), with that code's choice between the two PIP solutions
  (``pip_choice="side_rule"``; the default anatomical prior chooses differently by design) and every flag
  but AMBIGUOUS, which that code did not have;
- the compiled kernel is compared with its Python source on every output buffer, including the
  intermediate angle inputs and normalised quaternions, so a compiler-side change (fastmath, FMA
  contraction, a numba upgrade) shows up as a kernel difference, not only as a changed end result.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hand_poses import random_dof
from hand_scalar_reference import ScalarIK as ReferenceScalarIK

from bighand_capture.hand._scalar import ScalarIK
from bighand_capture.hand.ik import HandIK, IKFlags, IKOptions
from bighand_capture.hand.kinematics import forward_kinematics, quat_to_matrix
from bighand_capture.hand.names import DIP_IDX, MCP_IDX, dof_index
from bighand_capture.hand.shape import HandShape
from bighand_capture.hand.synthetic import add_tracker_noise


def _frames(shape: HandShape, seed: int, n: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """Seeded frames: clean and noisy poses plus every degenerate case (missing/invalid sensors, straight
    fingers, hyperextended DIP, gimbal, beyond reach, too close, NaN/inf values, quantised quaternions)."""
    rng = np.random.default_rng(seed)
    dofs = random_dof(n, seed=seed)
    fingers = rng.integers(0, 5, n)
    for i in range(n):
        f, u = int(fingers[i]), rng.random()
        if u < 0.1:
            dofs[i, dof_index(f, 3)] = dofs[i, dof_index(f, 4)] = 0.0  # straight: COLLINEAR
        elif u < 0.15:
            dofs[i, dof_index(f, 3)], dofs[i, dof_index(f, 4)] = 10.0, -50.0  # SIDE_CONFLICT
        elif u < 0.18:
            dofs[i, dof_index(f, 1)] = 90.0  # GIMBAL
        elif u < 0.25:
            dofs[i, dof_index(f, 3)], dofs[i, dof_index(f, 4)] = rng.uniform(0, 5), rng.uniform(0, 5)  # nearly flat
    fk = forward_kinematics(shape, dofs)
    pos, quat = add_tracker_noise(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz, position_rms_mm=0.5,
                                  orientation_rms_deg=0.3, seed=seed)  # fmt: skip
    pos, quat = np.array(pos), np.array(quat)
    pos[::2], quat[::2] = fk.sensor_positions_mm[::2], fk.sensor_quaternions_wxyz[::2]  # half noise-free
    out: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = []
    for i in range(n):
        p, q, v = pos[i].copy(), quat[i].copy(), np.ones(6, bool)
        f, s = int(rng.integers(0, 5)), int(rng.integers(0, 6))
        kind = i % 13
        if kind == 4:
            v[s] = False
        elif kind == 5:
            p[s, int(rng.integers(0, 3))] = (np.nan, np.inf, -np.inf)[int(rng.integers(0, 3))]
        elif kind == 6:
            q[s] *= (0.5, 1.04, 0.96, 0.0, 1.06)[int(rng.integers(0, 5))]
        elif kind == 7:
            p[f] += rng.uniform(0, 45) * (quat_to_matrix(q[f]) @ shape.fingers[f].sensor_axis_along_finger)
        elif kind == 8:
            p[f] += rng.uniform(0.8, 1.0) * (fk.joints_mm[i, MCP_IDX[f]] - fk.joints_mm[i, DIP_IDX[f]])
        elif kind == 9:
            v[5] = v[0] = False
        elif kind == 10:
            q[s, 2] = np.nan
        elif kind == 11:
            q = np.round(q * 8192) / 8192
        elif kind == 12:
            p[5] = np.nan
        out.append((p, q, v if i % 3 or kind in (4, 9) else None))
    return out


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _python_kernel(sk: ScalarIK) -> Callable[..., Any]:
    """The kernel's source as plain Python (skips when numba's JIT is off: then nothing is compiled)."""
    py = getattr(sk._kernel, "py_func", None)
    if py is None:
        pytest.skip("numba JIT disabled (NUMBA_DISABLE_JIT): the kernel already runs as Python")
    return py


def _with_python_kernel(sk: ScalarIK) -> ScalarIK:
    """A copy of ``sk`` whose ``solve`` runs the kernel's Python source instead of the compiled code
    (``sk`` itself when numba's JIT is off: its kernel is the Python source already)."""
    py = getattr(sk._kernel, "py_func", None)
    if py is None:
        return sk
    py_sk = copy.copy(sk)
    py_sk._kernel = py
    return py_sk


def _run_kernel(kernel: Callable[..., Any], sk: ScalarIK, pos: np.ndarray, quat: np.ndarray,
                valid: np.ndarray | None) -> tuple[bool, list[np.ndarray]]:  # fmt: skip
    """One raw kernel call as ``ScalarIK.solve`` makes it -> (palm usable, every output buffer).

    The buffers ``solve`` leaves uninitialised (angle inputs, quaternions) start as NaN here, so rows the
    kernel does not write compare equal too.
    """
    out = [np.full(63, np.nan), np.zeros(21, np.uint32), np.full(31, np.nan), np.zeros(31, np.uint32),
           np.full(5, np.nan), np.full((5, 10), np.nan), np.full((6, 4), np.nan), np.full(5, np.nan)]  # fmt: skip
    given = np.ones(6, np.bool_) if valid is None else np.ascontiguousarray(valid, dtype=np.bool_)
    no_continuity = np.full((5, 2), np.nan)
    palm_ok = kernel(np.ascontiguousarray(pos, dtype=np.float64), np.ascontiguousarray(quat, dtype=np.float64), given,
                     sk._fc, sk._pc, *sk.kernel_options(), no_continuity, False, *out)  # fmt: skip
    return bool(palm_ok), out


@pytest.mark.parametrize("pip_plane", ["tdm", "sensor"])
@pytest.mark.parametrize("collinear_tol_mm", [1.0, 0.0])
def test_live_path_bit_identical_to_previous_version(shape: HandShape, left_shape: HandShape, pip_plane: str,
                                                     collinear_tol_mm: float) -> None:  # fmt: skip
    """``HandIK.solve`` (compiled kernel) and the same path on the kernel's Python source reproduce the frozen
    helper-based version bit for bit, and the frames reach every flag (so every branch was compared)."""
    opt = IKOptions(pip_plane=pip_plane, collinear_tol_mm=collinear_tol_mm, pip_choice="side_rule")
    new_bits = np.uint32(IKFlags.AMBIGUOUS)  # flags the frozen code did not have
    for s, seed in ((shape, 1), (left_shape, 2)):
        ik = HandIK(s, options=opt)
        ref = ReferenceScalarIK(ik.frames, opt)
        py_sk = _with_python_kernel(ik._scalar)
        seen = 0
        for pos, quat, valid in _frames(s, seed, 400):
            fr = ik.solve(pos, quat, valid)
            j, d, jf, df, ex = ref.solve(pos, quat, None if valid is None else np.asarray(valid, bool))
            py = py_sk.solve(pos, quat, None if valid is None else np.asarray(valid, bool))
            for got in ((fr.joints_mm, fr.dof, fr.joint_flags, fr.dof_flags, fr.reach_excess_mm), py):
                np.testing.assert_array_equal(_bits(got[0]), _bits(j))
                np.testing.assert_array_equal(_bits(got[1]), _bits(d))
                np.testing.assert_array_equal(got[2] & ~new_bits, jf)
                np.testing.assert_array_equal(got[3] & ~new_bits, df)
                np.testing.assert_array_equal(_bits(got[4]), _bits(ex))
                assert got[2].dtype == np.uint32 and got[3].dtype == np.uint32
                assert got[0].shape == (21, 3) and got[1].shape == (31,) and got[4].shape == (5,)
            seen |= int(np.bitwise_or.reduce(jf)) | int(np.bitwise_or.reduce(df))
        expected = IKFlags.SENSOR_MISSING | IKFlags.SENSOR_INVALID | IKFlags.BEYOND_REACH | IKFlags.TOO_CLOSE
        expected |= IKFlags.GIMBAL | IKFlags.NOT_COMPUTED
        if pip_plane == "tdm":
            expected |= IKFlags.SIDE_CONFLICT | (IKFlags.COLLINEAR if collinear_tol_mm > 0 else 0)
        assert seen & expected == expected, IKFlags(seen)


@pytest.mark.parametrize("pip_plane", ["tdm", "sensor"])
def test_compiled_kernel_bit_identical_to_its_python_source(shape: HandShape, left_shape: HandShape,
                                                            pip_plane: str) -> None:  # fmt: skip
    """Every output buffer of the compiled kernel has the bits its source gives when run as Python."""
    opt = IKOptions(pip_plane=pip_plane)
    palm_seen: set[bool] = set()
    for s, seed in ((shape, 5), (left_shape, 6)):
        sk = HandIK(s, options=opt)._scalar
        compiled, python = sk._kernel, _python_kernel(sk)
        assert compiled is not python
        for pos, quat, valid in _frames(s, seed, 300):
            ok_c, out_c = _run_kernel(compiled, sk, pos, quat, valid)
            ok_p, out_p = _run_kernel(python, sk, pos, quat, valid)
            assert ok_c == ok_p
            palm_seen.add(ok_c)
            for got, want in zip(out_c, out_p, strict=True):
                assert got.dtype == want.dtype and got.shape == want.shape
                if got.dtype == np.float64:
                    np.testing.assert_array_equal(_bits(got), _bits(want))
                else:
                    np.testing.assert_array_equal(got, want)
    assert palm_seen == {True, False}


def test_live_path_accepts_any_layout(shape: HandShape) -> None:
    """Non-contiguous, float32, list and Fortran-ordered inputs give the same bits as the contiguous ones."""
    ik = HandIK(shape)
    pos, quat, _ = _frames(shape, 3, 1)[0]
    a = ik.solve(pos, quat)
    big_p = np.zeros((6, 6))
    big_p[:, ::2] = pos
    big_q = np.zeros((6, 8))
    big_q[:, ::2] = quat
    for p, q, v in ((big_p[:, ::2], big_q[:, ::2], None), (np.asfortranarray(pos), np.asfortranarray(quat), None),
                    (pos.tolist(), quat.tolist(), [1, 1, 1, 1, 1, 1]), (pos, quat, np.ones((2, 6), bool)[:, 0:6][0])):  # fmt: skip
        b = ik.solve(p, q, v)  # type: ignore[arg-type]
        np.testing.assert_array_equal(_bits(a.joints_mm), _bits(b.joints_mm))
        np.testing.assert_array_equal(_bits(a.dof), _bits(b.dof))
        np.testing.assert_array_equal(a.joint_flags, b.joint_flags)


def test_live_frames_do_not_share_buffers(shape: HandShape) -> None:
    """Each call returns fresh arrays (a consumer may keep or modify a frame)."""
    ik = HandIK(shape)
    pos, quat, _ = _frames(shape, 4, 1)[0]
    a = ik.solve(pos, quat)
    keep = a.joints_mm.copy()
    b = ik.solve(pos + 1.0, quat)
    np.testing.assert_array_equal(a.joints_mm, keep)
    for x, y in ((a.joints_mm, b.joints_mm), (a.dof, b.dof), (a.joint_flags, b.joint_flags),
                 (a.dof_flags, b.dof_flags), (a.reach_excess_mm, b.reach_excess_mm)):  # fmt: skip
        assert not np.shares_memory(x, y)
