"""Live estimate of the residual camera-tracker latency (issue 12 item 2), from what every frame already has.

What it measures: the error ``dt`` of the camera latency the pipeline applies (calibration ``[timing]`` or
the config override). If a frame's capture time is ``dt`` late, its annotation shows the hand ``dt`` later
than the depth image does, and a fingertip joint at camera depth ``z`` is compared with the depth
surface as it was ``dt`` earlier. To first order (the depth-image analogue of the optical-flow
constraint) its depth-consistency residual ``r = z_joint - D(u_joint)`` (``hand.checks``: the median
depth of a (2w+1)^2 window at the joint's pixel) is

    r(t) = r0 + (dz/dt - grad D . du/dt) * dt

with ``r0`` the joint's depth behind the visible surface (about a finger radius), ``dz/dt`` the joint's
velocity along the optical axis and ``grad D . du/dt`` the depth change its image velocity causes across
the surface. Estimating ``grad D`` from 25 noisy pixels would add more noise than signal; instead the
surface is the one the joint belongs to: the fingertip as a capsule around the distal bone
(``capsule_regressor``), from the annotated TIP and DIP, their velocities by central difference. The
regressor ``x`` (mm/s) is the rate at which the residual changes per unit of lag; the slope of ``r`` on
``x`` is ``dt`` (s).
Samples on a slope or an edge (window interquartile range above ``iqr_max_mm``) and samples far from the
running fit (``gate_mm``: an occluding finger, the background) are excluded and counted.

How, in O(1) per frame: samples go into per-block sums (``block_s`` of capture time, one set per tip:
count, x, y, x^2, xy, y^2; a Huber weight fixed when the sample enters). Each closed block contributes its
within-tip centred sums (the intercept ``r0`` of each tip is free per block, so a slow change of how the
finger faces the camera does not bias the slope). The window is the last ``n_blocks`` blocks: slope =
sum Cxy / sum Cxx; its 95 % interval from the delete-one-block jackknife with Student t (B - 1 dof), which
holds for samples correlated within a block (the motion is). The estimate is refreshed once per block.

``disagrees``: the interval excludes 0 by more than ``threshold_us``: the applied latency is off by at
least that much (dashboard amber; docs/OPERATIONS.md). The defaults (2 s blocks, 15 blocks = 30 s,
500 us) are chosen by bench/latency.py's "online" figures: a 2 ms step is reported within 60 s and a
simulated hour without a step raises no alarm.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from bighand_capture.hand.checks import window_depth_stats
from bighand_capture.hand.names import TIP_IDX

__all__ = ["LiveLatencyEstimator", "LiveLatencySettings", "capsule_regressor", "tip_depth_samples"]

N_TIPS = len(TIP_IDX)
_TIPS = np.asarray(TIP_IDX)


@dataclass(frozen=True)
class LiveLatencySettings:
    """Parameters of the live estimate (times in s unless the name says otherwise)."""

    block_s: float = 2.0  # samples are summed per block of capture time; the estimate refreshes per block
    n_blocks: int = 15  # window = n_blocks * block_s
    min_blocks: int = 8  # fewer closed blocks in the window: no estimate yet
    threshold_us: float = 500.0  # amber when the interval excludes 0 by more than this
    min_motion_mm_s: float = 40.0  # RMS of the centred regressor below this: too little motion to tell
    window_px: int = 2  # depth window (2w+1)^2 at the tip's pixel, as the depth-consistency check
    iqr_max_mm: float = 4.0  # window interquartile range above this: on a slope or an edge, not used
    gate_mm: float = 12.0  # |residual - running fit| above this: not the fingertip's surface, not used
    huber_k: float = 2.5  # Huber weight beyond k robust sigmas
    # the distal bone (TIP -> DIP) against the direction to the camera: above this cosine the ray through
    # the tip runs almost along the finger (the capsule model's 1/sin grows without bound): not used
    max_axis_cos: float = 0.75
    tip_radius_mm: float = 8.0  # nominal fingertip radius: where along the bone the ray meets the finger
    max_gap_ms: float = 50.0  # velocity by central difference only over frames this close

    def __post_init__(self) -> None:
        if not (self.block_s > 0 and self.n_blocks >= 3 and 2 <= self.min_blocks <= self.n_blocks):
            raise ValueError(f"live latency: block_s {self.block_s} must be > 0, n_blocks {self.n_blocks} >= 3 "
                             f"and min_blocks {self.min_blocks} within [2, n_blocks]")
        if self.threshold_us < 0 or self.iqr_max_mm <= 0 or self.gate_mm <= 0 or self.huber_k <= 0:
            raise ValueError("live latency: threshold_us must be >= 0 and iqr_max_mm, gate_mm, huber_k > 0")


def capsule_regressor(tip_mm: np.ndarray, dip_mm: np.ndarray, tip_velocity_mm_s: np.ndarray,
                      dip_velocity_mm_s: np.ndarray, max_axis_cos: float = 0.75,
                      tip_radius_mm: float = 8.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fingertip as a capsule of radius R around the distal bone (module doc): per tip (..., 5) the
    regressor x (mm/s), the scale s by which the residual is multiplied (so that its geometric part is
    the constant R e_z) and whether the geometry is usable (axis cosine <= ``max_axis_cos``).

    e: the ray through the tip (unit), u: TIP -> DIP (unit). Where u points away from the camera's side
    (cos = -e.u > 0: the finger points away) the ray enters the finger through the cylinder wall, at
    R / sin(phi) before the joint and R cot(phi) along the bone from the tip, surface normal m = e - (e.u) u:
    the residual moves by e_z (V.m) / |m|^2 per unit of lag, s = |m|, V the axis's velocity at the hit
    (interpolated between the tip's and the DIP's: a bending finger's wall moves slower than its tip; R
    enters only there, so the nominal ``tip_radius_mm`` serves). Otherwise it enters through the tip's
    hemisphere (normal e, moving with the tip): e_z (V_tip.e), s = 1."""
    p = np.asarray(tip_mm, dtype=np.float64)
    v = np.asarray(tip_velocity_mm_s, dtype=np.float64)
    vd = np.asarray(dip_velocity_mm_s, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = p / np.linalg.norm(p, axis=-1, keepdims=True)
        bone = np.asarray(dip_mm, dtype=np.float64) - p
        length = np.linalg.norm(bone, axis=-1)
        u = bone / length[..., None]
        eu = (e * u).sum(axis=-1)
        m = e - eu[..., None] * u
        sin = np.linalg.norm(m, axis=-1)
        cyl = -eu > 0
        alpha = np.clip(tip_radius_mm * -eu / (sin * length), 0.0, 1.0)  # the hit's place along the bone
        vh = v + alpha[..., None] * (vd - v)
        ez = e[..., 2]
        x = np.where(cyl, ez * (vh * m).sum(axis=-1) / (sin * sin), ez * (v * e).sum(axis=-1))
        s = np.where(cyl, sin, 1.0)
        ok = np.isfinite(x) & np.isfinite(s) & (-eu <= max_axis_cos)
    return x, s, ok


def tip_depth_samples(joints_camera_mm: np.ndarray, uv_px: np.ndarray, depth: np.ndarray, depth_scale_m: float,
                      settings: LiveLatencySettings = LiveLatencySettings()) -> tuple[np.ndarray, np.ndarray]:
    """Per fingertip (thumb..little): depth-consistency residual z_joint - median window depth (mm) and
    whether it is usable (joint finite, inside the image, valid depth, window IQR <= ``iqr_max_mm``)."""
    j = np.asarray(joints_camera_mm, dtype=np.float64)
    uv = np.asarray(uv_px, dtype=np.float64)[_TIPS]
    med, iqr = window_depth_stats(depth, uv, settings.window_px)
    scale_mm = depth_scale_m * 1000.0
    with np.errstate(invalid="ignore"):
        res = j[_TIPS, 2] - med * scale_mm
        ok = np.isfinite(res) & (iqr * scale_mm <= settings.iqr_max_mm) & (j[_TIPS, 2] > 0)
    return res, ok


class _Block:
    """Sums of one block, per tip: weight, wx, wy, wxx, wxy, wyy."""

    __slots__ = ("sums", "start_ns")

    def __init__(self, start_ns: int) -> None:
        self.start_ns = start_ns
        self.sums = np.zeros((6, N_TIPS))

    def centred(self) -> tuple[float, float, float, float]:
        """(Cxx, Cxy, Cyy, n) over the tips, each tip centred on its own block mean."""
        n, sx, sy, sxx, sxy, syy = self.sums
        m = n > 1.0
        if not m.any():
            return 0.0, 0.0, 0.0, 0.0
        n, sx, sy = n[m], sx[m], sy[m]
        return (float((sxx[m] - sx * sx / n).sum()), float((sxy[m] - sx * sy / n).sum()),
                float((syy[m] - sy * sy / n).sum()), float(n.sum()))


def t975_table(max_dof: int) -> tuple[float, ...]:
    """Student t 97.5 % quantiles for 0..max_dof degrees of freedom (index 0 unused: inf).

    Worked out when an estimator is made (at service start), not on the sync thread at its first
    estimate: importing scipy.stats there stalled every frame for ~1 s (bench/service.py's latency p99)."""
    from scipy.stats import t

    return (math.inf,) + tuple(float(t.ppf(0.975, dof)) for dof in range(1, max_dof + 1))


class LiveLatencyEstimator:
    """Sliding-window robust regression of fingertip depth residuals on their depth velocity (module doc).

    Feed ``add_frame`` once per annotated frame in capture order; read ``snapshot()`` for the status.
    """

    def __init__(self, settings: LiveLatencySettings = LiveLatencySettings()) -> None:
        self.settings = settings
        self._t975 = t975_table(settings.n_blocks)
        self._block_ns = int(settings.block_s * 1e9)
        self._max_gap_ns = int(settings.max_gap_ms * 1e6)
        self._blocks: deque[tuple[float, float, float, float, int]] = deque(maxlen=settings.n_blocks)
        self._cur: _Block | None = None
        self._prev: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []  # last two frames
        self._intercept = np.full(N_TIPS, np.nan)  # running r0 per tip (mm)
        self._scale_mm = 1.0  # running robust sigma of the fit residual
        self.estimate_s = 0.0  # slope used for the gate (0 until the first estimate)
        self.samples = 0
        self.gated = 0  # samples excluded by the gate
        self.unusable = 0  # tip samples without a usable depth residual or velocity
        self.frames = 0
        self.frames_without_depth = 0
        self._snap: dict[str, Any] = self._empty("warming_up")
        self.history: list[dict[str, Any]] | None = None  # set to a list to keep every refreshed snapshot (sims)

    # -- input ----------------------------------------------------------------------------------------

    def add_frame(self, capture_ns: int, tip_mm: np.ndarray, dip_mm: np.ndarray, joints_ok: np.ndarray,
                  residual_mm: np.ndarray | None, residual_ok: np.ndarray | None) -> None:
        """One annotated frame: the tips' and DIPs' camera positions (5, 3) mm with a validity mask (5,), and
        the tips' depth residual (None: the frame had no image).

        The sample of frame k-1 is formed when frame k arrives (central-difference velocity)."""
        if (residual_mm is None) != (residual_ok is None):
            raise ValueError("live latency: residual_mm and residual_ok go together (both None: no image)")
        if residual_mm is None or residual_ok is None:
            self.frames_without_depth += 1
            residual_mm, residual_ok = np.full(N_TIPS, np.nan), np.zeros(N_TIPS, dtype=bool)
        cur = (int(capture_ns), np.asarray(tip_mm, np.float64), np.asarray(dip_mm, np.float64),
               np.asarray(joints_ok, bool), np.asarray(residual_mm, np.float64), np.asarray(residual_ok, bool))
        shapes = tuple(a.shape for a in cur[1:])
        if shapes != ((N_TIPS, 3), (N_TIPS, 3), (N_TIPS,), (N_TIPS,), (N_TIPS,)):
            raise ValueError(f"live latency: expected tips and DIPs ({N_TIPS}, 3) and masks/residuals "
                             f"({N_TIPS},), got shapes {shapes}")
        self.frames += 1
        prev = self._prev
        if len(prev) == 2:
            (t0, p0, d0, ok0, _, _), (t1, p1, d1, ok1, r1, rok1) = prev
            t2, p2, d2, ok2 = cur[0], cur[1], cur[2], cur[3]
            if 0 < t2 - t0 <= self._max_gap_ns:
                per_s = 1e9 / (t2 - t0)
                x, scale, gok = capsule_regressor(p1, d1, (p2 - p0) * per_s, (d2 - d0) * per_s,
                                                  self.settings.max_axis_cos, self.settings.tip_radius_mm)
                ok = ok0 & ok1 & ok2 & rok1 & gok
                self.unusable += N_TIPS - int(ok.sum())
                if ok.any():
                    self._add(t1, x * scale, r1 * scale, ok)
            else:
                self.unusable += N_TIPS
            prev.pop(0)
        prev.append(cur)  # type: ignore[arg-type]

    def _add(self, t_ns: int, x: np.ndarray, y: np.ndarray, ok: np.ndarray) -> None:
        blk = self._cur
        if blk is None:
            blk = self._cur = _Block(t_ns)
        elif t_ns - blk.start_ns >= self._block_ns:
            self._close(blk)
            blk = self._cur = _Block(t_ns)
        st = self.settings
        a = self._intercept
        fresh = ok & ~np.isfinite(a)
        a[fresh] = y[fresh] - self.estimate_s * x[fresh]
        e = np.where(ok, y - a - self.estimate_s * x, 0.0)
        ae = np.abs(e)
        keep = ok & (ae <= st.gate_mm)
        self.gated += int((ok & ~keep).sum())
        if not keep.any():
            return
        self.samples += int(keep.sum())
        k = st.huber_k * self._scale_mm
        w = np.where(keep, np.minimum(1.0, k / np.maximum(ae, 1e-12)), 0.0)
        xx, yy = np.where(keep, x, 0.0), np.where(keep, y, 0.0)
        wx, wy = w * xx, w * yy
        s = blk.sums
        s[0] += w
        s[1] += wx
        s[2] += wy
        s[3] += wx * xx
        s[4] += wx * yy
        s[5] += wy * yy
        # running intercept per tip (~1 s of frames) and robust scale (mean |e| * 1.25 ~ sigma)
        a[keep] += 0.02 * e[keep]
        self._scale_mm = max(0.05, 0.99 * self._scale_mm + 0.01 * 1.2533 * float(ae[keep].mean()))

    def _close(self, blk: _Block) -> None:
        cxx, cxy, cyy, n = blk.centred()
        if n > 0:
            self._blocks.append((cxx, cxy, cyy, n, blk.start_ns))
        self._refresh(blk.start_ns + self._block_ns)

    # -- output ---------------------------------------------------------------------------------------

    def _empty(self, state: str) -> dict[str, Any]:
        st = self.settings
        return {"state": state, "residual_latency_us": None, "ci95_us": None, "disagrees": False,
                "threshold_us": st.threshold_us, "window_s": st.block_s * st.n_blocks, "blocks": len(self._blocks),
                "motion_mm_s": None, "samples": self.samples, "gated": self.gated, "unusable": self.unusable,
                "frames_without_depth": self.frames_without_depth, "at_capture_ns": None}

    def _refresh(self, at_ns: int) -> None:
        self._estimate(at_ns)
        if self.history is not None:
            self.history.append(self.snapshot())

    def _estimate(self, at_ns: int) -> None:
        st = self.settings
        b = np.array(self._blocks)
        if len(b) < st.min_blocks:
            self._snap = self._empty("warming_up")
            self._snap["at_capture_ns"] = int(at_ns)
            return
        sxx, sxy, n = b[:, 0].sum(), b[:, 1].sum(), b[:, 3].sum()
        motion = math.sqrt(sxx / n) if n > 0 else 0.0
        snap = self._empty("insufficient_motion")
        snap["motion_mm_s"] = round(motion, 1)
        snap["at_capture_ns"] = int(at_ns)
        if motion < st.min_motion_mm_s:
            self._snap = snap
            return
        slope = sxy / sxx
        loo = (sxy - b[:, 1]) / np.maximum(sxx - b[:, 0], 1e-9)
        nb = len(b)
        se = math.sqrt((nb - 1) / nb * float(((loo - loo.mean()) ** 2).sum()))
        hw = self._t975[nb - 1] * se
        lo, hi = (slope - hw) * 1e6, (slope + hw) * 1e6
        thr = st.threshold_us
        disagrees = bool(lo > thr or hi < -thr)
        self.estimate_s = float(slope)
        snap.update(state="disagrees" if disagrees else "agrees", residual_latency_us=round(float(slope) * 1e6, 1),
                    ci95_us=[round(float(lo), 1), round(float(hi), 1)], disagrees=disagrees)
        self._snap = snap

    def snapshot(self) -> dict[str, Any]:
        """The status's ``timing.live_latency`` (docs/FORMAT.md): the last refreshed estimate and counters."""
        snap = dict(self._snap)
        snap.update(samples=self.samples, gated=self.gated, unusable=self.unusable,
                    frames_without_depth=self.frames_without_depth, blocks=len(self._blocks))
        return snap
