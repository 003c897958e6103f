"""Cost of a recording's clock pre-roll: feeding 30 s of clock observations at record start.

At each record start the sync thread feeds the last 30 s of clock observations (2 units x 720 reports/s
and a 60 fps hardware-clock camera: ~45k observations) into the fresh clock models and queues them for
the file (timing/preroll.py). This script measures, on simulated streams (bighand_capture.sim, gamma
jitter), the CPU time of that feed (``warm_cpu_ms``: the pause the sync thread takes at record start),
the per-observation cost of the log the service keeps all the time (``log_add_ns_per_observation``,
against feeding the same observations to the clocks alone in the same run: ``log_overhead_ratio``),
and the size of the /timing/clock_preroll message.
Prints one JSON object; the committed copy is bench/results/clock_preroll.json.
Usage: python bench/clock_preroll.py [--span-s 30] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from bighand_capture.calibration.file import load_calibration
from bighand_capture.hand.shape import load_hand_shape
from bighand_capture.recording import schemas as S
from bighand_capture.sim.demo_session import SENSOR_PORTS
from bighand_capture.service.processing import FrameProcessor, ProcessorSettings
from bighand_capture.sim import SimConfig, simulate, with_jitter
from bighand_capture.timing.preroll import CAMERA_STREAM, ClockLog, ClockPreroll


def _preroll(span_s: float) -> ClockPreroll:
    """The clock observations of a simulated session, in arrival order, as the service logs them."""
    st = simulate(with_jitter(SimConfig(duration_s=span_s, seed=7), "gamma"))
    ev = st.events
    stream = np.where(ev[:, 1] >= 0, ev[:, 1], CAMERA_STREAM)
    value = np.empty(len(ev), np.int64)
    for u, us in enumerate(st.units):
        m = ev[:, 1] == u
        value[m] = us.counter[ev[m, 2]]
    m = ev[:, 1] == -1
    value[m] = st.camera.device_time_ns[ev[m, 2]]
    return ClockPreroll(stream.astype(np.int64), value, ev[:, 0].copy(), "hardware")


DEMO = Path(__file__).resolve().parent.parent / "fixtures" / "demo"


def _processor(**kw: int) -> FrameProcessor:
    ports = {f"S{i + 1}": p for i, p in enumerate(SENSOR_PORTS)}
    return FrameProcessor(ProcessorSettings(sensor_ports=ports, **kw), load_hand_shape(DEMO / "hand.toml"),
                          load_calibration(DEMO / "calibration.toml"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--span-s", type=float, default=30.0, help="pre-roll span (default 30 s, the service's)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    if args.span_s <= 0 or args.repeats < 1:
        ap.error("--span-s must be > 0 and --repeats >= 1")
    pre = _preroll(args.span_s)
    warm_ms = []
    for _ in range(args.repeats):
        proc = _processor(camera_warmup_ns=25_000_000_000)
        t0 = time.process_time()
        proc.warm_clocks(pre)
        warm_ms.append((time.process_time() - t0) * 1e3)
    # the log's cost on the live path: three list appends per observation, against the clocks' own cost
    rows = list(zip(pre.stream.tolist(), pre.value.tolist(), pre.host_ns.tolist()))
    log = ClockLog()
    t0 = time.process_time()
    for s, v, h in rows:
        log.add(s, v, h)
    log_s = time.process_time() - t0
    proc = _processor()
    proc.warm_clocks(ClockPreroll(pre.stream[:0], pre.value[:0], pre.host_ns[:0], ""))
    observe = proc.clock.observe
    t0 = time.process_time()
    for s, v, h in rows:
        if s != CAMERA_STREAM:
            observe(s, v, h)
    clocks_s = time.process_time() - t0
    n_tracker = int((pre.stream != CAMERA_STREAM).sum())
    msg = S.preroll_to_proto(pre).SerializeToString()
    out = {
        "observations": len(pre),
        "span_s": round(pre.span_ns / 1e9, 2),
        "warm_cpu_ms": {"median": round(float(np.median(warm_ms)), 1), "max": round(float(max(warm_ms)), 1)},
        "log_add_ns_per_observation": round(log_s / len(rows) * 1e9, 1),
        "tracker_clock_ns_per_observation": round(clocks_s / n_tracker * 1e9, 1),
        "log_overhead_ratio": round(log_s / len(rows) / (clocks_s / n_tracker), 3),
        "message_bytes": len(msg),
        "config": {"units": 2, "records_hz": 720, "camera_fps": 60, "jitter": "gamma", "repeats": args.repeats},
    }
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
