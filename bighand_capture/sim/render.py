"""A small depth renderer for synthetic sessions: a hand as capsules (bones, palm) seen by a pinhole camera.

Used by the demo-session generator (and benchmarks) to make depth frames that come from the same hand as
the tracker poses, so annotations can be checked against the truth. Each capsule is rendered as a chain
of spheres (ray-sphere intersection is closed form and vectorises over the capsule's bounding box; the
union of overlapping spheres spaced at a third of the radius is within a few percent of the capsule).
Then structured-light sensor effects: depth noise growing with distance squared, missing pixels at
grazing silhouettes and at random, a background wall, and quantisation to the camera's depth units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Bones of the 21-joint BigHand2.2M skeleton (indices in its joint order:
# Wrist, TMCP, IMCP, MMCP, RMCP, PMCP, TPIP, TDIP, TTIP, IPIP, IDIP, ITIP, MPIP, MDIP, MTIP,
# RPIP, RDIP, RTIP, PPIP, PDIP, PTIP).
FINGER_CHAINS = ((1, 6, 7, 8), (2, 9, 10, 11), (3, 12, 13, 14), (4, 15, 16, 17), (5, 18, 19, 20))
BONES: tuple[tuple[int, int], ...] = tuple(
    (chain[i], chain[i + 1]) for chain in FINGER_CHAINS for i in range(3)
) + ((0, 1),)
PALM_EDGES: tuple[tuple[int, int], ...] = ((0, 2), (0, 3), (0, 4), (0, 5), (2, 3), (3, 4), (4, 5), (1, 2))


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (no distortion: the synthetic camera is ideal). Any object with these
    attributes works, e.g. ``calibration.intrinsics.Intrinsics``."""

    width: int = 640
    height: int = 480
    fx: float = 475.0
    fy: float = 475.0
    cx: float = 319.5
    cy: float = 239.5


@dataclass(frozen=True)
class SensorModel:
    """Depth-sensor imperfections (all in mm unless stated)."""

    depth_scale_m: float = 0.000125  # SR300 depth unit: 1/8 mm
    noise_mm_at_1m: float = 1.5  # sigma of depth noise at 1 m, grows with z^2
    dropout: float = 0.01  # fraction of hand pixels randomly missing
    grazing_cos: float = 0.25  # surface normals steeper than this (cos to the ray) give no return
    wall_mm: float | None = 900.0  # background plane distance; None = no return beyond the hand
    max_range_mm: float = 1500.0


def capsule_spheres(joints_mm: np.ndarray, finger_radius_mm: float, palm_radius_mm: float) -> np.ndarray:
    """Sphere centres and radii (N, 4) approximating the hand's capsules (joints in camera mm)."""
    out: list[np.ndarray] = []
    for edges, r in ((BONES, finger_radius_mm), (PALM_EDGES, palm_radius_mm)):
        for a, b in edges:
            pa, pb = joints_mm[a], joints_mm[b]
            n = max(2, int(np.ceil(np.linalg.norm(pb - pa) / (r / 3.0))) + 1)
            t = np.linspace(0.0, 1.0, n)[:, None]
            c = pa[None, :] * (1 - t) + pb[None, :] * t
            out.append(np.hstack([c, np.full((n, 1), r)]))
    return np.vstack(out)


def _extent(x: float, z: float, r: float, *, low: bool) -> float:
    """x / depth for the box edge ``x``, using whichever of z - r, z + r gives the wider box."""
    near, far = z - r, z + r
    if low:
        return x / near if x < 0 else x / far
    return x / near if x > 0 else x / far


def render_depth_mm(spheres: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer of the spheres: (depth_mm float32 with inf where empty, cos of the incidence angle)."""
    h, w = intr.height, intr.width
    zbuf = np.full((h, w), np.inf, dtype=np.float32)
    cosb = np.zeros((h, w), dtype=np.float32)
    for cx_, cy_, cz_, r in spheres:
        if cz_ - r <= 1.0:
            continue  # behind or at the camera
        # conservative image extent of the sphere: divide by the near depth where that widens the box
        u0 = int(np.floor(_extent(cx_ - r, cz_, r, low=True) * intr.fx + intr.cx))
        u1 = int(np.ceil(_extent(cx_ + r, cz_, r, low=False) * intr.fx + intr.cx))
        v0 = int(np.floor(_extent(cy_ - r, cz_, r, low=True) * intr.fy + intr.cy))
        v1 = int(np.ceil(_extent(cy_ + r, cz_, r, low=False) * intr.fy + intr.cy))
        u0, u1, v0, v1 = max(u0, 0), min(u1 + 1, w), max(v0, 0), min(v1 + 1, h)
        if u0 >= u1 or v0 >= v1:
            continue
        dx = ((np.arange(u0, u1, dtype=np.float32) - intr.cx) / intr.fx)[None, :]
        dy = ((np.arange(v0, v1, dtype=np.float32) - intr.cy) / intr.fy)[:, None]
        dd = dx * dx + dy * dy + 1.0  # |d|^2 for d = (dx, dy, 1)
        dc = dx * cx_ + dy * cy_ + cz_
        disc = dc * dc - dd * (cx_ * cx_ + cy_ * cy_ + cz_ * cz_ - r * r)
        hit = disc > 0
        if not hit.any():
            continue
        sq = np.sqrt(np.where(hit, disc, 0.0))
        z = np.where(hit, (dc - sq) / dd, np.inf).astype(np.float32)
        # cos of incidence = |n . d| / |d|, n = (p - c)/r with p = z d; equals sqrt(disc)/(r |d|)
        cos_i = (sq / (r * np.sqrt(dd))).astype(np.float32)
        sub = zbuf[v0:v1, u0:u1]
        closer = z < sub
        sub[closer] = z[closer]
        cosb[v0:v1, u0:u1][closer] = cos_i[closer]
    return zbuf, cosb


def render_frame(joints_mm: np.ndarray, intr: Intrinsics, sensor: SensorModel, rng: np.random.Generator, *,
                 finger_radius_mm: float = 8.0, palm_radius_mm: float = 16.0) -> np.ndarray:
    """One depth image (uint16, device units of ``sensor.depth_scale_m``) of a hand with joints in camera mm."""
    spheres = capsule_spheres(np.asarray(joints_mm, dtype=np.float64), finger_radius_mm, palm_radius_mm)
    z, cos_i = render_depth_mm(spheres, intr)
    hand = np.isfinite(z)
    if sensor.wall_mm is not None:
        z = np.where(hand, z, np.float32(sensor.wall_mm))
    noise = rng.standard_normal(z.shape).astype(np.float32) * np.float32(sensor.noise_mm_at_1m)
    z = z + noise * (np.minimum(z, sensor.max_range_mm) / 1000.0) ** 2
    invalid = ~np.isfinite(z) | (z > sensor.max_range_mm) | (z <= 0)
    invalid |= hand & (cos_i < sensor.grazing_cos)
    invalid |= hand & (rng.random(z.shape) < sensor.dropout)
    units = np.where(invalid, 0.0, np.round(z / (sensor.depth_scale_m * 1000.0)))
    return np.clip(units, 0, 65535).astype(np.uint16)
