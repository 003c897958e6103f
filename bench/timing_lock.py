"""Lock-conditioned timing: the pose-time error of the frames the service annotates timing-locked.

For every clock source (tracker counters with the camera on V4L2 buffer times; camera V4L2 buffer times;
camera device clock) and start condition (cold start, replug = the source's clock segment restarts,
pre-rolled recording), bighand_capture.sim.lock runs the service's FrameProcessor on simulated streams
and measures each decided frame against the simulator's true clocks (see that module). Reported per
jitter model and scenario, over the seeds: locked frames, the first locked frame (s), and the p99 and
max of |pose-time error| over the locked frames (us; the figure is 20 us), with the worst over seeds.
``line_lock_only``: the same cold tracker scenario with the line's own 2 s lock and no warm-up (what
"locked" meant before), for comparison.

Prints one JSON object; the committed copy is bench/results/timing_lock.json.
Usage: python bench/timing_lock.py [--seeds 1,2,3,4,5,6,7,8] [--jitter usb_bursty,gamma]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from bighand_capture.sim.demo_fixture import demo_calibration
from bighand_capture.sim.demo_session import DemoSpec, generate
from bighand_capture.sim import JITTER_MODELS
from bighand_capture.sim.lock import CONDITIONS, SOURCES, run_scenario
from bighand_capture.timing.camera_clock import CAMERA_WARMUP_NS
from bighand_capture.timing.tracker_clock import TRACKER_WARMUP_NS


def _worst(rows: dict[str, dict], key: str) -> float | None:
    vals = [r[key] for r in rows.values() if r.get(key) is not None]
    return max(vals) if vals else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1,2,3,4,5,6,7,8")
    ap.add_argument("--jitter", default="usb_bursty,gamma", help=f"comma-separated, of {sorted(JITTER_MODELS)}")
    args = ap.parse_args(argv)
    try:
        seeds = [int(v) for v in args.seeds.split(",") if v.strip()]
    except ValueError:
        ap.error(f"--seeds {args.seeds!r}: expected comma-separated integers")
    jitters = [v.strip() for v in args.jitter.split(",") if v.strip()]
    unknown = sorted(set(jitters) - set(JITTER_MODELS))
    if not seeds or not jitters or unknown:
        ap.error(f"need seeds and known jitter models (unknown: {unknown})")
    t0 = time.perf_counter()
    session = generate(DemoSpec(duration_s=0.3))
    shape, calibration = session.shape, demo_calibration(session)
    out: dict[str, object] = {}
    for jitter in jitters:
        per: dict[str, dict[str, object]] = {}
        for source in SOURCES:
            for condition in CONDITIONS:
                rows = {str(s): run_scenario(source, condition, shape, calibration, seed=s, jitter=jitter).summary()
                        for s in seeds}
                per[f"{source}/{condition}"] = {
                    "locked_error_us_p99_worst": _worst(rows, "locked_error_us_p99"),
                    "locked_error_us_max_worst": _worst(rows, "locked_error_us_max"),
                    "per_seed": rows,
                }
        out[jitter] = per
    base = {str(s): run_scenario("tracker", "cold", shape, calibration, seed=s, jitter=jitters[0],
                                 tracker_warmup_ns=0).summary() for s in seeds}
    result = {
        "lock": out,
        "line_lock_only": {"scenario": "tracker/cold", "jitter": jitters[0],
                           "locked_error_us_max_worst": _worst(base, "locked_error_us_max"), "per_seed": base},
        "config": {"seeds": seeds, "jitter": jitters, "tracker_warmup_s": TRACKER_WARMUP_NS / 1e9,
                   "camera_warmup_s": CAMERA_WARMUP_NS / 1e9, "figure_us": 20.0, "sync_mode": "nearest"},
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    json.dump(result, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
