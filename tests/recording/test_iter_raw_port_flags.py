"""``RecordingReader.iter_raw`` and the tracker units' recorded health-flag changes (/tracker/unitN/port_flags)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bighand_capture.recording import proto
from bighand_capture.recording import schemas as S
from bighand_capture.recording.reader import (
    RecordingError,
    RecordingReader,
    TrackerCommandSent,
    TrackerPortFlagsChange,
    TrackerRead,
)
from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig
from drivers.trakstar.types import SensorFlags

T0 = 5_000_000_000
READ_NS = 1_000_000


class _RawMessageWriter(RecordingWriter):
    """The writer plus one item kind: a TrackerPortFlags message as given (to write an inconsistent one)."""

    def put_port_flags_message(self, unit: int, log_ns: int, msg: object) -> bool:
        return self._put("message", (S.TOPIC_TRACKER_PORT_FLAGS.format(unit=unit), log_ns, msg))

    def _on_message(self, topic: str, log_ns: int, msg: object) -> None:
        self._add(topic, self._epoch(log_ns), msg.SerializeToString())  # type: ignore[attr-defined]


def _session() -> SessionInfo:
    return SessionInfo(0, subject="s01", session="t", mode="random", software_version="0.1.0")


def test_flag_changes_come_before_the_read_they_apply_from(tmp_path: Path) -> None:
    path = tmp_path / "flags.mcap"
    w = RecordingWriter(WriterConfig(path), _session())
    w.start()
    w.put_tracker_command(0, b"\x40", T0 - 10, "STREAM")
    for k in range(6):
        t = T0 + k * READ_NS
        if k == 2:  # written before its read (as the recorder does)
            assert w.put_tracker_port_flags(0, t, [(0, 0), (1, int(SensorFlags.NOT_ATTACHED))])
        w.put_tracker_raw(0, bytes([k]) * 3, t, "usb")
        w.put_tracker_raw(1, bytes([0x80 | k]) * 3, t, "usb")  # unit 1 reads at the same ns
        if k == 4:  # put after its read (the writer batches reads: see the next test for a file order)
            assert w.put_tracker_port_flags(0, t, [(0, 0), (1, 0)])
    w.close()
    assert not w.stats.dropped

    reader = RecordingReader(path)
    events = list(reader.iter_raw())
    assert reader.problems() == []
    unit0 = [e for e in events if getattr(e, "unit", None) == 0]
    kinds = [(type(e).__name__, getattr(e, "arrival_ns", None) or getattr(e, "before_read_ns", None)
              or getattr(e, "sent_ns", None)) for e in unit0]
    expected: list[tuple[str, int]] = [("TrackerCommandSent", T0 - 10)]
    for k in range(6):
        t = T0 + k * READ_NS
        if k in (2, 4):
            expected.append(("TrackerPortFlagsChange", t))
        expected.append(("TrackerRead", t))
    assert kinds == expected
    changes = [e for e in events if isinstance(e, TrackerPortFlagsChange)]
    assert changes == [
        TrackerPortFlagsChange(0, T0 + 2 * READ_NS, {0: 0, 1: int(SensorFlags.NOT_ATTACHED)}),
        TrackerPortFlagsChange(0, T0 + 4 * READ_NS, {0: 0, 1: 0}),
    ]
    # before every read arriving at the same ns, of its unit and of the others
    for ch in changes:
        at = [i for i, e in enumerate(events) if getattr(e, "arrival_ns", None) == ch.before_read_ns]
        assert len(at) == 2 and events.index(ch) < min(at)
    assert [e.data for e in events if isinstance(e, TrackerRead) and e.unit == 0] == [bytes([k]) * 3 for k in range(6)]
    assert [e.text for e in events if isinstance(e, TrackerCommandSent)] == ["STREAM"]


def test_flag_change_sorts_first_whatever_the_file_order(tmp_path: Path) -> None:
    """The change's message in a later chunk than its read (a batched raw channel flushed first)."""
    path = tmp_path / "late.mcap"
    w = _RawMessageWriter(WriterConfig(path), _session())
    w.start()
    w.put_tracker_raw(0, b"\x01\x02", T0, "usb")
    w.put_tracker_raw(0, b"\x03\x04", T0 + READ_NS, "usb")
    w.close()
    # a second file, read as the rotated set's next one, holds the change for the second read
    path2 = tmp_path / "late.0001.mcap"
    w2 = _RawMessageWriter(WriterConfig(path2), _session())
    w2.start()
    w2.put_port_flags_message(0, T0 + READ_NS, proto.TrackerPortFlags(unit=0, before_read_ns=T0 + READ_NS,
                                                                        port=[0], flags=[int(SensorFlags.SATURATED)]))
    w2.close()
    events = list(RecordingReader([path, path2]).iter_raw())
    assert [type(e) for e in events] == [TrackerRead, TrackerPortFlagsChange, TrackerRead]
    assert events[1] == TrackerPortFlagsChange(0, T0 + READ_NS, {0: int(SensorFlags.SATURATED)})


def test_inconsistent_flag_message_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    w = _RawMessageWriter(WriterConfig(path), _session())
    w.start()
    w.put_tracker_raw(0, b"\x01", T0, "usb")
    w.put_port_flags_message(0, T0, proto.TrackerPortFlags(unit=0, before_read_ns=T0, port=[0, 1], flags=[2]))
    w.close()
    with pytest.raises(RecordingError, match=r"/tracker/unit0/port_flags message is inconsistent \(ports 2, flags 1"):
        list(RecordingReader(path).iter_raw())
