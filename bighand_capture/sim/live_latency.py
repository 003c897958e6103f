"""Ground truth for the live latency estimate (``calibration.live_latency``): two ways to feed it a session.

- The real thing: a demo fixture (``sim.demo_fixture.write_demo_fixture``: depth rendered by ``sim.render``,
  a known ``injected_latency_ns`` and ``latency_step_ns``) replayed with ``--live-latency`` or played by the
  service (decode, clocks, sync, IK, the fingertips' depth residuals): tests/e2e/test_live_latency_recording.py.
  About a second of rendering per second of session.
- ``stream_estimates`` (here): the cheap path, for an hour. The same hand motion and timing model, without
  rendering an image: per frame and fingertip, the annotated joint is the hand at the frame's capture
  time (its true instant + the residual latency, plus the nearest tracker record's offset, uniform within
  half a report period); its depth residual is against the true hand at the true instant, ray-cast
  through the joint's pixel onto the renderer's spheres (``sim.render.capsule_spheres``), with the
  renderer's depth noise, dropout and depth quantisation in a 5x5 window (the sphere's curvature across
  it), median and IQR as ``hand.checks.window_depth_stats`` takes them. That test checks both paths agree.

The residual latency truth is ``injected_latency_ns`` before ``latency_step_s`` and that plus
``latency_step_ns`` after (the capture times are that much late; the demo's camera clock maps the rest
exactly, checked by tests/calibration/test_latency_apply.py).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from bighand_capture.calibration.live_latency import LiveLatencyEstimator, LiveLatencySettings
from bighand_capture.hand.kinematics import forward_kinematics, shape_frames
from bighand_capture.hand.names import TIP_IDX
from bighand_capture.sim.demo_session import DemoSpec, camera_extrinsics, demo_hand_shape, dof_at
from bighand_capture.sim.render import capsule_spheres

__all__ = ["stream_estimates", "true_residual_latency_ns", "with_step"]

FINGER_RADIUS_MM, PALM_RADIUS_MM = 8.0, 16.0  # sim.render.render_frame's defaults


def true_residual_latency_ns(spec: DemoSpec, t_s: np.ndarray) -> np.ndarray:
    """The residual latency at session time ``t_s`` (s): injected, plus the step from its instant on."""
    t = np.asarray(t_s, dtype=np.float64)
    step = spec.latency_step_ns if spec.latency_step_ns else 0
    return spec.injected_latency_ns + np.where(t >= spec.latency_step_s, step, 0)


def _sphere_weights(joints_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n_spheres, 21) interpolation weights and radii of the renderer's spheres (rigid bones: the counts
    per capsule are those of any frame)."""
    sph = capsule_spheres(joints_mm, FINGER_RADIUS_MM, PALM_RADIUS_MM)
    from bighand_capture.sim.render import BONES, PALM_EDGES

    rows = []
    for edges in (BONES, PALM_EDGES):
        r = FINGER_RADIUS_MM if edges is BONES else PALM_RADIUS_MM
        for a, b in edges:
            n = max(2, int(np.ceil(np.linalg.norm(joints_mm[b] - joints_mm[a]) / (r / 3.0))) + 1)
            for t in np.linspace(0.0, 1.0, n):
                w = np.zeros(21)
                w[a] += 1 - t
                w[b] += t
                rows.append(w)
    w = np.array(rows)
    assert len(w) == len(sph)
    return w, sph[:, 3]


def stream_estimates(spec: DemoSpec, settings: LiveLatencySettings = LiveLatencySettings(), *, seed: int = 0,
                     chunk_frames: int = 3600) -> list[dict[str, Any]]:
    """The cheap path (module doc) over ``spec.duration_s``; every refreshed snapshot, with ``t_s``."""
    if not spec.duration_s > 0 or chunk_frames < 1:
        raise ValueError(f"stream_estimates: duration_s {spec.duration_s} must be > 0 and chunk_frames "
                         f"{chunk_frames} >= 1")
    rng = np.random.default_rng([seed, 31])
    shape = demo_hand_shape()
    sf = shape_frames(shape)
    r_cam, t_cam = camera_extrinsics(spec.hand_distance_mm)
    intr = spec.intrinsics
    sensor = spec.sensor
    fps = 60.0
    n = int(spec.duration_s * fps)
    half_period_s = 0.5 / (3.0 * spec.measurement_rate_hz)
    tips = np.asarray(TIP_IDX)
    off = np.arange(-2, 3)
    du, dv = np.meshgrid(off, off)
    rho2_px = (du**2 + dv**2).ravel().astype(np.float64)  # (25,)
    est = LiveLatencyEstimator(settings)
    est.history = []
    w_sph = radii = None
    for c0 in range(0, n, chunk_frames):
        t_true = np.arange(c0, min(n, c0 + chunk_frames)) / fps
        dt_s = true_residual_latency_ns(spec, t_true) * 1e-9
        t_ann = t_true + dt_s + rng.uniform(-half_period_s, half_period_s, t_true.shape)
        j_true = forward_kinematics(sf, dof_at(spec, t_true, r_cam)).joints_mm @ r_cam.T + t_cam
        j_ann = forward_kinematics(sf, dof_at(spec, t_ann, r_cam)).joints_mm @ r_cam.T + t_cam
        if w_sph is None:
            w_sph, radii = _sphere_weights(j_true[0])
        centres = np.einsum("sj,fjk->fsk", w_sph, j_true)  # (F, S, 3)
        p = j_ann[:, tips]  # (F, 5, 3)
        d = p / p[..., 2:3]  # rays through the joints' pixels (pinhole, as the renderer)
        dc = np.einsum("ftk,fsk->fts", d, centres)
        dd = np.einsum("ftk,ftk->ft", d, d)[..., None]
        cc = np.einsum("fsk,fsk->fs", centres, centres)[:, None, :]
        disc = dc**2 - dd * (cc - radii[None, None, :] ** 2)
        z = np.where(disc >= 0, (dc - np.sqrt(np.maximum(disc, 0.0))) / dd, np.inf).min(axis=-1)  # (F, 5)
        hit = np.isfinite(z)
        zz = np.where(hit, z, 1000.0)
        # the window: the rounded fingertip's curvature, the renderer's noise, dropout and depth units
        px_mm = zz / intr.fx
        win = zz[..., None] + rho2_px * (px_mm[..., None] ** 2) / (2 * FINGER_RADIUS_MM)
        win = win + rng.standard_normal(win.shape) * sensor.noise_mm_at_1m * (np.minimum(win, sensor.max_range_mm) / 1000.0) ** 2
        unit_mm = sensor.depth_scale_m * 1000.0
        win = np.round(win / unit_mm) * unit_mm
        win[rng.random(win.shape) < sensor.dropout] = np.nan
        srt = np.sort(win, axis=-1)
        nv = np.count_nonzero(~np.isnan(srt), axis=-1)
        idx = np.indices(nv.shape)
        med = 0.5 * (srt[idx[0], idx[1], np.maximum(nv - 1, 0) // 2] + srt[idx[0], idx[1], nv // 2 - (nv == 0)])
        iqr = srt[idx[0], idx[1], (3 * np.maximum(nv - 1, 0)) // 4] - srt[idx[0], idx[1], np.maximum(nv - 1, 0) // 4]
        res = p[..., 2] - med
        ok = hit & (nv > 0) & (iqr <= settings.iqr_max_mm)
        cap_ns = np.rint((t_true + dt_s) * 1e9).astype(np.int64)
        jok = np.ones(5, dtype=bool)
        dips = j_ann[:, tips - 1]
        for k in range(len(t_true)):
            est.add_frame(int(cap_ns[k]), p[k], dips[k], jok, res[k], ok[k])
    for h in est.history:
        h["t_s"] = h["at_capture_ns"] / 1e9 if h["at_capture_ns"] is not None else None
    return est.history


def with_step(spec: DemoSpec, *, duration_s: float, step_s: float, step_ns: int = 2_000_000) -> DemoSpec:
    """``spec`` with a latency step (the bench's and the tests' sessions)."""
    return replace(spec, duration_s=duration_s, latency_step_s=step_s, latency_step_ns=step_ns)
