"""A valid MCAP file may put its metadata after its messages (the format allows any order): the reader
finds it through the summary's indexes, so such a file is as much a recording as one of ours."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.writer import Writer

from bighand_capture.recording.reader import RecordingError, RecordingReader


def _outside_file(path: Path, *, with_session: bool = True) -> None:
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("/log", "json", w.register_schema("x", "jsonschema", b"{}"))
        w.add_message(ch, log_time=1, data=b"{}", publish_time=1)
        if with_session:
            w.add_metadata("session", {"format_version": "1", "realtime_offset_ns": "5", "subject": "s09",
                                       "session": "late-meta", "config.tracker.record_format": "POSITION_ANGLES"})
        w.add_attachment(2, 2, "hand.toml", "application/toml", b"subject = 's09'\n")
        w.finish()


def test_session_metadata_after_the_messages_is_read_from_the_summary(tmp_path: Path) -> None:
    path = tmp_path / "late.mcap"
    _outside_file(path)
    info = RecordingReader(path).read_session()
    assert (info.subject, info.session, info.realtime_offset_ns) == ("s09", "late-meta", 5)
    assert info.config == {"tracker.record_format": "POSITION_ANGLES"}
    assert [name for name, _, _ in info.attachments] == ["hand.toml"]
    reader = RecordingReader(path)
    reader.load_head()
    assert reader.metadata["session"]["subject"] == "s09" and reader.attachments["hand.toml"].startswith(b"subject")


def test_a_file_without_session_metadata_is_still_refused_by_name(tmp_path: Path) -> None:
    path = tmp_path / "none.mcap"
    _outside_file(path, with_session=False)
    with pytest.raises(RecordingError, match="none.mcap has no 'session' metadata"):
        RecordingReader(path).read_session()
