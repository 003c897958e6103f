"""`bighand-capture calibrate latency`: the camera-tracker latency from a waving recording.

Also the latency step of ``calibrate --from-recording`` (``estimate_from_recording``): the same estimate
runs first there, and the frames are paired at their capture time minus the measured offset.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bighand_capture.calibration.file import Calibration, CalibrationFileError, TimingCalibration
from bighand_capture.calibration.intrinsics import PRESETS, Intrinsics, IntrinsicsError, load_intrinsics
from bighand_capture.cli.errors import CliError, UsageError

if TYPE_CHECKING:
    from bighand_capture.calibration.from_recording import WavingRecording
    from bighand_capture.calibration.latency import LatencyResult

DESCRIPTION = """\
Measure the constant latency between the depth camera's frame times and the tracker's record times
from ~20 s of one sensor (or a small sphere fixed to it) waved through the depth view as the nearest
object (docs/OPERATIONS.md, "Latency calibration").

Stage A needs no extrinsics: the speed of the depth blob's 3-D centroid against the speed of the sensor,
cross-correlated over lags of +-100 ms, the peak refined below the grid step. Stage B refines the offset
jointly with the tracker->camera pose (robust reprojection fit). The 95% interval comes from a bootstrap
over 1-s segments. Refuses when the data cannot tell: too little motion, the blob lost in most frames,
two correlation peaks, an interval wider than 4 ms, a fit that does not explain the data.

The offset is relative to the recording's own frame times; the camera latency written is that plus the
camera latency the recording was mapped with (its config's camera.latency_us, else its calibration's
[timing]), against the tracker latency it was recorded with.
"""

EPILOG = """\
Examples:
  bighand-capture calibrate latency sessions/cal/waving.mcap --sensor S2 --calibration calibration.toml \\
      -o calibration-latency.toml
  bighand-capture calibrate latency waving.mcap --sensor S2 --intrinsics sr300 --json     # report only

Exit codes: 0 measured (and written with -o); 1 refused (the data cannot tell, or unreadable input);
2 bad usage.
"""


def register_latency(sub: Any) -> None:
    """Add `calibrate latency`."""
    p = sub.add_parser("latency", help="camera-tracker latency from a waving recording", description=DESCRIPTION,
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("recording", type=Path, metavar="RECORDING.mcap", help="the waving recording (first file of a set)")
    p.add_argument("--sensor", required=True, metavar="S1..S6|UNIT:PORT", help="the waved sensor")
    p.add_argument("--calibration", type=Path, metavar="FILE",
                   help="the calibration to add the latency to (its intrinsics are used unless --intrinsics)")  # fmt: skip
    p.add_argument("--intrinsics", metavar="FILE|PRESET", help=f"intrinsics file or preset ({', '.join(PRESETS)})")
    p.add_argument("-o", "--output", type=Path, metavar="FILE",
                   help="write --calibration with its [timing] table replaced by this measurement")  # fmt: skip
    p.add_argument("--bootstrap", type=int, default=200, metavar="N", help="bootstrap draws (default 200)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap and RANSAC seed (default 0: repeatable)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_latency)


def estimate_from_recording(path: Path, sensor: str, intr: Intrinsics, *, seed: int = 0, n_bootstrap: int = 200,
                            progress: bool = True) -> tuple[WavingRecording, LatencyResult]:  # fmt: skip
    """Read the recording's probe and blobs and estimate the latency; CliError when it is refused."""
    from bighand_capture.calibration.from_recording import read_waving_data
    from bighand_capture.calibration.latency import LatencyRefused, estimate_latency
    from bighand_capture.cli.calibrate import reading_recording

    with reading_recording(path, progress) as bar:
        waving = read_waving_data(path, sensor, image_size=(intr.width, intr.height), progress=bar.update)
    for problem in waving.integrity_problems:
        print(f"warning: {problem}", file=sys.stderr)
    try:
        result = estimate_latency(waving.data, intr, seed=seed, n_bootstrap=n_bootstrap)
    except LatencyRefused as exc:
        raise CliError(f"latency calibration refused for {waving.sensor.describe()} in {path}: {exc} "
                       f"(frames without a usable blob: {waving.rejected_text()}; `calibrate --from-recording "
                       "--no-latency` pairs at the recorded times instead)") from None  # fmt: skip
    return waving, result


def timing_calibration(waving: WavingRecording, result: LatencyResult, recording: Path) -> TimingCalibration:
    """The calibration file's [timing] table for a measurement (camera latency = recorded + offset)."""
    from bighand_capture.calibration.from_recording import sha256_files

    a = result.stage_a
    return TimingCalibration(
        camera_latency_us=waving.recorded_camera_latency_us + result.offset_us,
        tracker_latency_us=waving.recorded_tracker_latency_us,
        ci95_us=(waving.recorded_camera_latency_us + result.ci95_ns[0] / 1000.0,
                 waving.recorded_camera_latency_us + result.ci95_ns[1] / 1000.0),
        offset_us=result.offset_us, recorded_camera_latency_us=waving.recorded_camera_latency_us,
        peak_r=a.peak_r, peak_sharpness_per_ms2=a.sharpness_per_ms2, residual_before_px=result.residual_before_px,
        residual_after_px=result.residual_after_px,
        method=(f"speed-norm cross-correlation + joint pose/offset fit (soft-L1), {result.n_bootstrap}-draw bootstrap "
                f"over {result.n_segments} segments; frames mapped with {waving.recorded_latency_source}"),
        recording=str(recording), recording_sha256=sha256_files(waving.paths), sensor=waving.sensor.describe(),
        created_utc=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    )  # fmt: skip


def cmd_latency(args: argparse.Namespace) -> int:
    """Estimate, report, and with -o write the calibration with the new [timing]."""
    if args.bootstrap < 20:
        raise UsageError(f"--bootstrap {args.bootstrap}: at least 20 draws")
    if args.output is not None and args.calibration is None:
        raise UsageError("-o needs --calibration (the file whose [timing] is replaced); `calibrate --from-recording` "
                         "writes a whole calibration")  # fmt: skip
    if args.calibration is None and not args.intrinsics:
        raise UsageError("give --intrinsics or --calibration (whose intrinsics are used)")
    if args.output is not None and args.output.exists() and not args.force:
        raise CliError(f"{args.output}: exists (pass --force to overwrite)")
    base: Calibration | None = None
    try:
        if args.calibration is not None:
            base = Calibration.load(args.calibration)
        intr = load_intrinsics(args.intrinsics) if args.intrinsics else base.intrinsics  # type: ignore[union-attr]
    except (CalibrationFileError, IntrinsicsError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from None
    waving, result = estimate_from_recording(args.recording, args.sensor, intr, seed=args.seed,
                                             n_bootstrap=args.bootstrap, progress=not args.no_progress)  # fmt: skip
    timing = timing_calibration(waving, result, args.recording)
    summary: dict[str, Any] = {"recording": str(args.recording), "sensor": waving.sensor.describe(),
                               **result.to_dict(), "camera_latency_us": round(timing.camera_latency_us, 1),
                               "recorded_camera_latency_us": waving.recorded_camera_latency_us,
                               "recorded_tracker_latency_us": waving.recorded_tracker_latency_us,
                               "recorded_latency_source": waving.recorded_latency_source,
                               "frames_without_blob": dict(waving.rejected.most_common())}  # fmt: skip
    if base is not None and args.output is not None:
        try:
            replace(base, timing=timing).save(args.output)
        except OSError as exc:
            raise CliError(f"{args.output}: cannot write: {exc}") from None
        summary["output"] = str(args.output)
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False))
        return 0
    a = summary["stage_a"]
    print(f"camera latency offset {summary['offset_us']:+.1f} us (95% [{summary['ci95_us'][0]:+.1f}, "
          f"{summary['ci95_us'][1]:+.1f}]) for {summary['sensor']}; camera latency {timing.camera_latency_us:.1f} us "
          f"(recorded with {waving.recorded_camera_latency_us:g} us from {waving.recorded_latency_source})")  # fmt: skip
    print(f"  stage A: {a['offset_us']:+.1f} us, peak r {a['peak_r']:.3f}, sharpness {a['peak_sharpness_per_ms2']:.2e}/ms^2, "
          f"second peak {a['second_peak_r']}; probe speed p95 {a['speed_p95_mm_s']:.0f} mm/s")  # fmt: skip
    r = summary["residual_px"]
    print(f"  reprojection RMS without the offset {r['before']:.2f} px ({r['inliers_before']} frames within 5 px), "
          f"with it {r['after']:.2f} px ({r['inliers_after']}); {summary['frames_used']} of {summary['frames']} frames used")  # fmt: skip
    for w in summary["warnings"]:
        print(f"  warning: {w}")
    if "output" in summary:
        print(f"wrote {summary['output']}")
    return 0
