"""``bighand-capture replay``: re-annotate a recording from its raw channels."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bighand_capture.cli.build import add_job_options
from bighand_capture.cli.errors import CliError, UsageError, refuse_overwrite, require_file
from bighand_capture.service.config import SYNC_MODES, ConfigError

DESCRIPTION = """\
Re-run the driver decode, the clock models, the synchroniser and the IK on the raw channels of a
recording (every transport read of each tracker unit with its arrival time, every depth frame with its
device timestamp) and write a new recording with fresh tracker samples and annotations. Use it to
re-annotate a session with a corrected hand model or calibration without a new capture.

By default the recording's own configuration, hand model and calibration (its attachments) are used;
nothing changed gives annotations bit for bit equal to the recorded ones. A recording made outside the
service (e.g. the bundled fixtures/demo/session.mcap) needs --config.

Many files at once (a batch): --out names a directory (not ending in .mcap). Each rotated set becomes
DIR/<subject>/<session>/<stem>/<stem>.mcap with a .complete marker (its SHA-256 and counts), over a process
pool (--jobs) or on Ray (--ray); a re-run redoes only the sets without a marker (docs/DATASET.md).
"""


def _batch(args: argparse.Namespace) -> int:
    """``replay FILES... --out DIR``: every rotated set re-annotated into DIR/<subject>/<session>/<stem>/."""
    from bighand_capture.cli.build import inputs_of, run_build
    from bighand_capture.dataset.unit import Reannotation

    if args.quaternion_convention or args.matrix_convention:
        raise UsageError("--quaternion-convention/--matrix-convention apply to one file: replay it alone "
                         "with --out FILE.mcap")
    locations, use_ray, address = inputs_of(args, args.session)
    doc = run_build("replay", locations, args.out, jobs=args.jobs, use_ray=use_ray, ray_address=address,
                    reannotation=Reannotation(hand=args.hand, calibration=args.calibration, config=args.config,
                                              sync_mode=args.sync_mode))
    if args.json:
        print(json.dumps(doc, indent=2))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from bighand_capture.recording.reader import RecordingError
    from bighand_capture.service.replay import ReplayError, replay_recording

    if len(args.session) > 1 or not args.out.endswith(".mcap") or args.ray is not None:
        if args.force:  # --force overwrites one output file; a batch never overwrites (it resumes)
            what = "is a directory" if Path(args.out).is_dir() else "names a directory (a batch)"
            raise UsageError(f"{args.out} {what}: name the output file to overwrite it; a batch into a "
                             "directory resumes where it stopped and takes no --force")
        if args.live_latency:
            raise UsageError("--live-latency recomputes the estimate of one file: replay it alone (-o FILE.mcap)")
        return _batch(args)
    src = require_file(Path(args.session[0]))
    out = Path(args.out)
    if out.resolve() == src.resolve():
        raise UsageError(f"--out {out} is the input file: write the re-annotation to a new file")
    refuse_overwrite(out, args.force)
    try:
        res = replay_recording(src, out, hand=Path(args.hand) if args.hand else None,
                               calibration=Path(args.calibration) if args.calibration else None,
                               sync_mode=args.sync_mode, config=Path(args.config) if args.config else None,
                               quaternion_convention=args.quaternion_convention,
                               matrix_convention=args.matrix_convention, live_latency=args.live_latency)
    except (ReplayError, ConfigError, RecordingError, ValueError, OSError) as exc:
        raise CliError(str(exc)) from None
    summary = {"output": str(res.output), "frames": res.frames, "annotated": res.annotated,
               "rejected": res.rejected, "tracker_reads": res.reads, "session_s": round(res.session_s, 3),
               "wall_s": round(res.wall_s, 3), "realtime_factor": round(res.realtime_factor, 2)}
    if args.live_latency:
        summary["live_latency"] = res.status["timing"]["live_latency"]
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        rej = ", ".join(f"{k} {v}" for k, v in res.rejected.items()) or "none"
        print(f"replayed {src} -> {res.output}: {res.frames} frames, {res.annotated} annotated, rejected: {rej}; "
              f"{res.session_s:.1f} s of session in {res.wall_s:.1f} s ({res.realtime_factor:.1f}x real time)")
        if args.live_latency:
            from bighand_capture.dashboard.view import live_latency_line

            print(live_latency_line(res.status["timing"], []).plain)
    if res.frames == 0 and res.reads == 0:  # an output without data is not a replay
        raise CliError(f"nothing to replay: {src} has no readable depth frame or tracker read")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("replay", help="re-annotate a recording from its raw channels",
                              formatter_class=argparse.RawDescriptionHelpFormatter, description=DESCRIPTION,
                              epilog="examples:\n  bighand-capture replay s01/day1/day1.mcap --out day1-v2.mcap --hand s01-fixed.toml\n"
                                     "  bighand-capture replay fixtures/demo/session.mcap --out /tmp/demo-annotated.mcap "
                                     "--config fixtures/demo/config.toml\n"
                                     "  bighand-capture replay rec/*/*/*.mcap --out rec-v2/ --hand s07-v2.toml --jobs 2")
    p.add_argument("session", nargs="+", metavar="SESSION.mcap",
                   help="the recording(s) (first file of a rotated set; paths or fsspec URLs in a batch)")
    p.add_argument("-o", "--out", required=True, metavar="OUT.mcap|DIR",
                   help="the re-annotated recording to write, or a directory for a batch")
    p.add_argument("--force", action="store_true", help="overwrite an existing OUT.mcap")
    p.add_argument("--hand", metavar="FILE", help="hand-shape file to use instead of the recorded one")
    p.add_argument("--calibration", metavar="FILE", help="calibration file to use instead of the recorded one")
    p.add_argument("--sync-mode", choices=SYNC_MODES, help="synchroniser mode instead of the recorded one")
    p.add_argument("--config", metavar="PATH", help="service config to take tracker/camera/sync settings from")
    p.add_argument("--quaternion-convention", choices=("hamilton", "conjugate"),
                   help="read the units' QUATERNION words this way instead of as the file says it was recorded "
                        "(files without the setting, made before 0.2, are read as hamilton; `devices --selftest` "
                        "tells what your unit sends)")
    p.add_argument("--matrix-convention", choices=("manual", "transposed"),
                   help="read the units' MATRIX words this way instead of as the file says it was recorded")
    p.add_argument("--live-latency", action="store_true",
                   help="decode the depth images too and recompute the live latency estimate (docs/OPERATIONS.md)")
    p.add_argument("--json", action="store_true", help="print the summary (a batch: the dataset manifest) as JSON")
    add_job_options(p)
    p.set_defaults(func=cmd_replay)
