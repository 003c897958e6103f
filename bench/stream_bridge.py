"""Bridging a tracker clock across a health probe's stream restart, judged by the simulator's true clocks.

Per jitter model, many seeded trials: a unit streams 14 s (warm, timing-locked), stops for a probe's gap
(``GAP_MS``), and streams again with its counter restarted at 0, either on the same measurement cycle
("continuous") or on a cycle restarted at a random phase ("restart"). Reported per model:
- ``window_min_excess_us``: the smallest arrival excess over 1 s windows of a locked line (what
  ``BRIDGE_TOLERANCE_NS`` is set from): p50, p99, max;
- continuous: bridges accepted (should be all), capture-time error after the bridge (p99, max us, against
  the true measurement time), records whose error exceeds 20 us while the clock says timing-locked;
- restart: bridges refused (should be most), the same error figures, and the worst locked error;
- none: the same records without a gap (the clock's own figure, the baseline of the two above).

Prints one JSON object: ``python bench/stream_bridge.py [--trials N]``.
"""

from __future__ import annotations

import argparse
import json
import numpy as np

from bighand_capture.sim.stream_restart import GAP_MS, bridge_trial, window_minima_us
from bighand_capture.sim.streams import JITTER_MODELS
from bighand_capture.timing.stream_bridge import BRIDGE_EARLY_NS, BRIDGE_TOLERANCE_NS, BRIDGE_WINDOW_NS

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=40, help="trials per jitter model and mode")
    args = ap.parse_args()
    out: dict[str, object] = {"gap_ms": GAP_MS, "window_s": BRIDGE_WINDOW_NS / 1e9,
                              "tolerance_us": BRIDGE_TOLERANCE_NS / 1e3, "early_us": BRIDGE_EARLY_NS / 1e3, "trials": args.trials, "models": {}}
    for model in JITTER_MODELS:
        minima = [m for seed in range(4) for m in window_minima_us(model, seed)]
        res: dict[str, object] = {"window_min_excess_us": {
            "min": min(minima), "p50": float(np.percentile(minima, 50)), "p99": float(np.percentile(minima, 99)), "max": max(minima)}}
        for mode in ("none", "continuous", "restart"):
            trials = [bridge_trial(model, seed, mode) for seed in range(args.trials)]
            res[mode] = {
                "accepted": sum(bool(t["accepted"]) for t in trials),
                "all_records_err_p99_us_max": max(float(t["err_p99_us"]) for t in trials),
                "locked_err_max_us": max(float(t["locked_err_max_us"]) for t in trials),
                "locked_records_over_20us": sum(int(t["locked_over_20us"]) for t in trials),
                "relock_s_max": max((t["relock_s"] for t in trials if t["relock_s"] is not None), default=None),
                "not_relocked_within_4s": sum(t["relock_s"] is None for t in trials),
            }
        out["models"][model] = res  # type: ignore[index]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
