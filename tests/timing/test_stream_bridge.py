"""A health probe's stream restart: the tracker clock bridges it when the unit kept its measurement cycle
and refuses when the cycle restarted, judged by the simulator's true measurement times."""

from __future__ import annotations

import numpy as np
import pytest

from bighand_capture.sim.stream_restart import bridge_trial
from bighand_capture.timing.preroll import ClockPreroll, resumed_mark
from bighand_capture.timing.stream_bridge import BRIDGE_TOLERANCE_NS, BRIDGE_WINDOW_NS
from bighand_capture.timing.tracker_clock import TRACKER_WARMUP_NS, TrackerClock


@pytest.mark.parametrize("model", ["exponential", "late_bursts"])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_restart_on_the_same_cycle_is_bridged_without_a_warm_up(model: str, seed: int) -> None:
    base = bridge_trial(model, seed, "none")
    got = bridge_trial(model, seed, "continuous")
    assert got["accepted"]
    # locked again after the bridge's window (not after a segment's 10 s warm-up) ...
    assert got["relock_s"] is not None and BRIDGE_WINDOW_NS / 1e9 <= got["relock_s"] < 1.5
    # ... and a record mapped locked is no worse than without the stop
    assert got["locked_err_max_us"] <= base["locked_err_max_us"] + 1.0


@pytest.mark.parametrize("model", ["gamma", "usb_bursty"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_jittery_unit_is_bridged_no_worse_or_warms_up_afresh(model: str, seed: int) -> None:
    """Where the unit's own jitter is near the tolerance, the bridge may be refused: then the records are
    unlocked for a new segment's warm-up, never locked and off."""
    base = bridge_trial(model, seed, "none")
    got = bridge_trial(model, seed, "continuous")
    if got["accepted"]:
        assert got["locked_err_max_us"] <= base["locked_err_max_us"] + 1.0
    else:
        assert got["relock_s"] is None and got["locked_err_max_us"] == 0.0


@pytest.mark.parametrize("seed", range(6))
def test_a_restart_on_a_new_cycle_is_refused_or_off_by_less_than_the_tolerance(seed: int) -> None:
    got = bridge_trial("exponential", seed, "restart")
    if got["accepted"]:  # a phase within the tolerance of the old grid: mapped off by at most that much
        assert got["locked_err_max_us"] <= BRIDGE_TOLERANCE_NS / 1e3
    else:  # a new segment: timing-locked only after its warm-up, beyond the trial's 4 s
        assert got["relock_s"] is None and got["locked_err_max_us"] == 0.0


def test_most_restarts_on_a_new_cycle_are_refused() -> None:
    accepted = sum(bool(bridge_trial("exponential", seed, "restart")["accepted"]) for seed in range(12))
    assert accepted <= 2


def _feed(clock: TrackerClock, counters: np.ndarray, host: np.ndarray) -> list[int]:
    return [clock.observe(int(c), int(h)) for c, h in zip(counters, host)]


def test_a_bridge_survives_the_clock_pre_roll() -> None:
    """A clock warmed by a pre-roll holding a resumed-stream mark ends in the state of the live clock
    that saw the restart: same capture times for the records that follow."""
    period = 1e9 / 720
    rng = np.random.default_rng(3)
    n1, gap, n2 = 12 * 720, 22, 3 * 720
    k = np.arange(n1 + gap + n2)
    host = (5_000_000_000 + k * period + 900_000 + rng.exponential(40_000, len(k))).astype(np.int64)
    host = np.maximum.accumulate(host)
    before, after = slice(0, n1), slice(n1 + gap, None)
    live = TrackerClock(period_ns=period)
    _feed(live, k[before], host[before])
    live.expect_resumed_stream()
    _feed(live, np.arange(n2), host[after])
    assert live.bridges == 1 and live.timing_locked
    stream = np.concatenate([np.zeros(n1, np.int64), [resumed_mark(0)], np.zeros(n2, np.int64)])
    value = np.concatenate([k[before], [0], np.arange(n2)])
    hosts = np.concatenate([host[before], [host[n1 + gap]], host[after]])
    pre = ClockPreroll(stream, value, hosts)
    warmed = TrackerClock(period_ns=period)
    for s, v, h in zip(pre.stream.tolist(), pre.value.tolist(), pre.host_ns.tolist()):
        if s == resumed_mark(0):
            warmed.expect_resumed_stream()
        else:
            warmed.observe(v, h)
    assert warmed.bridges == 1 and warmed.segment_key == live.segment_key
    nxt = host[-1] + np.arange(1, 50) * int(period)
    assert _feed(warmed, n2 + np.arange(49), nxt) == _feed(live, n2 + np.arange(49), nxt)


def test_a_mark_must_carry_the_value_zero() -> None:
    with pytest.raises(ValueError, match="resumed-stream mark of unit 1"):
        ClockPreroll(np.array([0, resumed_mark(1)]), np.array([5, 7]), np.array([1, 2]))


def test_a_clock_not_warm_restarts_its_segment_as_before() -> None:
    """Before the line is locked there is nothing to bridge onto: a new segment, as a reset."""
    period = 1e9 / 720
    clock = TrackerClock(period_ns=period)
    _feed(clock, np.arange(100), (np.arange(100) * period).astype(np.int64) + 10**9)
    clock.expect_resumed_stream()
    clock.observe(0, 10**9 + int(130 * period))
    assert clock.resets == 1 and clock.bridges == 0 and clock.warmup_remaining_ns == TRACKER_WARMUP_NS
