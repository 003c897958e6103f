"""Shared helpers of the protocol tests: run the detector over a scripted session, match to the truth."""

from __future__ import annotations

from pathlib import Path

from bighand_capture.protocol.poses import FingerRanges
from bighand_capture.protocol.script import ScriptedSession, detect_transitions
from bighand_capture.protocol.transitions import Transition, TransitionDetector
from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig


def detect(session: ScriptedSession, ranges: FingerRanges | None = None) -> tuple[list[Transition], TransitionDetector]:
    """The classifier and detector over every annotation of the session, in order."""
    return detect_transitions(session.annotations, ranges)


def write_recording(path: Path, s: ScriptedSession, session: str, subject: str = "s01", mode: str = "schemed") -> None:
    """The session's annotations as a recording (in reverse capture order: readers must sort)."""
    w = RecordingWriter(WriterConfig(path, queue_max_items=100_000),
                        SessionInfo(1_700_000_000_000_000_000, subject=subject, session=session, mode=mode))
    w.start()
    for a in reversed(s.annotations):
        assert w.put_annotation(a)
    w.close()
