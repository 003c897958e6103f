"""Time from Enter to the service: how long `bighand-capture mark TEXT` takes to reach the control socket.

A control server in this process (the service's own ``ControlServer``) notes the CLOCK_MONOTONIC time at
which each request arrives; `bighand-capture mark` is started ``--runs`` times as the operator would
(a new process each time, through the console script) and the time from just before the spawn to the
request's arrival is the time to first byte. The marker's own stamp (``at_ns``, the command's start as
the client measured it) is reported too: how far before the arrival it lies. For scale, the time to
start an empty Python interpreter is measured the same way.
Prints one JSON object; the committed copy is bench/results/control_latency.json.
Usage: python bench/control_latency.py [--runs 10]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bighand_capture.control.socket_protocol import ControlServer  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    args = ap.parse_args()
    exe = shutil.which("bighand-capture") or sys.executable
    cmd = [exe] if exe != sys.executable else [sys.executable, "-m", "bighand_capture.cli.main"]
    arrivals: list[tuple[int, int]] = []  # (arrival ns, the client's at_ns)

    def handler(request: dict) -> dict:
        arrivals.append((time.monotonic_ns(), int(request.get("at_ns") or 0)))
        return {"time_ns": 0, "text": request.get("text", ""), "into_recording_s": 0.0, "session": "bench/b"}

    first_byte_ms, stamp_before_arrival_ms, python_ms = [], [], []
    with tempfile.TemporaryDirectory(prefix="bench-ctl-") as d:
        server = ControlServer(Path(d) / "c.sock", handler)
        server.start()
        try:
            for _ in range(args.runs):
                t0 = time.monotonic_ns()
                subprocess.run([*cmd, "mark", "--socket", str(Path(d) / "c.sock"), "bench"], check=True,
                               capture_output=True, timeout=120)
                arrived, at_ns = arrivals[-1]
                first_byte_ms.append((arrived - t0) / 1e6)
                stamp_before_arrival_ms.append((arrived - at_ns) / 1e6)
                t0 = time.monotonic_ns()
                subprocess.run([sys.executable, "-c", "pass"], check=True, timeout=120)
                python_ms.append((time.monotonic_ns() - t0) / 1e6)
        finally:
            server.stop()
    print(json.dumps({
        "first_byte_ms_median": round(statistics.median(first_byte_ms), 1),
        "first_byte_ms_max": round(max(first_byte_ms), 1),
        "marker_stamp_before_arrival_ms_median": round(statistics.median(stamp_before_arrival_ms), 1),
        "python_startup_ms_median": round(statistics.median(python_ms), 1),
        "runs": args.runs, "command": " ".join(Path(c).name for c in cmd),
        "cpu_count": os.cpu_count(), "load_avg_1m": round(os.getloadavg()[0], 2),
    }))


if __name__ == "__main__":
    main()
