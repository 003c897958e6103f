"""Clock pre-roll: a recording's fresh clock models start from what the service's clocks saw before."""

from __future__ import annotations

import numpy as np
import pytest

from bighand_capture.recording import schemas as S
from bighand_capture.sim.demo_fixture import demo_calibration
from bighand_capture.sim.demo_session import SENSOR_PORTS, DemoSpec, generate
from bighand_capture.devices.sources import TrackerChunk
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
    kw = {"camera_warmup_ns": 1_000_000_000, "tracker_warmup_ns": 2_000_000_000} | settings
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
    with pytest.raises(ValueError, match="resumed-stream mark of unit 0"):
        ClockPreroll(np.full(3, -2), np.ones(3, np.int64), z, "")  # a mark (stream -2 - unit) carries value 0
    proc = _processor(session)
    with pytest.raises(ValueError, match=r"unit\(s\) \[5\]"):
        proc.warm_clocks(ClockPreroll(np.full(3, 5), np.arange(3), np.arange(3), ""))
    with pytest.raises(ValueError, match=r"unit\(s\) \[4\]"):  # the resumed-stream mark of an unknown unit
        proc.warm_clocks(ClockPreroll(np.full(3, -6), z, np.arange(3), ""))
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


def test_a_camera_domain_change_leaves_the_old_domains_observations_out(session) -> None:
    """After the camera's timestamps change domain (e.g. a replug onto another backend), the pre-roll
    holds only the new domain's observations: the old ones are on another clock, and the new camera
    clock never saw them, so a warmed clock must not either."""
    from drivers.depth.frame import DepthFrame, TimestampDomain

    before, _ = _split(session)
    live = _processor(session)
    feed(live, before)
    last = max(it.host_ns for it in before)
    blank = np.zeros((0, 0), np.uint16)
    period = 16_666_667
    new = [DepthFrame(blank, 0.000125, 640, 480, "Z16 ", last + k * period - 2_000_000, TimestampDomain.SYSTEM,
                      100_000 + k, last + k * period) for k in range(1, 31)]
    feed(live, new)
    pre = live.clock_preroll()
    cam_values = pre.value[pre.stream == CAMERA_STREAM].tolist()
    assert pre.camera_domain == "system" and cam_values == [f.device_time_ns for f in new]
    warmed = _processor(session)
    warmed.warm_clocks(pre)
    assert warmed.camera_clock.domain is TimestampDomain.SYSTEM
    assert warmed.camera_clock.stats() == live.camera_clock.stats()
    assert warmed.camera_clock.status() == live.camera_clock.status()


def test_the_preroll_spans_a_configured_warmup_longer_than_the_default() -> None:
    """camera.clock_warmup_s may be set above 25 s: a 30 s pre-roll could then never carry a locked
    camera clock into a recording (every recording would start warming up again)."""
    import tomllib
    from pathlib import Path

    from bighand_capture.service.config import parse_config
    from bighand_capture.service.factory import processor_settings

    example = Path(__file__).resolve().parents[2] / "systemd" / "bighand-capture.toml"
    data = tomllib.loads(example.read_text())
    assert processor_settings(parse_config(data)).clock_preroll_ns == 30_000_000_000  # 25 s warm-up
    data["camera"]["clock_warmup_s"] = 60.0
    settings = processor_settings(parse_config(data))
    assert settings.camera_warmup_ns == 60_000_000_000
    assert settings.clock_preroll_ns >= settings.camera_warmup_ns + 5_000_000_000


def test_replay_applies_a_preroll_written_seconds_after_the_first_raw_reads(tmp_path) -> None:
    """The readers queue a recording's raw reads at once; the sync thread queues the pre-roll when it
    reaches the first of them, so under load it lands in the file seconds later. Replay must still feed
    it before the first read (a 2 s reorder window alone let the reads through: ReplayError)."""
    from bighand_capture.recording.reader import RecordingReader
    from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig
    from bighand_capture.service.replay import _iter_input

    path = tmp_path / "late_preroll.mcap"
    w = RecordingWriter(WriterConfig(path), SessionInfo(0, subject="s", session="t"))
    w.start()
    t0, step = 5_000_000_000, 10_000_000
    for k in range(400):  # 4 s of reads before the pre-roll reaches the file
        assert w.put_tracker_raw(0, bytes([k % 256]), t0 + k * step, "usb")
    pre = ClockPreroll(np.zeros(3, np.int64), np.arange(3, dtype=np.int64),
                       t0 - 3_000 + np.arange(3, dtype=np.int64) * 1_000, "")
    assert w.put_clock_preroll(int(pre.host_ns[-1]), pre)
    for k in range(400, 500):
        assert w.put_tracker_raw(0, bytes([k % 256]), t0 + k * step, "usb")
    w.close()
    kinds = [ev[0] for ev in _iter_input(RecordingReader(path)) if ev[0] != "copy"]
    assert kinds.count("preroll") == 1 and kinds.count("read") == 500
    assert kinds[0] == "preroll"


def _restart_counters(items: list) -> list:
    """The items as a rebased source delivers them after a recording's start: each unit's report counter
    restarts at 0 (DeviceThread -> rebase), everything else unchanged."""
    import dataclasses

    first: dict[int, int] = {}
    out = []
    for it in items:
        if isinstance(it, TrackerChunk) and it.records:
            base = first.setdefault(it.unit, it.records[0].counter)
            recs = [dataclasses.replace(r, counter=r.counter - base) for r in it.records]
            it = TrackerChunk(it.unit, it.host_ns, it.data, recs, it.sent)
        out.append(it)
    return out


def test_restarted_counters_continue_the_renumbered_preroll(session) -> None:
    """After a recording's start the sources count reports from 0 again. The pre-roll renumbered to end at
    -1 per unit makes one continuous sequence: the same capture times as the clocks that never stopped,
    and no counter reset. Fed as it was logged, the clock would see every recording start as a reset."""
    before, after = _split(session)
    live = _processor(session)
    feed(live, before)
    live.flush()
    preroll = live.clock_preroll()
    live_times = _times(feed(live, after) + live.flush())
    renumbered = preroll.with_counters_restarted()
    for unit in (0, 1):
        m = renumbered.stream == unit
        assert renumbered.value[m].max() == -1
        assert np.array_equal(np.diff(renumbered.value[m]), np.diff(preroll.value[m]))  # only shifted
    cam = renumbered.stream == CAMERA_STREAM
    assert np.array_equal(renumbered.value[cam], preroll.value[cam])  # device times are not counters
    warmed = _processor(session)
    warmed.warm_clocks(renumbered)
    assert _times(feed(warmed, _restart_counters(after)) + warmed.flush()) == live_times
    assert all(c.resets == 0 for c in warmed.clock.clocks.values())
    stale = _processor(session)
    stale.warm_clocks(preroll)
    feed(stale, _restart_counters(after))
    assert all(c.resets == 1 for c in stale.clock.clocks.values())


def test_a_warmup_beyond_60_s_is_refused_naming_the_key() -> None:
    """The pre-roll (warm-up + 5 s) is fed at every record start and stop: a warm-up of minutes would
    stall the sync thread past the watchdog's limit, so the config refuses it and says which key."""
    import tomllib
    from pathlib import Path

    from bighand_capture.service.config import ConfigError, parse_config

    example = Path(__file__).resolve().parents[2] / "systemd" / "bighand-capture.toml"
    data = tomllib.loads(example.read_text())
    data["camera"]["clock_warmup_s"] = 61.0
    with pytest.raises(ConfigError, match="clock_warmup_s"):
        parse_config(data)
