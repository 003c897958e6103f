"""``protocol next``: what the operator asks the subject to do next (the capture protocol, docs/PROTOCOL.md).

Asks the running service over its control socket (``protocol`` command): the recording subject's live
coverage, or with ``--subject`` that subject's saved coverage. Prints the prompt (one or two sentences an
operator reads out) and the counts; ``--json`` prints the whole answer for scripts.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from bighand_capture.cli.control import FIND_HELP, _add_target, _call
from bighand_capture.cli.errors import UsageError
from bighand_capture.service.sessions import CAPTURE_MODES


def format_next(r: dict[str, Any]) -> str:
    """The human-readable answer: the prompt, then one line of counts."""
    nxt = r.get("next") or {}
    counts = (f"{r.get('subject')}: pairs {r.get('pairs_done')}/{r.get('pairs_total')}, regions "
              f"{r.get('regions_filled')}/{r.get('regions_total')} (egocentric {r.get('egocentric_regions_filled')}), "
              f"angle bins {r.get('angle_bins_filled')}/{r.get('angle_bins_total')}, mode {r.get('mode')}")
    return f"{nxt.get('prompt', '-')}\n{counts}"


def _usage(args: argparse.Namespace) -> int:
    raise UsageError("protocol: say `protocol next`")


def cmd_next(args: argparse.Namespace) -> int:
    kw = {k: v for k, v in (("subject", args.subject), ("mode", args.mode)) if v is not None}
    r = _call(args, "protocol", **kw)
    print(json.dumps(r, indent=2) if args.json else format_next(r))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``protocol next``."""
    p = subparsers.add_parser(
        "protocol", help="the capture protocol: what to capture next (pairs, viewpoints, angles)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="The capture protocol of the paper (32 extremal poses, 496 transitions, 16 viewpoint\n"
                    "regions; random and egocentric subsets), run by the service: see docs/PROTOCOL.md.\n\n" + FIND_HELP,
    )
    sub = p.add_subparsers(dest="protocol_command", metavar="next")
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
