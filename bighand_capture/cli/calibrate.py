"""`bighand-capture calibrate`: tracker -> camera extrinsics by PnP from 3D-2D correspondences."""

from __future__ import annotations

import argparse
import json
import re
import shlex
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

import numpy as np
from scipy.spatial.transform import Rotation

from bighand_capture.calibration.correspondences import (
    CorrespondenceCollector,
    CorrespondenceError,
    read_correspondences,
    write_correspondences,
)
from bighand_capture.calibration.file import Calibration, Provenance, sha256_file
from bighand_capture.calibration.intrinsics import PRESETS, Intrinsics, IntrinsicsError, load_intrinsics
from bighand_capture.calibration.pnp import MIN_POINTS_ABSOLUTE, CalibrationError, solve_pnp
from bighand_capture.cli.errors import CliError, UsageError, refuse_overwrite, require_file

if TYPE_CHECKING:
    from bighand_capture.calibration.from_recording import RecordingCollection

DESCRIPTION = """\
Calibrate the tracker (trakSTAR transmitter frame) against the depth camera (paper section 3.2):
from sensor positions in the tracker frame and the pixels where the sensor appears in the depth image,
solve the camera pose by PnP (RANSAC + SQPnP + Levenberg-Marquardt), report the reprojection RMS and
per-point residuals, reject outliers, and write a calibration file with its provenance.

Correspondences come from a CSV file (--correspondences) or are collected from a recording
(--from-recording FILE.mcap --sensor S2): one sensor (the probe) moved through the camera's view as the
nearest object; each depth frame is paired with the probe's recorded tracker position by the live
synchroniser's rule (nearest record within 0.7 ms), the probe is found as the nearest blob in the depth
image, and every frame not used is counted with its reason (written to the calibration's provenance).
With --from-recording the camera-tracker latency is estimated first (as `calibrate latency` does: wave
the probe for ~20 s), each frame is paired at its capture time minus it, and the file gets the latency
in its [timing] table; --no-latency pairs at the recorded times and writes no [timing].

Correspondences CSV (header required, '#' comments allowed):
  x_mm,y_mm,z_mm,u_px,v_px[,label]
Intrinsics: a TOML/JSON file (fx, fy, cx, cy, distortion, width, height) or a preset name:
  sr300 (BigHand2.2M's SR300 640x480), d435 (a D435 640x480); presets are approximate: prefer the
  camera's own values.
"""

EPILOG = """\
Example:
  bighand-capture calibrate --correspondences fixtures/calibration/correspondences.csv \\
      --intrinsics fixtures/calibration/sr300-intrinsics.toml -o calibration.toml \\
      --tracker "trakSTAR 2 units, mid-range transmitter" --camera "SR300"

From a recording:
  bighand-capture calibrate --from-recording sessions/s01/calib.mcap --sensor S2 \\
      --intrinsics sr300 -o calibration.toml --save-correspondences calib-points.csv

Collecting correspondences: move one sensor (the probe) through the working volume as the nearest
object to the camera; the recording code pairs each synchronised frame's sensor position with the
nearest blob in the depth image (bighand_capture.calibration.CorrespondenceCollector). Aim for 30+
points spread over the whole volume and several depths.

Latency only (keeps the extrinsics of --calibration): bighand-capture calibrate latency --help

Exit codes: 0 written; 1 refused (too few/degenerate points, too many outliers, RMS above --max-rms-px,
unreadable input, a recording without that sensor, without depth, or with too few usable frames, a
latency the recording cannot tell); 2 bad usage (missing or out-of-range options, e.g. --threshold-px <= 0).
"""


def register(subparsers: Any) -> None:
    """Add `calibrate`."""
    p = subparsers.add_parser("calibrate", help="tracker->camera calibration by PnP",
                              description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    src = p.add_mutually_exclusive_group()  # one of them is required unless `calibrate latency` (checked)
    src.add_argument("--correspondences", type=Path, metavar="CSV",
                     help="3D sensor positions (tracker frame, mm) and image points (px)")  # fmt: skip
    src.add_argument("--from-recording", type=Path, metavar="FILE.mcap",
                     help="collect the correspondences from a recording (its rotated set is read too)")  # fmt: skip
    p.add_argument("--sensor", metavar="S1..S6|UNIT:PORT",
                   help="with --from-recording: the probe sensor (name from the recording's config, or "
                        "0-based unit:port)")  # fmt: skip
    p.add_argument("--save-correspondences", type=Path, metavar="CSV",
                   help="with --from-recording: also write the collected correspondences as CSV")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--intrinsics", metavar="FILE|PRESET",
                   help=f"(required) depth camera intrinsics file, or a preset: {', '.join(PRESETS)}")  # fmt: skip
    p.add_argument("-o", "--output", type=Path, metavar="FILE", help="(required) calibration TOML to write")
    p.add_argument("--no-latency", action="store_true",
                   help="with --from-recording: do not estimate the camera latency first (pair frames at their "
                        "recorded times; the file gets no [timing])")  # fmt: skip
    p.add_argument("--bootstrap", type=int, default=200, metavar="N",
                   help="with --from-recording: bootstrap draws for the latency's 95%% interval (default 200)")  # fmt: skip
    p.add_argument("--threshold-px", type=float, default=5.0,
                   help="reprojection error above which a point is an outlier (default 5 px)")  # fmt: skip
    p.add_argument("--max-rms-px", type=float, default=3.0,
                   help="refuse the calibration when the inlier RMS exceeds this (default 3 px)")  # fmt: skip
    p.add_argument("--min-points", type=int, default=6, help="fewest correspondences accepted (default 6)")
    p.add_argument("--tracker", default="", help="which tracker (provenance), e.g. serial numbers")
    p.add_argument("--camera", default="", help="which camera (provenance), e.g. model and serial")
    p.add_argument("--notes", default="", help="free text for the provenance")
    p.add_argument("--seed", type=int, default=0, help="RANSAC seed (default 0: repeatable)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.add_argument("--json", action="store_true", help="print the result summary as JSON")
    p.set_defaults(func=cmd_calibrate)
    sub = p.add_subparsers(dest="calibrate_action", metavar="latency")
    from bighand_capture.cli.calibrate_latency import register_latency

    register_latency(sub)


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Run the calibration and write the file."""
    _check_usage(args)
    refuse_overwrite(args.output, args.force)
    if args.save_correspondences is not None:
        refuse_overwrite(args.save_correspondences, args.force)
    try:
        intr = load_intrinsics(args.intrinsics)
    except IntrinsicsError as exc:
        raise CliError(str(exc)) from None
    collected: RecordingCollection | None = None
    timing = None
    if args.from_recording is not None:
        from bighand_capture.cli.calibrate_latency import estimate_from_recording, timing_calibration

        require_file(args.from_recording, "--from-recording")

        shift_ns = 0.0
        if not args.no_latency:
            waving, lat = estimate_from_recording(args.from_recording, args.sensor, intr, seed=args.seed,
                                                  n_bootstrap=args.bootstrap, progress=not args.no_progress)  # fmt: skip
            shift_ns = lat.offset_ns
            timing = timing_calibration(waving, lat, args.from_recording)
        collected = _collect(args, intr, shift_ns)
        corr = collected.correspondences
    else:
        require_file(args.correspondences, "--correspondences")
        try:
            corr = read_correspondences(args.correspondences)
        except CorrespondenceError as exc:
            raise CliError(str(exc)) from None
    try:
        res = solve_pnp(corr.object_points_mm, corr.image_points_px, intr, inlier_threshold_px=args.threshold_px,
                        min_points=args.min_points, seed=args.seed)  # fmt: skip
    except CalibrationError as exc:
        raise CliError(f"calibration refused: {exc}") from None
    summary = _summary(res, corr.labels, intr.name or str(args.intrinsics))
    if collected is not None:
        summary["recording"] = _collection_summary(collected)
    if timing is not None:
        summary["latency"] = {"camera_latency_us": round(timing.camera_latency_us, 1), "offset_us": round(timing.offset_us, 1),
                              "ci95_us": [round(x, 1) for x in timing.ci95_us],
                              "recorded_camera_latency_us": timing.recorded_camera_latency_us,
                              "residual_before_px": round(timing.residual_before_px, 3),
                              "residual_after_px": round(timing.residual_after_px, 3)}  # fmt: skip
    if res.rms_px > args.max_rms_px:
        _print(summary, args.json)
        raise CliError(f"calibration refused: inlier RMS {res.rms_px:.2f} px exceeds --max-rms-px "
                       f"{args.max_rms_px:g} (check the point pairing and the intrinsics)")  # fmt: skip
    if collected is None:
        prov = Provenance(
            tracker=args.tracker,
            camera=args.camera or intr.name,
            correspondences=str(args.correspondences),
            correspondences_sha256=sha256_file(args.correspondences),
            command=_command_line(args),
            notes=args.notes,
        )
    else:
        from bighand_capture.calibration.from_recording import sha256_files

        saved = args.save_correspondences
        prov = Provenance(
            tracker=args.tracker,
            camera=args.camera or intr.name,
            correspondences=str(saved) if saved is not None else "",
            correspondences_sha256=sha256_file(saved) if saved is not None else "",
            command=_command_line(args),
            notes=args.notes,
            recording=str(args.from_recording),
            recording_sha256=sha256_files(collected.paths),
            sensor=collected.sensor.describe(),
            frames_total=str(collected.frames_total),
            frames_used=str(collected.frames_used),
            frames_rejected=collected.rejected_text(),
        )
    cal = replace(Calibration.from_pnp(res, intr, prov), timing=timing)
    try:
        cal.save(args.output)
    except OSError as exc:
        raise CliError(f"{args.output}: cannot write: {exc}") from None
    summary["output"] = str(args.output)
    _print(summary, args.json)
    return 0


def _collect(args: argparse.Namespace, intr: Intrinsics, frame_shift_ns: float = 0.0) -> RecordingCollection:
    """Collect the correspondences from the recording (progress on stderr); refuse too few usable frames."""
    from bighand_capture.calibration.from_recording import collect_from_recording

    collector = CorrespondenceCollector(reject_border_blobs=True)
    with reading_recording(args.from_recording, not args.no_progress) as progress:
        collected = collect_from_recording(args.from_recording, args.sensor, collector=collector,
                                           image_size=(intr.width, intr.height), progress=progress.update,
                                           frame_shift_ns=frame_shift_ns)  # fmt: skip
    for problem in collected.integrity_problems:
        print(f"warning: {problem}", file=sys.stderr)
    mismatch = _intrinsics_mismatch(collected, intr)
    if mismatch:
        print(f"warning: {mismatch}", file=sys.stderr)
    if args.save_correspondences is not None:
        try:
            write_correspondences(args.save_correspondences, collected.correspondences)
        except OSError as exc:
            raise CliError(f"{args.save_correspondences}: cannot write: {exc}") from None
    if collected.frames_used < args.min_points:
        raise CliError(
            f"{args.from_recording}: too few usable frames for {collected.sensor.describe()}: "
            f"{collected.frames_used} of {collected.frames_total} depth frames gave a correspondence "
            f"(need --min-points {args.min_points}); rejected: {collected.rejected_text()}. Check that the "
            "probe is the nearest object to the camera, fully inside the image, and moving.")
    return collected


def _intrinsics_mismatch(c: RecordingCollection, intr: Intrinsics) -> str:
    """Words when the recording's own /camera/calibration disagrees with the intrinsics given ('' if not).

    Not an error: the recorded values may be the ones being replaced; but a mix-up of cameras or
    resolutions is the commonest cause of a bad calibration, so it is said.
    """
    if c.recorded_intrinsics is None:
        return ""
    given = (intr.fx, intr.fy, intr.cx, intr.cy)
    off = [abs(a - b) / max(abs(b), 1.0) for a, b in zip(c.recorded_intrinsics, given, strict=True)]
    if max(off) <= 0.01 and c.recorded_size == (intr.width, intr.height):
        return ""
    rw, rh = c.recorded_size or (0, 0)
    fx, fy, cx, cy = c.recorded_intrinsics
    return (f"the recording's /camera/calibration ({rw}x{rh}, fx {fx:.1f} fy {fy:.1f} cx {cx:.1f} cy {cy:.1f}) "
            f"differs from --intrinsics ({intr.width}x{intr.height}, fx {intr.fx:.1f} fy {intr.fy:.1f} "
            f"cx {intr.cx:.1f} cy {intr.cy:.1f}) by up to {100 * max(off):.1f} %")  # fmt: skip


def _collection_summary(c: RecordingCollection) -> dict[str, Any]:
    return {"paths": [str(p) for p in c.paths], "sensor": c.sensor.describe(), "frames_total": c.frames_total,
            "frames_used": c.frames_used, "probe_records": c.probe_records, "rejected": dict(c.rejected.most_common())}  # fmt: skip


@contextmanager
def reading_recording(path: Path, progress: bool) -> Iterator[_Progress]:
    """A progress bar while a recording is read; its reading errors become CliError (exit 1) naming it."""
    from bighand_capture.calibration.from_recording import RecordingCollectionError
    from bighand_capture.recording.reader import RecordingError

    if not path.is_file():
        raise CliError(f"{path}: recording not found")
    try:
        with _Progress(enabled=progress) as bar:
            yield bar
    except RecordingCollectionError as exc:
        raise CliError(str(exc)) from None
    except (RecordingError, OSError) as exc:
        raise CliError(f"{path}: cannot read the recording: {exc}") from None


class _Progress:
    """A rich progress bar on stderr for the two passes over a recording (nothing when not a terminal)."""

    def __init__(self, enabled: bool) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        console = Console(stderr=True)
        self._progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                  TimeElapsedColumn(), console=console, transient=True,
                                  disable=not (enabled and console.is_terminal))  # fmt: skip
        self._tasks: dict[str, Any] = {}

    def __enter__(self) -> Self:
        self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._progress.stop()

    def update(self, phase: str, done: int, total: int | None) -> None:
        if phase not in self._tasks:
            label = "scanning tracker samples and frames" if phase == "scan" else "finding the probe in the images"
            self._tasks[phase] = self._progress.add_task(label, total=total)
        self._progress.update(self._tasks[phase], completed=done, total=total)


def _check_usage(args: argparse.Namespace) -> None:
    """Out-of-range options are bad usage (exit 2), not a calibration that silently skips a check."""
    if args.correspondences is None and args.from_recording is None:
        raise UsageError("one of --correspondences CSV or --from-recording FILE.mcap is required "
                         "(or `calibrate latency RECORDING.mcap`)")  # fmt: skip
    if not args.intrinsics or args.output is None:
        raise UsageError("--intrinsics and -o/--output are required")
    if args.no_latency and args.from_recording is None:
        raise UsageError("--no-latency goes with --from-recording")
    if args.bootstrap < 20:
        raise UsageError(f"--bootstrap {args.bootstrap}: at least 20 draws")
    if args.from_recording is not None and not args.sensor:
        raise UsageError("--from-recording needs --sensor (the probe: S1..S6 or UNIT:PORT)")
    if args.sensor and not re.fullmatch(r"[Ss][1-6]|\d+:[0-3]", args.sensor.strip()):
        raise UsageError(f"--sensor {args.sensor!r}: expected S1..S6 or UNIT:PORT (0-based unit, port 0..3)")
    if args.from_recording is None and (args.sensor or args.save_correspondences):
        raise UsageError("--sensor and --save-correspondences go with --from-recording")
    if not (np.isfinite(args.threshold_px) and args.threshold_px > 0):
        raise UsageError(f"--threshold-px {args.threshold_px:g}: must be a positive number of px")
    if not (np.isfinite(args.max_rms_px) and args.max_rms_px > 0):
        raise UsageError(f"--max-rms-px {args.max_rms_px:g}: must be a positive number of px")
    if args.min_points < MIN_POINTS_ABSOLUTE:
        raise UsageError(f"--min-points {args.min_points}: must be >= {MIN_POINTS_ABSOLUTE} (PnP needs at least 4 points)")


def _command_line(args: argparse.Namespace) -> str:
    """The effective command (from the parsed arguments, so it is right however main() was called)."""
    source = (["--from-recording", str(args.from_recording), "--sensor", str(args.sensor)]
              if args.from_recording is not None else ["--correspondences", str(args.correspondences)])  # fmt: skip
    if args.from_recording is not None and args.save_correspondences is not None:
        source += ["--save-correspondences", str(args.save_correspondences)]
    if args.from_recording is not None:
        source += ["--no-latency"] if args.no_latency else ["--bootstrap", str(args.bootstrap)]
    parts = ["bighand-capture", "calibrate", *source, "--intrinsics", str(args.intrinsics), "-o", str(args.output), "--threshold-px", f"{args.threshold_px:g}",
             "--max-rms-px", f"{args.max_rms_px:g}", "--min-points", str(args.min_points), "--seed", str(args.seed)]  # fmt: skip
    return " ".join(shlex.quote(p) for p in parts)


def _summary(res: Any, labels: tuple[str, ...], intrinsics_name: str) -> dict[str, Any]:
    order = np.argsort(-np.where(np.isfinite(res.residuals_px), res.residuals_px, 1e9))
    worst = [{"index": int(i), "label": labels[i] if i < len(labels) else "", "residual_px": _finite_or_none(res.residuals_px[i]),
              "inlier": bool(res.inliers[i])} for i in order[:5]]  # fmt: skip
    return {
        "n_points": res.n_points,
        "n_inliers": res.n_inliers,
        "rms_px": res.rms_px,
        "median_residual_px": float(np.median(res.residuals_px[res.inliers])),
        "translation_mm": [float(x) for x in res.translation_mm],
        "rotation_rotvec_deg": [float(x) for x in Rotation.from_matrix(res.rotation).as_rotvec(degrees=True)],
        "intrinsics": intrinsics_name,
        "method": res.method,
        "warnings": list(res.warnings),
        "worst": worst,
    }


def _finite_or_none(value: float) -> float | None:
    """A residual for the JSON summary: inf (point behind the camera) becomes null, which JSON allows."""
    v = float(value)
    return v if np.isfinite(v) else None


def _print(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, indent=2, allow_nan=False))
        return
    print(f"PnP on {summary['n_points']} correspondences: {summary['n_inliers']} inliers, reprojection RMS "
          f"{summary['rms_px']:.3f} px (median {summary['median_residual_px']:.3f} px)")  # fmt: skip
    t = summary["translation_mm"]
    r = summary["rotation_rotvec_deg"]
    print(f"  tracker->camera translation [{t[0]:.1f}, {t[1]:.1f}, {t[2]:.1f}] mm, rotation vector "
          f"[{r[0]:.2f}, {r[1]:.2f}, {r[2]:.2f}] deg")  # fmt: skip
    print("  largest residuals: " + ", ".join(
        f"#{w['index']}{' ' + w['label'] if w['label'] else ''} "
        f"{'behind the camera' if w['residual_px'] is None else format(w['residual_px'], '.2f') + ' px'}"
        f"{'' if w['inlier'] else ' (outlier)'}" for w in summary["worst"]))  # fmt: skip
    for w in summary["warnings"]:
        print(f"  warning: {w}")
    if "output" in summary:
        print(f"wrote {summary['output']}")
