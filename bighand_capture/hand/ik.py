"""Online IK (paper section 3.1, DESIGN.md 6): six sensor poses -> 21 joints and 31 dof, per frame or batched.

- Wrist and MCPs: the palm sensor S6's pose applied to the shape.
- TIP = L(S) + l1 V1 + r V2, DIP = L(S) - l2 V1 + r V2 from each nail sensor (V1, V2 mapped to the
  tracker frame by the sensor's rotation).
- PIP: in the plane of T, D, M the point with |P - D| and |P - M| the bone lengths (circle-circle
  intersection). When T, D, M are collinear (a straight finger, a common pose) that plane is undefined
  and the nail sensor's plane (through D, spanned by V1 and V2) is used, flagged COLLINEAR.
  ``pip_plane="sensor"`` always uses the sensor's plane (an option beyond the paper: no collinear case).
- Which of the two intersections: both fit the sensors equally (mirror images about line MD; the DIP,
  TIP and MCP do not move, the PIP and MCP/PIP/DIP flexion do). The paper's rule (4) puts P on the other
  side of MD from T; right for a flexed PIP unless the DIP is hyperextended past the middle bone's angle,
  wrong for a hyperextended PIP unless the DIP is nearly straight (PIP -5 deg, DIP +20 deg: 3 mm off).
  ``pip_choice="prior"`` (default) chooses by anatomy and continuity: a solution whose MCP/PIP/DIP
  flexion lies outside the anatomical limits (limits.py) widened by ``prior_margin_deg`` is impossible
  and loses; between two possible ones the caller's ``PipContinuity`` decides (live path: the side of the
  PIP flexion tracked over the previous frames: the subject's own motion outranks population limits),
  else the one within the unwidened limits, else the plane's own rule (T-D-M plane: the paper's rule;
  sensor plane: the flexed side). bench/ik_ambiguity.py measures each rule.
  ``pip_choice="side_rule"`` is the previous versions' choice (paper rule in the T-D-M plane, flexed side
  in the sensor's plane and in the collinear fallback), kept for comparison (bench/ik_ambiguity.py).
  So ``pip_plane="sensor"`` gives the paper's answer on noise-free data only without hyperextension:
  with ``side_rule`` the sensor plane gives the flexed solution whatever the truth, the T-D-M plane the
  solution whose DIP is nearer straight (a flexed PIP unless its DIP is hyperextended past the middle
  bone's angle to line MCP-DIP, a hyperextended one only with a DIP bent less than that angle); a
  hyperextended PIP with a DIP bent more (PIP -5 deg, DIP +20 deg) neither recovers.
- Ambiguity is always reported, whatever the rule: ``pip_ambiguity_mm`` (per finger) is the distance
  from the reported PIP to the other solution when that one is anatomically possible (within the limits
  widened by ``prior_margin_deg``), 0 when it is not (or the finger is straight), and the PIP carries
  AMBIGUOUS when it exceeds ``ambiguity_tol_mm``. Hence on noise-free hands within the widened limits
  every joint more than ``ambiguity_tol_mm`` from the truth is flagged (tests/hand/test_hand_ik_ambiguity.py).
- Degenerate geometry never yields a silent guess: every joint carries ``IKFlags`` bits with a reason
  (``describe_flags``); a joint that cannot be computed is NaN with ``NOT_COMPUTED``.

``HandIK.solve_batch`` is the vectorised path (numpy over frames in chunks of 8192, for
replay/re-annotation; no continuity);
``HandIK.solve`` is the per-frame path for the live service: the same algorithm as one numba kernel plus
the angles on Python floats (_scalar.py; ~30 us per frame), because numpy's per-call overhead dominates a
batch of one. Tests check both agree (joints to 1e-9 mm, identical flags) on random and on degenerate
frames, and that ``solve`` with ``pip_choice="side_rule"`` is bit-identical to the previous per-frame code
(every float; every flag but AMBIGUOUS).
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from collections.abc import Mapping
from typing import TYPE_CHECKING, Literal

import numpy as np

from bighand_capture.hand import _scalar
from bighand_capture.hand import _soa as V
from bighand_capture.hand._scalar import ScalarIK
from bighand_capture.hand.kinematics import ShapeFrames, finger_angles_soa, shape_frames
from bighand_capture.hand.limits import flexion_limits
from bighand_capture.hand.names import (
    DIP_IDX,
    FINGERS,
    JOINT_NAMES,
    MCP_IDX,
    N_DOF,
    N_JOINTS,
    PALM_SENSOR,
    PIP_IDX,
    SENSOR_NAMES,
    TIP_IDX,
    WRIST,
)
from bighand_capture.hand.shape import HandShape
from drivers.trakstar.types import UNHEALTHY_FLAGS

if TYPE_CHECKING:
    from bighand_capture.calibration.file import Calibration

MCP_SLICE = slice(1, 6)
PIP_SLICE = slice(6, 21, 3)
DIP_SLICE = slice(7, 21, 3)
TIP_SLICE = slice(8, 21, 3)
assert tuple(range(21)[PIP_SLICE]) == PIP_IDX and tuple(range(21)[DIP_SLICE]) == DIP_IDX
assert tuple(range(21)[TIP_SLICE]) == TIP_IDX and tuple(range(21)[MCP_SLICE]) == MCP_IDX


_TANGENT_MM = 1e-10
_CHUNK_FRAMES = 8192


class IKFlags(enum.IntFlag):
    """Per-joint (and per-dof) findings of the IK. Bits combine; NONE = clean."""

    NONE = 0
    SENSOR_MISSING = 0x1  # a sensor this value depends on was marked invalid/unhealthy by the caller
    SENSOR_INVALID = 0x2  # a sensor this value depends on had a non-finite pose or a non-unit quaternion
    COLLINEAR = 0x4  # T, D, M (nearly) collinear: PIP plane taken from the nail sensor's axes
    BEYOND_REACH = 0x8  # |M - D| > MCP-PIP + PIP-DIP: PIP placed on segment MD (within reach_tol_mm)
    TOO_CLOSE = 0x10  # |M - D| < |MCP-PIP - PIP-DIP| (or ~0): the circles do not meet, no PIP
    SIDE_CONFLICT = 0x20  # the nail sensor's flexion axis disagrees with the paper's side rule
    TWIST_UNDEFINED = 0x40  # dof: straight finger and no flexion axis: MCP twist undefined
    GIMBAL = 0x80  # dof: MCP flexion at +-90 deg: abduction and twist not separable
    NOT_COMPUTED = 0x100  # the value is NaN (see the other bits for why)
    AMBIGUOUS = 0x200  # PIP: its mirror about line MCP-DIP fits the sensors too, is anatomically possible,
    # and lies more than ambiguity_tol_mm away (the distance: pip_ambiguity_mm)


_FLAG_TEXT = {
    IKFlags.SENSOR_MISSING: "a sensor it depends on is missing or unhealthy",
    IKFlags.SENSOR_INVALID: "a sensor it depends on reported a non-finite pose or a non-unit quaternion",
    IKFlags.COLLINEAR: "TIP, DIP and MCP collinear: finger plane taken from the nail sensor axes",
    IKFlags.BEYOND_REACH: "MCP-DIP distance exceeds the two bone lengths: PIP clamped onto segment MCP-DIP",
    IKFlags.TOO_CLOSE: "MCP-DIP distance too short for the two bone lengths: no PIP solution",
    IKFlags.SIDE_CONFLICT: "nail sensor says the finger bends the other way than the side rule assumes",
    IKFlags.TWIST_UNDEFINED: "straight finger: MCP twist undefined",
    IKFlags.GIMBAL: "MCP flexion at +-90 deg: abduction and twist not separable",
    IKFlags.NOT_COMPUTED: "not computed (NaN)",
    IKFlags.AMBIGUOUS: "PIP ambiguous: its mirror about line MCP-DIP fits the sensors too (distance in pip_ambiguity_mm)",
}


# the scalar live path uses plain ints for speed; they must be the same bits
for _name in ("SENSOR_MISSING", "SENSOR_INVALID", "COLLINEAR", "BEYOND_REACH", "TOO_CLOSE", "SIDE_CONFLICT", "GIMBAL",
              "NOT_COMPUTED", "AMBIGUOUS"):  # fmt: skip
    assert getattr(_scalar, _name) == IKFlags[_name], _name
assert _scalar._TANGENT_MM == _TANGENT_MM


def describe_flags(flags: int) -> list[str]:
    """Human-readable reasons for a flag word (empty when clean)."""
    return [text for bit, text in _FLAG_TEXT.items() if flags & bit]


@dataclass(frozen=True, slots=True)
class IKOptions:
    """Tunables of the IK; defaults suit trakSTAR noise (1.4 mm, 0.5 deg RMS). See the module docstring."""

    pip_plane: Literal["tdm", "sensor"] = "tdm"  # paper's plane of T, D, M, or the nail sensor's plane
    collinear_tol_mm: float = 1.0  # T closer than this to line MD counts as collinear
    reach_tol_mm: float = 5.0  # beyond-reach excess clamped (flagged); more than this: NOT_COMPUTED
    quat_norm_tol: float = 0.05  # |1 - |q|| above this marks the sensor invalid (14-bit words: ~1e-3)
    pip_choice: Literal["prior", "side_rule"] = "prior"  # which PIP solution: anatomy (+ continuity), or the old rule
    #: {finger: {dof: (lo, hi) deg}} the prior's MCP/PIP/DIP flexion limits (default limits.ANATOMICAL_LIMITS_DEG)
    angle_limits_deg: Mapping[str, Mapping[str, tuple[float, float]]] | None = None
    prior_margin_deg: float = 10.0  # a PIP solution within the limits widened by this is possible (flagged)
    ambiguity_tol_mm: float = 1.0  # AMBIGUOUS when the possible alternative lies further than this


@dataclass(frozen=True)
class IKBatch:
    """IK of N frames. NaN where not computed; flags as uint32 IKFlags words."""

    joints_mm: np.ndarray  # (N, 21, 3) tracker (transmitter) frame, mm
    dof: np.ndarray  # (N, 31) names.DOF_NAMES: wrist mm, global rotvec deg, finger angles deg
    joint_flags: np.ndarray  # (N, 21) uint32
    dof_flags: np.ndarray  # (N, 31) uint32
    reach_excess_mm: np.ndarray  # (N, 5) |M-D| - (b1 + b2) when positive, else 0 (diagnostic)
    joints_camera_mm: np.ndarray | None = None  # (N, 21, 3) camera frame when a calibration was given
    #: (N, 5) mm: distance from the PIP to its possible mirror solution (0: none; NaN: PIP not computed)
    pip_ambiguity_mm: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        """(N, 21) True where the joint was computed."""
        return (self.joint_flags & IKFlags.NOT_COMPUTED) == 0

    def __len__(self) -> int:
        return int(self.joints_mm.shape[0])

    def frame(self, i: int) -> IKFrame:
        """Frame ``i`` as an IKFrame."""
        return IKFrame(
            joints_mm=self.joints_mm[i],
            dof=self.dof[i],
            joint_flags=self.joint_flags[i],
            dof_flags=self.dof_flags[i],
            reach_excess_mm=self.reach_excess_mm[i],
            joints_camera_mm=None if self.joints_camera_mm is None else self.joints_camera_mm[i],
            pip_ambiguity_mm=None if self.pip_ambiguity_mm is None else self.pip_ambiguity_mm[i],
        )


@dataclass(frozen=True)
class IKFrame:
    """IK of one frame (the arrays of IKBatch without the leading axis)."""

    joints_mm: np.ndarray  # (21, 3)
    dof: np.ndarray  # (31,)
    joint_flags: np.ndarray  # (21,) uint32
    dof_flags: np.ndarray  # (31,) uint32
    reach_excess_mm: np.ndarray  # (5,)
    joints_camera_mm: np.ndarray | None = None
    pip_ambiguity_mm: np.ndarray | None = None  # (5,) mm, see IKBatch

    @property
    def valid(self) -> np.ndarray:
        """(21,) True where the joint was computed."""
        return (self.joint_flags & IKFlags.NOT_COMPUTED) == 0

    @property
    def ok(self) -> bool:
        """True when every joint was computed."""
        return bool(np.all(self.valid))

    def reasons(self) -> dict[str, list[str]]:
        """{joint name: reasons} for every flagged joint (for logs and the status CLI)."""
        return {JOINT_NAMES[i]: describe_flags(int(f)) for i, f in enumerate(self.joint_flags) if f}


# which sensors each joint depends on: wrist/MCPs on S6; PIP on S6 + its nail; DIP/TIP on the nail
_JOINT_SENSORS: list[tuple[int, ...]] = [(PALM_SENSOR,)] * 6 + [()] * 15
for _f in range(5):
    _JOINT_SENSORS[PIP_IDX[_f]] = (PALM_SENSOR, _f)
    _JOINT_SENSORS[DIP_IDX[_f]] = (_f,)
    _JOINT_SENSORS[TIP_IDX[_f]] = (_f,)
#: (21, 6) bool: joint j depends on sensor s
JOINT_SENSOR_DEPENDENCY = np.zeros((N_JOINTS, 6), dtype=bool)
for _j, _ss in enumerate(_JOINT_SENSORS):
    JOINT_SENSOR_DEPENDENCY[_j, list(_ss)] = True


@dataclass(frozen=True)
class _Rows:
    """HandIK._const_rows: per-finger constants broadcast to (n, 5)."""

    mcp_s6: V.Vec
    v1: V.Vec
    v2: V.Vec
    v3: V.Vec
    r: np.ndarray
    l1: np.ndarray
    minus_l2: np.ndarray
    b1: np.ndarray
    b2: np.ndarray
    prior: np.ndarray  # (8, n, 5) _scalar.prior_constants


class PipContinuity:
    """The live path's memory of each finger's PIP (for ``HandIK.solve``; one per stream of frames).

    ``tracked`` (5, 2): per finger the tracked PIP flexion (deg, negative = hyperextended) and its rate
    (deg per frame), NaN when unknown: an alpha-beta filter (_scalar.CONT_ALPHA, CONT_BETA) on the
    flexion of the solutions reported. When both PIP solutions are anatomically possible, the one on the
    side of the flexion it predicts for this frame is taken: a finger straightening through 0 deg into
    hyperextension continues there (the previous choice alone would bounce it back), and noise near
    0 deg (where the bend is ill-conditioned: 0.4 mm on MCP-DIP is ~8 deg at 10 deg) needs a sustained
    trend to change sides. Limits: a finger that stops at exactly straight and bends back is taken to have
    crossed (indistinguishable at the turn), and a wrong side is kept until that solution becomes
    impossible; both stay flagged AMBIGUOUS. A finger whose PIP was not computed forgets its history.
    The caller owns it and calls ``reset`` at a discontinuity (a new recording), so a replay of the same
    frames repeats it.
    """

    __slots__ = ("tracked",)

    def __init__(self) -> None:
        self.tracked = np.full((5, 2), np.nan)

    def reset(self) -> None:
        """Forget every finger's history."""
        self.tracked[:] = np.nan


class HandIK:
    """IK for one subject's hand shape (and optionally a tracker->camera calibration).

    Construct once per session; ``solve`` per live frame, ``solve_batch`` for arrays of frames.
    Thread-safe (no mutable state after construction but a cache of constants; the continuity state is the
    caller's). The first construction in a process imports numba
    and loads (or, after a code change, compiles) the per-frame kernel: ~0.8 s, so the first live frame
    does not pay it.
    """

    def __init__(
        self,
        shape: HandShape,
        calibration: Calibration | None = None,
        options: IKOptions | None = None,
    ) -> None:
        self.shape = shape
        self.frames: ShapeFrames = shape_frames(shape)
        self.calibration = calibration
        self.options = options or IKOptions()
        opt = self.options
        if opt.pip_plane not in ("tdm", "sensor"):
            raise ValueError(f"IKOptions.pip_plane: expected 'tdm' or 'sensor', got {opt.pip_plane!r}")
        if opt.pip_choice not in ("prior", "side_rule"):
            raise ValueError(f"IKOptions.pip_choice: expected 'prior' or 'side_rule', got {opt.pip_choice!r}")
        for name in ("collinear_tol_mm", "reach_tol_mm", "prior_margin_deg", "ambiguity_tol_mm"):
            if not getattr(opt, name) >= 0.0:
                raise ValueError(f"IKOptions.{name}: must be >= 0, got {getattr(opt, name)!r}")
        if not 0.0 < opt.quat_norm_tol < 1.0:
            raise ValueError(f"IKOptions.quat_norm_tol: must be in (0, 1), got {opt.quat_norm_tol!r}")
        try:
            self.flexion_limits_deg = flexion_limits(opt.angle_limits_deg)  # (5, 6) MCP, PIP, DIP (lo, hi)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"IKOptions.angle_limits_deg: expected {{finger: {{dof: (lo, hi)}}}} in deg ({exc})") from None
        if not np.all(self.flexion_limits_deg[:, 0::2] <= self.flexion_limits_deg[:, 1::2]):
            raise ValueError(f"IKOptions.angle_limits_deg: a (lo, hi) pair has lo > hi: {self.flexion_limits_deg.tolist()}")
        self._prior = _scalar.prior_constants(self.flexion_limits_deg, opt.prior_margin_deg + _scalar.LIMIT_EPS_DEG,
                                              self.frames.bones[:, 0])  # fmt: skip
        self._scalar = ScalarIK(self.frames, self.options, self._prior)
        self._rows: dict[int, _Rows] = {}

    def _const_rows(self, n: int) -> _Rows:
        """The shape's per-finger constants as full (n, 5) arrays, kept for the last two batch sizes (the
        chunk and a tail). An operation between an (n, 5) array and a (5,) row costs ~3x one between two
        (n, 5) arrays (numpy's inner loop then runs over the 5 only); _solve does ~100 of them. Same values,
        so the same results; ~11 MB for a chunk of 8192 frames."""
        rows = self._rows.get(n)
        if rows is None:
            sf = self.frames

            def full(row: np.ndarray) -> np.ndarray:
                return np.ascontiguousarray(np.broadcast_to(row, (n, 5)))

            def vec(a: np.ndarray) -> V.Vec:
                return (full(a[:, 0]), full(a[:, 1]), full(a[:, 2]))

            rows = _Rows(
                mcp_s6=vec(sf.mcp_s6), v1=vec(sf.v1), v2=vec(sf.v2), v3=vec(sf.v3), r=full(sf.r), l1=full(sf.l1),
                minus_l2=full(-sf.l2), b1=full(sf.bones[:, 0]), b2=full(sf.bones[:, 1]),
                prior=np.ascontiguousarray(np.broadcast_to(self._prior.T[:, None, :], (8, n, 5))))  # fmt: skip
            kept = dict(self._rows) if len(self._rows) < 2 else {}
            kept[n] = rows
            self._rows = kept  # one assignment: another thread sees the old or the new dict, never a half-made one
        return rows

    # -- per frame -----------------------------------------------------------------------------------
    def solve(
        self,
        positions_mm: np.ndarray,
        quaternions_wxyz: np.ndarray,
        valid: np.ndarray | None = None,
        continuity: PipContinuity | None = None,
    ) -> IKFrame:
        """IK of one frame: positions (6, 3) mm, quaternions (6, 4) wxyz, valid (6,) bool (S1..S6).

        ``continuity``: the previous frames' PIP choices (updated here); None decides each frame alone,
        as ``solve_batch`` does. Only used with ``pip_choice="prior"``.
        """
        pos = np.asarray(positions_mm, dtype=np.float64)
        quat = np.asarray(quaternions_wxyz, dtype=np.float64)
        if pos.shape != (6, 3):
            raise ValueError(f"positions_mm: expected shape (6, 3) (sensors {', '.join(SENSOR_NAMES)}), got {pos.shape}")
        if quat.shape != (6, 4):
            raise ValueError(f"quaternions_wxyz: expected shape (6, 4), got {quat.shape}")
        if valid is not None:
            valid = np.asarray(valid, dtype=bool)
            if valid.shape != (6,):
                raise ValueError(f"valid: expected shape (6,), got {valid.shape}")
        cs = None if continuity is None else continuity.tracked
        joints, dof, jflags, dflags, excess, amb = self._scalar.solve(pos, quat, valid, cs)
        cam = None if self.calibration is None else self.calibration.tracker_to_camera(joints)
        return IKFrame(joints, dof, jflags, dflags, excess, cam, amb)

    def solve_vectorised_frame(
        self, positions_mm: np.ndarray, quaternions_wxyz: np.ndarray, valid: np.ndarray | None = None
    ) -> IKFrame:
        """One frame through the batched code (a reference for ``solve``; slower per frame)."""
        v = None if valid is None else np.asarray(valid, dtype=bool).reshape(1, 6)
        return self.solve_batch(np.asarray(positions_mm)[None], np.asarray(quaternions_wxyz)[None], v).frame(0)

    # -- batched -------------------------------------------------------------------------------------
    def solve_batch(
        self,
        positions_mm: np.ndarray,
        quaternions_wxyz: np.ndarray,
        valid: np.ndarray | None = None,
    ) -> IKBatch:
        """IK of N frames: positions (N, 6, 3) mm, quaternions (N, 6, 4) wxyz, valid (N, 6) bool."""
        pos = np.asarray(positions_mm, dtype=np.float64)
        quat = np.asarray(quaternions_wxyz, dtype=np.float64)
        if pos.ndim != 3 or pos.shape[1:] != (6, 3):
            raise ValueError(f"positions_mm: expected shape (N, 6, 3), got {pos.shape}")
        n = pos.shape[0]
        if quat.shape != (n, 6, 4):
            raise ValueError(f"quaternions_wxyz: expected shape ({n}, 6, 4), got {quat.shape}")
        if valid is None:
            given = np.ones((n, 6), dtype=bool)
        else:
            given = np.asarray(valid, dtype=bool)
            if given.shape != (n, 6):
                raise ValueError(f"valid: expected shape ({n}, 6), got {given.shape}")
        if n <= _CHUNK_FRAMES:
            return self._solve(pos, quat, given)
        # chunks keep the ~400 intermediate arrays in cache (2x faster than one pass over 100k frames)
        parts = [self._solve(pos[i : i + _CHUNK_FRAMES], quat[i : i + _CHUNK_FRAMES], given[i : i + _CHUNK_FRAMES])
                 for i in range(0, n, _CHUNK_FRAMES)]  # fmt: skip
        return IKBatch(
            joints_mm=np.concatenate([p.joints_mm for p in parts]),
            dof=np.concatenate([p.dof for p in parts]),
            joint_flags=np.concatenate([p.joint_flags for p in parts]),
            dof_flags=np.concatenate([p.dof_flags for p in parts]),
            reach_excess_mm=np.concatenate([p.reach_excess_mm for p in parts]),
            joints_camera_mm=None if self.calibration is None else np.concatenate([p.joints_camera_mm for p in parts]),  # type: ignore[misc]
            pip_ambiguity_mm=np.concatenate([p.pip_ambiguity_mm for p in parts]),  # type: ignore[misc]
        )

    def _solve(self, pos: np.ndarray, quat: np.ndarray, given: np.ndarray) -> IKBatch:
        """The batched IK on checked arrays, structure-of-arrays (see _soa for why)."""
        sf = self.frames
        opt = self.options
        n = pos.shape[0]
        u32 = np.uint32

        # -- sensor sanity: finite, unit quaternion ---------------------------------------------------
        pc = np.ascontiguousarray(pos.transpose(2, 0, 1))  # (3, N, 6)
        qc = np.ascontiguousarray(quat.transpose(2, 0, 1))  # (4, N, 6)
        with np.errstate(invalid="ignore", over="ignore"):
            qn = np.sqrt(qc[0] * qc[0] + qc[1] * qc[1] + qc[2] * qc[2] + qc[3] * qc[3])
            finite = np.isfinite(pc[0]) & np.isfinite(pc[1]) & np.isfinite(pc[2]) & np.isfinite(qn)
            sane = finite & (np.abs(qn - 1.0) <= opt.quat_norm_tol)
            usable = given & sane
            all_usable = bool(usable.all())
            if all_usable:
                inv = 1.0 / qn
                qw, qx, qy, qz = qc[0] * inv, qc[1] * inv, qc[2] * inv, qc[3] * inv
                px, py, pz = pc[0], pc[1], pc[2]
            else:  # neutral values where unusable, so the maths below stays finite; results masked later
                inv = 1.0 / np.where(usable, qn, 1.0)
                qw = np.where(usable, qc[0] * inv, 1.0)
                qx, qy, qz = (np.where(usable, qc[k] * inv, 0.0) for k in (1, 2, 3))
                px, py, pz = (np.where(usable, pc[k], 0.0) for k in range(3))

        # -- palm: wrist and MCPs -------------------------------------------------------------------
        q6 = (qw[:, 5:6], qx[:, 5:6], qy[:, 5:6], qz[:, 5:6])
        r6 = V.quat_matrix(*q6)  # components (N, 1)
        t6 = (px[:, 5:6], py[:, 5:6], pz[:, 5:6])
        wrist = V.add(V.matvec(r6, tuple(sf.wrist_s6)), t6)  # (N, 1)
        rows = self._const_rows(n)
        mcp = V.add(V.matvec(r6, rows.mcp_s6), t6)  # (N, 5)

        # -- nails: TIP and DIP -------------------------------------------------------------------------
        rf = V.quat_matrix(qw[:, :5], qx[:, :5], qy[:, :5], qz[:, :5])  # components (N, 5)
        v1 = V.matvec(rf, rows.v1)
        v2 = V.matvec(rf, rows.v2)
        x_sensor = V.matvec(rf, rows.v3)  # flexion axis per the nail sensor
        loc = (px[:, :5], py[:, :5], pz[:, :5])
        off = V.axpy(rows.r, v2, loc)
        tip = V.axpy(rows.l1, v1, off)
        dip = V.axpy(rows.minus_l2, v1, off)

        # -- PIP: circle-circle in the finger plane ------------------------------------------------------
        b1 = rows.b1
        b2 = rows.b2
        md = V.sub(dip, mcp)
        c_tdm = V.cross(md, V.sub(tip, mcp))  # normal of plane T, D, M; |c| = |MD| * dist(T, line MD)
        d_md = V.norm(md)
        t_off_line = V.norm(c_tdm) / np.where(d_md > 1e-9, d_md, 1.0)
        collinear = t_off_line < opt.collinear_tol_mm
        prior = opt.pip_choice == "prior"
        if opt.pip_plane == "tdm":
            # oriented so that T is on the negative side: P goes to the positive side (paper rule (4))
            x_tdm = V.normalize(c_tdm)
            axis = V.where(collinear, x_sensor, x_tdm)
            # the normal against the nail sensor's flexion axis: rule (4) puts P on the hyperextended side
            side_conflict = ~collinear & (V.dot(x_tdm, x_sensor) < 0.0)
            if prior:  # orient the normal as the flexion axis: +w below is then the flexed side
                axis = V.where(side_conflict, V.scale(x_tdm, -1.0), axis)
        else:
            axis = x_sensor
            side_conflict = np.zeros_like(collinear)
        # plane through D with normal `axis`; M projected into it (exactly in it for the T-D-M plane)
        h_m = V.dot(V.sub(mcp, dip), axis)
        m_in = V.axpy(-h_m, axis, mcp)
        b1p_sq = b1 * b1 - h_m * h_m
        b1p = np.sqrt(np.maximum(b1p_sq, 0.0))
        e = V.sub(dip, m_in)
        d = V.norm(e)
        dd = np.where(d > 1e-9, d, 1.0)
        u = V.scale(e, 1.0 / dd)
        w = V.cross(u, axis)  # in-plane, perpendicular to MD; the side where PIP flexion is positive (see flip)
        excess = d - (b1p + b2)
        too_close = (d < np.abs(b1p - b2)) | (d <= 1e-9) | (b1p_sq <= 0.0)
        # |excess| below _TANGENT_MM counts as exactly tangent (a straight finger): at tangency h = sqrt(~excess)
        # turns 1e-13 mm of rounding into 1e-6 mm of PIP error, so snap it to the line (h = 0)
        tangent = np.abs(excess) <= _TANGENT_MM
        beyond = excess > _TANGENT_MM
        beyond_fatal = excess > opt.reach_tol_mm
        a = (b1p * b1p - b2 * b2 + d * d) / (2.0 * dd)
        # h^2 in the product form (Heron): exact zero for a straight finger, no cancellation in b1^2 - a^2
        h_sq = (b1p + b2 - d) * (d + b2 - b1p) * (d + b1p - b2) * (d + b1p + b2) / (4.0 * dd * dd)
        h = np.sqrt(np.maximum(h_sq, 0.0))
        a = np.where(beyond, d * b1p / np.maximum(b1p + b2, 1e-9), a)  # clamp: split the excess
        h = np.where(beyond | tangent, 0.0, h)

        # -- the two solutions m_in + a u +- h w: anatomy, then the plane's rule -------------------------
        # side_rule keeps the T-D-M orientation, whose +w is the extended side where the rule says so
        flip = side_conflict & (not prior)
        # hand frame = S6 rotation @ the shape's hand frame (the same as hand_frame() of these joints); its z
        # (palmar) is every finger's rest z (kinematics: z0 = z), for the MCP flexion of the two solutions
        hs = sf.hand_in_s6
        hand_axes = tuple(V.matvec(r6, (hs[0, k], hs[1, k], hs[2, k])) for k in range(3))
        bu = hand_axes[2]
        ext_in, ext_ok, flex_in, flex_ok = _candidates_in_limits(
            rows.prior, opt.prior_margin_deg + _scalar.LIMIT_EPS_DEG, a, h, d,
            1.0 if prior else np.where(flip, -1.0, 1.0), h_m,
            V.dot(bu, u), V.dot(bu, w), V.dot(bu, axis), V.dot(v1, u), V.dot(v1, w))  # fmt: skip
        # (boolean algebra rather than np.where: several times faster on these (N, 5) arrays)
        if prior:
            # an impossible solution loses; then one within the limits beats one only within the widened limits;
            # then the plane's rule (the per-frame path consults its continuity before the limits)
            d_ok, d_in = flex_ok ^ ext_ok, flex_in ^ ext_in
            choose_ext = (d_ok & ext_ok) | (~d_ok & ((d_in & ext_in) | (~d_in & side_conflict)))
        else:
            choose_ext = flip
        alt_ok = (choose_ext & flex_ok) | (~choose_ext & ext_ok)
        chosen_ok = (choose_ext & ext_ok) | (~choose_ext & flex_ok)
        ambiguity = (alt_ok | ~chosen_ok) * (2.0 * h)
        h_signed = h * (1.0 - 2.0 * choose_ext) if prior else h  # -h exactly where the extended one is chosen
        pip = V.add(m_in, V.add(V.scale(u, a), V.scale(w, h_signed)))

        # -- flags -----------------------------------------------------------------------------------
        # bool * flag bit rather than np.where(mask, bit, 0): the same words, ~10x faster on (N, 5) masks
        jflags = np.zeros((n, N_JOINTS), dtype=u32)
        nail_ok = usable[:, :5] & usable[:, PALM_SENSOR, None]
        geo = (collinear & (opt.pip_plane == "tdm")) * u32(IKFlags.COLLINEAR)
        geo |= beyond * u32(IKFlags.BEYOND_REACH)
        geo |= too_close * u32(IKFlags.TOO_CLOSE)
        geo |= side_conflict * u32(IKFlags.SIDE_CONFLICT)
        geo |= (too_close | beyond_fatal) * u32(IKFlags.NOT_COMPUTED)
        geo |= ((ambiguity > opt.ambiguity_tol_mm) & ~(too_close | beyond_fatal)) * u32(IKFlags.AMBIGUOUS)
        if not all_usable:
            geo = np.where(nail_ok, geo, u32(0))  # geometry of garbage input means nothing
            missing = ~given
            invalid = given & ~sane
            dep = JOINT_SENSOR_DEPENDENCY.T  # (6, 21)
            miss_j = (missing.astype(np.uint8) @ dep.astype(np.uint8)) > 0  # (N, 21): any needed sensor missing
            inval_j = (invalid.astype(np.uint8) @ dep.astype(np.uint8)) > 0
            jflags |= miss_j * u32(IKFlags.SENSOR_MISSING | IKFlags.NOT_COMPUTED)
            jflags |= inval_j * u32(IKFlags.SENSOR_INVALID | IKFlags.NOT_COMPUTED)
        jflags[:, PIP_SLICE] |= geo
        joints = np.empty((n, N_JOINTS, 3))
        for k in range(3):
            joints[:, WRIST, k] = wrist[k][:, 0]
            joints[:, MCP_SLICE, k] = mcp[k]
            joints[:, PIP_SLICE, k] = pip[k]
            joints[:, DIP_SLICE, k] = dip[k]
            joints[:, TIP_SLICE, k] = tip[k]
        bad = (jflags & u32(IKFlags.NOT_COMPUTED)) != 0
        any_bad = bool(bad.any())
        if any_bad:
            joints[bad] = np.nan
        reach_excess = np.maximum(excess, 0.0)
        if not all_usable:
            reach_excess = np.where(nail_ok, reach_excess, np.nan)
        if any_bad:
            ambiguity = np.where(bad[:, PIP_SLICE], np.nan, ambiguity)

        # -- 31 dof -------------------------------------------------------------------------------------
        if any_bad:
            pip_bad = bad[:, PIP_SLICE]
            pip = V.where(pip_bad, (np.nan, np.nan, np.nan), pip)  # type: ignore[arg-type]
            tip_bad = bad[:, TIP_SLICE]
            tip = V.where(tip_bad, (np.nan, np.nan, np.nan), tip)  # type: ignore[arg-type]
            mcp = V.where(bad[:, MCP_SLICE], (np.nan, np.nan, np.nan), mcp)  # type: ignore[arg-type]
        y_p = V.normalize(V.sub(pip, mcp))
        y_m = V.normalize(V.sub(dip, pip))
        y_d = V.normalize(V.sub(tip, dip))
        fingers, gimbal = finger_angles_soa(sf, hand_axes, y_p, y_m, y_d, axis)  # type: ignore[arg-type]
        dof = np.empty((n, N_DOF))
        dof[:, 0:3] = joints[:, WRIST]
        q_hand = V.quat_mul(q6, sf.hand_quat_s6)
        rv = V.quat_to_rotvec_deg(q_hand)
        for k in range(3):
            dof[:, 3 + k] = rv[k][:, 0]
        dof[:, 6:] = fingers.reshape(n, 25)
        dflags = np.empty((n, N_DOF), dtype=u32)
        dflags[:, 0:6] = jflags[:, WRIST, None]
        chain = jflags[:, MCP_SLICE] | jflags[:, PIP_SLICE] | jflags[:, DIP_SLICE] | jflags[:, TIP_SLICE]  # (N, 5)
        fl = np.repeat(chain[:, :, None], 5, axis=2)  # (N, 5, 5)
        if gimbal.any():
            g = gimbal * u32(IKFlags.GIMBAL)
            fl[:, :, 0] |= g
            fl[:, :, 2] |= g
        dflags[:, 6:] = fl.reshape(n, 25)
        if any_bad:
            dof[:, 0:6] = np.where(dflags[:, 0:6] & u32(IKFlags.NOT_COMPUTED), np.nan, dof[:, 0:6])
            dflags |= np.isnan(dof) * u32(IKFlags.NOT_COMPUTED)

        cam = None
        if self.calibration is not None:
            cam = self.calibration.tracker_to_camera(joints)
        return IKBatch(joints, dof, jflags, dflags, reach_excess, cam, ambiguity)


def _wrap_pi(x: np.ndarray) -> np.ndarray:
    """Angles in (-2 pi, 2 pi) -> (-pi, pi] (untouched, and no work, when all are in range already)."""
    if not (np.abs(x) > np.pi).any():
        return x
    return np.where(x > np.pi, x - 2.0 * np.pi, np.where(x <= -np.pi, x + 2.0 * np.pi, x))


def _candidates_in_limits(
    pc: np.ndarray, margin: float, a: np.ndarray, h: np.ndarray, d: np.ndarray, sw: np.ndarray | float,
    h_m: np.ndarray, bu_u: np.ndarray, bu_w: np.ndarray, bu_ax: np.ndarray, v1_u: np.ndarray, v1_w: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Whether each PIP solution's MCP, PIP and DIP flexion lie within the limits (``*_in``) and within them
    widened by ``margin`` deg (``*_ok``: anatomically possible) -> (ext_in, ext_ok, flex_in, flex_ok).

    ``pc``: _scalar.prior_constants as eight (N, 5) arrays (``HandIK._const_rows``). In the finger plane, u along M' -> D and w_f = sw * w the normal
    towards the flexed side: the flexed solution is M' + a u + h w_f, the extended one M' + a u - h w_f.
    Flexion turns a bone away from w_f, so a bone's direction angle is atan2(-v.w_f, v.u): MCP->PIP at
    -+alpha = atan2(h, a), PIP->DIP at +-beta = atan2(h, d - a); PIP flexion +-(alpha + beta), DIP flexion
    psi_d -+ beta (psi_d: the distal bone, V1); MCP flexion: asin of the proximal bone's palmar component
    (kinematics: Rx(flexion) tilts y towards z), compared as that component times b1 with b1 sin(limit).
    The same tests as the per-frame kernel (_scalar.py).
    """
    deg = 180.0 / np.pi
    alpha = np.arctan2(h, a)
    beta = np.arctan2(h, d - a)
    pip = (alpha + beta) * deg
    psi = np.arctan2(-(sw * v1_w), v1_u)
    base = a * bu_u - h_m * bu_ax
    side = h * (sw * bu_w)
    tl, th, tlw, thw, lp0, lp1, ld0, ld1 = pc
    out = []
    for ext in (True, False):
        dip = _wrap_pi(psi + beta if ext else psi - beta) * deg
        e_pip = np.maximum(lp0 + pip, -pip - lp1) if ext else np.maximum(lp0 - pip, pip - lp1)
        excess = np.maximum(e_pip, np.maximum(ld0 - dip, dip - ld1))
        y = base - side if ext else base + side
        out += [(excess <= 0.0) & (y >= tl) & (y <= th), (excess <= margin) & (y >= tlw) & (y <= thw)]
    return out[0], out[1], out[2], out[3]


def sensor_valid_mask(sensor_flags: np.ndarray | Sequence[int]) -> np.ndarray:
    """Per-sensor validity for the IK from the driver's health flags (drivers.trakstar.types.SensorFlags).

    ``sensor_flags`` (..., 6) ints in S1..S6 order -> (..., 6) bool, False where the flags mark the pose
    untrustworthy (``UNHEALTHY_FLAGS``: not attached, saturated, hardware fault, transmitter missing,
    out of the motion box).
    """
    f = np.asarray(sensor_flags, dtype=np.int64)
    return (f & int(UNHEALTHY_FLAGS)) == 0


def solve_ik(
    shape: HandShape,
    positions_mm: np.ndarray,
    quaternions_wxyz: np.ndarray,
    valid: np.ndarray | None = None,
    *,
    calibration: Calibration | None = None,
    options: IKOptions | None = None,
) -> IKBatch:
    """One-shot batched IK (builds a HandIK; keep a HandIK for repeated calls)."""
    return HandIK(shape, calibration, options).solve_batch(positions_mm, quaternions_wxyz, valid)


__all__ = [
    "FINGERS",
    "JOINT_SENSOR_DEPENDENCY",
    "HandIK",
    "IKBatch",
    "IKFlags",
    "IKFrame",
    "IKOptions",
    "PipContinuity",
    "describe_flags",
    "sensor_valid_mask",
    "solve_ik",
]
