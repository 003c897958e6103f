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

online: not measured (item 4 not done): nulls.
Prints one JSON object; the committed copy is bench/results/latency.json.
Usage: python bench/latency.py [--seeds 10] [--duration-s 20] [--demo-duration-s 10]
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
    args = p.parse_args()
    t0 = time.monotonic()
    out: dict[str, object] = {"offline": offline(args.seeds, args.duration_s) if args.seeds else None}
    out["online"] = {"step_detect_s": None, "false_alarms_per_hour": None, "note": "live estimate not implemented"}
    if not args.skip_demo:
        with tempfile.TemporaryDirectory(prefix="bench-latency-") as d:
            out["demo_joint_error_mm"] = demo(args.demo_duration_s, Path(d))
    out["wall_s"] = round(time.monotonic() - t0, 1)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
