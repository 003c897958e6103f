""""Locked" means the timing figure holds: every frame the service annotates timing-locked, for every clock
source and start condition, has a pose-time error <= 20 us against the simulator's true clocks.

The processor is the service's (bighand_capture.sim.lock runs FrameProcessor on simulated streams); the
truth is the simulator's true record and frame times, never the model under test.
"""

from __future__ import annotations

import numpy as np
import pytest

from bighand_capture.sim.demo_fixture import demo_calibration
from bighand_capture.sim.demo_session import DemoSpec, generate
from bighand_capture.sim.lock import CONDITIONS, PREROLL_SPAN_NS, REPLUG_AT_S, REPLUG_OUTAGE_S, SOURCES, run_scenario

FIGURE_US = 20.0


@pytest.fixture(scope="module")
def model():
    session = generate(DemoSpec(duration_s=0.3))
    return session.shape, demo_calibration(session)


@pytest.mark.parametrize("condition", CONDITIONS)
@pytest.mark.parametrize("source", SOURCES)
def test_every_locked_frame_meets_the_timing_figure(model, source: str, condition: str) -> None:
    shape, calibration = model
    run = run_scenario(source, condition, shape, calibration, seed=1)
    locked = run.locked_errors_us()
    assert locked.size >= 300, run.summary()  # not vacuous: hundreds of locked frames are judged
    assert float(np.max(locked)) <= FIGURE_US, run.summary()
    t = run.frame_true_s
    if condition == "preroll":
        # the recording starts locked: the pre-roll carried the warm-up over
        assert run.locked.all(), run.summary()
        assert t.min() >= PREROLL_SPAN_NS / 1e9
    elif condition == "cold":
        # nothing is locked before the source's warm-up (tracker 10 s; a fitted camera clock 25 s)
        warm_s = 25.0 if source == "camera_device" else 10.0
        assert not run.locked[t < warm_s].any() and run.locked[t > warm_s + 0.5].all(), run.summary()
    else:
        # a replug restarts the warm-up of a fitted clock; V4L2 buffer times need none, but the tracker's
        # cold start still counts
        back = REPLUG_AT_S + REPLUG_OUTAGE_S
        if source == "camera_v4l2":
            assert run.locked[(t > 10.5) & (t < REPLUG_AT_S + 30)].any()
            assert run.locked[t > back + 10.5].all(), run.summary()
        else:
            warm_s = 25.0 if source == "camera_device" else 10.0
            assert not run.locked[(t > back) & (t < back + warm_s)].any(), run.summary()
            assert run.locked[t > back + warm_s + 0.5].all(), run.summary()


def test_the_lines_own_lock_is_not_enough(model) -> None:
    """Why the warm-up: with the line's own lock (2 s, no warm-up) frames of a cold start are marked locked
    while their pose-time error is far beyond the figure (the independent replay of issue 12)."""
    shape, calibration = model
    run = run_scenario("tracker", "cold", shape, calibration, seed=1, tracker_warmup_ns=0)
    early = run.locked & run.paired & (run.frame_true_s < 10.0)
    assert early.any() and float(np.nanmax(run.error_us[early])) > FIGURE_US
