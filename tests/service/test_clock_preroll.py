"""Clock pre-roll: a recording's fresh clock models start from what the service's clocks saw before."""

from __future__ import annotations

import numpy as np
import pytest

from bighand_capture.recording import schemas as S
from bighand_capture.service.demo_fixture import demo_calibration
from bighand_capture.service.demo_session import SENSOR_PORTS, DemoSpec, generate
from bighand_capture.service.processing import FrameProcessor, FrameResult, ProcessorSettings, SampleBatch
from bighand_capture.timing.preroll import CAMERA_STREAM, ClockLog, ClockPreroll
from tests.service.test_processing import feed, merged_items

SPEC = DemoSpec(duration_s=5.0, seed=11)
SPLIT_S = 3.0  # the "recording" starts here


@pytest.fixture(scope="module")
def session():
    return generate(SPEC)


def _processor(session, **settings: int) -> FrameProcessor:
    ports = {f"S{i + 1}": p for i, p in enumerate(SENSOR_PORTS)}
    kw = {"camera_warmup_ns": 1_000_000_000} | settings
    return FrameProcessor(ProcessorSettings(sensor_ports=ports, tracker_latency_ns=SPEC.tracker_floor_ns[0],
                                            camera_latency_ns=SPEC.camera_floor_ns, **kw),
                          session.shape, demo_calibration(session))


def _arrival_order(session) -> list:
    """Tracker chunks and frames by arrival (merged_items gives all chunks first: no camera input yet)."""
    return sorted(merged_items(session), key=lambda it: it.host_ns)


def _split(session) -> tuple[list, list]:
    items = _arrival_order(session)
    t_split = int(session.frame_host_ns[0]) + int(SPLIT_S * 1e9)
    before = [it for it in items if it.host_ns < t_split]
    return before, items[len(before):]


def _times(results: list) -> tuple[list[int], list[tuple[int, int]]]:
    """Capture times the clocks gave: of every tracker record, and of every frame (sequence, ns)."""
    recs = [c for r in results if isinstance(r, SampleBatch) for c in r.capture_ns]
    frames = sorted((r.annotation.depth_sequence, r.annotation.frame_capture_ns) for r in results
                    if isinstance(r, FrameResult))
    return recs, frames


def test_warmed_clocks_continue_exactly_like_the_clocks_that_saw_the_stream(session) -> None:
    """A processor that ran through the first 3 s, and a fresh one warmed with its pre-roll, map every
    later record and frame to the same capture time: the recording starts with the live clock state."""
    before, after = _split(session)
    live = _processor(session)
    feed(live, before)
    live.flush()
    preroll = live.clock_preroll()
    assert len(preroll) > 0 and preroll.camera_domain == "hardware"
    assert {int(v) for v in np.unique(preroll.stream)} == {0, 1, CAMERA_STREAM}
    assert preroll.span_ns > 2.8e9
    warmed = _processor(session)
    warmed.warm_clocks(preroll)
    assert warmed.preroll_observations == len(preroll)
    assert warmed.clock.status() == live.clock.status()
    assert warmed.camera_clock is not None and warmed.camera_clock.status() == live.camera_clock.status()
    live_times = _times(feed(live, after) + live.flush())
    warmed_out = feed(warmed, after) + warmed.flush()
    assert _times(warmed_out) == live_times
    # and every frame of the "recording" is annotated with the clocks locked (tracker 2 s, camera 1 s here)
    anns = [r.annotation for r in warmed_out if isinstance(r, FrameResult)]
    assert len(anns) > 100 and all(a.timing_locked for a in anns)
    assert warmed.status()["timing"]["frames_timing_unlocked"] == 0


def test_without_a_preroll_the_recording_warms_up_again(session) -> None:
    _, after = _split(session)
    cold = _processor(session)
    anns = [r.annotation for r in feed(cold, after) + cold.flush() if isinstance(r, FrameResult)]
    assert not anns[0].timing_locked  # the tracker's 2 s: these frames are flagged
    assert cold.status()["timing"]["frames_timing_unlocked"] > 100


def test_preroll_span_is_bounded_and_zero_turns_it_off(session) -> None:
    before, _ = _split(session)
    short = _processor(session, clock_preroll_ns=500_000_000)
    feed(short, before)
    pre = short.clock_preroll()
    assert 0 < pre.span_ns <= 500_000_000
    off = _processor(session, clock_preroll_ns=0)
    feed(off, before)
    assert len(off.clock_preroll()) == 0


def test_preroll_survives_the_recording_message(session) -> None:
    before, _ = _split(session)
    proc = _processor(session)
    feed(proc, before)
    pre = proc.clock_preroll()
    back = S.preroll_from_proto(S.proto.ClockPreroll.FromString(S.preroll_to_proto(pre).SerializeToString()))
    assert np.array_equal(back.stream, pre.stream) and np.array_equal(back.value, pre.value)
    assert np.array_equal(back.host_ns, pre.host_ns) and back.camera_domain == pre.camera_domain


def test_bad_prerolls_are_named(session) -> None:
    z = np.zeros(3, np.int64)
    with pytest.raises(ValueError, match="one length"):
        ClockPreroll(z, z[:2], z, "")
    with pytest.raises(ValueError, match="camera_domain"):
        ClockPreroll(np.full(3, CAMERA_STREAM), z, z, "")
    with pytest.raises(ValueError, match="stream -2"):
        ClockPreroll(np.full(3, -2), z, z, "hardware")
    proc = _processor(session)
    with pytest.raises(ValueError, match=r"unit\(s\) \[5\]"):
        proc.warm_clocks(ClockPreroll(np.full(3, 5), np.arange(3), np.arange(3), ""))
    with pytest.raises(ValueError, match="span_ns"):
        ClockLog(-1)


def test_clock_log_keeps_the_last_span_in_order() -> None:
    log = ClockLog(span_ns=1_000)
    for k in range(20_000):  # several trims
        log.add(k % 2, k, 10 * k)
    snap = log.snapshot()
    assert snap.host_ns[-1] == 10 * 19_999 and snap.span_ns <= 1_000
    assert snap.host_ns[0] >= 10 * 19_999 - 1_000 and np.all(np.diff(snap.host_ns) > 0)
    assert np.array_equal(snap.value, snap.host_ns // 10) and np.array_equal(snap.stream, snap.value % 2)
    assert len(log) < 5_000  # bounded memory: trimmed, not only at snapshot time
