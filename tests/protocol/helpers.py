"""Shared helpers of the protocol tests: run the detector over a scripted session, match to the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bighand_capture.protocol.poses import FingerRanges, PoseClassifier
from bighand_capture.protocol.script import ScriptedSession, ScriptedTransition
from bighand_capture.protocol.transitions import Transition, TransitionDetector
from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig


def detect(session: ScriptedSession, ranges: FingerRanges | None = None) -> tuple[list[Transition], TransitionDetector]:
    """The classifier and detector over every annotation of the session, in order."""
    pc = PoseClassifier(ranges or FingerRanges())
    td = TransitionDetector()
    out = []
    for i, a in enumerate(session.annotations):
        st = pc.update(a.angles_deg)
        tr = td.update(i, a.frame_capture_ns, None if st is None else st.extremal)
        if tr is not None:
            out.append(tr)
    return out, td


def match(detected: list[Transition], truth: list[ScriptedTransition]) -> int:
    """Detected transitions that match a scripted one one-to-one: the same (a, b), and the detected frame
    range inside the scripted movement (from its last frame at a to its first frame at b, +-1 frame)."""
    used = np.zeros(len(truth), dtype=bool)
    n = 0
    for d in detected:
        for k, s in enumerate(truth):
            if not used[k] and (d.a, d.b) == (s.a, s.b) and s.start_frame - 1 <= d.start_frame <= d.end_frame <= s.end_frame + 1:
                used[k] = True
                n += 1
                break
    return n


def precision_recall(detected: list[Transition], truth: list[ScriptedTransition]) -> tuple[float, float]:
    m = match(detected, truth)
    return m / max(1, len(detected)), m / max(1, len(truth))


def write_recording(path: Path, s: ScriptedSession, session: str, subject: str = "s01", mode: str = "schemed") -> None:
    """The session's annotations as a recording (in reverse capture order: readers must sort)."""
    w = RecordingWriter(WriterConfig(path, queue_max_items=100_000),
                        SessionInfo(1_700_000_000_000_000_000, subject=subject, session=session, mode=mode))
    w.start()
    for a in reversed(s.annotations):
        assert w.put_annotation(a)
    w.close()
