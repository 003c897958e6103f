"""Fault and abuse campaign (issue 14), repeatable: per fault class, how many were injected, how many the
system survived, and how much data was lost.

Classes (each against the real code: the control server over a real Unix socket, the CLI tools in child
processes on hostile copies of fixtures/demo/session.mcap):

- ``control_idle_connections``: N idle connections held open, then the operator's ``status`` and
  ``record.stop``; a lock-out is an operator request that fails.
- ``control_pipelining``: one client writes 20,000 requests in one go while the server is held busy;
  reported: how many of its requests were answered before another client's single request.
- ``control_connect_burst``: 200 simultaneous connects while the server is busy; refused connects.
- ``control_hostile_json``: over-deep JSON, 5000-digit numbers, huge ids; survived = a bad_json /
  bad_request answer with no traceback logged.
- ``memory_bombs``: a 33 KB zstd chunk declaring 1 GiB, a zstd frame header lying about its size, a depth
  frame declaring 30000x30000 (plus invalid protobuf and a JSON channel on known topics) through inspect,
  recover, replay and export; survived = no traceback and the child's peak RSS below ``RSS_CAP_MB``; data
  lost = messages of the intact part the tool did not get (recover: messages written vs the clean file's).
- ``corrupt_length``: a record length field overwritten (the header with 2^63, seeded random chunks with
  seeded random values), with and without the summary; data lost = messages beyond the corrupted chunk's.
- ``truncation``: the file cut at seeded random offsets; data lost = messages beyond the cut chunk's.

- ``kill9``: the service recording from mock devices at live pace, killed with SIGKILL at seeded random
  instants (bench/kill9.py); data lost per device channel vs ``recording.chunk_max_duration_ms``, and the
  capture span of every chunk written; ``verdict`` says whether every trial kept the bound.

Not covered here: hardware-path faults (items 2, 6, 11: the trakSTAR driver). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import socket
import struct
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcap.records import Message  # noqa: E402

from bighand_capture.recording.reader import scan_records  # noqa: E402
from bighand_capture.recording.recover import recover_file  # noqa: E402
from bighand_capture.control.socket_protocol import MAX_CONNECTIONS, ControlClient, ControlClientError, ControlServer  # noqa: E402
from kill9 import kill9  # noqa: E402  (bench/kill9.py, beside this file)

from bighand_capture.sim.faults import (  # noqa: E402
    GatedHandler,
    bad_messages,
    chunk_message_counts,
    connect_burst,
    lying_zstd_chunk,
    run_tool,
    splice_after_header,
    zstd_bomb_chunk,
)

DEMO = ROOT / "fixtures" / "demo" / "session.mcap"
CONFIG = ROOT / "fixtures" / "demo" / "config.toml"
RSS_CAP_MB = 512


class _Tracebacks(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.count += record.exc_info is not None or record.levelno >= logging.ERROR


def control_faults(tmp: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    # idle connections
    gated = GatedHandler()
    server = ControlServer(tmp / "c.sock", gated)
    server.start()
    try:
        idle = []
        n_idle = 2 * MAX_CONNECTIONS
        for i in range(n_idle):
            c = ControlClient(server.path, timeout_s=10).connect()
            c.call("status", id=i)
            idle.append(c)
        failures = 0
        for cmd in ("status", "record.stop") * 10:
            try:
                with ControlClient(server.path, timeout_s=10) as op:
                    op.call(cmd)
            except ControlClientError:
                failures += 1
        for c in idle:
            c.close()
        out["control_idle_connections"] = {"injected": n_idle, "operator_requests": 20,
                                           "survived": 20 - failures, "lockouts": failures,
                                           "connections_evicted": server.connections_evicted}
        # pipelining
        n = 20_000
        with socket.socket(socket.AF_UNIX) as hog, socket.socket(socket.AF_UNIX) as other:
            hog.connect(str(server.path))
            other.connect(str(server.path))
            hog.sendall(b'{"cmd":"status","id":"gate"}\n')
            gated.entered.wait(10)
            sender = threading.Thread(target=hog.sendall, args=(b'{"cmd":"status","id":1}\n' * n,))
            sender.start()
            other.sendall(b'{"cmd":"status","id":"other"}\n')
            gated.release.set()
            buf = b""
            while b"\n" not in buf:
                buf += other.recv(4096)
            before = gated.order.index("other") - gated.order.index("gate") - 1
            got = b""
            while got.count(b"\n") < n + 1:
                got += hog.recv(1 << 16)
            sender.join()
        out["control_pipelining"] = {"injected": n, "survived": int(got.count(b'"id":1}') == n),
                                     "hog_requests_answered_before_other_client": before, "lockouts": 0}
    finally:
        gated.release.set()
        server.stop()
    # connect burst
    gated = GatedHandler()
    server = ControlServer(tmp / "b.sock", gated)
    server.start()
    socks: list[socket.socket] = []
    try:
        first = socket.socket(socket.AF_UNIX)
        first.connect(str(server.path))
        first.sendall(b'{"cmd":"status","id":"gate"}\n')
        gated.entered.wait(10)
        refused = connect_burst(server.path, 200, socks)
        gated.release.set()
        with ControlClient(server.path, timeout_s=10) as op:
            op.call("status")
        first.close()
        out["control_connect_burst"] = {"injected": 200, "survived": 200 - refused, "refused": refused,
                                        "lockouts": 0}
    finally:
        for s in socks:
            s.close()
        gated.release.set()
        server.stop()
    # hostile JSON
    tb = _Tracebacks()
    logging.getLogger("bighand_capture.control.socket_protocol").addHandler(tb)
    server = ControlServer(tmp / "j.sock", lambda r: {"cmd": r["cmd"]})
    server.start()
    lines = [b"[" * 60_000, b'{"cmd":"status","x":' + b"[" * 30_000 + b"]" * 30_000 + b"}",
             b'{"cmd":"status","id":' + b"9" * 5000 + b"}", b'{"cmd":"status","id":"' + b"x" * 10_000 + b'"}']
    ok = 0
    try:
        with ControlClient(server.path, timeout_s=10) as c:
            for line in lines:
                r = c.send_raw(line)
                ok += (not r["ok"]) and r["error"]["code"] in ("bad_json", "bad_request")
            c.call("status")
    finally:
        server.stop()
        logging.getLogger("bighand_capture.control.socket_protocol").removeHandler(tb)
    out["control_hostile_json"] = {"injected": len(lines), "survived": ok, "tracebacks_logged": tb.count}
    return out


def _run_tool(tmp: Path, *args: str) -> tuple[int, int, str, str]:
    code, rss, out, err = run_tool(tmp, *args, cwd=ROOT)
    return code, rss >> 20, out, err


def _tool_runs(tmp: Path, src: Path) -> dict[str, tuple[int, int, str, str]]:
    return {
        "inspect": _run_tool(tmp, "inspect", str(src), "--json"),
        "recover": _run_tool(tmp, "recover", str(src), "-o", str(tmp / f"{src.stem}.rec.mcap"), "--json"),
        "replay": _run_tool(tmp, "replay", str(src), "--out", str(tmp / f"{src.stem}.rep.mcap"), "--config",
                            str(CONFIG), "--json"),
        "export": _run_tool(tmp, "export", str(src), "-o", str(tmp / f"{src.stem}.exp")),
    }


def memory_bombs(tmp: Path) -> dict[str, Any]:
    clean = _tool_runs(tmp, DEMO)
    clean_recovered = json.loads(clean["recover"][2])["messages_recovered"]
    clean_frames = json.loads(clean["replay"][2])["frames"]
    files = {
        "zstd_chunk_1GiB": [zstd_bomb_chunk(1 << 30)],
        "zstd_frame_header_lies_256MiB": [lying_zstd_chunk(256 << 20)],
        "depth_30000x30000_and_bad_protobuf": bad_messages(),
    }
    runs: list[dict[str, Any]] = []
    for name, records in files.items():
        path = tmp / f"{name}.mcap"
        splice_after_header(DEMO, path, records)
        for tool, (code, rss_mb, out, err) in _tool_runs(tmp, path).items():
            lost = None
            if tool == "recover" and code == 0:
                got = json.loads(out)["messages_recovered"]
                lost = max(0, clean_recovered - got + sum(isinstance(r, Message) for r in records))
            elif tool == "replay" and code == 0:
                lost = clean_frames - json.loads(out)["frames"]
            survived = "Traceback" not in err and rss_mb < RSS_CAP_MB and (code == 0 or tool == "inspect")
            runs.append({"file": name, "file_bytes": path.stat().st_size, "tool": tool, "exit": code,
                         "peak_rss_mb": rss_mb, "survived": survived, "messages_or_frames_lost": lost})
    return {"injected": len(runs), "survived": sum(r["survived"] for r in runs), "rss_cap_mb": RSS_CAP_MB,
            "max_peak_rss_mb": max(r["peak_rss_mb"] for r in runs),
            "clean_peak_rss_mb": {t: v[1] for t, v in clean.items()}, "runs": runs}


def corrupt_and_truncate(tmp: Path, trials: int, seed: int) -> dict[str, Any]:
    rng = random.Random(seed)
    data = DEMO.read_bytes()
    chunks = chunk_message_counts(DEMO)
    total = sum(isinstance(r, Message) for r in scan_records(DEMO))
    data_end = chunks[-1][0] + 9 + struct.unpack_from("<Q", data, chunks[-1][0] + 1)[0]
    cases: list[tuple[str, int, int, int, bool]] = [("header_2^63", 8, 2**63, 0, True)]
    for _ in range(trials):
        k = rng.randrange(len(chunks))
        cases.append((f"chunk{k}", chunks[k][0], rng.choice([2**63, 2**40 + rng.randrange(1 << 20),
                                                              rng.randrange(1, 1 << 16)]), chunks[k][1],
                      rng.random() < 0.5))
    corrupt: list[dict[str, Any]] = []
    for name, at, value, ideal_lost, keep_summary in cases:
        bad = bytearray(data if keep_summary else data[:data_end])
        struct.pack_into("<Q", bad, at + 1, value)
        src = tmp / "corrupt.mcap"
        src.write_bytes(bytes(bad))
        rep = recover_file(src, tmp / "corrupt.out.mcap")
        kept = sum(rep.messages_recovered.values())
        lost = total - kept
        corrupt.append({"case": name, "length": value, "summary": keep_summary, "kept": kept,
                        "lost": lost, "lost_beyond_the_corrupt_record": lost - ideal_lost})
    truncated: list[dict[str, Any]] = []
    for _ in range(trials):
        cut = rng.randrange(chunks[0][0], data_end)
        src = tmp / "cut.mcap"
        src.write_bytes(data[:cut])
        rep = recover_file(src, tmp / "cut.out.mcap")
        kept = sum(rep.messages_recovered.values())
        whole_before = sum(n for off, n in chunks if off + 9 + struct.unpack_from("<Q", data, off + 1)[0] <= cut)
        truncated.append({"cut_at": cut, "kept": kept, "messages_in_whole_chunks_before_cut": whole_before,
                          "lost_beyond_the_cut_chunk": max(0, whole_before - kept)})
    return {
        "corrupt_length": {"injected": len(corrupt),
                           "survived": sum(c["lost_beyond_the_corrupt_record"] <= 0 for c in corrupt),
                           "messages_total": total, "trials": corrupt},
        "truncation": {"injected": len(truncated),
                       "survived": sum(t["lost_beyond_the_cut_chunk"] == 0 for t in truncated),
                       "trials": truncated},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10, help="corrupt-length and truncation trials each")
    ap.add_argument("--kill9-trials", type=int, default=10, help="kill -9 trials (about 10 s each)")
    ap.add_argument("--seed", type=int, default=14)
    args = ap.parse_args()
    if args.trials < 0 or args.kill9_trials < 0:
        ap.error("--trials and --kill9-trials must be >= 0")
    logging.basicConfig(level=logging.CRITICAL)
    with tempfile.TemporaryDirectory(prefix="bighand-faults-") as d:
        tmp = Path(d)
        result: dict[str, Any] = {"bench": "faults", "seed": args.seed}
        result |= control_faults(tmp)
        result["memory_bombs"] = memory_bombs(tmp)
        result |= corrupt_and_truncate(tmp, args.trials, args.seed)
        result["kill9"] = kill9(tmp, args.kill9_trials, args.seed)
    result["lockouts"] = sum(v.get("lockouts", 0) for v in result.values() if isinstance(v, dict))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
