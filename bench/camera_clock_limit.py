"""How long a 60 frames/s hardware camera clock needs before its p99 error is within 20 us.

The DESIGN figure (clock-model error p99 <= 20 us) was first measured after a fixed 10 s warm-up for
every stream. For the tracker (720 Hz) that holds; for a camera whose frames carry a device clock
and arrive with gamma-like jitter (the sim's camera jitter of the "gamma" session: shape 2, mean
400 us above a 6 ms floor) it is beyond what 600 frames can tell. This script measures it over many
seeded runs instead of three, for three estimators on the same streams:

- ``hull``: the plain minimum-delay hull line (the tracker's fit);
- ``envelope_mle``: the camera's production fit (hull refined by a gamma-excess likelihood, shape fitted);
- ``envelope_mle_true_shape``: the same with the jitter shape fixed at its true value, an oracle no
  live system has: what the best likelihood fit of this model can do with this much data.

For each warm-up W (s) and estimator: the per-run p99 of |estimated - true capture time| over the
frames after W, summarised over the runs as median / p90 / max and ``runs_over_20us`` (runs whose
p99 exceeds the figure). The error is online: each frame mapped when it arrives, as the service does.
Prints one JSON object; the committed copy is bench/results/camera_clock_limit.json.
Usage: python bench/camera_clock_limit.py [--runs 40] [--duration-s 50] [--first-seed 2000]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from bighand_capture.sim import SimConfig, simulate, with_jitter
from bighand_capture.timing.camera_clock import CAMERA_WARMUP_NS, CameraClock
from bighand_capture.timing.lower_bound import LowerBoundLine
from drivers.depth.frame import TimestampDomain

WARMUPS_S = (10, 15, 20, 25, 30)
FIGURE_US = 20.0
TRUE_SHAPE = 2.0  # the sim's gamma shape (bighand_capture.sim.JITTER_MODELS["gamma"].shape)


class _TrueShapeLine(LowerBoundLine):
    """Oracle: the envelope fit with the jitter shape pinned to the simulated one."""

    MLE_SHAPE_RANGE = (TRUE_SHAPE, TRUE_SHAPE)


def _errors_us(seed: int, duration_s: float, estimator: str) -> tuple[np.ndarray, np.ndarray]:
    """|error| (us) and time since the first frame (s) of every frame of one seeded run."""
    st = simulate(with_jitter(SimConfig(duration_s=duration_s, seed=seed, units=1, start_cycle=(0,),
                                        tracker_floor_ns=(900_000,)), "gamma"))
    cfg, cam = st.config, st.camera
    factory = None
    kw: dict[str, str] = {}
    if estimator == "hull":
        kw["fit"] = "hull"
    elif estimator == "envelope_mle_true_shape":
        def factory() -> LowerBoundLine:
            return _TrueShapeLine(bin_ns=500_000_000, window_ns=60_000_000_000, fit="envelope_mle")
    cc = CameraClock(TimestampDomain.HARDWARE, latency_ns=cfg.camera_floor_ns, wrap_ns=cfg.camera_wrap_ns,
                     line_factory=factory, **kw)
    observe = cc.observe
    est = np.array([observe(d, h) for d, h in zip(cam.device_time_ns.tolist(), cam.host_ns.tolist())], dtype=np.int64)
    err = np.abs(est - cam.true_ns) * 1e-3
    t_s = (cam.true_ns - cam.true_ns[0]) * 1e-9
    return err, t_s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=40, help="seeded runs per estimator (default 40)")
    ap.add_argument("--duration-s", type=float, default=50.0, help="length of each run (default 50 s)")
    ap.add_argument("--first-seed", type=int, default=2000)
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error(f"--runs {args.runs}: need at least one run")
    if args.duration_s <= max(WARMUPS_S) + 5:
        ap.error(f"--duration-s {args.duration_s}: must exceed the longest warm-up ({max(WARMUPS_S)} s) by 5 s")
    t0 = time.perf_counter()
    out: dict[str, dict[str, dict[str, float]]] = {}
    for estimator in ("hull", "envelope_mle", "envelope_mle_true_shape"):
        per_w: dict[int, list[float]] = {w: [] for w in WARMUPS_S}
        for k in range(args.runs):
            err, t_s = _errors_us(args.first_seed + k, args.duration_s, estimator)
            for w in WARMUPS_S:
                per_w[w].append(float(np.percentile(err[t_s >= w], 99)))
        out[estimator] = {}
        for w, v in per_w.items():
            a = np.array(v)
            out[estimator][f"after_{w}s"] = {
                "run_p99_us_median": round(float(np.median(a)), 2),
                "run_p99_us_p90": round(float(np.percentile(a, 90)), 2),
                "run_p99_us_max": round(float(a.max()), 2),
                "runs_over_20us": int((a > FIGURE_US).sum()),
            }
    result = {
        "estimators": out,
        "camera_warmup_s": CAMERA_WARMUP_NS / 1e9,
        "config": {"runs": args.runs, "duration_s": args.duration_s, "first_seed": args.first_seed,
                   "camera_fps": 60, "jitter": "gamma shape 2, mean 400 us, floor 6 ms", "drift_ppm": -63.0,
                   "figure_us": FIGURE_US},
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    json.dump(result, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
