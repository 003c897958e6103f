"""The ``bighand-capture`` command: one argparse parser, one module per subcommand.

Each module in ``COMMAND_MODULES`` exposes ``register(subparsers)``, which adds its parser and sets
``func`` (called with the parsed namespace, returning an exit code). Exit codes follow DESIGN.md 8:
0 ok, 1 failure, 2 bad usage.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from bighand_capture import __version__
from bighand_capture.cli.errors import CliError

COMMAND_MODULES = (
    "bighand_capture.cli.run",
    "bighand_capture.cli.demo",
    "bighand_capture.cli.control",  # status, record, mark
    "bighand_capture.cli.devices",
    "bighand_capture.cli.replay",
    "bighand_capture.cli.inspect",
    "bighand_capture.cli.recover",
    "bighand_capture.cli.export",
    "bighand_capture.cli.protocol",  # protocol next
    "bighand_capture.cli.coverage",
    "bighand_capture.cli.calibrate",
    "bighand_capture.cli.hand",
    "bighand_capture.cli.trakstar",
)

DESCRIPTION = """\
Capture system for hand-pose datasets (the BigHand2.2M method): six trakSTAR 6D sensors on a hand,
a depth camera, every depth frame paired with the nearest tracker record (|gap| <= 0.7 ms), 21 joints
by inverse kinematics, recorded to MCAP files that open in Foxglove.

Start with `bighand-capture demo`: the whole service on a bundled recorded session, no hardware needed.
"""


def build_parser() -> argparse.ArgumentParser:
    """The full command-line parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="bighand-capture",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"bighand-capture {__version__}")
    parser.add_argument(
        "--log-level",
        default="INFO",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="log verbosity on stderr (default INFO)",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except CliError as exc:
        print(f"bighand-capture {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"bighand-capture {args.command}: interrupted", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
