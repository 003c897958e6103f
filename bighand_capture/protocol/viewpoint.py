"""The palm's orientation relative to the camera, binned into the paper's 16 viewpoint regions.

From one frame's joints in camera coordinates (mm): the hand frame H (hand.kinematics conventions:
x radial, y wrist -> middle MCP, z palmar) and the direction d from the palm centre (mean of the wrist
and the five MCPs) to the camera (the origin), in H coordinates. Two angles (deg):

- yaw: rotation about the hand's long axis y, ``atan2(d_x, -d_z)`` in (-180, 180]: 0 = the camera sees
  the back of the hand, +90 = the radial (thumb) side, 180 = the palm, -90 = the ulnar side;
- pitch: rotation about the hand's x axis, ``asin(d_y)`` in [-90, 90]: + = the camera ahead of the
  fingertips, - = behind the wrist.

Third-person regions (4 x 4, uniform along each axis): yaw bins centred on 0, 90, 180, -90 (edges
-135, -45, 45, 135), pitch bins with edges -90, -45, 0, 45, 90; region = 4 * yaw_bin + pitch_bin.
Egocentric regions (a head-mounted camera sees the back of the hand from behind the wrist): yaw edges
-90, -45, 0, 45, 90 and pitch edges -90, -67.5, -45, -22.5, 0; views outside that window are region -1
(counted as outside).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

N_REGIONS = 16
YAW_NAMES = ("back", "radial", "palm", "ulnar")
PITCH_NAMES = ("from wrist", "low", "high", "from fingertips")
THIRD_PERSON_YAW_EDGES_DEG = (-135.0, -45.0, 45.0, 135.0)  # bin 0 wraps: [-45, 45) is 0, [45, 135) 1, ...
PITCH_EDGES_DEG = (-90.0, -45.0, 0.0, 45.0, 90.0)
EGO_YAW_EDGES_DEG = (-90.0, -45.0, 0.0, 45.0, 90.0)
EGO_PITCH_EDGES_DEG = (-90.0, -67.5, -45.0, -22.5, 0.0)

_DEG = 180.0 / math.pi


def view_angles(joints_camera_mm: np.ndarray | Sequence[Sequence[float]], mirror: float = 1.0) -> tuple[float, float] | None:
    """(yaw_deg, pitch_deg) of the camera seen from the hand (see the module doc); None when the joints
    are not finite or degenerate. ``mirror``: +1 right hand, -1 left (HandShape.mirror). Plain Python on
    the six joints it needs (numpy's per-call overhead dominates on arrays this small)."""
    j = joints_camera_mm.tolist() if isinstance(joints_camera_mm, np.ndarray) else joints_camera_mm
    if len(j) != 21:
        raise ValueError(f"joints_camera_mm: expected 21 joints, got {len(j)}")
    w, i, m, p = j[0], j[2], j[3], j[5]
    ax, ay, az = i[0] - w[0], i[1] - w[1], i[2] - w[2]
    bx, by, bz = p[0] - w[0], p[1] - w[1], p[2] - w[2]
    nx, ny, nz = mirror * (ay * bz - az * by), mirror * (az * bx - ax * bz), mirror * (ax * by - ay * bx)
    yx, yy, yz = m[0] - w[0], m[1] - w[1], m[2] - w[2]
    ln = math.sqrt(yx * yx + yy * yy + yz * yz)
    if not ln > 1e-9:
        return None
    yx, yy, yz = yx / ln, yy / ln, yz / ln
    k = nx * yx + ny * yy + nz * yz
    zx, zy, zz = nx - k * yx, ny - k * yy, nz - k * yz
    lz = math.sqrt(zx * zx + zy * zy + zz * zz)
    if not lz > 1e-9:
        return None
    zx, zy, zz = zx / lz, zy / lz, zz / lz
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    cx = sum(j[q][0] for q in range(6)) / 6.0
    cy = sum(j[q][1] for q in range(6)) / 6.0
    cz = sum(j[q][2] for q in range(6)) / 6.0
    lc = math.sqrt(cx * cx + cy * cy + cz * cz)
    if not lc > 1e-9:
        return None
    dx, dy, dz = -cx / lc, -cy / lc, -cz / lc  # palm centre -> camera
    hx, hy, hz = dx * xx + dy * xy + dz * xz, dx * yx + dy * yy + dz * yz, dx * zx + dy * zy + dz * zz
    return math.atan2(hx, -hz) * _DEG, math.asin(max(-1.0, min(1.0, hy))) * _DEG


def _bin(value: float, edges: Sequence[float]) -> int:
    """Index of the half-open bin [edges[k], edges[k+1]) holding value (the last bin closed); -1 outside."""
    if value < edges[0] or value > edges[-1]:
        return -1
    for k in range(len(edges) - 2, -1, -1):
        if value >= edges[k]:
            return k
    return 0


def third_person_region(yaw_deg: float, pitch_deg: float) -> int:
    """Region 0..15 = 4 * yaw_bin + pitch_bin (module doc)."""
    yaw_bin = int(((yaw_deg + 45.0) % 360.0) // 90.0) % 4
    pitch_bin = max(0, _bin(pitch_deg, PITCH_EDGES_DEG))
    return 4 * yaw_bin + pitch_bin


def egocentric_region(yaw_deg: float, pitch_deg: float) -> int:
    """Region 0..15 of the egocentric window, or -1 outside it (module doc)."""
    yb, pb = _bin(yaw_deg, EGO_YAW_EDGES_DEG), _bin(pitch_deg, EGO_PITCH_EDGES_DEG)
    return -1 if yb < 0 or pb < 0 else 4 * yb + pb


def region_name(region: int, egocentric: bool = False) -> str:
    """Readable name of a region, e.g. 'palm side, camera high' (third person) or 'ego yaw 2 pitch 1'."""
    if not 0 <= region < N_REGIONS:
        raise ValueError(f"region: expected 0..15, got {region}")
    if egocentric:
        return f"egocentric yaw {EGO_YAW_EDGES_DEG[region // 4]:+.0f}..{EGO_YAW_EDGES_DEG[region // 4 + 1]:+.0f} deg, " \
               f"pitch {EGO_PITCH_EDGES_DEG[region % 4]:+.1f}..{EGO_PITCH_EDGES_DEG[region % 4 + 1]:+.1f} deg"
    return f"{YAW_NAMES[region // 4]} side towards the camera, camera {PITCH_NAMES[region % 4]}"
