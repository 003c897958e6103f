"""kill -9 loss vs the chunk interval (issue 14 item 9), the ``kill9`` class of bench/faults.py.

Each trial starts the service in a child process (mock devices playing fixtures/demo/session.mcap at live
pace, in a loop), starts a recording once the mock plays on time (start-up leaves it seconds behind its
schedule, catching up), and kills the child with SIGKILL at a seeded random instant; the
file is then recovered (``recover_file``). Data lost, per device channel (each tracker unit's raw reads,
the depth frames): the kill instant minus the capture time of the first message the recovered file lacks
(its last message's capture time plus the channel's median spacing), in ms, clipped at 0. The bound is
the configured ``recording.chunk_max_duration_ms``; a trial survives when the recovered file opens and
every device channel lost at most that. Derived channels (IK samples, annotations: what replay rebuilds
from the raw ones) are reported, not bounded. Each trial also reads the killed file's whole chunks as
written: a chunk whose device data spans X ms of capture time held data X ms old just before it reached
the kernel, so ``chunks_over_bound`` checks every instant of the recording, not only the kill's (a
seeded kill lands in a rare long chunk with a small chance; the spans show one wherever it was). Both processes read CLOCK_MONOTONIC, the clock capture times
are in at live pace. Run alone: ``python bench/kill9.py --trials N`` prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402
from mcap.records import Channel, Chunk, Message  # noqa: E402
from mcap.stream_reader import StreamReader, breakup_chunk  # noqa: E402

from bighand_capture.recording import schemas as S  # noqa: E402
from bighand_capture.recording.recover import recover_file  # noqa: E402

CONFIG = ROOT / "fixtures" / "demo" / "config.toml"
KILL_AFTER_S = (1.0, 9.0)  # the kill instant after the recording starts: over two loop seams of the mock (3.98 s)

CHILD = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
from pathlib import Path
from bighand_capture.checks.startup import run_checks
from bighand_capture.service.config import load_config
from bighand_capture.service.factory import build_service, with_overrides
out = Path(sys.argv[3])
cfg = with_overrides(load_config(Path(sys.argv[2])), recording_dir=out / "rec", socket=out / "control.sock")
_, loaded = run_checks(cfg)
built = build_service(cfg, loaded.shape, loaded.calibration, pace="realtime", loop=True)
svc = built.service
svc.start()
t0 = time.monotonic()
while built.world.behind_ns > 20_000_000 or time.monotonic() - t0 < 3.0:  # the mock caught up since start-up
    time.sleep(0.1)
    svc.tick()
svc.handle({"cmd": "record.start", "subject": "kill9", "session": "s", "mode": "random"})
print(json.dumps({"chunk_max_duration_ms": cfg.recording.chunk_max_duration_ms,
                  "recording_started_ns": time.monotonic_ns()}), flush=True)
while True:  # the service's main loop, until killed
    time.sleep(1.0)
    svc.tick()
"""


def _device_times(topic: str, data: bytes) -> list[int]:
    """Capture ns of the device items in one message of ``topic`` (empty for a channel that is not a device's)."""
    if topic.startswith("/tracker/") and topic.endswith("/raw"):
        return list(S.message_class_for(topic).FromString(data).arrival_ns)
    if topic == S.TOPIC_DEPTH_META:
        return [S.message_class_for(topic).FromString(data).capture_ns]
    return []


def _is_derived(topic: str) -> bool:
    return topic == S.TOPIC_ANNOTATION or topic.endswith("/samples")


def _capture_times(path: Path) -> dict[str, np.ndarray]:
    """Capture ns (CLOCK_MONOTONIC) of every device item per channel of a recovered file, plus the log
    times (capture) of the derived channels."""
    times: dict[str, list[int]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = next((m.metadata for m in reader.iter_metadata() if m.name == "session"), {})
        offset = int(meta.get("realtime_offset_ns", "0"))  # log time = capture + offset
        f.seek(0)
        reader = make_reader(f)
        for _, channel, msg in reader.iter_messages():
            topic = channel.topic
            if _is_derived(topic):
                times.setdefault(topic, []).append(msg.log_time - offset)
            elif dev := _device_times(topic, msg.data):
                times.setdefault(topic, []).extend(dev)
    return {k: np.sort(np.asarray(v, dtype=np.int64)) for k, v in times.items()}


def chunk_spans_ms(path: Path) -> list[float]:
    """Capture-time span (ms) of the device data in each whole chunk of ``path`` as written (read up to
    where the kill cut it). A chunk spanning X ms held data X ms old just before it reached the kernel:
    a kill then would have lost X ms, so this checks every instant of the recording, not only the kill's."""
    spans: list[float] = []
    topics: dict[int, str] = {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, emit_chunks=True).records:
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Chunk):
                    inner = breakup_chunk(rec)
                    topics.update((c.id, c.topic) for c in inner if isinstance(c, Channel))
                    t = [x for m in inner if isinstance(m, Message) for x in _device_times(topics.get(m.channel_id, ""), m.data)]
                    if t:
                        spans.append((max(t) - min(t)) / 1e6)
        except Exception:  # noqa: BLE001 - the file ends where the kill cut it: the whole chunks before count
            pass
    return spans


def _trial(tmp: Path, delay_s: float, index: int) -> dict[str, Any]:
    out = tmp / f"kill9-{index}"
    out.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(ROOT), str(CONFIG), str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        if not line:
            return {"trial": index, "survived": False, "error": f"child exited {proc.wait()} before recording"}
        started = json.loads(line)
        time.sleep(delay_s)  # the seeded random instant (the child runs on its own meanwhile)
        kill_ns = time.monotonic_ns()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
        if proc.stdout:
            proc.stdout.close()
    files = sorted((out / "rec").rglob("*.mcap"))
    src = files[-1]  # the file being written (one per 600 s of rotation: the first)
    rep = recover_file(src, out / "recovered.mcap")
    times = _capture_times(out / "recovered.mcap")
    bound = float(started["chunk_max_duration_ms"])
    device: dict[str, float] = {}
    derived: dict[str, float] = {}
    for topic, t in times.items():
        spacing = float(np.median(np.diff(t[-200:]))) if len(t) > 2 else 0.0
        lost_ms = max(0.0, (kill_ns - (int(t[-1]) + spacing)) / 1e6) if len(t) else float("inf")
        (derived if _is_derived(topic) else device)[topic] = round(lost_ms, 2)
    spans = chunk_spans_ms(src)
    return {"trial": index, "kill_after_recording_start_ms": round((kill_ns - started["recording_started_ns"]) / 1e6, 1),
            "messages_recovered": int(sum(rep.messages_recovered.values())), "lost_ms": device,
            "derived_lost_ms": derived, "bound_ms": bound, "chunks": len(spans),
            "chunk_span_ms_max": round(max(spans, default=0.0), 2),
            "chunks_over_bound": sum(x > bound for x in spans),
            "survived": bool(device) and max(device.values()) <= bound}


def kill9(tmp: Path, trials: int, seed: int) -> dict[str, Any]:
    """``trials`` kill -9s at seeded random instants; the summary plus each trial."""
    rng = random.Random(seed)
    runs = [_trial(tmp, rng.uniform(*KILL_AFTER_S), i) for i in range(trials)]
    losses = [v for r in runs for v in r.get("lost_ms", {}).values()]
    per_channel: dict[str, float] = {}
    for r in runs:
        for topic, v in r.get("lost_ms", {}).items():
            per_channel[topic] = max(per_channel.get(topic, 0.0), v)
    failed = sum(not r["survived"] for r in runs)
    verdict = (f"kill -9 loss <= one chunk interval in every trial ({len(runs)})" if runs and not failed
               else f"kill -9 loss above one chunk interval in {failed} of {len(runs)} trials")
    return {"injected": len(runs), "survived": sum(r["survived"] for r in runs),
            "bound_ms": runs[0].get("bound_ms") if runs else None,
            "max_loss_ms": max(losses) if losses else None,
            "max_derived_loss_ms": max((v for r in runs for v in r.get("derived_lost_ms", {}).values()), default=None),
            "max_loss_ms_per_channel": per_channel,
            "chunks": sum(r.get("chunks", 0) for r in runs),
            "chunk_span_ms_max": max((r.get("chunk_span_ms_max", 0.0) for r in runs), default=None),
            "chunks_over_bound": sum(r.get("chunks_over_bound", 0) for r in runs),
            "verdict": verdict, "trials": runs}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=14)
    args = ap.parse_args()
    if args.trials < 1:
        ap.error("--trials must be >= 1")
    with tempfile.TemporaryDirectory(prefix="bighand-kill9-") as d:
        print(json.dumps({"bench": "kill9", "seed": args.seed} | kill9(Path(d), args.trials, args.seed), indent=1))


if __name__ == "__main__":
    main()
