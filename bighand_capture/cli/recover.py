"""`bighand-capture recover`: rebuild a valid, indexed MCAP file from a truncated one."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bighand_capture.cli.errors import CliError, UsageError, refuse_overwrite, require_file

DESCRIPTION = """\
Rebuild a valid, indexed MCAP file from one that was cut short (power loss, kill -9, disk full):
every whole record is copied into OUT.mcap, which gets a summary and indexes; the report says
what could not be read (the open chunk at the moment of the crash: at most ~45 ms: the open 40 ms chunk and the 5 ms queue drain; 0-33 ms measured over 9 kills).
"""
EPILOG = """\
examples:
  bighand-capture recover session.mcap -o session.recovered.mcap
  bighand-capture recover session.mcap -o fixed.mcap --json
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "recover",
        help="rebuild a valid indexed MCAP from a truncated one",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("input", type=Path, metavar="IN.mcap")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.mcap")
    p.add_argument(
        "--compression",
        choices=["lz4", "zstd", "none"],
        default="lz4",
        help="chunk compression of OUT",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing OUT.mcap")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bighand_capture.recording.reader import RecordingError
    from bighand_capture.recording.recover import recover_file

    require_file(args.input, "input")
    if args.output.resolve() == args.input.resolve():
        raise UsageError("the output must be a new file, not the input")
    refuse_overwrite(args.output, args.force)
    try:
        report = recover_file(args.input, args.output, compression=args.compression)
    except RecordingError as exc:
        raise CliError(str(exc)) from exc
    d = report.to_dict()
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print(report.source.describe())
        print(
            f"wrote {args.output}: {d['messages_recovered']} messages, {d['metadata_recovered']} metadata, "
            f"{d['attachments_recovered']} attachments"
        )
        for topic, n in d["messages_recovered_per_topic"].items():
            print(f"  {topic:<28} {n:>9}")
    if d["messages_recovered"] == 0:  # an empty output is not a recovery
        print(f"bighand-capture recover: no message could be recovered from {args.input}", file=sys.stderr)
        return 1
    return 0
