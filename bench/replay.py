"""Whole-pipeline replay speed: decode, timing, sync, IK and writing of the demo session's raw channels.

First records the bundled session through the service (mock devices, as fast as they go), then replays
that recording with ``bighand-capture replay``'s code (``service.replay.replay_recording``), several times;
``realtime_factor`` = session duration / wall time of the best run (``cpu_realtime_factor`` uses process
CPU time instead, less sensitive to other load on this shared machine). ``cpu_cores``: process CPU seconds
per second of session (the cores replay would need at live pace), ``per_thread`` splits it into the
replaying thread (decode, timing, sync, IK) and the rest (the writer thread); ``floor_cores``: the floor
measured in the same run (bench/floor.py: tracker decode and IK of the same session alone; replay copies
the encoded depth frames, so no RVL encode), ``overhead_ratio`` = ``cpu_cores`` / ``floor_cores``.
Prints one JSON object.
"""

from __future__ import annotations

import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(ROOT / "bench"))

from floor import measure_floor  # noqa: E402

from bighand_capture.service.replay import replay_recording  # noqa: E402


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> None:
    out = Path(tempfile.mkdtemp(prefix="bench-replay-"))
    src = ROOT / "fixtures" / "demo" / "session.mcap"
    cfg = ROOT / "fixtures" / "demo" / "config.toml"
    replay_recording(src, out / "warm.mcap", config=cfg)  # warm-up: imports, numba cache load
    runs = []
    for i in range(3):
        c0, m0, t0 = cpu_s(), time.thread_time(), time.perf_counter()
        res = replay_recording(src, out / f"r{i}.mcap", config=cfg)
        runs.append((time.perf_counter() - t0, cpu_s() - c0, res.session_s, res.frames, time.thread_time() - m0))
    wall, cpu, session_s, frames, main_cpu = min(runs)
    floor = measure_floor(src, cfg, encode=False)
    print(json.dumps({
        "realtime_factor": round(session_s / wall, 2),
        "cpu_realtime_factor": round(session_s / cpu, 2),
        "session_s": round(session_s, 2),
        "wall_s_best": round(wall, 3),
        "frames": frames,
        "cpu_cores": round(cpu / session_s, 4),
        "floor_cores": floor["floor_cores"],
        "floor_parts": floor["parts"],
        "overhead_ratio": round(cpu / session_s / floor["floor_cores"], 2),
        "per_thread": {"replay": round(main_cpu / session_s, 4), "writer_and_rest": round((cpu - main_cpu) / session_s, 4)},
        "cpu_count": os.cpu_count(),
        "load_avg_1m": round(os.getloadavg()[0], 2),
    }))


if __name__ == "__main__":
    main()
