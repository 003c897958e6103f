"""``protocol next``: what the operator asks the subject to do next (the capture protocol, docs/PROTOCOL.md).

Asks the running service over its control socket (``protocol`` command): the recording subject's live
coverage, or with ``--subject`` that subject's saved coverage. Prints the prompt (one or two sentences an
operator reads out) and the counts; ``--json`` prints the whole answer for scripts.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bighand_capture.cli.control import FIND_HELP, _add_target, _call
from bighand_capture.cli.errors import CliError, UsageError
from bighand_capture.service.sessions import CAPTURE_MODES


def format_next(r: dict[str, Any]) -> str:
    """The human-readable answer: the prompt, then one line of counts."""
    nxt = r.get("next") or {}
    counts = (f"{r.get('subject')}: pairs {r.get('pairs_done')}/{r.get('pairs_total')}, regions "
              f"{r.get('regions_filled')}/{r.get('regions_total')} (egocentric {r.get('egocentric_regions_filled')}), "
              f"angle bins {r.get('angle_bins_filled')}/{r.get('angle_bins_total')}, mode {r.get('mode')}")
    return f"{nxt.get('prompt', '-')}\n{counts}"


def _usage(args: argparse.Namespace) -> int:
    raise UsageError("protocol: say `protocol next` or `protocol range FILE --recordings DIR`")


def cmd_next(args: argparse.Namespace) -> int:
    kw = {k: v for k, v in (("subject", args.subject), ("mode", args.mode)) if v is not None}
    r = _call(args, "protocol", **kw)
    print(json.dumps(r, indent=2) if args.json else format_next(r))
    return 0


def cmd_range(args: argparse.Namespace) -> int:
    """Set a subject's finger ranges from a range-of-motion recording (stored in its coverage file)."""
    import numpy as np

    from bighand_capture.protocol.coverage import coverage_path, load_or_new
    from bighand_capture.protocol.poses import FingerRanges
    from bighand_capture.recording.reader import RecordingError, RecordingReader
    from bighand_capture.recording.schemas import TOPIC_ANNOTATION, annotation_from_proto

    for f in args.files:
        if not f.is_file():
            raise UsageError(f"{f} does not exist")
    try:
        reader = RecordingReader(list(args.files), rotated=False)
        subject = args.subject or reader.read_session().subject
        angles = [a.angles_deg for a in (annotation_from_proto(m) for _, _, m, _ in reader.iter_messages([TOPIC_ANNOTATION]))
                  if a.angles_deg is not None]
        ranges = FingerRanges.from_range_of_motion(np.asarray(angles).reshape(-1, 31),
                                                   source=f"range of motion: {', '.join(str(f) for f in args.files)}")
        cov = load_or_new(args.recordings, subject)
    except (RecordingError, ValueError) as exc:
        raise CliError(str(exc)) from None
    cov.ranges = ranges
    path = coverage_path(args.recordings, subject)
    cov.save(path)
    print(f"{subject}: finger curl ranges (deg, extended..bent) from {len(angles)} frames, saved in {path}:")
    for name, e, b in zip(("thumb", "index", "middle", "ring", "little"), ranges.extended, ranges.bent, strict=True):
        print(f"  {name:7s} {e:6.1f} .. {b:6.1f}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``protocol next``."""
    p = subparsers.add_parser(
        "protocol", help="the capture protocol: what to capture next (pairs, viewpoints, angles)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="The capture protocol of the paper (32 extremal poses, 496 transitions, 16 viewpoint\n"
                    "regions; random and egocentric subsets), run by the service: see docs/PROTOCOL.md.\n\n" + FIND_HELP,
    )
    sub = p.add_subparsers(dest="protocol_command", metavar="next|range")
    p.set_defaults(func=_usage)
    n = sub.add_parser("next", help="the next pair / region / angle by largest deficit, as a prompt",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="The next target by largest deficit: while recording, for the recording's\n"
                                   "subject and mode (from the pose the hand holds now); otherwise for --subject's\n"
                                   "saved coverage.\n\n" + FIND_HELP,
                       epilog="examples:\n  bighand-capture protocol next\n"
                              "  bighand-capture protocol next --subject s01 --mode random\n"
                              "  bighand-capture protocol next --json | jq .next.pair")
    _add_target(n)
    n.add_argument("--subject", help="a subject's saved coverage (default: the recording subject)")
    n.add_argument("--mode", choices=CAPTURE_MODES, help="targets of this mode (default: the recording's, else schemed)")
    n.add_argument("--json", action="store_true", help="print the whole answer as JSON")
    n.set_defaults(func=cmd_next)

    rg = sub.add_parser("range", help="set a subject's finger ranges from a range-of-motion recording",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        description="Until a range-of-motion capture sets them, a finger counts as bent or extended\n"
                                    "against anatomical defaults. Record the subject holding the open hand and the\n"
                                    "fist a few times (any mode), then run this on the file: each finger's curl\n"
                                    "extremes (10th / 90th percentiles) go into the subject's coverage file\n"
                                    "(DIR/coverage/<subject>.json), used from the next record start.",
                        epilog="example:\n  bighand-capture protocol range recordings/s01/rom/*.mcap --recordings recordings")
    rg.add_argument("files", type=Path, nargs="+", metavar="FILE.mcap")
    rg.add_argument("--recordings", type=Path, required=True, metavar="DIR",
                    help="the service's recording.directory (the coverage files live in DIR/coverage)")
    rg.add_argument("--subject", help="the subject (default: the recording's)")
    rg.set_defaults(func=cmd_range)
