"""The crash-loss bound under load (issue 14 item 9): a writer that was starved closes chunks by the data's
capture time, not by the wall time it took to catch up.

The writer is starved deterministically: its chunk-flushed callback blocks on an event while the test
queues a backlog, as a writer thread that got no CPU would find one. No timing is asserted: the chunks'
message time spans in the finished file are.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import make_reader

from bighand_capture.recording import schemas as S
from bighand_capture.recording.chunk_bound import ChunkBound
from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig

OFFSET_NS = 1_700_000_000_000_000_000  # epoch ns of capture time 0 (any fixed offset)

T0_NS = 5_000_000_000
MS = 1_000_000


class _Starved:
    """Blocks the writer thread in its first chunk-flushed callback until ``release()``."""

    def __init__(self) -> None:
        self.entered = threading.Event()
        self._go = threading.Event()

    def __call__(self, stats: object) -> None:
        if not self.entered.is_set():
            self.entered.set()
            self._go.wait()

    def release(self) -> None:
        self._go.set()


def _starved_writer(path: Path, clock_ns: Callable[[], int] | None = None) -> tuple[RecordingWriter, _Starved]:
    starved = _Starved()
    w = RecordingWriter(WriterConfig(path, chunk_max_bytes=4_000, chunk_max_duration_ms=40.0),
                        SessionInfo(OFFSET_NS), on_chunk_flushed=starved, clock_ns=clock_ns)
    w.start()
    w.put_log(T0_NS - 100 * MS, "INFO", "test", "x" * 5_000)  # past chunk_max_bytes: the first flush, at once
    assert starved.entered.wait(30.0), "the writer never flushed its first chunk"
    return w, starved


def _raw_chunks(path: Path) -> list[tuple[int, int, int]]:
    """(message start ns, message end ns, raw reads) of each chunk holding /tracker/unit0/raw messages."""
    topic = S.TOPIC_TRACKER_RAW.format(unit=0)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        cid = next(c.id for c in summary.channels.values() if c.topic == topic)
        reads_at: dict[int, int] = {}
        for _, _, msg in reader.iter_messages(topics=[topic]):
            reads_at[msg.log_time] = reads_at.get(msg.log_time, 0) + len(S.message_class_for(topic).FromString(
                msg.data).arrival_ns)
        out = []
        for ci in summary.chunk_indexes:
            if cid in ci.message_index_offsets:
                n = sum(v for t, v in reads_at.items() if ci.message_start_time <= t <= ci.message_end_time)
                out.append((ci.message_start_time, ci.message_end_time, n))
    return out


def test_backlog_after_starvation_becomes_chunks_of_the_configured_span(tmp_path: Path) -> None:
    path = tmp_path / "starved.mcap"
    w, starved = _starved_writer(path)
    try:
        for k in range(300):  # 300 ms of tracker reads, 1 ms apart, queued while the writer got no turn
            assert w.put_tracker_raw(0, bytes([k % 256]) * 20, T0_NS + k * MS, "usb")
    finally:
        starved.release()
        w.close()
    chunks = _raw_chunks(path)
    assert sum(n for *_, n in chunks) == 300  # every read is in the file
    spans_ms = [(end - start) / MS for start, end, _ in chunks]
    assert len(chunks) >= 300 // 40, spans_ms
    assert max(spans_ms) <= 40.0, spans_ms  # no chunk holds more than chunk_max_duration_ms of capture time


def test_backlog_of_old_data_is_not_one_chunk_per_item(tmp_path: Path) -> None:
    """With the capture clock every queued read is already past the age limit; the age rule is applied
    once the queued items are in, so the 30 ms of reads share a chunk (not 30 chunks of one read; the wall
    rule may split them once if the machine preempts the writer for 40 ms)."""
    path = tmp_path / "old.mcap"
    w, starved = _starved_writer(path, clock_ns=lambda: T0_NS + 10_000 * MS)
    try:
        for k in range(30):
            assert w.put_tracker_raw(0, bytes([k]) * 20, T0_NS + k * MS, "usb")
    finally:
        starved.release()
        w.close()
    chunks = _raw_chunks(path)
    assert sum(n for *_, n in chunks) == 30
    assert len(chunks) <= 2, chunks


def test_chunk_bound_rules_and_invalid_input() -> None:
    now = [T0_NS]
    b = ChunkBound(40.0, 5.0, clock_ns=lambda: now[0])
    assert not b.open and b.seconds_left(0.0) == 0.25
    b.hold(T0_NS)
    assert not b.exceeds_span(T0_NS + 40 * MS) and b.exceeds_span(T0_NS + 41 * MS)
    assert b.exceeds_span(T0_NS - 41 * MS)  # out of order (a depth frame captured before the held reads)
    assert not b.due(b.started_wall_s or 0.0)
    now[0] = T0_NS + 35 * MS  # 40 ms less one 5 ms poll: due by age, not by wall time
    assert b.due(b.started_wall_s or 0.0) and not b.due(b.started_wall_s or 0.0, by_age=False)
    b.reset()
    assert not b.open and not b.exceeds_span(T0_NS + 10_000 * MS)
    with pytest.raises(ValueError, match="chunk_max_duration_ms"):
        ChunkBound(0.0, 5.0)
    with pytest.raises(ValueError, match="poll_ms"):
        ChunkBound(40.0, -1.0)


def test_an_infinite_duration_closes_chunks_by_size_only() -> None:
    """Replay's writer (chunk_max_duration_ms = inf): no span, wall or age rule, whatever the clock says."""
    import math

    now = [T0_NS]
    b = ChunkBound(math.inf, 5.0, clock_ns=lambda: now[0])
    b.hold(T0_NS)
    now[0] = T0_NS + 10**12
    assert b.open and not b.exceeds_span(T0_NS + 10**12)
    assert not b.due((b.started_wall_s or 0.0) + 1e6) and b.seconds_left(0.0) == 0.25
