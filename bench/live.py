"""CPU of the live view (Foxglove WebSocket server) on the running service, in one run on the mock devices.

The service runs on the mock devices playing fixtures/demo/session.mcap in a loop at real-time pace (60 fps
depth, 6 x 720 Hz tracker). Phases of ``--phase-s`` each, one after the other in this process:

- not recording: ``off`` (no live server), ``idle`` (server listening, no client), ``one_client`` (one
  client subscribed to every channel, full-resolution depth both as RVL and as foxglove.RawImage),
  ``one_client_layout`` (one client subscribed to what the shipped layout reads:
  bighand_capture/live/layout.py on foxglove/bighand-layout.json);
- recording (RVL, the default): ``off_recording`` (no live server) then, with the live server,
  ``one_client_recording`` and ``one_client_layout_recording``: the recording's writer hands the live
  view the depth, annotation and skeleton bytes it wrote, so they are not encoded twice.

The client is another process (tests/live/fgclient.py, the wire protocol), so its own CPU is not counted.

Reported, per phase (``ratio_to_off``: the phase's ``cpu_cores`` over its baseline's, ``off`` or
``off_recording``, measured minutes apart in this run: the figure to compare across runs):

- ``cpu_cores``: the service process's CPU time / wall time, minus the mock playback thread (the simulated
  hardware, as bench/service.py); the difference between phases is the live view's cost, within the
  noise of a shared machine;
- ``live_cpu_cores``: CPU of the threads the live view adds (its publisher thread and foxglove-sdk's
  native server threads, read per thread from /proc/self/task): the figure the <= 0.03 core target is
  about, not blurred by the other threads' noise (the hooks in the capture threads, a queue put per
  item only while a client subscribed, and, while recording, the writer thread's hand-over of its bytes
  are not in it: ``live_cost_cores`` = ``cpu_cores`` - the baseline's has them, with the noise);
- ``frames_to_client_per_s`` (client phases): full-resolution depth frames the client received per second,
  and ``messages_per_s`` per topic.

Prints one JSON object. The machine is shared: compare with care, and with the cores it has.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.service import cpu_s  # noqa: E402
from bighand_capture.live.layout import layout_topics  # noqa: E402
from bighand_capture.live.server import TOPICS, LiveServer  # noqa: E402
from bighand_capture.live.settings import LiveConfig  # noqa: E402
from bighand_capture.recording import schemas as S  # noqa: E402
from bighand_capture.checks.startup import run_checks  # noqa: E402
from bighand_capture.service.config import load_config  # noqa: E402
from bighand_capture.service.factory import build_service, with_overrides  # noqa: E402

LAYOUT_TOPICS = layout_topics()
BASELINE = {"idle": "off", "one_client": "off", "one_client_layout": "off", "one_client_recording": "off_recording",
            "one_client_layout_recording": "off_recording"}

CLIENT = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, sys.argv[1])
    from tests.live.fgclient import FoxgloveClient
    url, topics, seconds = sys.argv[2], json.loads(sys.argv[3]), float(sys.argv[4])
    counts = {t: 0 for t in topics}
    with FoxgloveClient(url, max_queue=None) as c:
        c.wait_channels(set(topics))
        c.subscribe(topics)
        print("subscribed", flush=True)
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            m = c.recv()
            if m is not None:
                counts[m[0]] += 1
        wall = time.monotonic() - t0
    print(json.dumps({"wall_s": wall, "counts": counts}), flush=True)
""")


def task_cpu_s() -> dict[int, float]:
    """CPU seconds (user + system) of every thread of this process, Python or native, by thread id."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[int, float] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the thread ended meanwhile
        out[int(tid)] = (int(fields[11]) + int(fields[12])) / tick
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--phase-s", type=float, default=30.0)
    ap.add_argument("--warmup-s", type=float, default=10.0)
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench-live-"))
    cfg = with_overrides(load_config(ROOT / "fixtures" / "demo" / "config.toml"), recording_dir=out / "rec",
                         socket=out / "control.sock")
    cfg = replace(cfg, live=LiveConfig(enabled=False))
    _, loaded = run_checks(cfg)
    built = build_service(cfg, loaded.shape, loaded.calibration, pace="realtime", loop=True)
    svc, p = built.service, built.pipeline
    python_tids = set()  # every thread of the service before the live view: what is not the live view's

    def record_start(session: str) -> None:
        before = set(task_cpu_s())
        svc.record_start("bench", session, "schemed", force=True)
        # the threads the recording started (its writer) are the service's, not the live view's; counted by
        # thread id, since threading.enumerate() also lists foxglove-sdk's native threads once they have
        # called into Python (its listener callbacks: dummy threads), which made them the service's
        python_tids.update(set(task_cpu_s()) - before)

    results: dict[str, dict] = {}

    def phase(name: str, client_topics: list[str] | None = None) -> None:
        client = None
        if client_topics is not None:
            client = subprocess.Popen([sys.executable, "-c", CLIENT, str(ROOT), f"ws://127.0.0.1:{live.port}",
                                       json.dumps(client_topics), str(args.phase_s)],
                                      stdout=subprocess.PIPE, text=True)
            assert client.stdout is not None
            assert client.stdout.readline().strip() == "subscribed"
        cpu0, mock0, tasks0, t0 = cpu_s(), built.world.cpu_s, task_cpu_s(), time.monotonic()
        while time.monotonic() - t0 < args.phase_s:
            time.sleep(1.0)
            svc.tick()  # what the service's main loop does (status once a second: /status)
        wall = time.monotonic() - t0
        cpu, mock, tasks1 = cpu_s() - cpu0, built.world.cpu_s - mock0, task_cpu_s()
        live_cpu = sum(v - tasks0.get(tid, 0.0) for tid, v in tasks1.items() if tid not in python_tids)
        live_tid = live._thread.native_id if live is not None and live._thread is not None else None
        publisher = tasks1.get(live_tid, 0.0) - tasks0.get(live_tid, 0.0) if live_tid else 0.0
        r = {"cpu_cores": round((cpu - mock) / wall, 4), "live_cpu_cores": round(live_cpu / wall, 4),
             "live_publisher_thread_cpu_cores": round(publisher / wall, 4),
             "live_server_threads_cpu_cores": round((live_cpu - publisher) / wall, 4)}
        if client is not None:
            line, _ = client.communicate(timeout=60)
            got = json.loads(line)
            r["frames_to_client_per_s"] = round(got["counts"].get(S.TOPIC_DEPTH_COMPRESSED,
                                                                  got["counts"].get(S.TOPIC_DEPTH_PREVIEW, 0))
                                                / got["wall_s"], 2)
            r["messages_per_s"] = {t: round(n / got["wall_s"], 2) for t, n in got["counts"].items()}
        results[name] = r

    svc.start()
    live = None
    try:
        time.sleep(args.warmup_s)
        python_tids.update(task_cpu_s())
        phase("off")
        record_start("off")  # a recording with no live view
        phase("off_recording")
        p.stop_recording("bench phase over")
        live = LiveServer(replace(cfg.live, enabled=True, port=0), lambda: built.processor.calibration,
                          clock_ns=p.clock_ns)
        live.start()
        p.live = live
        phase("idle")
        phase("one_client", list(TOPICS))
        phase("one_client_layout", LAYOUT_TOPICS)
        st = svc.status()
        record_start("live")  # its writer hands the live view its bytes
        phase("one_client_recording", list(TOPICS))
        phase("one_client_layout_recording", LAYOUT_TOPICS)
        st_rec = svc.status()
        p.stop_recording("bench over")
    finally:
        svc.shutdown()  # stops the live server with the pipeline
        shutil.rmtree(out, ignore_errors=True)  # ~9 MB/s of recording
    for name, base in BASELINE.items():
        r, b = results[name], results[base]
        r["ratio_to_off"] = round(r["cpu_cores"] / b["cpu_cores"], 3)
        r["live_cost_cores"] = round(r["cpu_cores"] - b["cpu_cores"], 4)
    devices = {d["name"]: {"drops": d["drops"], "overflow": d["overflow"]} for d in st_rec["devices"]}
    print(json.dumps({
        "cpu_cores": {k: v["cpu_cores"] for k, v in results.items()},
        "ratio_to_off": {k: results[k]["ratio_to_off"] for k in BASELINE},
        "live_cost_cores": {k: results[k]["live_cost_cores"] for k in BASELINE},
        "live_cpu_cores": {k: v["live_cpu_cores"] for k, v in results.items()},
        "frames_to_client_per_s": results["one_client"]["frames_to_client_per_s"],
        "layout_topics": LAYOUT_TOPICS,
        "phases": results,
        "live_status": st["live"],
        "live_status_recording": st_rec["live"],
        "recording_dropped": st_rec.get("recording", {}).get("dropped"),
        "capture": {"devices": devices, "sync_overflow": st_rec["queues"]["sync"]["overflow"]},
        "phase_s": args.phase_s,
        "cpu_count": os.cpu_count(),
        "load_avg_1m": round(os.getloadavg()[0], 2),
    }))


if __name__ == "__main__":
    main()
