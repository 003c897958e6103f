"""Clock-model accuracy on simulated streams, against a least-squares baseline in the same run.

For each jitter model of bighand_capture.sim (exponential, gamma, late bursts, USB-like bursty reads):
a 60 s session of 2 units x 3 sensors at 720 Hz on the sync cable (+87 ppm) and a 60 fps camera
(-63 ppm, wrapping hardware timestamp), run through CycleClock + CameraClock + Synchroniser exactly as
the service does. Errors are |estimated - true capture time| of every tracker record after a 10 s
warm-up; ``paired_fraction`` is the fraction of frames after the warm-up paired within 0.7 ms
(nearest mode). Extra keys: camera clock error after the same 10 s and after the camera clock's own
warm-up (``CAMERA_WARMUP_NS``, 25 s: a 60 frames/s device clock needs it, see
bench/camera_clock_limit.py), pose-time error with nearest vs interpolate.
The baseline replaces every lower-bound line by a sliding-window least-squares line (same windows).

``models``, ``baseline_least_squares`` and ``with_1pct_losses_exponential`` are for the first seed;
the clock models are then run for every seed of ``--seeds`` and ``per_seed`` / ``worst_over_seeds``
give the tracker and camera errors per seed and the worst p99 over the seeds (the figure to hold
under 20 us for every model and stream: the tracker after 10 s, the camera after its warm-up).

What the frames the service marks timing-locked get, per clock source and start condition (cold, replug,
pre-roll), through the service's own FrameProcessor: bench/timing_lock.py.

Prints one JSON object; the committed copy is bench/results/timing_accuracy.json.
Usage: python bench/timing_accuracy.py [--duration-s 60] [--seeds 1,2,3,4,5,6,7,8]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from bighand_capture.sim import JITTER_MODELS, SimConfig, error_summary_us, run_pipeline, simulate, with_jitter
from bighand_capture.timing.camera_clock import CAMERA_WARMUP_NS

WARMUP_NS = 10_000_000_000
_SEED_KEYS = ("error_us_p99", "error_us_max", "camera_error_us_p99", "camera_error_us_max",
              "camera_error_us_p99_after_camera_warmup", "paired_fraction")


def _measure(streams, rr) -> dict[str, float]:
    cfg = streams.config
    warm = cfg.t0_ns + WARMUP_NS
    errs = []
    for u, us in enumerate(streams.units):
        m = us.true_ns >= warm
        errs.append(rr.record_est_ns[u][m] - us.true_ns[m])
    out = error_summary_us(np.concatenate(errs))
    cam = streams.camera
    late_ids = set(cam.frame_id[cam.true_ns >= warm].tolist())
    late = [r for r in rr.results if r.frame_id in late_ids]
    out["paired_fraction"] = round(sum(r.paired for r in late) / max(1, len(late)), 6)
    mc = cam.true_ns >= warm
    cs = error_summary_us(rr.frame_est_ns[mc] - cam.true_ns[mc])
    out["camera_error_us_p99"] = cs["error_us_p99"]
    out["camera_error_us_p50"] = cs["error_us_p50"]
    out["camera_error_us_max"] = cs["error_us_max"]
    mw = cam.true_ns >= cfg.t0_ns + CAMERA_WARMUP_NS
    cw = error_summary_us(rr.frame_est_ns[mw] - cam.true_ns[mw])
    out["camera_error_us_p99_after_camera_warmup"] = cw["error_us_p99"]
    out["camera_error_us_max_after_camera_warmup"] = cw["error_us_max"]
    return out


def _pose_time_p99_us(streams, rr) -> float:
    cam = streams.camera
    warm = streams.config.t0_ns + WARMUP_NS
    true_frame = dict(zip(cam.frame_id.tolist(), cam.true_ns.tolist()))
    errs = [tt - true_frame[fid] for fid, tt in rr.pose_true_ns.items() if true_frame[fid] >= warm]
    return error_summary_us(np.concatenate(errs) if errs else np.zeros(0))["error_us_p99"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--seeds", default="1,2,3,4,5,6,7,8", help="comma-separated seeds; the first gives the detailed keys")
    ap.add_argument("--seed", type=int, default=None, help="one seed only (same as --seeds N)")
    args = ap.parse_args(argv)
    try:
        seeds = [args.seed] if args.seed is not None else [int(v) for v in args.seeds.split(",") if v.strip()]
    except ValueError:
        ap.error(f"--seeds {args.seeds!r}: expected comma-separated integers")
    if not seeds:
        ap.error("--seeds: need at least one seed")
    args.seed = seeds[0]
    t_start = time.perf_counter()
    models: dict[str, dict[str, float]] = {}
    baseline: dict[str, dict[str, float]] = {}
    for name in JITTER_MODELS:
        streams = simulate(with_jitter(SimConfig(duration_s=args.duration_s, seed=args.seed), name))
        rr = run_pipeline(streams, mode="nearest")
        m = _measure(streams, rr)
        m["pose_time_error_us_p99_nearest"] = _pose_time_p99_us(streams, rr)
        ri = run_pipeline(streams, mode="interpolate")
        m["pose_time_error_us_p99_interpolate"] = _pose_time_p99_us(streams, ri)
        m["paired_fraction_interpolate"] = _measure(streams, ri)["paired_fraction"]
        m["unit_offset_us_measured"] = round(rr.tracker_clock.unit_offsets_ns()[1] * 1e-3, 3)
        models[name] = m
        rb = run_pipeline(streams, mode="nearest", baseline=True)
        baseline[name] = _measure(streams, rb)
    # with losses: 1% of reports and 1% of frames lost (unpaired frames must carry a reason)
    lossy = simulate(SimConfig(duration_s=args.duration_s, seed=args.seed, report_loss_probability=0.01, frame_loss_probability=0.01))
    rl = run_pipeline(lossy, mode="nearest")
    lossy_out = _measure(lossy, rl)
    lossy_out["results"] = rl.sync.stats()["results"]
    per_seed: dict[str, dict[str, dict[str, float]]] = {
        str(seeds[0]): {n: {k: m[k] for k in _SEED_KEYS} for n, m in models.items()}
    }
    for seed in seeds[1:]:
        per_seed[str(seed)] = {}
        for name in JITTER_MODELS:
            streams = simulate(with_jitter(SimConfig(duration_s=args.duration_s, seed=seed), name))
            m = _measure(streams, run_pipeline(streams, mode="nearest"))
            per_seed[str(seed)][name] = {k: m[k] for k in _SEED_KEYS}
    worst = {
        name: {
            "tracker_error_us_p99": max(per_seed[s][name]["error_us_p99"] for s in per_seed),
            "camera_error_us_p99": max(per_seed[s][name]["camera_error_us_p99"] for s in per_seed),
            "camera_error_us_p99_after_camera_warmup": max(
                per_seed[s][name]["camera_error_us_p99_after_camera_warmup"] for s in per_seed),
            "paired_fraction_min": min(per_seed[s][name]["paired_fraction"] for s in per_seed),
        }
        for name in JITTER_MODELS
    }
    out = {
        "models": models,
        "baseline_least_squares": baseline,
        "with_1pct_losses_exponential": lossy_out,
        "per_seed": per_seed,
        "worst_over_seeds": worst,
        "config": {
            "duration_s": args.duration_s,
            "seed": args.seed,
            "seeds": seeds,
            "warmup_s": WARMUP_NS / 1e9,
            "camera_warmup_s": CAMERA_WARMUP_NS / 1e9,
            "units": 2,
            "sensors": 6,
            "records_hz": 720,
            "camera_fps": 60,
            "tracker_drift_ppm": 87.0,
            "camera_drift_ppm": -63.0,
            "bound_us": 700,
            "jitter_models": {k: {"kind": v.kind, "mean_us": v.mean_us} for k, v in JITTER_MODELS.items()},
        },
        "wall_s": round(time.perf_counter() - t_start, 1),
    }
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
