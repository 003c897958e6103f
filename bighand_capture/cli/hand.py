"""`bighand-capture hand make|check`: make a subject's hand-shape file from measurements; check one."""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from bighand_capture.cli.errors import CliError, UsageError, refuse_overwrite, require_file
from bighand_capture.hand.ik import HandIK, IKFlags, describe_flags
from bighand_capture.hand.kinematics import forward_kinematics
from bighand_capture.hand.names import FINGERS, JOINT_NAMES, N_DOF
from bighand_capture.hand.shape import (
    HandMeasurements,
    HandShape,
    HandShapeError,
    measurements_template,
    shape_from_measurements,
)

DESCRIPTION = """\
Per-subject hand-shape files for the IK: wrist and MCP positions in the palm sensor's
(S6) frame, bone lengths, half finger thickness, where each nail sensor sits, and how it is mounted.

  hand make   from manual measurements (paper figure 3 (c)-(d)) to a hand-shape TOML
  hand check  validate a hand-shape file and run an IK self-test on it
"""

MAKE_EPILOG = """\
Steps:
  1. bighand-capture hand make --template > S01-measurements.toml
  2. measure the subject's hand with a ruler/caliper and fill the file in (all lengths mm)
  3. bighand-capture hand make --measurements S01-measurements.toml -o S01-hand.toml
  4. bighand-capture hand check S01-hand.toml
"""

CHECK_EPILOG = """\
Exit code 0: the file is valid and the IK reproduces a posed synthetic hand of this shape exactly.
Exit code 1: the first invalid field is named, e.g.
  S01-hand.toml: fingers.index.bone_lengths_mm[1]: 250 mm is not plausible (5..100 mm)
"""


def register(subparsers: Any) -> None:
    """Add `hand make` and `hand check`."""
    p = subparsers.add_parser("hand", help="make or check a subject's hand-shape file",
                              description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    sub = p.add_subparsers(dest="hand_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda args: _no_subcommand(p))

    mk = sub.add_parser("make", help="hand-shape file from manual measurements",
                        description="Make a hand-shape TOML from manual measurements (all lengths mm).",
                        epilog=MAKE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    mk.add_argument("--measurements", type=Path, metavar="FILE", help="measurements TOML (see --template)")
    mk.add_argument("--template", action="store_true", help="print a measurements template to fill in and exit")
    mk.add_argument("-o", "--output", type=Path, metavar="FILE", help="hand-shape TOML to write ('-' = stdout)")
    mk.add_argument("--subject", help="override the subject id of the measurements file")
    mk.add_argument("--force", action="store_true", help="overwrite an existing output file")
    mk.set_defaults(func=cmd_make)

    ck = sub.add_parser("check", help="validate a hand-shape file",
                        description="Validate a hand-shape TOML and run an IK round-trip self-test on it.",
                        epilog=CHECK_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ck.add_argument("file", type=Path, metavar="FILE", help="hand-shape TOML")
    ck.add_argument("--json", action="store_true", help="print the summary as JSON")
    ck.set_defaults(func=cmd_check)


def _no_subcommand(parser: argparse.ArgumentParser) -> int:
    parser.print_help(sys.stderr)
    return 2


def cmd_make(args: argparse.Namespace) -> int:
    """`hand make`."""
    if args.template:
        text = measurements_template()
        if args.output and str(args.output) != "-":
            _write(args.output, text, args.force)
            print(f"wrote measurements template {args.output}", file=sys.stderr)
        else:
            sys.stdout.write(text)
        return 0
    if args.measurements is None or args.output is None:
        raise UsageError("hand make needs --measurements FILE and -o FILE (or --template)")
    require_file(args.measurements, "--measurements")
    try:
        doc = tomllib.loads(args.measurements.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CliError(f"{args.measurements}: cannot read: {exc}") from None
    if args.subject:
        doc["subject"] = args.subject
    try:
        m = HandMeasurements.from_dict(doc, source=args.measurements)
        shape = shape_from_measurements(m, source=f"manual measurements ({args.measurements.name})")
    except HandShapeError as exc:  # the shape's plausibility checks know the field, not the file: name it
        raise CliError(str(exc) if exc.source is not None else f"{args.measurements}: {exc}") from None
    text = shape.to_toml()
    if str(args.output) == "-":
        sys.stdout.write(text)
    else:
        _write(args.output, text, args.force)
        print(f"wrote hand shape for subject {shape.subject!r} ({shape.handedness} hand) to {args.output}",
              file=sys.stderr)  # fmt: skip
    return 0


def _write(path: Path, text: str, force: bool) -> None:
    refuse_overwrite(path, force)
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise CliError(f"{path}: cannot write: {exc}") from None


def self_test(shape: HandShape) -> dict[str, Any]:
    """Pose the shape in a few known poses, run the IK, report the largest joint and dof errors.

    AMBIGUOUS (a slightly bent PIP's mirror solution is anatomically possible) is a property of the sensor
    set-up, not of the shape: counted apart (``ambiguous_pips``), not a failure; the joint error shows
    whether the IK chose the right solution.
    """
    rng = np.random.default_rng(0)
    n = 64
    dof = np.zeros((n, N_DOF))
    dof[:, 0:3] = [300.0, 0.0, 100.0]
    dof[:, 3:6] = rng.uniform(-40, 40, (n, 3))
    fa = np.stack([rng.uniform(-10, 10, (n, 5)), rng.uniform(0, 70, (n, 5)), rng.uniform(-10, 10, (n, 5)),
                   rng.uniform(10, 90, (n, 5)), rng.uniform(5, 60, (n, 5))], axis=-1)  # fmt: skip
    dof[:, 6:] = fa.reshape(n, 25)
    fk = forward_kinematics(shape, dof)
    res = HandIK(shape).solve_batch(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
    amb = int(IKFlags.AMBIGUOUS)
    flagged = sorted({t for f in res.joint_flags.ravel().tolist() if f & ~amb for t in describe_flags(f & ~amb)})
    return {
        "poses": n,
        "ambiguous_pips": int(np.count_nonzero(res.joint_flags & amb)),
        "max_joint_error_mm": float(np.nanmax(np.abs(res.joints_mm - fk.joints_mm))),
        "max_dof_error": float(np.nanmax(np.abs(res.dof - dof))),
        "flags": flagged,
    }


def cmd_check(args: argparse.Namespace) -> int:
    """`hand check FILE`."""
    require_file(Path(args.file))
    try:
        shape = HandShape.load(args.file)
    except HandShapeError as exc:
        raise CliError(str(exc)) from None
    st = self_test(shape)
    mcp = shape.mcp_mm
    summary: dict[str, Any] = {
        "file": str(args.file),
        "subject": shape.subject,
        "handedness": shape.handedness,
        "source": shape.source,
        "palm_width_mm": float(np.linalg.norm(mcp[1] - mcp[4])),
        "wrist_to_mcp_mm": {f: float(np.linalg.norm(mcp[i] - shape.wrist_mm)) for i, f in enumerate(FINGERS)},
        "bone_lengths_mm": {f: list(shape.fingers[i].bone_lengths_mm) for i, f in enumerate(FINGERS)},
        "finger_length_mm": {f: float(sum(shape.fingers[i].bone_lengths_mm)) for i, f in enumerate(FINGERS)},
        "self_test": st,
    }
    ok = st["max_joint_error_mm"] < 1e-6 and not st["flags"]
    summary["ok"] = ok
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{args.file}: subject {shape.subject!r}, {shape.handedness} hand, valid")
        print(f"  palm width (index-little MCP) {summary['palm_width_mm']:.1f} mm")
        for f in FINGERS:
            b = summary["bone_lengths_mm"][f]
            print(f"  {f:<7} wrist-MCP {summary['wrist_to_mcp_mm'][f]:6.1f} mm   bones "
                  f"{b[0]:5.1f} {b[1]:5.1f} {b[2]:5.1f} mm  (finger {summary['finger_length_mm'][f]:.1f} mm)")  # fmt: skip
        print(f"  IK self-test on {st['poses']} posed hands: max joint error {st['max_joint_error_mm']:.2e} mm, "
              f"max dof error {st['max_dof_error']:.2e}" + (f"; flags: {st['flags']}" if st["flags"] else ""))  # fmt: skip
        print(f"  joints: {', '.join(JOINT_NAMES)}")
    if not ok:
        raise CliError(f"{args.file}: IK self-test failed (max joint error {st['max_joint_error_mm']:.3g} mm, "
                       f"flags {st['flags']}): the shape is valid but inconsistent")  # fmt: skip
    return 0
