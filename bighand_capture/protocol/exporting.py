"""Coverage manifests for a dataset export: one per exported file, and one merged per subject.

``write_export_manifests(files, out_dir)`` writes ``out_dir/<file stem>/coverage.json`` (what that file
alone covers, as in ``bighand-capture coverage``'s manifest, without plots) and ``out_dir/coverage.json``
(per subject, every recording set among the files counted once: the dataset build sees what is missing
per subject). Called by ``bighand-capture export`` after the images are written.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bighand_capture.protocol.coverage import SubjectCoverage
from bighand_capture.protocol.rebuild import RecordingCoverage, add_recording, recording_sets
from bighand_capture.protocol.report import build_manifest
from bighand_capture.recording.reader import RecordingReader

EXPORT_MANIFEST = "coverage.json"


def write_export_manifests(files: Sequence[Path], out_dir: Path) -> dict[str, Any]:
    """Per-file and merged coverage manifests (see the module doc); returns the merged one."""
    out_dir = Path(out_dir)
    for f in files:
        cov, rec = add_recording(None, [Path(f)])
        folder = out_dir / Path(f).stem
        folder.mkdir(parents=True, exist_ok=True)
        (folder / EXPORT_MANIFEST).write_text(json.dumps(build_manifest(cov, [rec]), indent=1))
    subjects: dict[str, tuple[SubjectCoverage, list[RecordingCoverage]]] = {}
    for paths in recording_sets([Path(f) for f in files]):
        info = RecordingReader(paths).read_session()
        cov, recs = subjects.get(info.subject, (None, []))
        name = info.session or paths[0].stem
        if cov is not None and name in cov.sessions:
            name = f"{name}@{paths[0].name}"  # two recordings with one session name: keep both
        cov, rec = add_recording(cov, paths, session=name)
        subjects[info.subject] = (cov, [*recs, rec])
    doc = {"format": "bighand-coverage-dataset", "format_version": 1,
           "subjects": {s: build_manifest(cov, recs) for s, (cov, recs) in sorted(subjects.items())}}
    (out_dir / EXPORT_MANIFEST).write_text(json.dumps(doc, indent=1))
    return doc
