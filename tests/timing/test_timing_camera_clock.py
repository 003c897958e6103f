"""CameraClock: V4L2 passthrough, wrapping hardware timestamps, resets, missing timestamps."""

from __future__ import annotations

import numpy as np
import pytest

from bighand_capture.sim import SimConfig, error_summary_us, simulate
from bighand_capture.timing import CameraClock
from drivers.depth.frame import TimestampDomain


def test_v4l2_monotonic_is_passed_through_minus_latency():
    cc = CameraClock(TimestampDomain.V4L2_MONOTONIC, latency_ns=-8_000_000)
    assert cc.observe(1_000_000_000, 1_020_000_000) == 1_008_000_000
    assert cc.locked
    assert cc.min_arrival_delay_ns == 20_000_000
    assert cc.status().drift_ppm == 0.0


def test_missing_device_time_falls_back_to_arrival_and_is_counted():
    cc = CameraClock(TimestampDomain.HARDWARE, latency_ns=5_000_000)
    assert cc.observe(None, 2_000_000_000) == 1_995_000_000
    assert cc.stats().fallbacks == 1


def test_wrapping_hardware_timestamp_is_unwrapped_with_drift():
    st = simulate(SimConfig(duration_s=40, seed=3, camera_wrap_ns=2**32))
    cfg, cam = st.config, st.camera
    cc = CameraClock(TimestampDomain.HARDWARE, latency_ns=cfg.camera_floor_ns, wrap_ns=2**32)
    est = np.array([cc.observe(int(d), int(h)) for d, h in zip(cam.device_time_ns, cam.host_ns)])
    assert cc.stats().wraps >= 8
    assert cc.stats().resets == 0 and cc.stats().jumps == 0
    assert cc.locked
    assert cc.status().drift_ppm == pytest.approx(cfg.camera_drift_ppm, abs=2.0)
    warm = cam.true_ns >= cfg.t0_ns + 10_000_000_000
    assert error_summary_us(est[warm] - cam.true_ns[warm])["error_us_p99"] < 50.0


def test_device_reset_backwards_starts_a_new_segment():
    cc = CameraClock(TimestampDomain.HARDWARE)
    period = 16_666_667
    for i in range(200):
        cc.observe(5_000_000_000 + i * period, 10_000_000_000 + i * period + 3_000_000)
    # device restarted: its clock is back near zero, host time goes on
    t = cc.observe(1_000, 10_000_000_000 + 200 * period + 3_000_000)
    assert cc.stats().resets == 1
    assert t == 10_000_000_000 + 200 * period + 3_000_000  # new segment seeded at this arrival
    assert not cc.locked


def test_slightly_older_timestamp_is_reordered_not_reset():
    cc = CameraClock(TimestampDomain.HARDWARE)
    for i in range(10):
        cc.observe(i * 16_666_667, 1_000_000 + i * 16_666_667)
    cc.observe(8 * 16_666_667, 1_000_000 + 10 * 16_666_667)
    assert cc.stats().reordered == 1 and cc.stats().resets == 0


def test_bad_arguments_are_named():
    with pytest.raises(TypeError, match="domain"):
        CameraClock("hardware")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="wrap_ns"):
        CameraClock(TimestampDomain.HARDWARE, wrap_ns=1000)


def test_observe_frame_uses_the_flags_and_checks_the_domain():
    from drivers.depth.frame import DepthFrame, FrameFlags

    def frame(dev, host, flags=FrameFlags.NONE, domain=TimestampDomain.V4L2_MONOTONIC):
        return DepthFrame(np.zeros((2, 2), np.uint16), 0.001, 2, 2, "Z16 ", dev, domain, 1, host, flags)

    cc = CameraClock(TimestampDomain.V4L2_MONOTONIC, latency_ns=1_000)
    assert cc.observe_frame(frame(5_000_000, 9_000_000)) == 4_999_000
    assert cc.observe_frame(frame(5_000_000, 9_000_000, FrameFlags.TIMESTAMP_UNTRUSTED)) == 8_999_000
    assert cc.stats().fallbacks == 1
    with pytest.raises(ValueError, match="HARDWARE"):
        cc.observe_frame(frame(1, 2, domain=TimestampDomain.HARDWARE))


def _camera_errors(name: str, seed: int, **line_kwargs):
    """Camera-only run of a simulated session: (clock, |error| us after the 10 s warm-up)."""
    from bighand_capture.sim import with_jitter

    st = simulate(with_jitter(SimConfig(duration_s=60, seed=seed), name))
    cfg, cam = st.config, st.camera
    cc = CameraClock(TimestampDomain.HARDWARE, latency_ns=cfg.camera_floor_ns, wrap_ns=cfg.camera_wrap_ns, **line_kwargs)
    est = np.array([cc.observe(int(d), int(h)) for d, h in zip(cam.device_time_ns.tolist(), cam.host_ns.tolist())])
    warm = cam.true_ns >= cfg.t0_ns + 10_000_000_000
    return cc, np.abs(est[warm] - cam.true_ns[warm]) * 1e-3


def test_camera_clock_under_gamma_jitter_stays_within_bound():
    """60 frames/s with gamma (shape 2) jitter: few frames land near the floor. The plain hull fit
    gave a p99 of 32.5 us on this seed (simulated error, not wall-clock); the envelope fit 17.5 us."""
    cc, err = _camera_errors("gamma", 3)
    assert cc.line.fit == "envelope_mle"
    assert cc.line.mle_fits > 50 and cc.line.mle_fallbacks == 0
    assert 1.3 < cc.line.mle_shape < 3.0  # the simulated shape is 2
    assert cc.status().drift_ppm == pytest.approx(-63.0, abs=0.3)
    assert np.percentile(err, 99) < 25.0
    _, err_hull = _camera_errors("gamma", 3, fit="hull")
    assert np.percentile(err_hull, 99) > 1.3 * np.percentile(err, 99)  # the refinement is what helps


def test_envelope_fit_matches_the_hull_under_exponential_jitter():
    """Exponential jitter is the k = 1 case, where the likelihood fit is the hull (LP) line."""
    cc, err = _camera_errors("exponential", 2)
    _, err_hull = _camera_errors("exponential", 2, fit="hull")
    assert cc.line.mle_shape < 1.2
    assert np.percentile(err, 99) < 6.0
    assert np.percentile(err, 99) < np.percentile(err_hull, 99) + 1.0


def test_fitted_clock_reports_locked_only_after_its_warmup():
    """The line locks after 2 s, but a 60 frames/s device clock is not within the 20 us figure until
    its warm-up (here 5 s); the status says the same, and a device reset starts the warm-up again."""
    st = simulate(SimConfig(duration_s=12, seed=4, camera_wrap_ns=None))
    cfg, cam = st.config, st.camera
    cc = CameraClock(TimestampDomain.HARDWARE, latency_ns=cfg.camera_floor_ns, warmup_ns=5_000_000_000)
    assert cc.warmup_remaining_ns == 5_000_000_000 and not cc.locked
    span_s = []
    for d, h in zip(cam.device_time_ns.tolist(), cam.host_ns.tolist()):
        cc.observe(d, h)
        span_s.append(((d - int(cam.device_time_ns[0])) / 1e9, cc.line.locked, cc.locked, cc.status().locked,
                       cc.warmup_remaining_ns))
    assert any(line and not ours for _, line, ours, _, _ in span_s)  # the line alone would say locked
    for t, _, ours, reported, left in span_s:
        assert ours == reported == (t >= 5.0)
        assert abs(left - max(0.0, 5e9 - t * 1e9)) < 2
    # device reset: a new segment, warm-up again (the drift is kept, the span is not)
    h = int(cam.host_ns[-1])
    for i in range(60):
        cc.observe(1_000 + i * 16_666_667, h + (i + 1) * 16_666_667)
    assert cc.stats().resets == 1 and not cc.locked
    assert 3.9e9 < cc.warmup_remaining_ns < 4.1e9


def test_warmup_zero_and_passthrough():
    cc = CameraClock(TimestampDomain.HARDWARE, warmup_ns=0)
    period = 16_666_667
    for i in range(200):
        cc.observe(i * period, 1_000_000 + i * period + 3_000_000)
    assert cc.locked == cc.line.locked and cc.locked  # no warm-up: the line's own lock
    v4l2 = CameraClock(TimestampDomain.V4L2_MONOTONIC)
    assert v4l2.locked and v4l2.warmup_remaining_ns == 0
    with pytest.raises(ValueError, match="warmup_ns"):
        CameraClock(TimestampDomain.HARDWARE, warmup_ns=-1)
