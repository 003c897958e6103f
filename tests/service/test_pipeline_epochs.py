"""Epoch hand-over at a recording's start: an item read before it but handed on after another reader's
first item of the recording is adopted into the recording (decoded afresh), never queued behind it as
an earlier epoch's item (the sync thread would drop it and the next records' counters would no longer
follow the clock pre-roll). Deterministic: the device threads' delivery is called directly."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from bighand_capture.sim.demo_fixture import demo_calibration
from bighand_capture.sim.demo_session import SENSOR_PORTS, DemoSpec, generate
from bighand_capture.devices.sources import TrackerChunk
from bighand_capture.service.pipeline import Pipeline
from bighand_capture.service.processing import FrameProcessor, ProcessorSettings
from bighand_capture.service.sessions import SessionInfo
from tests.service.test_processing import feed, merged_items


class _Source:
    def __init__(self, name: str) -> None:
        self.name = name
        self.redecoded: list[TrackerChunk] = []

    def redecode(self, chunk: TrackerChunk) -> TrackerChunk:
        self.redecoded.append(chunk)
        return TrackerChunk(chunk.unit, chunk.host_ns, chunk.data, [], chunk.sent)


class _Recorder:
    def __init__(self) -> None:
        self.raw: list[tuple[int, int]] = []

    def put_tracker_raw(self, chunk: TrackerChunk) -> bool:
        self.raw.append((chunk.unit, chunk.host_ns))
        return True

    def put_log(self, *args: Any) -> bool:
        return True


def test_an_item_read_before_the_start_but_delivered_after_joins_the_recording() -> None:
    units = [_Source("tracker0"), _Source("tracker1")]
    camera = _Source("camera")
    rec = _Recorder()
    pipe = Pipeline(units, camera, processor=None, recorder_factory=lambda session: rec)  # type: ignore[arg-type]
    t0, t1 = pipe.devices[0], pipe.devices[1]
    old = TrackerChunk(1, 1_000, b"\x01", [], [])
    pipe._deliver(t1, TrackerChunk(1, 900, b"\x00", [], []))  # before the recording: epoch 0
    # unit 1's thread has read `old` (epoch 0) when the recording starts; unit 0 delivers first
    pipe.start_recording(SessionInfo("s01", "t", "schemed", Path("."), 0, 0.0))
    t0.epoch = pipe.epoch  # unit 0's thread saw the new epoch before its read (it rebased its decoder)
    pipe._deliver(t0, TrackerChunk(0, 1_100, b"\x02", [], []))
    pipe._deliver(t1, old)
    queued = pipe.sync_in.get_batch(10, 0.0)
    assert [(e, c.unit, c.host_ns) for e, c in queued] == [(0, 1, 900), (1, 0, 1_100), (1, 1, 1_000)]
    assert units[1].redecoded == [old] and units[0].redecoded == []  # decoded afresh as its epoch's first
    assert t1.epoch == pipe.epoch == 1
    assert rec.raw == [(0, 1_100), (1, 1_000)]  # both are the recording's: their bytes are in the file


class _LatchedProcessor(FrameProcessor):
    """The real processor; its pre-roll feed waits for the test (the moment a status read used to see the
    half-built state: clocks reset, "camera clock model not locked (warming up ...)")."""

    entered: threading.Event
    release: threading.Event

    def warm_clocks(self, preroll: Any) -> None:
        self.entered.set()
        assert self.release.wait(10.0)
        super().warm_clocks(preroll)


class _Device(_Source):
    expected_hz = 0.0

    def counters(self) -> dict[str, int]:
        return {}


def test_status_during_an_epoch_switch_is_the_state_before_it_not_a_half_built_one() -> None:
    session = generate(DemoSpec(duration_s=4.0, seed=3))
    ports = {f"S{i + 1}": p for i, p in enumerate(SENSOR_PORTS)}
    proc = _LatchedProcessor(ProcessorSettings(sensor_ports=ports, tracker_latency_ns=1_200_000,
                                               camera_latency_ns=9_000_000, camera_warmup_ns=1_000_000_000,
                                               tracker_warmup_ns=1_000_000_000),
                             session.shape, demo_calibration(session))
    proc.entered, proc.release = threading.Event(), threading.Event()
    feed(proc, sorted(merged_items(session), key=lambda it: it.host_ns))
    before = proc.status()
    assert before["timing"]["ready"] and before["sync"]["frames"] > 100
    pipe = Pipeline([_Device("tracker0"), _Device("tracker1")], _Device("camera"), processor=proc,  # type: ignore[list-item]
                    recorder_factory=lambda session: _Recorder())  # type: ignore[arg-type,return-value]
    switch = threading.Thread(target=pipe._switch_epoch, args=(1,))
    switch.start()
    try:
        assert proc.entered.wait(10.0)
        assert proc.camera_clock is None  # the processor is reset: its own status would say "not locked"
        st = pipe.status()
        assert st["timing"]["ready"] and st["sync"]["frames"] == before["sync"]["frames"]
        assert pipe.timing_readiness() == (True, 0.0)
    finally:
        proc.release.set()
        switch.join(10.0)
    assert not switch.is_alive()
    # the new epoch starts from the pre-roll: locked, its counters from zero
    st = pipe.status()
    assert st["timing"]["ready"] and st["sync"]["frames"] == 0
