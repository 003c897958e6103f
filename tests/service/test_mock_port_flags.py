"""Mock devices playing a recording with the driver's health-flag changes (/tracker/unitN/port_flags)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig
from bighand_capture.devices.sources import (
    DeviceDisconnected,
    EndOfSession,
    TrackerChunk,
)
from bighand_capture.devices.mock import MockTrackerSource, MockWorld
from drivers.trakstar.decoder import encode_record
from drivers.trakstar.types import RecordFormat, SensorFlags

FMT = RecordFormat.POSITION_QUATERNION
PORTS = (0, 1)
T0 = 5_000_000_000
READ_NS = 1_000_000
N_READS = 6
NA = SensorFlags.NOT_ATTACHED


def _read_bytes(k: int) -> bytes:
    """One read: a record of each port (group mode)."""
    return b"".join(encode_record(FMT, position_mm=(k, p, 100.0), quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), port=p)
                    for p in PORTS)


def _write(path: Path, clear: bool = True) -> None:
    """Six reads of unit 0; port 1 flagged NOT_ATTACHED from read 2 on, healthy again from read 4 on
    (``clear``; else flagged to the end)."""
    w = RecordingWriter(WriterConfig(path), SessionInfo(0, subject="s", session="t", mode="random",
                                                        software_version="0.1.0"))
    w.start()
    for k in range(N_READS):
        t = T0 + k * READ_NS
        if k == 2:
            w.put_tracker_port_flags(0, t, [(0, 0), (1, int(NA))])
        w.put_tracker_raw(0, _read_bytes(k), t, "usb")
        if k == 4 and clear:  # put after its read: iter_raw still sorts it first
            w.put_tracker_port_flags(0, t, [(0, 0), (1, 0)])
    w.close()
    assert not w.stats.dropped


@pytest.fixture
def session(tmp_path: Path) -> Path:
    path = tmp_path / "flags.mcap"
    _write(path)
    return path


def _source(world: MockWorld) -> MockTrackerSource:
    src = world.tracker(0, FMT, PORTS, expected_hz=1000.0)
    src.open()
    return src


def _next(src: MockTrackerSource) -> TrackerChunk:
    chunk = src.read(timeout_s=30.0)  # fast pace: the world waits for the reader, never the reverse
    assert chunk is not None, "the mock world delivered nothing"
    return chunk


def _flags(chunk: TrackerChunk) -> dict[int, SensorFlags]:
    assert [r.port for r in chunk.records] == list(PORTS)
    return {r.port: r.flags for r in chunk.records}


def _healthy() -> dict[int, SensorFlags]:
    return dict.fromkeys(PORTS, SensorFlags.NONE)


def test_recorded_flags_go_on_the_records_of_the_reads_they_apply_from(session: Path) -> None:
    world = MockWorld(session, pace="fast")
    src = _source(world)
    try:
        got = [_flags(_next(src)) for _ in range(N_READS)]
        with pytest.raises(EndOfSession):
            _next(src)
    finally:
        world.stop()
    flagged = {0: SensorFlags.NONE, 1: NA}
    assert got == [_healthy(), _healthy(), flagged, flagged, _healthy(), _healthy()]


def test_recorded_flags_and_a_sensor_fault_combine(session: Path) -> None:
    world = MockWorld(session, pace="fast")
    # session time of read k is k ms: the fault covers reads 1 (port 1 healthy) and 3 (port 1 flagged)
    world.sensor_flags(0, 1, SensorFlags.SATURATED, at_s=0.0005, duration_s=0.001)
    world.sensor_flags(0, 1, SensorFlags.SATURATED, at_s=0.0025, duration_s=0.001)
    src = _source(world)
    try:
        got = [_flags(_next(src))[1] for _ in range(N_READS)]
    finally:
        world.stop()
    assert got == [SensorFlags.NONE, SensorFlags.SATURATED, NA, NA | SensorFlags.SATURATED,
                   SensorFlags.NONE, SensorFlags.NONE]


def test_flags_in_force_survive_rebase_and_redecode(session: Path) -> None:
    world = MockWorld(session, pace="fast")
    src = _source(world)
    try:
        chunks = [_next(src) for _ in range(3)]  # read 2: port 1 flagged from here
        src.rebase()  # a recording starts: decoder restarted, the flags in force stay
        assert src.decoder.port_flags(1) == NA
        redone = src.redecode(chunks[2])
        assert _flags(redone) == {0: SensorFlags.NONE, 1: NA}
        assert [r.counter for r in redone.records] == [0, 0]  # decoded afresh
        assert _flags(_next(src)) == {0: SensorFlags.NONE, 1: NA}  # read 3
        assert _flags(_next(src)) == _healthy()  # read 4: the recorded change clears it
    finally:
        world.stop()


def test_a_change_whose_read_was_lost_while_unplugged_stays_in_force(session: Path) -> None:
    world = MockWorld(session, pace="fast")
    world.unplug("tracker0", at_s=0.0015, duration_s=0.001)  # read 2 (the change's read) is lost
    src = _source(world)
    try:
        got = [_flags(_next(src)) for _ in range(2)]
        with pytest.raises(DeviceDisconnected):
            src.read(timeout_s=30.0)
        got.append(_flags(_next(src)))  # read 3, after the replug
    finally:
        world.stop()
    assert got == [_healthy(), _healthy(), {0: SensorFlags.NONE, 1: NA}]


def test_each_loop_starts_without_the_recorded_flags(tmp_path: Path) -> None:
    path = tmp_path / "flagged_to_the_end.mcap"
    _write(path, clear=False)
    world = MockWorld(path, pace="fast", loop=True)
    src = _source(world)
    try:
        got = [_flags(_next(src))[1] for _ in range(2 * N_READS)]
    finally:
        world.stop()
    one_pass = [SensorFlags.NONE, SensorFlags.NONE, NA, NA, NA, NA]
    assert got == one_pass + one_pass


def test_a_flagged_port_the_config_does_not_stream_is_a_clear_error(session: Path) -> None:
    """The recording flags port 1; a configuration streaming only port 0 of the unit cannot play it
    truthfully: the reader fails naming the port, instead of dropping the flag."""
    from bighand_capture.devices.sources import DeviceError

    world = MockWorld(session, pace="fast")
    src = world.tracker(0, FMT, (0,), expected_hz=1000.0)
    src.open()
    try:
        with pytest.raises(DeviceError, match=r"port\(s\) \[1\] of unit 0"):
            for _ in range(N_READS):
                src.read(5.0)
    finally:
        world.stop()


def test_the_first_read_after_a_rebase_carries_the_flags_in_force(session: Path) -> None:
    """A recording that starts with a flagged sensor gets the flags with its first read (replay's decoder
    starts healthy): after ``rebase`` the next chunk, or a ``redecode``d one, carries ``port_flags``."""
    world = MockWorld(session, pace="fast")
    src = _source(world)
    flagged = {0: SensorFlags.NONE, 1: NA}
    try:
        chunks = [_next(src) for _ in range(3)]  # read 2: port 1 flagged from here (a change: carried)
        assert [c.port_flags for c in chunks] == [None, None, flagged]
        src.rebase()
        assert src.redecode(chunks[2]).port_flags == flagged
        src.rebase()
        assert _next(src).port_flags == flagged  # read 3: no change, but the first of the new epoch
    finally:
        world.stop()
