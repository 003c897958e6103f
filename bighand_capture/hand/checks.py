"""Per-frame checks after the IK (DESIGN.md 6): camera coordinates, (u, v), depth consistency, angle limits.

- ``joints_to_camera``: tracker-frame joints -> camera frame with the calibration (mm).
- ``project_joints``: camera-frame joints -> pixels with the intrinsics (OpenCV distortion model).
- ``depth_consistency``: for every joint inside the image, the measured depth there vs the joint's own
  depth. Depth images of RealSense/V4L2 depth cameras hold z (distance along the optical axis), not
  range, so the joint's z is compared directly. A joint on or inside the hand lies at or *behind* the
  visible surface: residual = z_joint - z_measured >= 0 is consistent (joints are up to a finger radius
  behind the skin, more when occluded); a joint clearly *in front of* the measured surface
  (residual < -tolerance) means the annotation or the calibration is off.
- ``check_angle_limits``: the 31 dof against anatomical ranges (limits.py: approximate static limits from
  the hand-tracking literature, e.g. Lin, Wu & Huang 2000; Cobos et al. 2008), configurable.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from bighand_capture.calibration.file import Calibration
from bighand_capture.calibration.intrinsics import Intrinsics
from bighand_capture.calibration.pnp import project_points
from bighand_capture.hand.limits import ANATOMICAL_LIMITS_DEG, limits_arrays
from bighand_capture.hand.names import DOF_NAMES, N_DOF, N_JOINTS


def joints_to_camera(joints_mm: np.ndarray, calibration: Calibration) -> np.ndarray:
    """Tracker-frame joints (..., 3) mm -> camera frame (..., 3) mm."""
    return calibration.tracker_to_camera(joints_mm)


def project_joints(joints_camera_mm: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Camera-frame joints (..., 3) mm -> (u, v) px (..., 2); NaN for NaN joints or joints behind the camera."""
    return project_points(joints_camera_mm, intrinsics)


class DepthCheck(enum.IntEnum):
    """Outcome of the depth-consistency check for one joint."""

    OK = 0  # measured depth available, joint at or behind the surface (within tolerance)
    IN_FRONT = 1  # joint more than the tolerance in front of the measured surface: inconsistent
    NO_DEPTH = 2  # no valid depth around the joint's pixel (holes, out of range)
    OUTSIDE_IMAGE = 3  # the joint projects outside the image
    BEHIND_CAMERA = 4  # joint at or behind the camera plane (z <= 0)
    NOT_COMPUTED = 5  # the joint itself is NaN


@dataclass(frozen=True)
class DepthConsistency:
    """Depth check of one frame's joints."""

    residual_mm: np.ndarray  # (21,) z_joint - z_measured; NaN where not checked
    status: np.ndarray  # (21,) DepthCheck codes (uint8)
    uv_px: np.ndarray  # (21, 2)

    @property
    def n_inconsistent(self) -> int:
        """Joints in front of the measured surface."""
        return int(np.count_nonzero(self.status == DepthCheck.IN_FRONT))

    @property
    def worst_in_front_mm(self) -> float:
        """Largest distance any joint lies in front of the surface (0 when none), mm."""
        r = self.residual_mm[np.isfinite(self.residual_mm)]
        return float(max(0.0, -r.min())) if r.size else 0.0


def depth_consistency(
    joints_camera_mm: np.ndarray,
    depth: np.ndarray,
    depth_scale_m: float,
    intrinsics: Intrinsics,
    *,
    tolerance_mm: float = 10.0,
    window_px: int = 2,
    uv_px: np.ndarray | None = None,
) -> DepthConsistency:
    """Compare each joint's depth with the depth image around its pixel (see module docstring).

    ``depth``: (H, W) device units (as delivered), ``depth_scale_m`` metres per unit. The measured depth
    is the median of the valid pixels in a (2 * window_px + 1)^2 window (robust to edge pixels and
    single holes). ``tolerance_mm`` absorbs depth noise and calibration error before calling a joint
    in front of the surface.
    """
    j = np.asarray(joints_camera_mm, dtype=np.float64)
    if j.shape != (N_JOINTS, 3):
        raise ValueError(f"joints_camera_mm: expected shape (21, 3), got {j.shape}")
    d = np.asarray(depth)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth: shape {d.shape} does not match the intrinsics "
                         f"{intrinsics.width}x{intrinsics.height}")  # fmt: skip
    uv = project_points(j, intrinsics) if uv_px is None else np.asarray(uv_px, dtype=np.float64)
    status = np.full(N_JOINTS, DepthCheck.OK, dtype=np.uint8)
    residual = np.full(N_JOINTS, np.nan)
    scale_mm = depth_scale_m * 1000.0
    h, w = d.shape
    # vectorised over the joints (a per-joint loop with np.median cost ~1.4 ms a frame: ~9% of a core
    # at 60 fps); same outcome joint by joint, checked against a loop in the tests
    finite = np.isfinite(j).all(axis=1)
    status[~finite] = DepthCheck.NOT_COMPUTED
    with np.errstate(invalid="ignore"):
        behind = finite & ~(j[:, 2] > 0)
        uv_ok = np.isfinite(uv).all(axis=1)
        status[behind | (finite & ~uv_ok)] = DepthCheck.BEHIND_CAMERA
        rest = finite & ~behind & uv_ok
        col = np.where(rest, np.rint(np.where(rest, uv[:, 0], 0.0)), -1.0)
        row = np.where(rest, np.rint(np.where(rest, uv[:, 1], 0.0)), -1.0)
    inside = rest & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    status[rest & ~inside] = DepthCheck.OUTSIDE_IMAGE
    idx = np.flatnonzero(inside)
    if idx.size:
        srt, n_valid = _window_sorted(d, row[idx].astype(np.int64), col[idx].astype(np.int64), window_px)
        has = n_valid > 0
        status[idx[~has]] = DepthCheck.NO_DEPTH
        if has.any():
            k = idx[has]
            n = n_valid[has]
            rows = np.arange(k.size)
            s = srt[has]
            med = 0.5 * (s[rows, (n - 1) // 2] + s[rows, n // 2])
            residual[k] = j[k, 2] - med * scale_mm
            status[k[residual[k] < -tolerance_mm]] = DepthCheck.IN_FRONT
    return DepthConsistency(residual, status, uv)


def _window_sorted(d: np.ndarray, row: np.ndarray, col: np.ndarray, window_px: int) -> tuple[np.ndarray, np.ndarray]:
    """The valid depth values (> 0, inside the image) of a (2w+1)^2 window at each (row, col), sorted with
    NaN last (k, (2w+1)^2), and how many are valid (k,). Sorting and taking the middle one or two is the
    median (np.nanmedian goes through masked arrays: ten times slower on 21 rows of 25)."""
    h, w = d.shape
    off = np.arange(-window_px, window_px + 1)
    rr = row[:, None, None] + off[None, :, None]  # (k, W, 1)
    cc = col[:, None, None] + off[None, None, :]  # (k, 1, W)
    in_image = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)  # the window clipped at the border
    vals = d[np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)].astype(np.float64)
    vals = np.where(in_image & (vals > 0), vals, np.nan).reshape(row.size, -1)
    return np.sort(vals, axis=1), np.count_nonzero(~np.isnan(vals), axis=1)


def window_depth_stats(depth: np.ndarray, uv_px: np.ndarray, window_px: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Median and interquartile range (device units) of the valid depth in a (2w+1)^2 window at each pixel
    of ``uv_px`` (k, 2); NaN where the point is not finite, outside the image or has no valid depth. The
    depth-consistency check's median (``depth_consistency``), with the IQR telling a flat patch from an edge."""
    d = np.asarray(depth)
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    med = np.full(len(uv), np.nan)
    iqr = np.full(len(uv), np.nan)
    if d.ndim != 2 or d.size == 0:
        return med, iqr
    h, w = d.shape
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(uv).all(axis=1)
        col = np.rint(np.where(ok, uv[:, 0], -1.0))
        row = np.rint(np.where(ok, uv[:, 1], -1.0))
    ok &= (col >= 0) & (col < w) & (row >= 0) & (row < h)
    idx = np.flatnonzero(ok)
    if not idx.size:
        return med, iqr
    srt, n = _window_sorted(d, row[idx].astype(np.int64), col[idx].astype(np.int64), window_px)
    has = n > 0
    k, n, srt = idx[has], n[has], srt[has]
    r = np.arange(k.size)
    med[k] = 0.5 * (srt[r, (n - 1) // 2] + srt[r, n // 2])
    iqr[k] = srt[r, (3 * (n - 1)) // 4] - srt[r, (n - 1) // 4]
    return med, iqr


# ---------------------------------------------------------------------------------------------------
# anatomical limits (the tables live in limits.py; ANATOMICAL_LIMITS_DEG and limits_arrays re-exported here)

def check_angle_limits(
    dof: np.ndarray, limits: Mapping[str, Mapping[str, tuple[float, float]]] | None = None
) -> np.ndarray:
    """(..., 31) bool: True where a dof lies outside its anatomical range (NaN dof are not flagged)."""
    a = np.asarray(dof, dtype=np.float64)
    if a.shape[-1] != N_DOF:
        raise ValueError(f"dof: expected a trailing axis of {N_DOF}, got shape {a.shape}")
    lo, hi = limits_arrays(limits)
    with np.errstate(invalid="ignore"):
        return (a < lo) | (a > hi)


def describe_limit_violations(dof: np.ndarray, limits: Mapping[str, Mapping[str, tuple[float, float]]] | None = None) -> list[str]:
    """One frame's violations as text, e.g. 'index_pip_flexion_deg = 131.2 outside [-10, 125]'."""
    a = np.asarray(dof, dtype=np.float64).reshape(N_DOF)
    bad = check_angle_limits(a, limits)
    lo, hi = limits_arrays(limits)
    return [f"{DOF_NAMES[i]} = {a[i]:.1f} outside [{lo[i]:g}, {hi[i]:g}]" for i in np.flatnonzero(bad)]


@dataclass(frozen=True)
class FrameCheck:
    """All per-frame checks of one IK result against its depth image."""

    joints_camera_mm: np.ndarray  # (21, 3)
    uv_px: np.ndarray  # (21, 2)
    depth: DepthConsistency
    limit_violations: np.ndarray  # (31,) bool

    @property
    def ok(self) -> bool:
        """No joint in front of the surface and no dof outside its anatomical range."""
        return self.depth.n_inconsistent == 0 and not bool(self.limit_violations.any())


def check_frame(
    joints_mm: np.ndarray,
    dof: np.ndarray,
    depth: np.ndarray,
    depth_scale_m: float,
    calibration: Calibration,
    *,
    tolerance_mm: float = 10.0,
    limits: Mapping[str, Mapping[str, tuple[float, float]]] | None = None,
) -> FrameCheck:
    """Tracker-frame joints (21, 3) and dof (31,) of one frame -> camera frame, (u, v), depth and limit checks."""
    cam = joints_to_camera(joints_mm, calibration)
    uv = project_joints(cam, calibration.intrinsics)
    dc = depth_consistency(cam, depth, depth_scale_m, calibration.intrinsics, tolerance_mm=tolerance_mm, uv_px=uv)
    return FrameCheck(cam, uv, dc, check_angle_limits(dof, limits))


__all__ = [
    "ANATOMICAL_LIMITS_DEG",
    "DepthCheck",
    "DepthConsistency",
    "FrameCheck",
    "check_angle_limits",
    "check_frame",
    "depth_consistency",
    "describe_limit_violations",
    "joints_to_camera",
    "limits_arrays",
    "project_joints",
    "window_depth_stats",
]
