"""How long `systemctl stop` takes: SIGTERM to exit of `bighand-capture run` while recording.

Runs the service on the demo config (mock devices, real-time pace, looping; socket and recordings in a
temporary directory) as its own process, starts a recording, waits until it holds ``--record-s`` seconds
of depth frames, sends SIGTERM and measures the wall time until the process has exited; then checks that
the recording was finished (summary and index written: `inspect` says whole). Repeated ``--runs`` times.
Prints one JSON object; the committed copy is bench/results/sigterm_stop.json.
Usage: python bench/sigterm_stop.py [--runs 3] [--record-s 5]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bighand_capture.recording.inspection import inspect_recording  # noqa: E402
from bighand_capture.control.socket_protocol import ControlClient, ControlClientError  # noqa: E402


def _config(tmp: Path) -> Path:
    """The demo config with absolute fixture paths and the socket/recordings inside ``tmp``."""
    demo = ROOT / "fixtures" / "demo"
    text = (demo / "config.toml").read_text()
    for name in ("session.mcap", "hand.toml", "calibration.toml"):
        text = text.replace(f'"{name}"', f'"{demo / name}"')
    text = text.replace("~/.cache/bighand-capture-demo/recordings", str(tmp / "rec"))
    text = text.replace("~/.cache/bighand-capture-demo/control.sock", str(tmp / "control.sock"))
    path = tmp / "config.toml"
    path.write_text(text)
    return path


def _call(sock: Path, cmd: str, **kw: object) -> dict:
    with ControlClient(sock) as c:
        return c.call(cmd, **kw)


def _wait(cond, timeout_s: float, what: str) -> None:  # noqa: ANN001 - a predicate
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if cond():
                return
        except (ControlClientError, OSError):
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.1)


def one_run(record_s: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-sigterm-") as d:
        tmp = Path(d)
        cfg = _config(tmp)
        sock = tmp / "control.sock"
        proc = subprocess.Popen([sys.executable, "-m", "bighand_capture.cli.main", "--log-level", "WARNING",
                                 "run", "--config", str(cfg)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            _wait(lambda: _call(sock, "status")["service"]["state"] == "running", 120, "the service")
            _call(sock, "record.start", subject="bench", session="sigterm")
            _wait(lambda: (_call(sock, "status")["recording"].get("depth_frames") or 0) >= 60 * record_s,
                  120, "the recording's frames")
            t0 = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(timeout=120)
            stop_s = time.monotonic() - t0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        files = sorted((tmp / "rec" / "bench" / "sigterm").glob("*.mcap"))
        report = inspect_recording(files) if files else {"ok": False, "depth": {"frames": 0}}
        return {"stop_s": round(stop_s, 3), "exit_code": rc, "recording_whole": bool(report["ok"]),
                "frames": report["depth"]["frames"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--record-s", type=float, default=5.0)
    args = ap.parse_args()
    runs = [one_run(args.record_s) for _ in range(args.runs)]
    stops = sorted(r["stop_s"] for r in runs)
    print(json.dumps({"stop_s_median": stops[len(stops) // 2], "stop_s_max": stops[-1], "runs": runs,
                      "record_s": args.record_s, "cpu_count": os.cpu_count(),
                      "load_avg_1m": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
