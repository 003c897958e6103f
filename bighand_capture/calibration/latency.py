"""Camera-tracker latency from one sensor waved through the depth view (DESIGN.md 5, issue 12).

The clock models put every depth frame and tracker record on one clock, but a constant one-way latency
(what instant a frame timestamp really marks against the instant a tracker record is measured) cannot
be seen from arrival times. It can be seen in the data: a sensor (or a small sphere fixed to it) moved
through the camera's view is the nearest blob of every depth image, and its image motion lags (or
leads) its tracker motion by that latency.

Sign: ``offset`` is how much later a frame's capture time is than the instant its image shows
(image instant = capture time - offset). A positive offset is corrected by adding it to the camera
latency the camera clock subtracts (``bighand_capture.calibration.file.TimingCalibration``).

Stage A (no extrinsics, after Kalibr's and hand_eye_calibration's speed-norm prior): the speed of the
depth blob's 3-D centroid (central differences over neighbouring frames) against the speed of the sensor
resampled at the same instants shifted by a candidate lag (same differences, so both are filtered alike),
Pearson correlation over a grid of lags, the peak refined to a fraction of the grid step by a quadratic fit.
Refuses too little motion, a blob lost in most frames, a weak peak, a second peak of similar height, or
a peak at the edge of the search range.

Stage B: the offset as one more parameter of the tracker -> camera pose fit: the reprojection error of
the tracker positions (a cubic spline through the 720 Hz records, evaluated at frame time - offset)
against the blob centroids, minimised with a robust loss (``scipy.optimize.least_squares``, soft-L1)
from the stage-A offset and a PnP pose solved at it. The 95 % interval comes from a bootstrap over
segments of the recording (whole seconds, drawn with replacement, so that errors correlated within a
second are resampled together). Reported: the offset, its interval, stage A's peak and its sharpness,
the reprojection residual of the best pose without any offset and with the estimated one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from bighand_capture.calibration.correspondences import nearest_blob
from bighand_capture.calibration.intrinsics import Intrinsics
from bighand_capture.calibration.pnp import CalibrationError, project_points, solve_pnp

__all__ = [
    "LatencyRefused",
    "LatencyResult",
    "StageA",
    "WavingData",
    "blob_positions_camera_mm",
    "probe_blob",
    "estimate_latency",
    "stage_a",
]

MAX_LAG_MS = 100.0  # search range of stage A (+-)
LAG_STEP_MS = 0.25
MIN_VALID_FRACTION = 0.5  # frames with a usable blob
MIN_SPEED_SAMPLES = 200  # blob speed samples (three consecutive usable frames each)
MIN_SPEED_STD_MM_S = 80.0  # the sensor's speed must vary this much for a correlation to say anything
MIN_PEAK_R = 0.6
SECOND_PEAK_MARGIN = 0.05  # a second local maximum within this of the peak: two peaks, refuse
TRACKER_COVER_NS = 4_000_000  # a query instant farther than this from every tracker record is not used
SEGMENT_S = 1.0  # bootstrap segment length
N_BOOTSTRAP = 200
MAX_CI_WIDTH_MS = 4.0  # wider 95 % interval: the data cannot tell
MAX_STAGE_DISAGREEMENT_MS = 5.0  # at least; more for a flat stage-A peak (see estimate_latency)
# depth band of the probe blob: the whole front of a 25-mm sphere and its motion blur (at 2 m/s and 15 ms
# of exposure the streak spans 30 mm, part of it in depth). The 8 mm of the PnP collector keep only the
# nearest part of a streak, biased to the end of the exposure nearest the camera: measured on sim.waving
# sessions, -660 us with 8 mm against -140 us with 25 mm (320x240, seed 2)
BLOB_BAND_MM = 25.0
INLIER_PX = 5.0  # residual below which a frame counts in the reported RMS
MAX_RMS_PX = 3.0


class LatencyRefused(ValueError):
    """The data cannot tell the latency; the message says why and what to record instead."""


@dataclass(frozen=True)
class WavingData:
    """One probe sensor's tracker samples and the depth blob of every frame, on the capture clock.

    ``probe_t_ns`` (n,) capture ns of the probe's healthy records; ``probe_mm`` (n, 3) its positions in
    the tracker frame; ``frame_t_ns`` (m,) capture ns of every depth frame; ``blob_uv_px`` (m, 2) the
    nearest blob's centroid (NaN when the frame has no usable blob); ``blob_depth_mm`` (m,) its mean depth.
    """

    probe_t_ns: np.ndarray
    probe_mm: np.ndarray
    frame_t_ns: np.ndarray
    blob_uv_px: np.ndarray
    blob_depth_mm: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.probe_t_ns, dtype=np.int64)
        p = np.asarray(self.probe_mm, dtype=np.float64).reshape(-1, 3)
        ft = np.asarray(self.frame_t_ns, dtype=np.int64)
        uv = np.asarray(self.blob_uv_px, dtype=np.float64).reshape(-1, 2)
        d = np.asarray(self.blob_depth_mm, dtype=np.float64).reshape(-1)
        if len(t) != len(p):
            raise ValueError(f"probe_t_ns has {len(t)} entries, probe_mm {len(p)}")
        if not (len(ft) == len(uv) == len(d)):
            raise ValueError(f"frame_t_ns ({len(ft)}), blob_uv_px ({len(uv)}) and blob_depth_mm ({len(d)}) differ in length")
        order = np.argsort(t, kind="stable")
        t, p = t[order], p[order]
        keep = np.isfinite(p).all(axis=1)
        if len(t):  # one position per instant (a spline needs strictly increasing times)
            keep &= np.concatenate([[True], np.diff(t) > 0])
        forder = np.argsort(ft, kind="stable")
        object.__setattr__(self, "probe_t_ns", t[keep])
        object.__setattr__(self, "probe_mm", p[keep])
        object.__setattr__(self, "frame_t_ns", ft[forder])
        object.__setattr__(self, "blob_uv_px", uv[forder])
        object.__setattr__(self, "blob_depth_mm", d[forder])

    @property
    def valid(self) -> np.ndarray:
        """Frames with a usable blob."""
        return np.isfinite(self.blob_uv_px).all(axis=1) & np.isfinite(self.blob_depth_mm) & (self.blob_depth_mm > 0)


@dataclass(frozen=True)
class StageA:
    """Speed-norm cross-correlation: the offset (ns), the peak's correlation and sharpness."""

    offset_ns: float
    peak_r: float
    sharpness_per_ms2: float  # -d2r/dlag2 at the peak (1/ms^2): larger is a sharper peak
    second_peak_r: float  # highest other local maximum of r (NaN: none)
    second_peak_lag_ms: float
    n_samples: int  # blob speed samples correlated
    speed_std_mm_s: float  # the sensor's speed variation over them
    speed_p95_mm_s: float


@dataclass(frozen=True)
class LatencyResult:
    """The estimated offset with its 95 % interval and the evidence for it (see the module doc)."""

    offset_ns: float
    ci95_ns: tuple[float, float]
    stage_a: StageA
    rotation: np.ndarray  # tracker -> camera, jointly refined with the offset
    translation_mm: np.ndarray
    residual_before_px: float  # RMS reprojection (frames within INLIER_PX) of the best pose at offset 0
    residual_after_px: float  # the same at the estimated offset
    inliers_before: int
    inliers_after: int
    n_frames: int  # depth frames
    n_used: int  # frames in the stage-B fit
    n_segments: int
    n_bootstrap: int
    warnings: tuple[str, ...] = field(default=())

    @property
    def offset_us(self) -> float:
        return self.offset_ns / 1000.0

    def to_dict(self) -> dict[str, object]:
        """Plain types (the CLI's JSON summary)."""
        a = self.stage_a
        return {
            "offset_us": round(self.offset_ns / 1000.0, 1),
            "ci95_us": [round(self.ci95_ns[0] / 1000.0, 1), round(self.ci95_ns[1] / 1000.0, 1)],
            "stage_a": {"offset_us": round(a.offset_ns / 1000.0, 1), "peak_r": round(a.peak_r, 4),
                        "peak_sharpness_per_ms2": round(a.sharpness_per_ms2, 6),
                        "second_peak_r": None if not np.isfinite(a.second_peak_r) else round(a.second_peak_r, 4),
                        "second_peak_lag_ms": None if not np.isfinite(a.second_peak_lag_ms) else round(a.second_peak_lag_ms, 2),
                        "speed_samples": a.n_samples, "speed_std_mm_s": round(a.speed_std_mm_s, 1),
                        "speed_p95_mm_s": round(a.speed_p95_mm_s, 1)},  # fmt: skip
            "residual_px": {"before": round(self.residual_before_px, 3), "after": round(self.residual_after_px, 3),
                            "inliers_before": self.inliers_before, "inliers_after": self.inliers_after},  # fmt: skip
            "frames": self.n_frames,
            "frames_used": self.n_used,
            "segments": self.n_segments,
            "bootstrap": self.n_bootstrap,
            "warnings": list(self.warnings),
        }


def probe_blob(depth: np.ndarray, depth_scale_m: float, *, band_mm: float = BLOB_BAND_MM,
               min_pixels: int = 4) -> tuple[float, float, float] | str:  # fmt: skip
    """(u px, v px, mean depth mm) of the probe (the nearest blob), or why the frame has none."""
    blob = nearest_blob(depth, depth_scale_m, band_mm=band_mm, min_pixels=min_pixels)
    if blob is None:
        return "no probe in depth image"
    if blob.touches_border:
        return "nearest blob touches the image border"
    return blob.u_px, blob.v_px, blob.depth_mm


def blob_positions_camera_mm(uv_px: np.ndarray, depth_mm: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Blob centroids (u, v px; mean depth mm) -> camera-frame points (mm), undistorted (NaN stays NaN)."""
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth_mm, dtype=np.float64).reshape(-1)
    if intrinsics.has_distortion:
        import cv2

        out = np.full(uv.shape, np.nan)
        ok = np.isfinite(uv).all(axis=1)
        if ok.any():
            und = cv2.undistortPoints(uv[ok].reshape(-1, 1, 2), intrinsics.camera_matrix(), intrinsics.dist_coeffs())
            out[ok] = und.reshape(-1, 2)
        xn, yn = out[:, 0], out[:, 1]
    else:
        xn = (uv[:, 0] - intrinsics.cx) / intrinsics.fx
        yn = (uv[:, 1] - intrinsics.cy) / intrinsics.fy
    return np.stack([xn * z, yn * z, z], axis=1)


def _covered(probe_t_ns: np.ndarray, query_ns: np.ndarray) -> np.ndarray:
    """Query instants within TRACKER_COVER_NS of a tracker record on both sides (no interpolation over gaps)."""
    t = probe_t_ns
    i = np.searchsorted(t, query_ns)
    left = np.where(i > 0, query_ns - t[np.clip(i - 1, 0, len(t) - 1)], np.inf)
    right = np.where(i < len(t), t[np.clip(i, 0, len(t) - 1)] - query_ns, np.inf)
    exact = (i < len(t)) & (t[np.clip(i, 0, len(t) - 1)] == query_ns)
    return exact | ((left <= TRACKER_COVER_NS) & (right <= TRACKER_COVER_NS))


def _speed_triples(data: WavingData) -> np.ndarray:
    """Indices (k, 3) of frames i-1, i, i+1 with usable blobs and regular spacing (central differences)."""
    valid = data.valid
    t = data.frame_t_ns
    if len(t) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    period = float(np.median(np.diff(t)))
    i = np.arange(1, len(t) - 1)
    ok = valid[i - 1] & valid[i] & valid[i + 1] & ((t[i + 1] - t[i - 1]) <= 2.5 * period)
    i = i[ok]
    return np.stack([i - 1, i, i + 1], axis=1)


def stage_a(data: WavingData, intrinsics: Intrinsics, *, max_lag_ms: float = MAX_LAG_MS,
            step_ms: float = LAG_STEP_MS) -> StageA:  # fmt: skip
    """Offset from the cross-correlation of blob and sensor speed norms (no extrinsics); refuses ambiguity."""
    m = len(data.frame_t_ns)
    n_valid = int(np.count_nonzero(data.valid))
    if m == 0 or len(data.probe_t_ns) < 10:
        raise LatencyRefused(f"no data: {m} depth frames, {len(data.probe_t_ns)} probe records")
    if n_valid < MIN_VALID_FRACTION * m:
        raise LatencyRefused(f"blob lost: only {n_valid} of {m} depth frames show a usable probe blob (need "
                             f"{MIN_VALID_FRACTION:.0%}); keep the probe the nearest object, inside the image")  # fmt: skip
    tri = _speed_triples(data)
    lags_ns = np.arange(-max_lag_ms, max_lag_ms + step_ms / 2, step_ms) * 1e6
    t0 = data.frame_t_ns[tri[:, 0]]
    t2 = data.frame_t_ns[tri[:, 2]]
    # the same samples at every lag: each must be covered by tracker records at both ends of the range
    cov = np.ones(len(tri), dtype=bool)
    for lag in (lags_ns[0], lags_ns[-1], 0.0):
        cov &= _covered(data.probe_t_ns, t0 - int(lag)) & _covered(data.probe_t_ns, t2 - int(lag))
    tri, t0, t2 = tri[cov], t0[cov], t2[cov]
    if len(tri) < MIN_SPEED_SAMPLES:
        raise LatencyRefused(f"blob lost: only {len(tri)} blob speed samples (three consecutive frames with the "
                             f"blob, tracker records around them) of {m} frames; need {MIN_SPEED_SAMPLES}")  # fmt: skip
    pc = blob_positions_camera_mm(data.blob_uv_px, data.blob_depth_mm, intrinsics)
    dt_s = (t2 - t0) * 1e-9
    v_blob = np.linalg.norm(pc[tri[:, 2]] - pc[tri[:, 0]], axis=1) / dt_s
    # tracker positions at (frame time - lag), linear between the 720 Hz records (speeds only)
    ref = data.probe_t_ns[0]
    tp = (data.probe_t_ns - ref).astype(np.float64)
    q0 = (t0 - ref)[None, :] - lags_ns[:, None]
    q2 = (t2 - ref)[None, :] - lags_ns[:, None]
    d = np.stack([np.interp(q2, tp, data.probe_mm[:, k]) - np.interp(q0, tp, data.probe_mm[:, k]) for k in range(3)])
    v_tr = np.sqrt((d * d).sum(axis=0)) / dt_s[None, :]  # (lags, samples)
    vb = v_blob - v_blob.mean()
    vt = v_tr - v_tr.mean(axis=1, keepdims=True)
    r = (vt @ vb) / np.maximum(np.sqrt((vt * vt).sum(axis=1) * (vb @ vb)), 1e-12)
    speed = v_tr[len(lags_ns) // 2]
    speed_std = float(np.std(speed))
    if speed_std < MIN_SPEED_STD_MM_S:
        raise LatencyRefused(f"too little motion: the probe's speed varies by {speed_std:.0f} mm/s (std) over "
                             f"the frames, need {MIN_SPEED_STD_MM_S:.0f}; wave it through the view at 0.3-2 m/s "
                             "with stops and turns for ~20 s")  # fmt: skip
    k = int(np.argmax(r))
    if k < 2 or k > len(r) - 3:
        raise LatencyRefused(f"the correlation peaks at the edge of the search range ({lags_ns[k] / 1e6:+.1f} ms of "
                             f"+-{max_lag_ms:g} ms): the latency is outside it or the data cannot tell")  # fmt: skip
    peak_r = float(r[k])
    if peak_r < MIN_PEAK_R:
        raise LatencyRefused(f"the blob's motion does not follow the sensor's (peak correlation {peak_r:.2f} < "
                             f"{MIN_PEAK_R}): is the probe the nearest blob? is --sensor the waved sensor?")  # fmt: skip
    # quadratic fit over +-1.5 ms around the grid peak: sub-step offset and curvature
    w = max(2, int(round(1.5 / step_ms)))
    lo, hi = max(0, k - w), min(len(r), k + w + 1)
    x = (lags_ns[lo:hi] - lags_ns[k]) / 1e6
    c2, c1, _ = np.polyfit(x, r[lo:hi], 2)
    if c2 >= 0:
        raise LatencyRefused("the correlation has no peak (flat or dipping around its maximum): the data cannot tell")
    delta_ms = float(np.clip(-c1 / (2 * c2), x[0], x[-1]))
    offset_ns = float(lags_ns[k] + delta_ms * 1e6)
    # a second peak: the highest local maximum outside the main lobe (the lags around the peak where r stays
    # within 0.1 of it: ripples of noise on the lobe are not peaks; anything beyond a dip of 0.1 is)
    left, right = k, k
    while left > 0 and r[left - 1] > peak_r - 0.1:
        left -= 1
    while right < len(r) - 1 and r[right + 1] > peak_r - 0.1:
        right += 1
    is_max = np.zeros(len(r), dtype=bool)
    is_max[1:-1] = (r[1:-1] >= r[:-2]) & (r[1:-1] >= r[2:])
    is_max[[0, -1]] = True  # an edge counts: the other peak may be beyond the range
    outside = is_max.copy()
    outside[max(0, left - 1) : right + 2] = False
    second_r, second_lag = float("nan"), float("nan")
    if outside.any():
        j = int(np.flatnonzero(outside)[np.argmax(r[outside])])
        second_r, second_lag = float(r[j]), float(lags_ns[j] / 1e6)
        if second_r > peak_r - SECOND_PEAK_MARGIN:
            raise LatencyRefused(f"two peaks: the correlation is {peak_r:.3f} at {offset_ns / 1e6:+.1f} ms and "
                                 f"{second_r:.3f} at {second_lag:+.1f} ms; periodic motion cannot tell them "
                                 "apart: wave irregularly (changing speed and direction)")  # fmt: skip
    return StageA(offset_ns, peak_r, float(-2 * c2), second_r, second_lag, len(tri), speed_std,
                  float(np.percentile(speed, 95)))  # fmt: skip


class _Model:
    """Stage B's reprojection residuals as a function of (rotation vector, translation mm, offset ms)."""

    def __init__(self, data: WavingData, intrinsics: Intrinsics, frames: np.ndarray) -> None:
        self.ref = int(data.probe_t_ns[0])
        tp = (data.probe_t_ns - self.ref) * 1e-6  # ms
        self.spline = make_interp_spline(tp, data.probe_mm, k=3)
        self.t_ms = (data.frame_t_ns[frames] - self.ref) * 1e-6
        self.uv = data.blob_uv_px[frames]
        self.intr = intrinsics

    def residuals(self, x: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        t = self.t_ms if idx is None else self.t_ms[idx]
        uv = self.uv if idx is None else self.uv[idx]
        p = self.spline(t - x[6])
        cam = p @ Rotation.from_rotvec(x[:3]).as_matrix().T + x[3:6]
        proj = project_points(cam, self.intr)
        res = proj - uv
        return np.where(np.isfinite(res), res, 1e3).ravel()  # behind the camera: a large residual

    def points_at(self, offset_ms: float) -> np.ndarray:
        return self.spline(self.t_ms - offset_ms)


def _fit(model: _Model, x0: np.ndarray, idx: np.ndarray | None, *, fix_offset: bool = False,
         max_nfev: int | None = None) -> np.ndarray:  # fmt: skip
    """Robust least squares from ``x0`` (soft-L1, 1.5 px scale); ``fix_offset``: the pose only."""
    if fix_offset:
        off = float(x0[6])
        sol = least_squares(lambda y: model.residuals(np.concatenate([y, [off]]), idx), x0[:6], loss="soft_l1",
                            f_scale=1.5, x_scale="jac", max_nfev=max_nfev)  # fmt: skip
        return np.concatenate([sol.x, [off]])
    sol = least_squares(lambda y: model.residuals(y, idx), x0, loss="soft_l1", f_scale=1.5, x_scale="jac",
                        max_nfev=max_nfev)  # fmt: skip
    return sol.x


def _rms(res: np.ndarray) -> tuple[float, int]:
    """RMS of the per-frame reprojection errors below INLIER_PX and how many they are."""
    e = np.linalg.norm(res.reshape(-1, 2), axis=1)
    inl = e <= INLIER_PX
    return (float(np.sqrt(np.mean(e[inl] ** 2))) if inl.any() else float("nan")), int(np.count_nonzero(inl))


def estimate_latency(data: WavingData, intrinsics: Intrinsics, *, seed: int = 0, n_bootstrap: int = N_BOOTSTRAP,
                     segment_s: float = SEGMENT_S, max_lag_ms: float = MAX_LAG_MS) -> LatencyResult:  # fmt: skip
    """Stage A then stage B and the segment bootstrap (module doc); raises LatencyRefused when it cannot tell."""
    a = stage_a(data, intrinsics, max_lag_ms=max_lag_ms)
    warnings: list[str] = []
    valid = data.valid
    # frames whose tracker query stays covered for offsets around stage A's (+-10 ms)
    ft = data.frame_t_ns
    cov = valid.copy()
    for d in (-10e6, 0.0, 10e6):
        cov &= _covered(data.probe_t_ns, ft - int(a.offset_ns + d))
    frames = np.flatnonzero(cov)
    if len(frames) < MIN_SPEED_SAMPLES:
        raise LatencyRefused(f"blob lost: only {len(frames)} frames with a blob and tracker records around them")
    model = _Model(data, intrinsics, frames)
    try:
        pnp = solve_pnp(model.points_at(a.offset_ns / 1e6), model.uv, intrinsics, inlier_threshold_px=INLIER_PX,
                        min_points=6, seed=seed)  # fmt: skip
    except CalibrationError as exc:
        raise LatencyRefused(f"no tracker -> camera pose at stage A's offset ({a.offset_ns / 1e6:+.2f} ms): {exc}") from None
    x0 = np.concatenate([Rotation.from_matrix(pnp.rotation).as_rotvec(), pnp.translation_mm, [a.offset_ns / 1e6]])
    x = _fit(model, x0, None)
    # the same pose fit without any offset: the residual a calibration ignoring the latency would have
    try:
        pnp0 = solve_pnp(model.points_at(0.0), model.uv, intrinsics, inlier_threshold_px=INLIER_PX, min_points=6,
                         seed=seed)  # fmt: skip
        x_zero = _fit(model, np.concatenate([Rotation.from_matrix(pnp0.rotation).as_rotvec(), pnp0.translation_mm, [0.0]]),
                      None, fix_offset=True)  # fmt: skip
    except CalibrationError:
        x_zero = _fit(model, np.concatenate([x[:6], [0.0]]), None, fix_offset=True)
    before, n_before = _rms(model.residuals(x_zero))
    after, n_after = _rms(model.residuals(x))
    if not (np.isfinite(after) and after <= MAX_RMS_PX and n_after >= 0.5 * len(frames)):
        raise LatencyRefused(f"the joint fit does not explain the data: reprojection RMS {after:.2f} px over "
                             f"{n_after} of {len(frames)} frames (need <= {MAX_RMS_PX} px over half of them)")  # fmt: skip
    # stage A is a prior: its peak is flat (speed norms are smooth), r falls by 0.02 only sqrt(0.02 / sharpness)
    # ms from it; the stages may differ by that much, not more
    allowed_ms = min(25.0, max(MAX_STAGE_DISAGREEMENT_MS, float(np.sqrt(0.02 / a.sharpness_per_ms2))))
    if abs(x[6] * 1e6 - a.offset_ns) > allowed_ms * 1e6:
        raise LatencyRefused(f"the stages disagree: speed correlation {a.offset_ns / 1e6:+.2f} ms, joint fit "
                             f"{x[6]:+.2f} ms (more than {allowed_ms:.1f} ms apart)")  # fmt: skip
    # bootstrap over segments
    seg = np.floor((model.t_ms - model.t_ms[0]) / (segment_s * 1e3)).astype(np.int64)
    groups = [np.flatnonzero(seg == s) for s in np.unique(seg)]
    groups = [g for g in groups if len(g) >= 5]
    if len(groups) < 8:
        raise LatencyRefused(f"too short: {len(groups)} usable {segment_s:g}-s segments, need 8 (record ~20 s of waving)")
    rng = np.random.default_rng(seed)
    boots = np.empty(n_bootstrap)
    for b in range(n_bootstrap):
        pick = rng.integers(0, len(groups), len(groups))
        idx = np.concatenate([groups[i] for i in pick])
        boots[b] = _fit(model, x, idx, max_nfev=40)[6]
    lo, hi = (float(v) * 1e6 for v in np.percentile(boots, [2.5, 97.5]))
    if hi - lo > MAX_CI_WIDTH_MS * 1e6:
        raise LatencyRefused(f"the data cannot tell: 95 % interval [{lo / 1e6:+.2f}, {hi / 1e6:+.2f}] ms is wider "
                             f"than {MAX_CI_WIDTH_MS:g} ms; record longer, faster, more varied waving")  # fmt: skip
    if not lo <= x[6] * 1e6 <= hi:
        warnings.append(f"the estimate {x[6]:+.3f} ms lies outside its bootstrap interval: skewed data")
    return LatencyResult(
        offset_ns=float(x[6] * 1e6), ci95_ns=(lo, hi), stage_a=a, rotation=Rotation.from_rotvec(x[:3]).as_matrix(),
        translation_mm=np.asarray(x[3:6], dtype=np.float64), residual_before_px=before, residual_after_px=after,
        inliers_before=n_before, inliers_after=n_after, n_frames=len(ft), n_used=len(frames), n_segments=len(groups),
        n_bootstrap=n_bootstrap, warnings=tuple(warnings),
    )  # fmt: skip
