"""``bighand-capture demo``: the whole service on the bundled session through mock devices, then a summary."""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bighand_capture.cli.errors import CliError
from bighand_capture.checks.startup import StartupError, run_checks
from bighand_capture.service.config import ConfigError, load_config
from bighand_capture.service.factory import build_service, with_overrides
from bighand_capture.service.processing import FrameResult

REPO_ROOT = Path(__file__).resolve().parents[2]
DEMO_DIR = REPO_ROOT / "fixtures" / "demo"

DESCRIPTION = """\
Run the capture service on the bundled recorded session (fixtures/demo/: a synthetic hand going through
extremal-pose transitions and viewpoint changes, two trakSTAR units' raw bytes, 60 fps depth) through
mock devices: the same pipeline as `run` apart from the device layer. It starts the service, starts a
recording over the control handler, puts a marker, plays the whole session, stops, and prints what
happened: frames, paired, rejected by reason, gaps, IK validity, the annotation error against the
session's true joints, and the file written (open it in Foxglove, or `bighand-capture inspect FILE`).

The bundled session carries a clock pre-roll (30 s of the rig's clock observations before it, as a
recording started after the warm-up does), so the clocks are locked from its first frame: every frame
meets the timing figure. --cold starts without it, the way a service starts after a reboot: the
recording is then forced during the warm-up and its frames are annotated timing_unlocked.

As fast as it goes by default; --realtime paces it like live capture.
"""


def _summary(st: dict[str, Any], pipe_status: dict[str, Any], results: list[FrameResult],
             truth: dict[str, np.ndarray] | None, session: dict[str, Any], elapsed_s: float) -> dict[str, Any]:
    sync, ik = st["sync"], st["ik"]
    out: dict[str, Any] = {
        "frames": sync["frames"], "paired": sync["paired"], "rejected": {k: v for k, v in sync["rejected"].items() if v},
        "gap_us": sync["gap_us"], "ik_valid_pct": ik["valid_pct"], "ik_invalid": ik["invalid"],
        "tracker_records_lost": {d["name"]: d.get("records_lost", 0) for d in pipe_status["devices"]
                                 if d["kind"] == "tracker"},
        "frames_flagged_by_reader": sync["flagged_frames"],
        "timing": {s["name"]: {"locked": s["locked"], "drift_ppm": round(s["drift_ppm"], 1),
                               "warmup_remaining_s": s.get("warmup_remaining_s", 0.0)} for s in st["timing"]["streams"]},
        "frames_timing_unlocked": st["timing"].get("frames_timing_unlocked", 0),
        "unit_offset_us": st["timing"]["unit_offset_us"],
        "files": session.get("files"), "duration_s": session.get("duration_s"),
        "writer": {k: session.get("writer", {}).get(k) for k in ("bytes", "messages", "annotations", "dropped")},
        "elapsed_s": round(elapsed_s, 2),
    }
    proto = pipe_status.get("protocol") or {}
    if proto.get("subject") is not None:  # the capture protocol's count of this take (docs/PROTOCOL.md)
        out["protocol"] = {k: proto.get(k) for k in ("transitions", "pairs_done", "pairs_total", "regions_filled",
                                                     "too_slow")} | {"next": (proto.get("next") or {}).get("prompt")}
    if truth is not None:
        idx = {int(s): i for i, s in enumerate(truth["sequence"])}
        errs = []
        for r in results:
            a = r.annotation
            if a.joints_camera_mm is None or a.depth_sequence not in idx:
                continue
            d = np.linalg.norm(np.asarray(a.joints_camera_mm) - truth["joints_camera_mm"][idx[a.depth_sequence]], axis=1)
            errs.append(d)
        if errs:
            e = np.concatenate(errs)
            out["error_vs_truth_mm"] = {"mean": float(e.mean()), "p99": float(np.percentile(e, 99)), "max": float(e.max()),
                                        "frames": len(errs)}
    return out


def _print_summary(s: dict[str, Any]) -> None:
    rej = ", ".join(f"{k} {v}" for k, v in s["rejected"].items()) or "none"
    g = s["gap_us"]
    lines = [
        "bighand-capture demo: done" + (" (cold start)" if s.get("start") == "cold" else ""),
        f"  frames        {s['frames']} depth frames, {s['paired']} paired (|gap| <= 0.7 ms), rejected: {rej}",
        f"  gaps          p50 {g['p50'] or 0:.0f} us, p99 {g['p99'] or 0:.0f} us, max {g['max'] or 0:.0f} us",
        f"  IK            {s['ik_valid_pct'] or 0:.1f}% of paired frames with all 21 joints valid",
    ]
    if "error_vs_truth_mm" in s:
        e = s["error_vs_truth_mm"]
        lines.append(f"  vs truth      joint error mean {e['mean']:.2f} mm, p99 {e['p99']:.2f} mm, max {e['max']:.2f} mm "
                     f"({e['frames']} frames)")
    lost = ", ".join(f"{k} {v}" for k, v in s["tracker_records_lost"].items())
    lines.append(f"  tracker       records lost on the wire: {lost}; unit offset {s['unit_offset_us'] or 0:.1f} us; "
                 f"frames flagged by the reader: {s['frames_flagged_by_reader']}")
    clocks = ", ".join(
        f"{name} locked" if t["locked"] else
        f"{name} warming up ({math.ceil(t['warmup_remaining_s'])} s to go)" if t.get("warmup_remaining_s") else f"{name} not locked"
        for name, t in s["timing"].items())
    if s["frames_timing_unlocked"]:
        lines.append(f"  timing        {clocks}; {s['frames_timing_unlocked']} of {s['frames']} frames annotated before "
                     "every clock had locked (timing_unlocked)")
    else:
        lines.append(f"  timing        {clocks}: every frame within the timing figure (none timing_unlocked)")
    if s.get("start") == "cold":
        lines.append("  cold start    no clock pre-roll: the clocks warm up during this take (a service waits for "
                     "'ready' before record start)")
    w = s["writer"]
    files = s["files"] or []
    lines.append(f"  recording     {', '.join(files)} ({(w.get('bytes') or 0) / 1e6:.1f} MB, {w.get('annotations')} "
                 f"annotations, {s['duration_s'] or 0:.1f} s)")
    if "protocol" in s:
        p = s["protocol"]
        lines.append(f"  protocol      {p['transitions']} extremal-pose transitions, {p['pairs_done']}/{p['pairs_total']} pairs, "
                     f"{p['regions_filled']}/16 viewpoint regions; next: {p['next']}")
    lines.append(f"  next          bighand-capture inspect {files[0] if files else 'FILE.mcap'}")
    if "protocol" in s:
        lines.append(f"                bighand-capture coverage {files[0] if files else 'FILE.mcap'} --out coverage-report")
    print("\n".join(lines))


def cmd_demo(args: argparse.Namespace) -> int:
    cfg_path = Path(args.config) if args.config else DEMO_DIR / "config.toml"
    try:
        config = load_config(cfg_path)
    except ConfigError as exc:
        raise CliError(f"{exc} (the demo needs the repository's fixtures/demo; run it from a clone)") from None
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bighand-demo-"))
    out = out.resolve()
    config = with_overrides(config, recording_dir=out, socket=out / "control.sock")
    try:
        _, loaded = run_checks(config)
    except StartupError as exc:
        raise CliError(str(exc)) from None
    truth = None
    truth_path = cfg_path.parent / "truth.npz"
    if truth_path.is_file():
        with np.load(truth_path) as z:
            truth = {k: z[k] for k in z.files}
    built = build_service(config, loaded.shape, loaded.calibration, pace="realtime" if args.realtime else "fast",
                          loop=False, session_preroll=not args.cold)
    results: list[FrameResult] = []
    built.pipeline.on_results = lambda rs: results.extend(r for r in rs if isinstance(r, FrameResult))
    service = built.service
    t0 = time.monotonic()
    assert built.world is not None
    built.world.hold()  # the recording starts before the first byte: it holds the whole session
    try:
        service.start()
    except OSError as exc:  # e.g. the control socket cannot be created
        raise CliError(f"cannot start the demo service: {exc}") from None
    try:
        # cold: the clocks have seen nothing yet, so the start is forced (an operator would wait for "ready")
        # the bundled hand model's subject: the take is of that hand (any other name is warned about)
        subject = getattr(loaded.shape, "subject", None) or "demo"
        service.handle({"cmd": "record.start", "subject": subject, "session": "demo", "mode": "schemed",
                        "force": bool(args.cold)})
        service.handle({"cmd": "mark", "text": "demo: recording started"})
        built.world.release()
        while not built.pipeline.wait_drained(0.25):
            # what the service's main loop does: status once a second, recorder health (alerts are not logged:
            # rates against the wall clock mean nothing when the session plays faster than real time)
            service.tick(log_alerts=args.realtime)
        built.pipeline.flush()
        # the counters of this recording (record stop starts the next epoch afresh)
        proc_status, pipe_status = built.processor.status(), built.pipeline.status()
        session = built.pipeline.stop_recording("demo finished")
    finally:
        service.shutdown()
    summary = _summary(proc_status, pipe_status, results, truth, session, time.monotonic() - t0)
    summary["start"] = "cold" if args.cold else "clock pre-roll"
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("demo", help="the whole service on the bundled session (no hardware needed)",
                              formatter_class=argparse.RawDescriptionHelpFormatter, description=DESCRIPTION,
                              epilog="examples:\n  bighand-capture demo\n  bighand-capture demo --out /tmp/demo --realtime\n"
                                     "  bighand-capture demo --cold   # the clock warm-up, labelled\n"
                                     "  bighand-capture run --config fixtures/demo/config.toml   # the live service on the same mocks")
    p.add_argument("--out", metavar="DIR", help="where the recording goes (default: a new temporary directory)")
    p.add_argument("--realtime", action="store_true", help="pace the session like live capture")
    p.add_argument("--config", metavar="PATH", help=argparse.SUPPRESS)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--cold", action="store_true",
                   help="start the clocks cold (no pre-roll): shows the warm-up and timing_unlocked frames")
    p.set_defaults(func=cmd_demo)
