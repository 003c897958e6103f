"""LowerBoundLine / LeastSquaresLine: exactness, lower-bound property, jumps, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from bighand_capture.timing.lower_bound import LeastSquaresLine, LowerBoundLine

PERIOD = 1e9 / 720


def _feed(line, x, y):
    return [line.add(float(a), int(b)) for a, b in zip(x, y)]


def test_noise_free_line_is_recovered_exactly():
    drift = 73e-6
    x = np.arange(20_000) * PERIOD
    y = (5_000_000_000_000 + 1_000_000 + x * (1 + drift)).round().astype(np.int64)
    line = LowerBoundLine()
    _feed(line, x, y)
    assert line.locked
    assert line.drift_ppm == pytest.approx(73.0, abs=0.01)
    pred = np.array([line.predict(v) for v in x[-100:]])
    assert np.abs(pred - y[-100:]).max() < 2.0


def test_line_stays_below_every_observation_and_beats_least_squares():
    rng = np.random.default_rng(3)
    drift = -91e-6
    x = np.arange(30 * 720) * PERIOD
    true_y = 1_000_000_000_000 + x * (1 + drift)
    floor = 800_000.0
    y = np.rint(true_y + floor + rng.exponential(300_000, len(x))).astype(np.int64)
    lb = LowerBoundLine()
    ls = LeastSquaresLine()
    _feed(lb, x, y)
    _feed(ls, x, y)
    tail = slice(-720, None)
    err_lb = np.array([lb.predict(v) for v in x[tail]]) - (true_y[tail] + floor)
    err_ls = np.array([ls.predict(v) for v in x[tail]]) - (true_y[tail] + floor)
    assert np.abs(err_lb).max() < 20_000  # within 20 us of the floor line
    assert np.abs(err_ls).mean() > 200_000  # least squares is biased by the mean jitter (300 us)
    # a lower bound: no recent observation lies below the line
    assert (np.array([lb.predict(v) for v in x[-2000:]]) <= y[-2000:] + 1e-6).all()


def test_far_early_arrival_is_a_jump_and_reseeds():
    x = np.arange(5000) * PERIOD
    y = (1_000_000_000 + x).astype(np.int64)
    line = LowerBoundLine()
    _feed(line, x, y)
    assert line.jumps == 0 and line.segments == 1
    d = line.add(float(x[-1] + PERIOD), int(y[-1] + PERIOD - 50_000_000))  # 50 ms earlier than possible
    assert d < -49_000_000
    assert line.jumps == 1 and line.segments == 2
    assert not line.locked


def test_short_burst_of_late_reads_is_not_a_jump_but_a_sustained_one_is():
    x = np.arange(10_000) * PERIOD
    y = (1_000_000_000 + x).astype(np.int64)
    y2 = y.copy()
    y2[3000:3100] += 8_000_000  # 140 ms of reads 8 ms late: a burst
    line = LowerBoundLine()
    _feed(line, x, y2)
    assert line.jumps == 0
    assert abs(line.predict(x[-1]) - y[-1]) < 1.0
    y3 = y.copy()
    y3[5000:] += 2_000_000_000  # the time base jumped by 2 s for good (device paused)
    line = LowerBoundLine()
    _feed(line, x, y3)
    assert line.jumps == 1
    assert abs(line.predict(x[-1]) - y3[-1]) < 1.0


def test_same_inputs_give_bit_identical_outputs():
    rng = np.random.default_rng(7)
    x = np.arange(8000) * PERIOD
    y = np.rint(1e12 + x * (1 + 5e-5) + rng.gamma(2.0, 100_000, len(x))).astype(np.int64)
    a, b = LowerBoundLine(), LowerBoundLine()
    ra = _feed(a, x, y)
    rb = _feed(b, x, y)
    assert ra == rb
    assert [a.predict(v) for v in x[::97]] == [b.predict(v) for v in x[::97]]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"window_ns": 0},
        {"bin_ns": 0},
        {"window_ns": 1_000, "bin_ns": 1_000},
        {"jump_threshold_ns": 0},
        {"support_fraction": 2.0},
    ],
)
def test_bad_parameters_are_named(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        LowerBoundLine(**kwargs)


def test_a_drop_of_the_latency_floor_does_not_tilt_the_line():
    """The floor drops by 1 ms for good at 20 s. Before, the hull joined old and new minima into a false
    drift: the line erred by up to the whole step (1 ms) for ~25 s; now the window shifts with it."""
    rng = np.random.default_rng(5)
    drift = 50e-6
    x = np.arange(60 * 720) * PERIOD
    floor = np.where(x >= 20e9, 900_000.0 - 1_000_000.0, 900_000.0)
    true_y = 1e12 + x * (1 + drift)
    y = np.rint(true_y + floor + rng.exponential(200_000, len(x))).astype(np.int64)
    line = LowerBoundLine()
    err = np.array([(line.add(float(a), int(b)), line.predict(a))[1] for a, b in zip(x, y)]) - (true_y + floor)
    after = x >= 21e9
    assert line.steps >= 1 and line.jumps == 0  # the step may be absorbed in two parts (jitter)
    assert np.abs(err[after]).max() < 100_000  # ns; it was ~1_000_000
    assert line.drift_ppm == pytest.approx(50.0, abs=0.5)


def _gamma_stream(seed: int, seconds: float = 30.0, rate_hz: float = 60.0):
    rng = np.random.default_rng(seed)
    x = np.arange(int(seconds * rate_hz)) * (1e9 / rate_hz)
    floor_y = 2e12 + 6e6 + x * (1 - 40e-6)
    y = np.rint(floor_y + rng.gamma(2.0, 200_000, len(x))).astype(np.int64)
    return x, y, floor_y


def test_envelope_fit_stays_a_lower_bound_and_is_deterministic():
    x, y, floor_y = _gamma_stream(11)
    a = LowerBoundLine(bin_ns=500_000_000, window_ns=60_000_000_000, fit="envelope_mle")
    b = LowerBoundLine(bin_ns=500_000_000, window_ns=60_000_000_000, fit="envelope_mle")
    ra, rb = _feed(a, x, y), _feed(b, x, y)
    assert ra == rb
    assert [a.predict(v) for v in x[::37]] == [b.predict(v) for v in x[::37]]
    assert a.mle_fits > 0 and a.mle_fallbacks == 0
    assert (np.array([a.predict(v) for v in x]) <= y + 1e-6).all()  # below every observation
    assert a.drift_ppm == pytest.approx(-40.0, abs=1.0)
    assert abs(a.predict(x[-1]) - floor_y[-1]) < 20_000  # ns, near the floor


def test_envelope_fit_window_keeps_at_most_max_points():
    x, y, _ = _gamma_stream(12, seconds=20.0)
    line = LowerBoundLine(bin_ns=500_000_000, window_ns=60_000_000_000, fit="envelope_mle", max_points=500)
    _feed(line, x, y)
    assert len(line._pts_x) <= 500 + 31  # trimmed at each bin close (30 points per bin at 60/s)


@pytest.mark.parametrize("kwargs", [{"fit": "least_squares"}, {"max_points": 10}])
def test_bad_fit_parameters_are_named(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        LowerBoundLine(**kwargs)


def test_kept_hull_is_the_hull_of_the_window_at_every_bin():
    """The hull kept across bins (extended per bin, redone only up to its first surviving vertex when
    bins leave the window, rebuilt after an offset step) equals the monotone chain of the window's bins
    from scratch, through window slides, a gap longer than the window, offset steps and jumps."""
    from bighand_capture.timing.lower_bound import _lower_hull

    rng = np.random.default_rng(7)
    line = LowerBoundLine(window_ns=4_000_000_000, bin_ns=100_000_000)
    x, off, checked, seen_bins = 0.0, 1_000_000_000, 0, 0
    for i in range(30_000):
        x += 1e9 / 720
        if i == 12_000:
            x += 9e9  # a gap: every bin leaves the window at once
        if i in (6_000, 20_000):
            off -= 300_000  # offset steps (the bins are shifted: the hull is rebuilt)
        if i == 25_000:
            off -= 9_000_000  # a jump: the line re-seeds
        line.add(x, int(off + x * (1 + 40e-6) + rng.exponential(300_000)))
        if len(line._bins_x) != seen_bins or i % 500 == 0:
            seen_bins = len(line._bins_x)
            if line._hull is not None:
                assert line._hull == _lower_hull(line._bins_x, line._bins_r)
                checked += 1
    assert checked > 200 and line.steps == 2 and line.jumps == 1
