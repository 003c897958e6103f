"""Coverage recomputed from recordings: the /hand/annotation channel run through a ProtocolTracker.

The live coverage and the rebuilt one agree frame for frame when the annotations are the same (the
tracker sees the same annotations in capture order); so a subject's coverage survives a lost JSON file,
and a replay (re-annotation) can be recounted. The session name, subject and mode come from the
recording's ``session`` metadata, the handedness (mirror) from its ``hand.toml`` attachment (right when
it has none).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bighand_capture.protocol.coverage import SubjectCoverage
from bighand_capture.protocol.live import ProtocolTracker
from bighand_capture.protocol.transitions import Transition
from bighand_capture.recording.reader import RecordingReader, rotated_set
from bighand_capture.recording.schemas import TOPIC_ANNOTATION, annotation_from_proto


@dataclass
class RecordingCoverage:
    """What one recording (a rotated set) contributed, and its transitions and poses for the report."""

    subject: str
    session: str
    mode: str
    paths: list[Path]
    transitions: list[Transition] = field(default_factory=list)
    joints_camera_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 21, 3)))  # annotated frames
    # runs [first, last] of depth_sequence numbers whose frames sit at an already-held pose (near-duplicates
    # of a still hand: counted, never dropped; a dataset build can subsample them)
    held_ranges: list[list[int]] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    mirror: float = 1.0  # +1 right hand, -1 left (from the recording's hand.toml)


def _mirror(reader: RecordingReader) -> float:
    att = reader.attachments.get("hand.toml")
    if att is None:
        return 1.0
    return -1.0 if tomllib.loads(att.decode()).get("handedness") == "left" else 1.0


def add_recording(coverage: SubjectCoverage | None, paths: Path | Sequence[Path], *, keep_joints: bool = False,
                  subject: str | None = None, session: str | None = None) -> tuple[SubjectCoverage, RecordingCoverage]:
    """Count one recording into ``coverage`` (created for its subject when None), replacing that
    session's earlier entry. ``subject`` and ``session`` override the recording's own. ``keep_joints``:
    keep the annotated frames' joints (the report's embedding)."""
    reader = RecordingReader(paths)
    info = reader.read_session()
    reader.load_head()
    subj = subject or info.subject
    session = session or info.session or reader.paths[0].stem
    mode = info.mode or "schemed"
    if coverage is None:
        coverage = SubjectCoverage(subj)
    elif coverage.subject != subj:
        raise ValueError(f"{reader.paths[0]}: subject {subj!r}, but the coverage is of {coverage.subject!r} "
                         "(pass --subject to count it anyway)")
    coverage.sessions.pop(session, None)
    tracker = ProtocolTracker(coverage, session, mode, mirror=_mirror(reader))
    anns = [annotation_from_proto(msg) for _, _, msg, _ in reader.iter_messages([TOPIC_ANNOTATION])]
    anns.sort(key=lambda a: a.frame_capture_ns)  # the writer does not keep capture order across channels
    out = RecordingCoverage(subj, session, mode, list(reader.paths), mirror=tracker.mirror)
    joints = []
    prev_seq = None
    for a in anns:
        tr = tracker.observe(a)
        if tr is not None:
            out.transitions.append(tr)
        if tracker.last_held:
            runs = out.held_ranges
            if runs and runs[-1][1] == prev_seq:
                runs[-1][1] = a.depth_sequence
            else:
                runs.append([a.depth_sequence, a.depth_sequence])
        prev_seq = a.depth_sequence
        if keep_joints and a.joints_camera_mm is not None:
            joints.append(a.joints_camera_mm)
    tracker.flush()
    if joints:
        out.joints_camera_mm = np.asarray(joints)
    out.problems = reader.problems()
    return coverage, out


_ROTATED = re.compile(r"^(?P<stem>.+)\.\d{4}\.mcap$")


def recording_sets(files: Sequence[Path]) -> list[list[Path]]:
    """The distinct rotated sets the files belong to (in the order given): a set is counted once, whichever
    of its files are named; a piece whose first file is gone is counted on its own."""
    out: list[list[Path]] = []
    seen: set[Path] = set()
    for f in files:
        m = _ROTATED.match(f.name)
        first = f.with_name(m["stem"] + ".mcap") if m else f
        lone = not first.is_file()
        key = (f if lone else first).resolve()
        if key not in seen:
            seen.add(key)
            out.append([f] if lone else rotated_set(first))
    return out
