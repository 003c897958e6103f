"""`bighand-capture inspect`: what is in a recording and whether it is whole."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bighand_capture.cli.errors import CliError, require_file

DESCRIPTION = """\
Summarise recordings: duration, channels and message counts, depth frames paired and rejected (by
reason), tracker-frame gap statistics, IK validity, and file integrity (complete, or truncated and
where). Several files (a rotated set) are summarised together. Exit code 1 when a file is not whole.
"""
EPILOG = """\
examples:
  bighand-capture inspect session.mcap
  bighand-capture inspect session.mcap session.0001.mcap --json
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "inspect",
        help="summarise a recording (counts, sync, gaps, IK, integrity)",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("files", type=Path, nargs="+", metavar="FILE.mcap")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bighand_capture.recording.inspection import format_report, inspect_recording
    from bighand_capture.recording.reader import RecordingError

    for f in args.files:
        require_file(f)
    try:
        report = inspect_recording(list(args.files))
    except RecordingError as exc:
        raise CliError(str(exc)) from exc
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0 if report["ok"] else 1
