"""CPU per observation of the tracker/camera clock's lower-bound line (timing/lower_bound.py), A/B.

Feeds 200k seeded observations (720 Hz, 40 ppm drift, exponential arrival excess) to ``LowerBoundLine``
of this checkout and, with ``--ref DIR``, of another checkout (say, the previous commit's worktree) in
child processes one after the other, best of 3 each, CPU time (process_time). Prints one JSON object:
``{"us_per_observation": {"this": ..., "ref": ...}, "ratio_ref_over_this": ...}``.

``python bench/clock_line.py [--ref /path/to/other/checkout]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from bighand_capture.timing.lower_bound import LowerBoundLine
rng = np.random.default_rng(1)
n = 200_000
xs = np.arange(n) * (1e9 / 720)
ys = (1e9 + xs * (1 + 40e-6) + rng.exponential(300_000, n)).astype(np.int64)
best = []
for _ in range(3):
    line = LowerBoundLine()
    t = time.process_time()
    for x, y in zip(xs.tolist(), ys.tolist()):
        line.add(x, y)
    line.status()
    best.append(time.process_time() - t)
print(min(best) / n * 1e6)
"""


def us_per_observation(checkout: Path) -> float:
    """CPU us per ``LowerBoundLine.add`` of the package in ``checkout``."""
    out = subprocess.run([sys.executable, "-c", CHILD, str(checkout)], check=True, capture_output=True, text=True)
    return float(out.stdout.strip())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", type=Path, help="another checkout to measure in the same run")
    args = ap.parse_args()
    res: dict[str, object] = {"us_per_observation": {"this": round(us_per_observation(ROOT), 3)}}
    if args.ref is not None:
        ref = round(us_per_observation(args.ref), 3)
        res["us_per_observation"]["ref"] = ref  # type: ignore[index]
        res["ratio_ref_over_this"] = round(ref / res["us_per_observation"]["this"], 2)  # type: ignore[index]
        res["ref"] = str(args.ref)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
