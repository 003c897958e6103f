"""Kinematic model of the hand: frames, forward kinematics (angles -> joints and sensor poses), and the
31 dof from joints.

Conventions (all frames right-handed, rotations as matrices whose columns are the frame's axes):

- Hand frame H: origin at the wrist; y from the wrist to the middle MCP; z the palm normal pointing
  palmar (out of the palm), made orthogonal to y; x = y x z. The palm plane is (wrist, index MCP, little
  MCP). For a right hand x points radial (towards the thumb); a left hand is its mirror image.
- Finger rest frame F0 (per finger, fixed in H): y0 along the wrist->MCP direction projected into the
  palm plane, z0 = z (palmar), x0 = y0 x z0. Zero MCP angles = the finger continues its metacarpal.
- Bone frames (proximal, middle, distal phalanx): y along the bone towards the tip, z palmar, x = y x z
  the flexion axis. A finger is planar (paper constraint (3)): all three bones share x.
- MCP: R_prox = R_F0 @ Rz(-m*abduction) @ Rx(flexion) @ Ry(m*twist), m = +1 right hand, -1 left. Positive
  flexion curls towards the palm; positive abduction moves the finger radially (towards the thumb) for
  both hands; twist is the rotation about the proximal bone. PIP and DIP: Rx(flexion) after the parent.
- 31 dof (names.DOF_NAMES): wrist position in mm (input frame), the hand frame's rotation as a rotation
  vector in deg, then per finger twist, MCP flexion, abduction, PIP flexion, DIP flexion, all deg.
- Nail sensor mounting: V1 (sensor frame) = distal y, V2 = distal z; the sensor sits on the nail at
  L = TIP - l1 * V1 - r * V2, so TIP = L + l1 V1 + r V2 and DIP = L - l2 V1 + r V2 (paper eq. 1-2).
- Quaternions are w, x, y, z, rotating sensor-frame vectors into the tracker frame (TrackerRecord).

Everything is vectorised over a leading frame axis with numpy; a single frame is a batch of one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from bighand_capture.hand import _soa as V
from bighand_capture.hand.names import DIP_IDX, MCP_IDX, N_DOF, N_JOINTS, PIP_IDX, TIP_IDX, WRIST
from bighand_capture.hand.shape import HandShape

_EPS = 1e-12


# ---------------------------------------------------------------------------------------------------
# small vectorised helpers (numpy has no batched cross/normalise that is as fast as writing them out)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis; faster than np.cross for small trailing dims."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(a, a))


def _normalize(a: np.ndarray) -> np.ndarray:
    n = _norm(a)
    return a / np.where(n > _EPS, n, 1.0)[..., None]


def _matvec(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched R @ v for R (..., 3, 3) and v (..., 3)."""
    return np.einsum("...ij,...j->...i", r, v)


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) w, x, y, z -> rotation matrices (..., 3, 3). No normalisation."""
    w, x, y, z = q_wxyz[..., 0], q_wxyz[..., 1], q_wxyz[..., 2], q_wxyz[..., 3]
    r = np.empty(q_wxyz.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) w, x, y, z with w >= 0."""
    shape = r.shape[:-2]
    q = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    q = np.where(q[:, :1] < 0, -q, q)
    return q.reshape(shape + (4,))


def _rx(angle_rad: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    r = np.zeros(np.shape(angle_rad) + (3, 3))
    r[..., 0, 0] = 1
    r[..., 1, 1], r[..., 1, 2] = c, -s
    r[..., 2, 1], r[..., 2, 2] = s, c
    return r


def _ry(angle_rad: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    r = np.zeros(np.shape(angle_rad) + (3, 3))
    r[..., 1, 1] = 1
    r[..., 0, 0], r[..., 0, 2] = c, s
    r[..., 2, 0], r[..., 2, 2] = -s, c
    return r


def _rz(angle_rad: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    r = np.zeros(np.shape(angle_rad) + (3, 3))
    r[..., 2, 2] = 1
    r[..., 0, 0], r[..., 0, 1] = c, -s
    r[..., 1, 0], r[..., 1, 1] = s, c
    return r


# ---------------------------------------------------------------------------------------------------
# frames


def hand_frame(wrist: np.ndarray, imcp: np.ndarray, mmcp: np.ndarray, pmcp: np.ndarray, mirror: float) -> np.ndarray:
    """The hand frame H (..., 3, 3) (columns x, y, z) from wrist, index/middle/little MCP (..., 3).

    Defined on points so that the same function gives H in the S6 frame (from the shape) and in the
    tracker frame (from IK joints): both agree because rigid motions commute with it.
    """
    palmar = mirror * _cross(imcp - wrist, pmcp - wrist)
    y = _normalize(mmcp - wrist)
    z = _normalize(palmar - _dot(palmar, y)[..., None] * y)
    x = _cross(y, z)
    return np.stack([x, y, z], axis=-1)


@dataclass(frozen=True)
class ShapeFrames:
    """Constants derived once from a hand shape for the kinematics (all float64)."""

    hand_in_s6: np.ndarray  # (3, 3) hand frame axes in S6 coordinates
    rest_in_hand: np.ndarray  # (5, 3, 3) finger rest frames F0 in hand coordinates
    wrist_s6: np.ndarray  # (3,)
    mcp_s6: np.ndarray  # (5, 3)
    bones: np.ndarray  # (5, 3)
    r: np.ndarray  # (5,)
    l1: np.ndarray  # (5,)
    l2: np.ndarray  # (5,)
    v1: np.ndarray  # (5, 3) sensor frame
    v2: np.ndarray  # (5, 3) sensor frame
    v3: np.ndarray  # (5, 3) = v1 x v2: the flexion axis in the sensor frame
    mount: np.ndarray  # (5, 3, 3) C with distal_frame @ C = sensor frame (rows v3, v1, v2)
    mirror: float
    hand_quat_s6: tuple[float, float, float, float]  # hand_in_s6 as a quaternion (w, x, y, z)


def shape_frames(shape: HandShape) -> ShapeFrames:
    """Precompute the frames and stacked constants of ``shape``."""
    wrist, mcp = shape.wrist_mm, shape.mcp_mm
    h = hand_frame(wrist, mcp[1], mcp[2], mcp[4], shape.mirror)
    rest = np.empty((5, 3, 3))
    for f in range(5):
        d = h.T @ (mcp[f] - wrist)
        d[2] = 0.0
        y0 = d / np.linalg.norm(d)
        z0 = np.array([0.0, 0.0, 1.0])
        rest[f] = np.stack([np.cross(y0, z0), y0, z0], axis=-1)
    v1, v2 = shape.sensor_v1, shape.sensor_v2
    v3 = np.cross(v1, v2)
    mount = np.stack([v3, v1, v2], axis=1)  # rows v3, v1, v2: maps sensor-frame vectors to distal coords
    return ShapeFrames(
        hand_in_s6=h,
        rest_in_hand=rest,
        wrist_s6=wrist.copy(),
        mcp_s6=mcp,
        bones=shape.bone_lengths_mm,
        r=shape.half_thickness_mm,
        l1=shape.sensor_to_tip_mm,
        l2=shape.sensor_to_dip_mm,
        v1=v1,
        v2=v2,
        v3=v3,
        mount=mount,
        mirror=shape.mirror,
        hand_quat_s6=tuple(float(c) for c in matrix_to_quat(h)),  # type: ignore[arg-type]
    )


# ---------------------------------------------------------------------------------------------------
# forward kinematics


@dataclass(frozen=True)
class ForwardResult:
    """Output of ``forward_kinematics``: joints and the six sensor poses that a tracker would report.

    Leading axes match the input dof (``(31,)`` -> no leading axis; ``(N, 31)`` -> N).
    """

    joints_mm: np.ndarray  # (..., 21, 3) BigHand2.2M order
    sensor_positions_mm: np.ndarray  # (..., 6, 3) S1..S6
    sensor_quaternions_wxyz: np.ndarray  # (..., 6, 4) sensor -> tracker, w >= 0
    sensor_rotations: np.ndarray  # (..., 6, 3, 3) the same as matrices


def forward_kinematics(shape: HandShape | ShapeFrames, dof: np.ndarray) -> ForwardResult:
    """Pose a hand by its 31 dof (names.DOF_NAMES; mm and deg) -> joints and sensor poses.

    The exact inverse of the IK on well-posed poses (PIP flexion > 0 and the TIP on the other side of
    line MCP-DIP from the PIP, as the paper's construction assumes). Used to make synthetic sessions.
    """
    sf = shape if isinstance(shape, ShapeFrames) else shape_frames(shape)
    dof = np.asarray(dof, dtype=np.float64)
    if dof.shape[-1] != N_DOF:
        raise ValueError(f"dof: expected a trailing axis of {N_DOF}, got shape {dof.shape}")
    single = dof.ndim == 1
    d = dof.reshape(-1, N_DOF)
    n = d.shape[0]
    m = sf.mirror
    r_hand = Rotation.from_rotvec(d[:, 3:6], degrees=True).as_matrix()  # (N,3,3)
    r_s6 = r_hand @ sf.hand_in_s6.T
    t_s6 = d[:, 0:3] - _matvec(r_s6, np.broadcast_to(sf.wrist_s6, (n, 3)))
    wrist = d[:, 0:3]
    mcp = np.einsum("nij,fj->nfi", r_s6, sf.mcp_s6) + t_s6[:, None, :]
    fa = np.deg2rad(d[:, 6:].reshape(n, 5, 5))
    twist, flex, abd, pip, dip = (fa[..., k] for k in range(5))
    r_rel = _rz(-m * abd) @ _rx(flex) @ _ry(m * twist)  # (N,5,3,3)
    r_prox = r_hand[:, None] @ sf.rest_in_hand[None] @ r_rel
    r_mid = r_prox @ _rx(pip)
    r_dist = r_mid @ _rx(dip)
    b = sf.bones
    p = mcp + b[None, :, 0, None] * r_prox[..., :, 1]
    dj = p + b[None, :, 1, None] * r_mid[..., :, 1]
    t = dj + b[None, :, 2, None] * r_dist[..., :, 1]
    joints = np.empty((n, N_JOINTS, 3))
    joints[:, WRIST] = wrist
    joints[:, list(MCP_IDX)] = mcp
    joints[:, list(PIP_IDX)] = p
    joints[:, list(DIP_IDX)] = dj
    joints[:, list(TIP_IDX)] = t
    # nail sensors: rotation maps sensor axes onto distal axes (R_S @ v1 = y_d, R_S @ v2 = z_d)
    r_nail = r_dist @ sf.mount[None]
    l_nail = t - sf.l1[None, :, None] * r_dist[..., :, 1] - sf.r[None, :, None] * r_dist[..., :, 2]
    rots = np.concatenate([r_nail, r_s6[:, None]], axis=1)
    pos = np.concatenate([l_nail, t_s6[:, None]], axis=1)
    quats = matrix_to_quat(rots)
    if single:
        return ForwardResult(joints[0], pos[0], quats[0], rots[0])
    lead = dof.shape[:-1]
    return ForwardResult(
        joints.reshape(lead + (N_JOINTS, 3)),
        pos.reshape(lead + (6, 3)),
        quats.reshape(lead + (6, 4)),
        rots.reshape(lead + (6, 3, 3)),
    )


# ---------------------------------------------------------------------------------------------------
# joints -> 31 dof


@dataclass(frozen=True)
class AnglesResult:
    """31 dof (names.DOF_NAMES) with per-dof problems (see ik.IKFlags for the bits)."""

    dof: np.ndarray  # (N, 31) mm / deg
    twist_undefined: np.ndarray  # (N, 5) bool: straight finger and no flexion axis given
    gimbal: np.ndarray  # (N, 5) bool: MCP flexion at +-90 deg: abduction and twist not separable


def finger_angles_soa(
    sf: ShapeFrames,
    hand_axes: tuple[V.Vec, V.Vec, V.Vec],
    y_p: V.Vec,
    y_m: V.Vec,
    y_d: V.Vec,
    axis: V.Vec,
) -> tuple[np.ndarray, np.ndarray]:
    """The 25 finger dof from bone directions, in structure-of-arrays form (see _soa).

    ``hand_axes``: the hand frame's x, y, z axes in the input frame, components shaped (N, 1);
    ``y_p, y_m, y_d``: unit bone directions (N, 5); ``axis``: the flexion axis per finger (N, 5).
    Returns (fingers (N, 5, 5) deg in FINGER_DOF order, gimbal (N, 5) bool).
    """
    rest = sf.rest_in_hand  # (5, 3, 3): rest[f, m, k] = component m (hand coords) of rest axis k
    hx, hy, hz = hand_axes
    base: list[V.Vec] = []
    # shape_frames' rest frames have z0 = the hand's z and x0, y0 in the palm plane: then the rest axes in
    # the input frame need 12 products instead of 27 (the (N, 1) x (5,) products are ~5x a plain one)
    planar = not rest[:, 2, :2].any() and bool(np.all(rest[:, :, 2] == (0.0, 0.0, 1.0)))
    for k in range(3):
        r0, r1, r2 = rest[:, 0, k], rest[:, 1, k], rest[:, 2, k]
        if planar and k == 2:
            base.append(hz)
        elif planar:
            base.append((hx[0] * r0 + hy[0] * r1, hx[1] * r0 + hy[1] * r1, hx[2] * r0 + hy[2] * r1))
        else:
            base.append((hx[0] * r0 + hy[0] * r1 + hz[0] * r2, hx[1] * r0 + hy[1] * r1 + hz[1] * r2,
                         hx[2] * r0 + hy[2] * r1 + hz[2] * r2))  # fmt: skip
    ax_along = V.dot(axis, y_p)
    x_p = V.normalize(V.axpy(-ax_along, y_p, axis))
    yb0, yb1, yb2 = V.dot(base[0], y_p), V.dot(base[1], y_p), V.dot(base[2], y_p)
    xr0, xr1, xr2 = V.dot(base[0], x_p), V.dot(base[1], x_p), V.dot(base[2], x_p)
    horiz = np.hypot(yb0, yb1)
    gimbal = horiz < 1e-9
    abd = np.arctan2(yb0, yb1)
    flex = np.arctan2(yb2, horiz)
    safe = np.where(gimbal, 1.0, horiz)
    ca = np.where(gimbal, 1.0, yb1 / safe)
    sa = np.where(gimbal, 0.0, yb0 / safe)
    # A = Rz(-abd) Rx(flex): columns a0 = (ca, -sa, 0), a2 = (-sf*sa, -sf*ca, cf); A^T x_rel = (cos tw, 0, -sin tw)
    twist = np.arctan2(yb2 * (sa * xr0 + ca * xr1) - horiz * xr2, ca * xr0 - sa * xr1)
    pip = np.arctan2(V.dot(V.cross(y_p, y_m), x_p), V.dot(y_p, y_m))
    dip = np.arctan2(V.dot(V.cross(y_m, y_d), x_p), V.dot(y_m, y_d))
    m = sf.mirror
    out = np.empty(abd.shape + (5,))
    out[..., 0] = twist * (m * _DEG)
    out[..., 1] = flex * _DEG
    out[..., 2] = abd * (m * _DEG)
    out[..., 3] = pip * _DEG
    out[..., 4] = dip * _DEG
    return out, gimbal


_DEG = 180.0 / np.pi


def angles_from_joints(
    shape: HandShape | ShapeFrames,
    joints_mm: np.ndarray,
    flexion_axes: np.ndarray | None = None,
) -> AnglesResult:
    """The 31 dof of joints (N, 21, 3) (or (21, 3)), the inverse of ``forward_kinematics``.

    ``flexion_axes`` (N, 5, 3): the finger plane normals oriented as the flexion axis (x of the bone
    frames), e.g. from the nail sensors; the IK passes the ones it used. Without them the axis comes from
    the joints (PIP bend, else DIP bend) with PIP flexion taken as positive (the paper's model); for a
    perfectly straight finger the twist is then undefined (NaN, flagged). NaN joints give NaN dof.
    """
    sf = shape if isinstance(shape, ShapeFrames) else shape_frames(shape)
    j = np.asarray(joints_mm, dtype=np.float64)
    single = j.ndim == 2
    j = j.reshape(-1, N_JOINTS, 3)
    n = j.shape[0]
    c = np.ascontiguousarray(j.transpose(2, 0, 1))  # (3, N, 21)
    mcp = (c[0][:, 1:6], c[1][:, 1:6], c[2][:, 1:6])
    p = (c[0][:, 6::3], c[1][:, 6::3], c[2][:, 6::3])
    dj = (c[0][:, 7::3], c[1][:, 7::3], c[2][:, 7::3])
    t = (c[0][:, 8::3], c[1][:, 8::3], c[2][:, 8::3])
    r_hand = hand_frame(j[:, WRIST], j[:, MCP_IDX[1]], j[:, MCP_IDX[2]], j[:, MCP_IDX[4]], sf.mirror)  # (N,3,3)
    hand_axes = tuple((r_hand[:, 0, k, None], r_hand[:, 1, k, None], r_hand[:, 2, k, None]) for k in range(3))
    y_p = V.normalize(V.sub(p, mcp))
    y_m = V.normalize(V.sub(dj, p))
    y_d = V.normalize(V.sub(t, dj))
    if flexion_axes is None:
        c1 = V.cross(y_p, y_m)
        c2 = V.cross(y_m, y_d)
        use1 = V.norm(c1) > 1e-9
        axis = V.where(use1, c1, c2)  # DIP-only bend: its sign is not known from joints; taken as flexion
        twist_undefined = ~use1 & ~(V.norm(c2) > 1e-9)
    else:
        a = np.asarray(flexion_axes, dtype=np.float64).reshape(n, 5, 3)
        axis = (a[..., 0], a[..., 1], a[..., 2])
        twist_undefined = np.zeros((n, 5), dtype=bool)
    fingers, gimbal = finger_angles_soa(sf, hand_axes, y_p, y_m, y_d, axis)  # type: ignore[arg-type]
    fingers[..., 0] = np.where(twist_undefined, np.nan, fingers[..., 0])
    out = np.full((n, N_DOF), np.nan)
    out[:, 0:3] = j[:, WRIST]
    finite_h = np.all(np.isfinite(r_hand), axis=(1, 2))
    if np.any(finite_h):
        out[finite_h, 3:6] = Rotation.from_matrix(r_hand[finite_h]).as_rotvec(degrees=True)
    out[:, 6:] = fingers.reshape(n, 25)
    if single:
        return AnglesResult(out[0], twist_undefined[0], gimbal[0])
    return AnglesResult(out, twist_undefined, gimbal)
