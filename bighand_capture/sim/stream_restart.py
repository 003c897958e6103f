"""A tracker unit stopped for a health probe and streamed again, on the simulator's true clock.

Shared by tests/timing/test_stream_bridge.py and bench/stream_bridge.py: the clock model under test maps
each record; the simulator knows when it was measured.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from bighand_capture.sim.streams import JITTER_MODELS, SimConfig, simulate
from bighand_capture.timing.stream_bridge import BRIDGE_WINDOW_NS
from bighand_capture.timing.tracker_clock import TrackerClock

__all__ = ["GAP_MS", "bridge_trial", "window_minima_us"]

GAP_MS = 31.0  # a quick health probe's gap (bench/results/health_probe.json)
WARM_S = 14.0
AFTER_S = 4.0


def bridge_trial(model: str, seed: int, mode: str) -> dict[str, float | bool]:
    """One trial: 14 s warm, a ``GAP_MS`` stop, the new stream on the same cycle (``mode`` "continuous"), on
    a cycle restarted at a random phase ("restart"), or no stop at all ("none", the baseline). Returns
    whether the bridge was taken, the p99 capture-time error (us) of every record after the stop, the
    largest error of a record mapped timing-locked, how many of those exceed 20 us, and how long after the
    stop the clock was timing-locked again."""
    cfg = replace(SimConfig(duration_s=WARM_S + AFTER_S + 1.0, seed=seed, units=1), jitter=JITTER_MODELS[model])
    s = simulate(cfg).units[0]
    rng = np.random.default_rng(seed + 1000)
    t_stop = cfg.t0_ns + int((WARM_S + rng.uniform(0, 0.5)) * 1e9)
    gap = int(GAP_MS * 1e6)
    before = s.true_ns < t_stop
    after = s.true_ns >= (t_stop + gap if mode != "none" else t_stop)
    clock = TrackerClock(period_ns=cfg.period_ns)
    for c, h in zip(s.counter[before].tolist(), s.host_ns[before].tolist()):
        clock.observe(c, h)
    # the new stream: counter restarts at 0; "restart" shifts the cycle by a random phase
    true_after = s.true_ns[after]
    host_after = s.host_ns[after]
    if mode == "restart":
        shift = int(rng.uniform(0.0, 1.0) * cfg.period_ns)
        true_after = true_after + shift
        host_after = host_after + shift
    if mode != "none":
        clock.expect_resumed_stream()
    else:  # the baseline: the same records without a gap or a restart
        host_after = s.host_ns[after]
    c0 = int(s.counter[after][0]) if mode == "none" else 0
    errs_locked: list[float] = []
    errs: list[float] = []
    relock_s: float | None = None
    t_first = int(true_after[0])
    for j, (h, t) in enumerate(zip(host_after.tolist(), true_after.tolist())):
        cap = clock.observe(c0 + j, h)
        if relock_s is None and clock.timing_locked:
            relock_s = (t - t_first) / 1e9
        e = abs(cap - t - cfg.tracker_floor_ns[0]) / 1e3  # the clock maps to arrival floor minus latency 0
        errs.append(e)
        if clock.timing_locked:
            errs_locked.append(e)
    return {
        "accepted": clock.bridges == 1 or mode == "none",
        "err_p99_us": float(np.percentile(errs, 99)),
        "locked_err_max_us": max(errs_locked) if errs_locked else 0.0,
        "locked_over_20us": int(sum(e > 20.0 for e in errs_locked)),
        "relock_s": relock_s,  # from the first record after the stop to timing-locked again (None: not within)
    }


def window_minima_us(model: str, seed: int) -> list[float]:
    """Smallest excess over 1 s windows of a warm line (each record's excess as it is fed)."""
    cfg = replace(SimConfig(duration_s=30.0, seed=seed, units=1), jitter=JITTER_MODELS[model])
    s = simulate(cfg).units[0]
    clock = TrackerClock(period_ns=cfg.period_ns)
    out: list[float] = []
    wmin = float("inf")
    w0 = None
    for c, h, t in zip(s.counter.tolist(), s.host_ns.tolist(), s.true_ns.tolist()):
        clock.observe(c, h)
        if not clock.timing_locked:
            continue
        floor = clock._map(clock._unwrapped) + clock.latency_ns  # the line's floor at this record
        wmin = min(wmin, h - floor)
        if w0 is None:
            w0 = t
        if t - w0 >= BRIDGE_WINDOW_NS:
            out.append(wmin / 1e3)
            wmin, w0 = float("inf"), None
    return out


