"""`bighand-capture inspect`: what is in a recording and whether it is whole."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bighand_capture.cli.errors import CliError, UsageError, require_file

DESCRIPTION = """\
Summarise recordings: duration, channels and message counts, depth frames paired and rejected (by
reason), tracker-frame gap statistics, IK validity, session markers, and file integrity (complete, or
truncated and where). Arguments are files or session directories (a directory stands for all its
.mcap files). The files of one rotated set are summarised together; unrelated recordings get one report
each (with --json: one object for one recording, else {"reports": [...], "ok": ...}). Exit code 1 when a
file is not whole.
"""
EPILOG = """\
examples:
  bighand-capture inspect session.mcap
  bighand-capture inspect session.mcap session.0001.mcap --json
  bighand-capture inspect /var/lib/bighand-capture/recordings/s07/schemed-1
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "inspect",
        help="summarise a recording (counts, sync, gaps, IK, integrity)",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("files", type=Path, nargs="+", metavar="FILE.mcap|DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bighand_capture.recording.inspection import format_report, inspect_recording, recording_sets
    from bighand_capture.recording.reader import RecordingError

    for f in args.files:
        if f.is_dir():
            if not any(f.glob("*.mcap")):
                raise UsageError(f"{f} is a directory without .mcap files: name a session directory or files")
        else:
            require_file(f)
    try:
        reports = [inspect_recording(files) for files in recording_sets(list(args.files))]
    except RecordingError as exc:
        raise CliError(str(exc)) from exc
    ok = all(r["ok"] for r in reports)
    if args.json:
        out: Any = reports[0] if len(reports) == 1 else {"reports": reports, "ok": ok}
        print(json.dumps(out, indent=2))
    else:
        print("\n\n".join(format_report(r) for r in reports))
    return 0 if ok else 1
