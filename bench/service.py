"""Live load of the whole service: 60 fps depth + 6 sensors x 720 Hz, recording, at real-time pace.

The service runs on the mock devices playing fixtures/demo/session.mcap in a loop (raw tracker bytes
through the driver's decoder, depth frames as delivered), paced like live capture, recording with the
configured chunk compression, for ``--duration-s`` (a soak of several minutes by default). Reported:

- ``cpu_cores``: process CPU time / wall time, minus the mock playback thread (the simulated hardware:
  reading and decoding the fixture's compressed depth, which a real camera does not cost);
  ``cpu_cores_incl_mock`` without that subtraction;
- ``rss_mb_start`` (after a 10 s warm-up) and ``rss_mb_end``;
- ``latency_ms_p50/p99``: depth frame arrival -> its annotation leaving the sync+IK thread;
  ``latency_ms_p99_steady``/``_max_steady``: the same without the frames within ``SEAM_MS`` of the mock's
  loop seam (every ~4 s the fixture restarts; at the seam the merger holds items up to its stall time,
  100 ms, and frames wait for coverage: 2-3 % of all frames, so they alone set the plain p99);
- ``duration_s``: the measured span;
- ``per_thread``: CPU cores per thread (the mock playback thread included: ``cpu_cores`` subtracts it);
- ``floor_cores``: the floor measured in the same run after the service stopped (bench/floor.py: RVL
  encode, tracker decode and IK of the same session alone, per second of it), ``overhead_ratio`` =
  ``cpu_cores`` / ``floor_cores``;
- ``librealsense_depth_only_cores``: librealsense's own recorder on real depth frames at 60 fps, measured
  in the same run (bench/record_vs_librealsense.py's measurement; ``--no-librealsense`` skips it), and
  ``ratio`` = ``cpu_cores`` / that (the issue-18 goal: <= 0.5).

With ``--soak`` (issue 14 item 12: an hour at live pace with 60 s rotation) it also reports ``soak``: RSS
and CPU per minute, every status alert seen at the 1 s ticks (a false alarm is any alert: the mock devices
are healthy throughout), and whether every recorded file is finished and indexed (a summary with a chunk
index the plain mcap reader opens). The soak's command (not run in review sessions: it takes the hour)::

    PYTHONPATH=$PWD python bench/service.py --soak --duration-s 3600 --rotate-s 60 > bench/results/soak.json

Prints one JSON object. The machine is shared: compare with care, and with the cores it has.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(ROOT / "bench"))

from floor import measure_floor  # noqa: E402

from bighand_capture.checks.startup import run_checks  # noqa: E402
from bighand_capture.service.config import load_config  # noqa: E402
from bighand_capture.service.factory import build_service, with_overrides  # noqa: E402


def _slope_per_min(samples_1hz: list[float]) -> float:
    """Least-squares slope of samples taken once a second, per minute (0 when too few)."""
    if len(samples_1hz) < 3:
        return 0.0
    return float(np.polyfit(np.arange(len(samples_1hz), dtype=np.float64), np.asarray(samples_1hz), 1)[0] * 60.0)


class LatencyHistogram:
    """Latencies in 0.05 ms bins up to 10 s (the last bin holds anything later): percentiles to the bin's
    resolution in a fixed 1.6 MB, however long the run."""

    BIN_MS = 0.05

    def __init__(self, max_ms: float = 10_000.0) -> None:
        self.counts = np.zeros(int(max_ms / self.BIN_MS) + 1, np.int64)
        self.count = 0
        self.max_ms = 0.0

    def add(self, ms: float) -> None:
        self.counts[min(max(int(ms / self.BIN_MS), 0), len(self.counts) - 1)] += 1
        self.count += 1
        self.max_ms = max(self.max_ms, ms)

    def percentile(self, q: float) -> float | None:
        """The ``q``-th percentile, ms (the upper edge of its bin); None when empty."""
        if not self.count:
            return None
        k = int(np.searchsorted(np.cumsum(self.counts), q / 100.0 * self.count))
        return round((k + 1) * self.BIN_MS, 2)


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


SEAM_MS = 150.0  # frames this close after (or before) a loop seam of the mock session


def thread_cpu_s() -> dict[str, float]:
    """CPU seconds (user + system) of every live Python thread, by thread name (/proc/self/task)."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for t in threading.enumerate():
        try:
            with open(f"/proc/self/task/{t.native_id}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, TypeError):
            continue  # the thread ended meanwhile
        out[t.name] = out.get(t.name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration-s", type=float, default=300.0)
    ap.add_argument("--warmup-s", type=float, default=10.0)
    ap.add_argument("--soak", action="store_true", help="also report alerts, per-minute RSS/CPU and file integrity")
    ap.add_argument("--compression", default=None, help="override recording.compression")
    ap.add_argument("--rotate-s", type=float, default=None,
                    help="override recording.rotate_duration_s: mcap keeps one chunk index entry (~1.2 KB) per "
                         "40 ms chunk in memory until the file is finished, so RSS rises until each rotation")
    ap.add_argument("--no-librealsense", action="store_true", help="skip the librealsense reference")
    ap.add_argument("--fps", type=float, default=60.0, help="depth rate of the librealsense reference")
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench-service-"))
    cfg = with_overrides(load_config(ROOT / "fixtures" / "demo" / "config.toml"), recording_dir=out / "rec",
                         socket=out / "control.sock")
    if args.compression:
        from dataclasses import replace
        cfg = replace(cfg, recording=replace(cfg.recording, compression=args.compression))
    if args.rotate_s:
        from dataclasses import replace
        cfg = replace(cfg, recording=replace(cfg.recording, rotate_duration_s=args.rotate_s))
    _, loaded = run_checks(cfg)
    built = build_service(cfg, loaded.shape, loaded.calibration, pace="realtime", loop=True)
    svc, p = built.service, built.pipeline
    # fixed-size histograms, not per-frame lists: an hour's lists grew this process by ~0.5 MB/min, which the
    # soak's RSS slope then charged to the service
    lat_all, lat_steady = LatencyHistogram(), LatencyHistogram()
    recent_ms: deque[float] = deque(maxlen=3600)  # the last minute's frames, for the per-minute p99
    measuring = threading.Event()  # set after the warm-up
    world = built.world  # frames arrive at session time + playback offset + loops x the camera's shift
    emit = p._emit

    def emit_logged(results: list) -> None:  # the pipeline's own _emit, plus a note per frame
        now = p.clock_ns()
        if measuring.is_set():
            seam_ns = float(world.shift_ns["camera"])
            first_ns = float(world.first_ns + (world._start_offset_ns or 0))
            for r in results:
                if hasattr(r, "frame_host_ns"):
                    ms = (now - r.frame_host_ns) / 1e6
                    lat_all.add(ms)
                    recent_ms.append(ms)
                    phase_ms = ((r.frame_host_ns - first_ns) % seam_ns) / 1e6
                    if SEAM_MS < phase_ms < seam_ns / 1e6 - SEAM_MS:
                        lat_steady.add(ms)
        emit(results)

    p._emit = emit_logged
    svc.start()
    try:
        svc.handle({"cmd": "record.start", "subject": "bench", "session": "soak", "mode": "random"})
        time.sleep(args.warmup_s)
        rss0, cpu0, mock0, t0 = rss_mb(), cpu_s(), built.world.cpu_s, time.monotonic()
        th0 = thread_cpu_s()
        rss_samples = []
        measuring.set()
        alerts_seen: dict[str, dict[str, Any]] = {}  # key -> first message, level, ticks it was up
        per_min: list[dict[str, float]] = []
        minute_cpu, minute_t = cpu_s(), t0
        while time.monotonic() - t0 < args.duration_s:
            time.sleep(1.0)
            svc.tick()  # what the service's main loop does
            rss_samples.append(rss_mb())
            if args.soak:
                for a in svc.status()["alerts"]:
                    seen = alerts_seen.setdefault(a["key"], {"level": a["level"], "first_message": a["message"],
                                                             "first_at_s": round(time.monotonic() - t0, 1),
                                                             "ticks": 0})
                    seen["ticks"] += 1
                if time.monotonic() - minute_t >= 60.0:
                    c, now = cpu_s(), time.monotonic()
                    per_min.append({"t_s": round(now - t0), "rss_mb": round(rss_samples[-1], 1),
                                    "cpu_cores_incl_mock": round((c - minute_cpu) / (now - minute_t), 4),
                                    "latency_ms_p99": round(float(np.percentile(recent_ms, 99)), 1) if recent_ms else None,
                                    "load_avg_1m": round(os.getloadavg()[0], 2)})
                    minute_cpu, minute_t = c, now
        wall = time.monotonic() - t0
        th1 = thread_cpu_s()
        cpu, mock = cpu_s() - cpu0, built.world.cpu_s - mock0
        rss1 = rss_mb()
        st = svc.status()
    finally:
        svc.shutdown()
    result = {
        "cpu_cores": round((cpu - mock) / wall, 4),
        "cpu_cores_incl_mock": round(cpu / wall, 4),
        "rss_mb_start": round(rss0, 1),
        "rss_mb_end": round(rss1, 1),
        "rss_mb_max": round(max(rss_samples), 1),
        # growth over the second half of the soak (least-squares slope of the 1 s samples), so a warm-up
        # plateau is not mistaken for a leak
        "rss_mb_per_min_second_half": round(_slope_per_min(rss_samples[len(rss_samples) // 2 :]), 3),
        "latency_ms_p50": lat_all.percentile(50),
        "latency_ms_p99": lat_all.percentile(99),
        "latency_ms_p50_steady": lat_steady.percentile(50),
        "latency_ms_p99_steady": lat_steady.percentile(99),
        "latency_ms_max_steady": round(lat_steady.max_ms, 2),
        "frames_in_seams": lat_all.count - lat_steady.count,
        "duration_s": round(wall, 1),
        # per thread (includes the mock playback thread(s), which cpu_cores subtracts)
        "per_thread": {k: round((v - th0.get(k, 0.0)) / wall, 4) for k, v in sorted(th1.items())},
        "frames": st["sync"]["frames"],
        "paired": st["sync"]["paired"],
        "writer_overflow": st["recording"].get("overflow", 0) if st["recording"].get("active") else None,
        "sync_overflow": st["queues"]["sync"]["overflow"],
        "compression": cfg.recording.compression,
        "cpu_count": os.cpu_count(),
        "load_avg_1m": round(os.getloadavg()[0], 2),
    }
    # the references, measured now that the service has stopped (this process runs nothing else)
    floor = measure_floor(ROOT / "fixtures" / "demo" / "session.mcap", ROOT / "fixtures" / "demo" / "config.toml")
    result["floor_cores"] = floor["floor_cores"]
    result["floor_parts"] = floor["parts"]
    result["overhead_ratio"] = round(result["cpu_cores"] / floor["floor_cores"], 2)
    if not args.no_librealsense:
        from record_vs_librealsense import librealsense_cpu_ms_per_frame

        rs_cores = librealsense_cpu_ms_per_frame() * args.fps / 1000.0
        result["librealsense_depth_only_cores"] = round(rs_cores, 4)
        result["ratio"] = round(result["cpu_cores"] / rs_cores, 3)
    if args.soak:
        files = sorted((out / "rec").rglob("*.mcap"))
        bad = [f.name for f in files if not _finished_and_indexed(f)]
        result["soak"] = {"files": len(files), "files_not_finished_or_indexed": bad, "alerts": alerts_seen,
                          "false_alarms": len(alerts_seen), "per_minute": per_min}
    print(json.dumps(result))


def _finished_and_indexed(path: Path) -> bool:
    """True when the plain mcap reader finds ``path``'s summary with a chunk index (a finished file)."""
    from mcap.reader import make_reader
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - any failure to read the summary is an unfinished file
        return False
    return summary is not None and bool(summary.chunk_indexes)


if __name__ == "__main__":
    main()
