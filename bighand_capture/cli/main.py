"""The ``bighand-capture`` command: one argparse parser, one module per subcommand.

Each module in ``COMMAND_MODULES`` exposes ``register(subparsers)``, which adds its parser and sets
``func`` (called with the parsed namespace, returning an exit code). Exit codes, the same for every
command: 0 ok; 1 failure (the command ran and something refused or failed: a file's content, an
existing output without --force, the service, a device, a closed output pipe); 2 bad usage (a wrong
option or value, an input path that names no file, a name the service does not allow).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import time
from collections.abc import Sequence

from bighand_capture import __version__
from bighand_capture.cli.errors import CliError

#: when the command was started (CLOCK_MONOTONIC ns, and time.time()), i.e. when the operator pressed
#: Enter: `mark` stamps its marker with it. Set again by each main() call (tests call it in-process).
KEY_PRESS = {"monotonic_ns": time.monotonic_ns(), "wall_s": time.time()}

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
#: the module of each command: a command imports only its own module (``mark`` must not wait for the IK,
#: scipy and numba to load); the full parser (``--help``, a mistyped command) imports them all
COMMAND_MODULE = {
    "run": "bighand_capture.cli.run", "demo": "bighand_capture.cli.demo",
    "status": "bighand_capture.cli.control", "record": "bighand_capture.cli.control",
    "mark": "bighand_capture.cli.control", "devices": "bighand_capture.cli.devices",
    "replay": "bighand_capture.cli.replay", "inspect": "bighand_capture.cli.inspect",
    "recover": "bighand_capture.cli.recover", "export": "bighand_capture.cli.export",
    "calibrate": "bighand_capture.cli.calibrate", "hand": "bighand_capture.cli.hand",
    "trakstar": "bighand_capture.cli.trakstar",
    "protocol": "bighand_capture.cli.protocol", "coverage": "bighand_capture.cli.coverage",
}

DESCRIPTION = """\
Capture system for hand-pose datasets (the BigHand2.2M method): six trakSTAR 6D sensors on a hand,
a depth camera, every depth frame paired with the nearest tracker record (|gap| <= 0.7 ms), 21 joints
by inverse kinematics, recorded to MCAP files that open in Foxglove.

Start with `bighand-capture demo`: the whole service on a bundled recorded session, no hardware needed.
"""


def _command_of(argv: Sequence[str]) -> str | None:
    """The command word of ``argv`` (skipping the global options), or None."""
    it = iter(argv)
    for arg in it:
        if arg == "--log-level":
            next(it, None)
        elif not arg.startswith("-"):
            return arg
    return None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command-line parser: every subcommand, or only ``command``'s module when it names one."""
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
    modules = [COMMAND_MODULE[command]] if command in COMMAND_MODULE else COMMAND_MODULES
    for module_name in modules:
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    KEY_PRESS.update(monotonic_ns=time.monotonic_ns(), wall_s=time.time())
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command_of(argv))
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
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # here, not at exit: a reader that went away is handled below
        return code
    except CliError as exc:
        print(f"bighand-capture {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"bighand-capture {args.command}: interrupted", file=sys.stderr)
        return 1
    except BrokenPipeError:
        # `inspect FILE | head`: the reader has what it wanted. As the Python docs advise, point stdout
        # at /dev/null so the interpreter's flush at exit does not fail again, and end quietly.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 1
    except OSError as exc:  # a file or device the command could not use: a message, not a traceback
        where = f" ({exc.filename})" if exc.filename and str(exc.filename) not in str(exc) else ""
        print(f"bighand-capture {args.command}: error: {exc}{where}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
