"""One corrupt length field costs one record, not the rest of the file (issue 14 item 5).

The scanner resynchronises on the next whole chunk: from an intact summary's chunk index when there is one,
else by searching for a consistently framed chunk whose CRC matches. Checked through ``recover_file`` and
``bighand-capture recover`` (exit code 1 when nothing was recovered).
"""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Message

from bighand_capture.cli.main import main
from bighand_capture.recording.reader import scan_records
from bighand_capture.recording.recover import recover_file
from bighand_capture.sim.faults import chunk_message_counts

from .helpers import write_session


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("resync") / "s.mcap"
    write_session(path, n_frames=40, chunk_max_bytes=6_000)
    return path


def _messages(path: Path) -> int:
    return sum(isinstance(r, Message) for r in scan_records(path))


def _with_length(src: Path, dst: Path, at: int, length: int, keep_bytes: int | None = None) -> None:
    data = bytearray(src.read_bytes()[:keep_bytes])
    struct.pack_into("<Q", data, at + 1, length)
    dst.write_bytes(bytes(data))


def _last_chunk_end(path: Path) -> int:
    with open(path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    last = max(indexes, key=lambda c: c.chunk_start_offset)
    return last.chunk_start_offset + last.chunk_length


def test_header_length_of_2_pow_63_loses_nothing_with_an_intact_summary(tmp_path: Path, recording: Path) -> None:
    bad = tmp_path / "bad.mcap"
    _with_length(recording, bad, 8, 2**63)
    report = recover_file(bad, tmp_path / "out.mcap")
    assert sum(report.messages_recovered.values()) == _messages(recording)
    assert report.source.resyncs == 1 and report.messages_lost_no_channel == 0
    assert any("corrupt HEADER record at byte 8" in e and "chunk index" in e for e in report.source.errors)


@pytest.mark.parametrize("summary", ["intact", "cut_off"])
@pytest.mark.parametrize("which", ["first", "middle"])
def test_bad_chunk_length_costs_that_chunk_only(tmp_path: Path, recording: Path, summary: str,
                                                which: str) -> None:
    chunks = chunk_message_counts(recording)
    assert len(chunks) >= 6
    k = 0 if which == "first" else len(chunks) // 2
    at, lost = chunks[k]
    bad = tmp_path / "bad.mcap"
    keep = None if summary == "intact" else _last_chunk_end(recording)  # no summary, no footer
    _with_length(recording, bad, at, 2**40 + 17, keep_bytes=keep)
    report = recover_file(bad, tmp_path / "out.mcap")
    # the first chunk defines the channels: with the summary they come from there, without it the
    # messages of channels defined only in the lost chunk are lost too (and counted)
    kept = sum(report.messages_recovered.values())
    assert kept + report.messages_lost_no_channel == _messages(recording) - lost
    if summary == "intact" or which == "middle":
        assert report.messages_lost_no_channel == 0
    assert report.source.resyncs == 1
    assert report.source.bytes_skipped == chunks[k + 1][0] - at
    assert _messages(tmp_path / "out.mcap") == kept  # and the output is a valid file holding them


def test_recover_exits_non_zero_when_nothing_was_recovered(tmp_path: Path, recording: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    only_head = tmp_path / "head.mcap"
    only_head.write_bytes(recording.read_bytes()[: chunk_message_counts(recording)[0][0]])
    assert main(["recover", str(only_head), "-o", str(tmp_path / "out.mcap")]) == 1
    assert "no message could be recovered" in capsys.readouterr().err
    assert main(["recover", str(recording), "-o", str(tmp_path / "ok.mcap")]) == 0
