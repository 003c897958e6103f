"""Synthetic hands: smooth plausible motions as 31-dof sequences, and trakSTAR-like sensor noise.

Used by the tests (exact IK recovery), the noise-propagation bench, and the demo-fixture generator (a
synthetic session: ``synthetic_dof`` -> ``kinematics.forward_kinematics`` -> six sensor poses per record).
The motions stay inside the IK's well-posed region (PIP flexion > 0, TIP on the other side of line
MCP-DIP from the PIP) and inside the anatomical limits of limits.py. ``collinear_dip_deg`` poses the
ambiguous straight-looking finger on purpose (tests/hand/test_hand_ik_ambiguity.py, bench/ik_ambiguity.py).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from bighand_capture.hand.names import N_DOF

#: per-finger dof ranges (deg) of the synthetic motions: (centre, amplitude) for twist, MCP flexion,
#: abduction, PIP flexion, DIP flexion (thumb first)
_THUMB = ((0.0, 10.0), (20.0, 20.0), (10.0, 15.0), (30.0, 20.0), (25.0, 20.0))
_FINGER = ((0.0, 5.0), (35.0, 35.0), (0.0, 10.0), (50.0, 40.0), (30.0, 25.0))


def synthetic_dof(
    n_frames: int,
    *,
    rate_hz: float = 720.0,
    seed: int = 0,
    wrist_centre_mm: tuple[float, float, float] = (300.0, 0.0, 100.0),
    wrist_amplitude_mm: float = 60.0,
    rotation_amplitude_deg: float = 35.0,
    base_rotvec_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """(n_frames, 31) smooth hand motion sampled at ``rate_hz`` (mm, deg; names.DOF_NAMES).

    Each dof is a sum of three sinusoids with random phases and frequencies 0.1-1.5 Hz (seeded), so
    consecutive records move like a real hand (a few mm per 720 Hz record at most). The hand rotates by
    up to ``rotation_amplitude_deg`` about ``base_rotvec_deg`` (a rotation vector, deg).
    """
    if n_frames < 0:
        raise ValueError(f"n_frames: must be >= 0, got {n_frames}")
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / float(rate_hz)
    freq = rng.uniform(0.1, 1.5, (N_DOF, 3))
    phase = rng.uniform(0, 2 * np.pi, (N_DOF, 3))
    weight = rng.uniform(0.2, 1.0, (N_DOF, 3))
    weight /= weight.sum(axis=1, keepdims=True)
    wave = np.einsum("dk,ndk->nd", weight, np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None]))  # in [-1, 1]
    dof = np.empty((n_frames, N_DOF))
    dof[:, 0:3] = np.asarray(wrist_centre_mm) + wrist_amplitude_mm * wave[:, 0:3]
    base_rot = Rotation.from_rotvec(base_rotvec_deg, degrees=True)  # hand orientation about which it moves
    delta = Rotation.from_rotvec(rotation_amplitude_deg * wave[:, 3:6], degrees=True)
    dof[:, 3:6] = (base_rot * delta).as_rotvec(degrees=True) if n_frames else np.empty((0, 3))
    for f in range(5):
        table = _THUMB if f == 0 else _FINGER
        for k, (centre, amp) in enumerate(table):
            i = 6 + 5 * f + k
            dof[:, i] = centre + amp * wave[:, i]
    return dof


def add_tracker_noise(
    positions_mm: np.ndarray,
    quaternions_wxyz: np.ndarray,
    *,
    position_rms_mm: float = 1.4,
    orientation_rms_deg: float = 0.5,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Sensor poses with isotropic Gaussian noise of the given 3D RMS (trakSTAR spec: 1.4 mm, 0.5 deg).

    Position: each axis sigma = rms / sqrt(3), so the 3D RMS error is ``position_rms_mm``. Orientation:
    a random small rotation (rotation vector, each axis sigma = rms / sqrt(3)) applied in the sensor
    frame, so the RMS rotation angle is ``orientation_rms_deg``.
    """
    rng = np.random.default_rng(seed)
    pos = np.asarray(positions_mm, dtype=np.float64)
    q = np.asarray(quaternions_wxyz, dtype=np.float64)
    noisy_pos = pos + rng.normal(0.0, position_rms_mm / np.sqrt(3.0), pos.shape)
    flat = q.reshape(-1, 4)
    rot = Rotation.from_quat(flat, scalar_first=True)
    delta = Rotation.from_rotvec(rng.normal(0.0, orientation_rms_deg / np.sqrt(3.0), (flat.shape[0], 3)), degrees=True)
    noisy_q = (rot * delta).as_quat(scalar_first=True).reshape(q.shape)
    return noisy_pos, noisy_q


def collinear_dip_deg(bone_lengths_mm: np.ndarray, pip_deg: np.ndarray | float) -> np.ndarray:
    """The DIP flexion (deg) that puts the TIP on line MCP-DIP for a PIP flexion ``pip_deg`` (deg).

    ``bone_lengths_mm`` (..., 3) MCP-PIP, PIP-DIP, DIP-TIP. In the finger plane the line MCP-DIP leaves
    the MCP at atan2(b2 sin p, b1 + b2 cos p) from the proximal bone; the distal bone lies on it when
    p + q equals that angle. Used to pose the IK's collinear (straight-looking) case, where the plane of
    T, D, M is undefined and the hyperextended and flexed PIP fit the sensors alike.
    """
    b = np.asarray(bone_lengths_mm, dtype=np.float64)
    p = np.deg2rad(np.asarray(pip_deg, dtype=np.float64))
    return np.rad2deg(np.arctan2(b[..., 1] * np.sin(p), b[..., 0] + b[..., 1] * np.cos(p)) - p)
