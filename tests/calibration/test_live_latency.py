"""The live residual-latency estimate (calibration/live_latency.py) on the simulator's cheap stream path
(sim/live_latency.py): the truth is the simulator's injected latency, never the estimator's; status,
alerts, the dashboard line and the config keys that carry it."""

from __future__ import annotations

import copy
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bighand_capture.calibration.live_latency import LiveLatencyEstimator, LiveLatencySettings, capsule_regressor
from bighand_capture.dashboard.view import live_latency_line
from bighand_capture.service.config import ConfigError, parse_config
from bighand_capture.service.status import AMBER, assess
from bighand_capture.sim.demo_session import DemoSpec
from bighand_capture.sim.live_latency import stream_estimates, true_residual_latency_ns, with_step

ROOT = Path(__file__).resolve().parents[2]
KEYS = {"state", "residual_latency_us", "ci95_us", "disagrees", "threshold_us", "window_s", "blocks",
        "motion_mm_s", "samples", "gated", "unusable", "frames_without_depth", "at_capture_ns"}


@pytest.mark.parametrize("injected_ns", [0, 2_000_000, 5_000_000])
def test_stream_path_recovers_the_injected_latency(injected_ns: int) -> None:
    spec = replace(DemoSpec(), duration_s=40.0, injected_latency_ns=injected_ns)
    hist = stream_estimates(spec, seed=3)
    last = hist[-1]
    truth_us = float(true_residual_latency_ns(spec, np.array([spec.duration_s]))[0]) / 1e3
    assert set(last) - {"t_s"} == KEYS
    assert last["residual_latency_us"] is not None
    assert abs(last["residual_latency_us"] - truth_us) < 150.0
    lo, hi = last["ci95_us"]
    assert lo <= truth_us <= hi
    assert last["disagrees"] is (truth_us > 1000.0)
    assert last["state"] == ("disagrees" if truth_us > 1000.0 else "agrees")
    assert last["window_s"] == 30.0 and last["blocks"] == 15


def test_a_2ms_step_flips_disagrees_within_60_s_and_not_before() -> None:
    spec = with_step(DemoSpec(), duration_s=110.0, step_s=40.0)
    hist = stream_estimates(spec, seed=4)
    before = [h for h in hist if h["t_s"] < spec.latency_step_s]
    after = [h for h in hist if h["t_s"] >= spec.latency_step_s]
    assert before and not any(h["disagrees"] for h in before)
    assert any(h["state"] == "agrees" for h in before)
    first = next(h for h in after if h["disagrees"])
    assert first["t_s"] - spec.latency_step_s <= 60.0
    # once the window holds only blocks after the step, it stays amber and near the 2 ms of truth
    settled = [h for h in after if h["t_s"] >= spec.latency_step_s + 32.0]
    assert settled and all(h["disagrees"] for h in settled)
    assert abs(settled[-1]["residual_latency_us"] - 2000.0) < 200.0


def _static_frames(est: LiveLatencyEstimator, seconds: float, wobble_mm: float, seed: int = 0) -> None:
    """A hand held still (or wobbling ``wobble_mm``) at 60 fps, fingertips pointing at the camera."""
    rng = np.random.default_rng(seed)
    tips = np.array([[-40.0, 0, 400], [-20, -10, 400], [0, -12, 400], [20, -10, 400], [40, 0, 400]])
    dips = tips + np.array([0.0, 0.0, 20.0])
    ok = np.ones(5, dtype=bool)
    for k in range(int(seconds * 60)):
        t_s = k / 60.0
        p = tips + wobble_mm * np.sin(2 * np.pi * 1.5 * t_s)
        res = 8.0 + rng.normal(0.0, 0.3, 5)
        est.add_frame(int(t_s * 1e9), p, dips + (p - tips), ok, res, ok)


def test_too_little_motion_gives_no_estimate() -> None:
    est = LiveLatencyEstimator()
    _static_frames(est, 10.0, wobble_mm=0.0)
    assert est.snapshot()["state"] == "warming_up"  # fewer than min_blocks closed blocks
    _static_frames(est, 40.0, wobble_mm=0.5)
    snap = est.snapshot()
    assert snap["state"] == "insufficient_motion"
    assert snap["residual_latency_us"] is None and snap["ci95_us"] is None and snap["disagrees"] is False
    assert snap["motion_mm_s"] is not None and snap["motion_mm_s"] < LiveLatencySettings().min_motion_mm_s


def test_frames_without_image_are_counted_not_used() -> None:
    est = LiveLatencyEstimator()
    z = np.zeros((5, 3)) + [0, 0, 400]
    for k in range(5):
        est.add_frame(k * 16_666_667, z, z + [0, 0, 20], np.ones(5, bool), None, None)
    snap = est.snapshot()
    assert snap["frames_without_depth"] == 5 and snap["samples"] == 0 and snap["unusable"] == 15


def test_invalid_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="n_blocks"):
        LiveLatencySettings(n_blocks=2)
    with pytest.raises(ValueError, match="min_blocks"):
        LiveLatencySettings(min_blocks=20)
    with pytest.raises(ValueError, match="threshold_us"):
        LiveLatencySettings(threshold_us=-1.0)
    est = LiveLatencyEstimator()
    z = np.zeros((5, 3))
    with pytest.raises(ValueError, match="shapes"):
        est.add_frame(0, np.zeros((4, 3)), z, np.ones(5, bool), None, None)
    with pytest.raises(ValueError, match="go together"):
        est.add_frame(0, z, z, np.ones(5, bool), np.zeros(5), None)


def test_capsule_regressor_branches() -> None:
    """Finger pointing at the camera: the tip's hemisphere, x = e_z (V.e); pointing away past the cosine
    limit: not usable; a finger across the ray: the wall moves with the axis at the hit, between TIP and DIP."""
    tip = np.array([[0.0, 0.0, 400.0]])
    v = np.array([[0.0, 0.0, 100.0]])
    x, s, ok = capsule_regressor(tip, tip + [0, 0, 20.0], v, v * 0)
    assert ok[0] and s[0] == 1.0 and x[0] == pytest.approx(100.0)
    _, _, ok = capsule_regressor(tip, tip + [0, 0, -20.0], v, v)
    assert not ok[0]
    # 45 degrees away from the camera: the ray meets the wall R cot(45) = 8 mm along the 20 mm bone, where
    # the axis moves at 0.6 of the tip's speed (the DIP still); normal m = (0.5, 0, 0.5), sin = |m|
    x, s, ok = capsule_regressor(tip, tip + [14.142136, 0, -14.142136], v, v * 0, tip_radius_mm=8.0)
    assert ok[0] and s[0] == pytest.approx(np.sqrt(0.5))
    assert x[0] == pytest.approx(0.6 * 100.0 * 0.5 / 0.5, rel=1e-6)


def test_status_alert_and_dashboard_line() -> None:
    live = {"state": "disagrees", "residual_latency_us": 1980.0, "ci95_us": [1800.0, 2150.0], "disagrees": True,
            "threshold_us": 500.0, "window_s": 30.0, "blocks": 15, "motion_mm_s": 120.0}
    alerts = assess({"timing": {"live_latency": live}})
    hit = [a for a in alerts if a["key"] == "timing.live_latency"]
    assert hit and hit[0]["level"] == AMBER and "+1980 us" in hit[0]["message"]
    line = live_latency_line({"live_latency": live}, alerts)
    assert "DISAGREES" in line.plain and "+1980" in line.plain and line.style == "yellow"
    agrees = dict(live, disagrees=False, state="agrees", residual_latency_us=20.0, ci95_us=[-80.0, 120.0])
    assert not [a for a in assess({"timing": {"live_latency": agrees}}) if a["key"] == "timing.live_latency"]
    assert "agrees" in live_latency_line({"live_latency": agrees}, []).plain
    for state, word in (("warming_up", "collecting"), ("insufficient_motion", "too little")):
        off = dict(live, state=state, residual_latency_us=None, ci95_us=None, disagrees=False)
        assert word in live_latency_line({"live_latency": off}, []).plain
    assert "not computed" in live_latency_line({"live_latency": None}, []).plain


def test_config_keys() -> None:
    data = tomllib.loads((ROOT / "systemd" / "bighand-capture.toml").read_text())
    assert parse_config(copy.deepcopy(data)).camera.live_latency is True
    d = copy.deepcopy(data)
    d["camera"].update(live_latency=False, live_latency_threshold_us=800.0)
    cam = parse_config(d).camera
    assert cam.live_latency is False and cam.live_latency_threshold_us == 800.0
    d = copy.deepcopy(data)
    d["camera"]["live_latency_threshold_us"] = -5
    with pytest.raises(ConfigError, match="live_latency_threshold_us"):
        parse_config(d)
    d["camera"]["live_latency_threshold_us"] = 500
    d["camera"]["live_latency"] = "yes"
    with pytest.raises(ConfigError, match="live_latency"):
        parse_config(d)
