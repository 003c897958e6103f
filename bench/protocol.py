"""Capture-protocol benchmark: prompted vs unprompted operators, detector accuracy, per-frame cost.

Prints one JSON object:
  prompted.time_to_95pct_pairs_s    simulated capture time until 95 % of the 496 pairs (472) are counted, for an
                                    operator who does what `protocol next` says (the next pair by largest deficit,
                                    from the pose the detector last saw held); moves 0.5-1.5 s, holds 0.3-0.8 s, a
                                    random viewpoint region per move
  unprompted.time_to_95pct_pairs_s  the same operator picking pairs uniformly at random (coupon collector)
  (both: transitions counted, moves made; median over SEEDS runs, each run's figure alongside)
  detector                          precision / recall of the transition detector against the script over a
                                    few hundred scripted transitions (with excursions and too-slow moves as
                                    distractors), at the measured tracker jitter (0.31 mm / 0.15 deg) and at the
                                    trakSTAR spec (1.4 mm / 0.5 deg)
  classifier_us_per_frame           ProtocolTracker.observe per frame (classifier + detector + viewpoint +
                                    coverage, what the service's sync thread adds per frame): mean, p50, p99
  status_snapshot                   ProtocolTracker.snapshot for a subject with 20 sessions (once a second)
Everything is simulated through forward kinematics, tracker noise and the IK (protocol.script); the truth is
the script. Run: python bench/protocol.py > bench/results/protocol.json
"""

from __future__ import annotations

import json
import math
import platform
import sys
import time

import numpy as np

from bighand_capture.protocol.coverage import SubjectCoverage
from bighand_capture.protocol.live import ProtocolTracker
from bighand_capture.protocol.poses import PAIRS
from bighand_capture.protocol.prompts import next_pair
from bighand_capture.protocol.script import (
    REAL_JITTER, SPEC_NOISE, HandSimulator, _bits, detect_transitions, precision_recall, random_view, scripted_session,
)

GOAL = math.ceil(0.95 * len(PAIRS))
SEEDS = (1, 2, 3)
MAX_S = 6 * 3600.0


def operator_run(policy: str, seed: int) -> dict[str, float]:
    """Simulate one operator until 95 % of the pairs are counted; capture seconds, transitions, moves."""
    sim = HandSimulator(seed=seed)
    rng = np.random.default_rng([seed, 7])
    cov = SubjectCoverage("bench")
    tracker = ProtocolTracker(cov, "bench", "schemed", mirror=sim.shape.mirror)
    held, view = 0, random_view(rng, int(rng.integers(16)))
    sim.hold(held, 0.6, view)
    moves = 0
    while True:
        for a in sim.render()[0]:
            tracker.observe(a)
        done = int(np.sum(cov.pair_counts() >= 1))
        t = sim.frames / sim.fps
        if done >= GOAL or t > MAX_S:
            break
        if policy == "prompted":
            pair = next_pair(cov, tracker.detector.held)
            assert pair is not None
            a, b = pair
        else:
            a, b = PAIRS[int(rng.integers(len(PAIRS)))]
            if held == b or (held != a and rng.uniform() < 0.5):
                a, b = b, a
        for c in ([b] if held == a else [a, b]):
            new_view = random_view(rng, int(rng.integers(16)))
            sim.move(_bits(held), _bits(c), rng.uniform(0.5, 1.5), view, new_view)
            sim.hold(c, rng.uniform(0.3, 0.8), new_view)
            held, view = c, new_view
            moves += 1
    return {"time_to_95pct_pairs_s": round(t, 1), "pairs_done": done, "transitions": int(cov.pair_counts().sum()),
            "moves": moves, "reached": done >= GOAL}


def detector_figures(noise: tuple[float, float], seed: int) -> dict[str, float]:
    s = scripted_session(400, seed=seed, noise=noise)
    detected, td = detect_transitions(s.annotations)
    p, r = precision_recall(detected, s.transitions)
    return {"precision": round(p, 4), "recall": round(r, 4), "scripted_transitions": len(s.transitions),
            "detected": len(detected), "excursions": s.excursions, "too_slow_scripted": s.slow_moves,
            "too_slow_counted": td.too_slow}


def classifier_cost() -> dict[str, float]:
    s = scripted_session(150, seed=5)
    best_mean = math.inf
    per_frame = np.empty(len(s.annotations))
    for _ in range(3):
        tracker = ProtocolTracker(SubjectCoverage("bench"), "x", "schemed")
        clock = time.perf_counter_ns
        t0 = clock()
        for i, a in enumerate(s.annotations):
            t1 = clock()
            tracker.observe(a)
            per_frame[i] = clock() - t1
        best_mean = min(best_mean, (clock() - t0) / len(s.annotations) / 1e3)
    return {"mean": round(best_mean, 2), "p50": round(float(np.percentile(per_frame, 50)) / 1e3, 2),
            "p99": round(float(np.percentile(per_frame, 99)) / 1e3, 2), "frames": len(s.annotations)}


def snapshot_cost() -> dict[str, float]:
    """ProtocolTracker.snapshot (the status section, once a second, under the lock the sync thread takes):
    ms for a subject with 20 sessions."""
    rng = np.random.default_rng(0)
    cov = SubjectCoverage("bench")
    for k in range(20):
        s = cov.session(f"s{k}", "schemed")
        s.transitions[:] = rng.integers(0, 2, s.transitions.shape)
        s.regions[:] = rng.integers(0, 1000, s.regions.shape)
    tracker = ProtocolTracker(cov, "s0", "schemed")
    times = []
    for _ in range(50):
        t0 = time.perf_counter()
        tracker.snapshot()
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": round(float(np.median(times)), 3), "sessions": 20}


def main() -> None:
    runs = {p: [operator_run(p, seed) for seed in SEEDS] for p in ("prompted", "unprompted")}
    out = {}
    for p, rs in runs.items():
        out[p] = {"time_to_95pct_pairs_s": float(np.median([r["time_to_95pct_pairs_s"] for r in rs])), "runs": rs}
        print(f"{p}: {out[p]['time_to_95pct_pairs_s']} s", file=sys.stderr)
    out["prompted_speedup"] = round(out["unprompted"]["time_to_95pct_pairs_s"] / out["prompted"]["time_to_95pct_pairs_s"], 2)
    out["goal_pairs"] = GOAL
    out["detector"] = {"measured_jitter_0.31mm_0.15deg": detector_figures(REAL_JITTER, 3),
                       "spec_1.4mm_0.5deg": detector_figures(SPEC_NOISE, 4)}
    out["classifier_us_per_frame"] = classifier_cost()
    out["status_snapshot"] = snapshot_cost()
    out["machine"] = {"python": platform.python_version(), "numpy": np.__version__, "cpu_count_shared": 2}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
