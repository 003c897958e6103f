"""Camera-tracker latency calibration against a known injected latency (issue 12 item 3).

offline: 10 seeded waving sessions (``bighand_capture.sim.waving``: one sensor with a 12-mm sphere waved
for 20 s at up to 2 m/s before an SR300-like 640x480 camera; depth noise, holes, motion blur, partial
occlusion of the blob; V4L2 start-of-exposure stamps 12 ms late with the exposure switching between 3, 8
and 15 ms) through ``calibration.latency.estimate_latency`` (stage A + B, 200-draw bootstrap). The blobs
are found as ``read_waving_data`` finds them in a recording (``session_waving_data``: same function, no
MCAP round trip, which is lossless). Figures: bias and sigma of (estimate - truth) over the seeds, and how
often the 95 % interval covers the truth. The truth is the generator's (frame capture time - true
mid-exposure instant, less the tracker clock's error), not the estimator's.

demo_joint_error_mm: the demo session (``sim.demo_session``, 10 s) with 12 ms more camera latency than
its configuration knows. "uncalibrated": replayed with its configuration (camera.latency_us = the known
9 ms floor). "calibrated": a waving session recorded with the same camera model (fitted hardware clock,
arrival floor 9 + 12 ms, configuration 9 ms) is written as an MCAP and calibrated by the CLI's path
(``estimate_from_recording``); the demo is replayed with that [timing] in its calibration and no latency
override. Error: mean over valid joints of |annotation - truth| (truth at each frame's true instant).

online: the live estimate (``calibration.live_latency``, issue 12 item 2) on the simulator's cheap stream
path (``sim.live_latency.stream_estimates``: the demo's hand motion and timing, the renderer's fingertip
geometry and depth noise, no image rendered; tests/e2e/test_live_latency_recording.py checks it against
the rendered pipeline). step_detect_s: a 2 ms step of the camera latency injected mid-session (90 s into
180 s, ``--step-seeds`` seeds): seconds from the step to the first refreshed estimate with
``disagrees`` (the worst seed; null if one never flags it). false_alarms_per_hour: an hour with no
residual latency, the count of agrees -> disagrees onsets. The truth is the simulator's.

Prints one JSON object; the committed copy is bench/results/latency.json. ``--online-only`` runs only the
online part (~2 min; the offline and demo parts take ~20 min) and keeps the other figures of
``--merge-into FILE`` (bench/results/latency.json), writing the merged object back to it.
Usage: python bench/latency.py [--seeds 10] [--duration-s 20] [--demo-duration-s 10]
       python bench/latency.py --online-only [--merge-into bench/results/latency.json]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bighand_capture.calibration.file import Calibration
from bighand_capture.calibration.latency import estimate_latency
from bighand_capture.sim.waving import WavingSpec, generate_waving, session_waving_data, write_waving_recording

INJECTED_NS = 12_000_000


def offline(seeds: int, duration_s: float) -> dict[str, object]:
    """Bias / sigma / coverage over seeded waving sessions."""
    errs, covers, widths, refused = [], [], [], []
    for seed in range(seeds):
        s = generate_waving(WavingSpec(duration_s=duration_s, seed=seed, injected_latency_ns=INJECTED_NS))
        try:
            r = estimate_latency(session_waving_data(s), s.spec.intrinsics, seed=seed)
        except ValueError as exc:
            refused.append(f"seed {seed}: {exc}")
            continue
        errs.append(r.offset_ns - s.true_offset_ns)
        covers.append(r.ci95_ns[0] <= s.true_offset_ns <= r.ci95_ns[1])
        widths.append(r.ci95_ns[1] - r.ci95_ns[0])
        print(f"seed {seed}: error {errs[-1] / 1e3:+.1f} us, interval width {widths[-1] / 1e3:.0f} us, "
              f"covers {covers[-1]}", file=sys.stderr)  # fmt: skip
    e = np.asarray(errs) / 1e3
    return {"seeds": seeds, "duration_s": duration_s, "injected_us": INJECTED_NS / 1e3,
            "bias_us": round(float(e.mean()), 1) if len(e) else None,
            "sigma_us": round(float(e.std(ddof=1)), 1) if len(e) > 1 else None,
            "max_abs_error_us": round(float(np.abs(e).max()), 1) if len(e) else None,
            "ci95_covers_truth_fraction": (sum(covers) / seeds),
            "ci95_width_us_median": round(float(np.median(widths)) / 1e3, 1) if widths else None,
            "errors_us": [round(float(x), 1) for x in e], "refused": refused}  # fmt: skip


def online(step_seeds: int, hour_s: float) -> dict[str, object]:
    """Step detection delay and false alarms of the live estimate on the stream path (module doc)."""
    from bighand_capture.calibration.live_latency import LiveLatencySettings
    from bighand_capture.sim.demo_session import DemoSpec
    from bighand_capture.sim.live_latency import stream_estimates, with_step

    settings = LiveLatencySettings()
    step_s, step_ns = 90.0, 2_000_000
    delays: list[float | None] = []
    after_us: list[float] = []
    for seed in range(step_seeds):
        spec = with_step(replace(DemoSpec(), seed=seed), duration_s=2 * step_s, step_s=step_s, step_ns=step_ns)
        hist = stream_estimates(spec, settings, seed=seed)
        early = [h for h in hist if h["t_s"] < step_s and h["disagrees"]]
        hit = next((h for h in hist if h["t_s"] >= step_s and h["disagrees"]), None)
        delays.append(None if hit is None or early else round(hit["t_s"] - step_s, 1))
        after_us.append(hist[-1]["residual_latency_us"])
        print(f"step seed {seed}: flagged {delays[-1]} s after the step, final estimate {after_us[-1]} us, "
              f"false alarms before it {len(early)}", file=sys.stderr)  # fmt: skip
    hour = stream_estimates(replace(DemoSpec(), seed=1000, duration_s=hour_s), settings, seed=1000)
    onsets = sum(1 for a, b in zip(hour, hour[1:]) if b["disagrees"] and not a["disagrees"])
    onsets += int(bool(hour) and hour[0]["disagrees"])
    est = np.array([h["residual_latency_us"] for h in hour if h["residual_latency_us"] is not None])
    half = np.array([(h["ci95_us"][1] - h["ci95_us"][0]) / 2 for h in hour if h["ci95_us"] is not None])
    states = [h["state"] for h in hour]
    print(f"hour: {onsets} alarm onsets over {len(hour)} refreshes", file=sys.stderr)
    return {"step_ns": step_ns, "step_at_s": step_s, "step_seeds": step_seeds,
            "step_detect_s": None if None in delays else max(delays),  # type: ignore[type-var]
            "step_detect_s_per_seed": delays, "after_step_estimate_us": after_us,
            "false_alarms_per_hour": round(onsets * 3600.0 / hour_s, 2), "hour_s": hour_s,
            "hour_estimate_us_p50_abs": round(float(np.median(np.abs(est))), 1) if len(est) else None,
            "hour_estimate_us_max_abs": round(float(np.abs(est).max()), 1) if len(est) else None,
            "hour_ci95_half_width_us_median": round(float(np.median(half)), 1) if len(half) else None,
            "hour_refreshes_without_estimate": sum(s in ("warming_up", "insufficient_motion") for s in states),
            "threshold_us": settings.threshold_us, "window_s": settings.block_s * settings.n_blocks,
            "path": "sim.live_latency.stream_estimates"}  # fmt: skip


def _joint_error_mm(path: Path, truth: dict[str, np.ndarray]) -> float:
    from bighand_capture.recording import schemas as S
    from bighand_capture.recording.reader import RecordingReader

    idx = {int(q): i for i, q in enumerate(truth["sequence"])}
    errs = []
    for _topic, _t, msg, _p in RecordingReader(path).iter_messages({S.TOPIC_ANNOTATION}):
        if not msg.joints_camera_mm or int(msg.depth_sequence) not in idx:
            continue
        j = np.asarray(msg.joints_camera_mm, dtype=np.float64).reshape(21, 3)
        ok = np.asarray(msg.joint_valid, dtype=bool)
        d = np.linalg.norm(j - truth["joints_camera_mm"][idx[int(msg.depth_sequence)]], axis=1)
        errs.extend(d[ok].tolist())
    return float(np.mean(errs))


def demo(duration_s: float, work: Path) -> dict[str, object]:
    """Joint error of the demo session with 12 ms unknown camera latency, without and with the calibration."""
    from bighand_capture.cli.calibrate_latency import estimate_from_recording, timing_calibration
    from bighand_capture.sim.demo_fixture import write_demo_fixture
    from bighand_capture.sim.demo_session import DemoSpec
    from bighand_capture.service.replay import replay_recording

    spec = DemoSpec(duration_s=duration_s, injected_latency_ns=INJECTED_NS)
    fx = work / "demo"
    write_demo_fixture(fx, spec)
    with np.load(fx / "truth.npz") as z:
        truth = {k: z[k] for k in z.files}
    replay_recording(fx / "session.mcap", work / "uncal.mcap", config=fx / "config.toml")
    uncal = _joint_error_mm(work / "uncal.mcap", truth)
    # the same camera model waved: hardware clock, arrival floor 9 + 12 ms, the configuration knows 9 ms
    wspec = WavingSpec(duration_s=20.0, seed=100, camera_timing="hardware", camera_floor_ns=spec.camera_floor_ns,
                       config_camera_latency_us=spec.camera_floor_ns / 1000.0, injected_latency_ns=INJECTED_NS,
                       tracker_floor_ns=spec.tracker_floor_ns[0])  # fmt: skip
    wpath = write_waving_recording(generate_waving(wspec), work / "waving.mcap")
    waving, result = estimate_from_recording(wpath, "S2", wspec.intrinsics, progress=False)
    timing = timing_calibration(waving, result, wpath)
    wpath.unlink()
    cal = replace(Calibration.load(fx / "calibration.toml"), timing=timing)
    cal.save(work / "calibration-latency.toml")
    cfg_text = (fx / "config.toml").read_text()
    cfg_cal = re.sub(r"(?m)^(\[camera\][^\[]*?)^latency_us = .*\n", r"\1", cfg_text)  # the calibration's latency applies
    if cfg_cal == cfg_text:
        raise RuntimeError("the demo config has no [camera] latency_us line to remove")
    (fx / "config-calibrated.toml").write_text(cfg_cal)
    replay_recording(fx / "session.mcap", work / "cal.mcap", config=fx / "config-calibrated.toml",
                     calibration=work / "calibration-latency.toml")  # fmt: skip
    calibrated = _joint_error_mm(work / "cal.mcap", truth)
    return {"uncalibrated": round(uncal, 3), "calibrated": round(calibrated, 3), "duration_s": duration_s,
            "calibrated_camera_latency_us": round(timing.camera_latency_us, 1),
            "true_camera_latency_us": (spec.camera_floor_ns + INJECTED_NS) / 1e3,
            "configured_camera_latency_us": spec.camera_floor_ns / 1e3}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--duration-s", type=float, default=20.0)
    p.add_argument("--demo-duration-s", type=float, default=10.0)
    p.add_argument("--skip-demo", action="store_true")
    p.add_argument("--step-seeds", type=int, default=5, help="sessions with a 2 ms step (online)")
    p.add_argument("--hour-s", type=float, default=3600.0, help="length of the no-step session (online)")
    p.add_argument("--online-only", action="store_true", help="only the online figures (module doc)")
    p.add_argument("--merge-into", type=Path, help="with --online-only: keep this file's other figures, "
                   "write the merged object back to it")
    args = p.parse_args()
    if args.merge_into is not None and not args.online_only:
        p.error("--merge-into goes with --online-only")
    if args.step_seeds < 1 or args.hour_s < 60:
        p.error("--step-seeds must be >= 1 and --hour-s >= 60")
    t0 = time.monotonic()
    if args.online_only:
        out: dict[str, object] = {}
        if args.merge_into is not None:
            out = json.loads(args.merge_into.read_text())
        out["online"] = online(args.step_seeds, args.hour_s)
        out["online"]["wall_s"] = round(time.monotonic() - t0, 1)  # type: ignore[index]
        text = json.dumps(out, indent=2)
        if args.merge_into is not None:
            args.merge_into.write_text(text + "\n")
        print(text)
        return
    out = {"offline": offline(args.seeds, args.duration_s) if args.seeds else None}
    out["online"] = online(args.step_seeds, args.hour_s)
    if not args.skip_demo:
        with tempfile.TemporaryDirectory(prefix="bench-latency-") as d:
            out["demo_joint_error_mm"] = demo(args.demo_duration_s, Path(d))
    out["wall_s"] = round(time.monotonic() - t0, 1)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
