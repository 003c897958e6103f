"""The daemon as systemd runs it (`bighand-capture run` in a subprocess): SIGTERM and SIGKILL mid-recording."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bighand_capture.recording.inspection import inspect_recording
from bighand_capture.recording.recover import recover_file
from bighand_capture.control.socket_protocol import ControlClient, ControlClientError
from tests.e2e.conftest import wait_for


def _status(sock: Path) -> dict | None:
    try:
        with ControlClient(sock, timeout_s=5) as c:
            return c.call("status")
    except ControlClientError:
        return None


@pytest.fixture
def daemon(make_config, tmp_path: Path):
    cfg = make_config(pace="realtime", loop=True)
    sock = tmp_path / "run" / "control.sock"
    log = open(tmp_path / "daemon.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "bighand_capture.cli.main", "--log-level", "INFO", "run",
                             "--config", str(cfg)], stdout=log, stderr=subprocess.STDOUT,
                            env={**os.environ, "NOTIFY_SOCKET": ""})
    try:
        # the socket answers while the service is still "starting" (record start: not_ready): wait for running
        wait_for(lambda: ((_status(sock) or {}).get("service", {}).get("state") == "running"
                          or proc.poll() is not None), what="the daemon to be running")
        assert proc.poll() is None, (tmp_path / "daemon.log").read_text()
        yield proc, sock, tmp_path
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(30)
        log.close()


def _record_a_while(sock: Path) -> Path:
    with ControlClient(sock) as c:
        r = c.call("record.start", subject="s01", session="sig", mode="schemed")
        c.call("mark", text="before the signal")
    # frames recorded and annotated, annotations in chunks handed to the kernel (what a kill -9 keeps; a
    # record start first feeds the clock pre-roll: ~0.5 s of CPU, and a loaded machine lags the writer)
    wait_for(lambda: ((_status(sock) or {}).get("recording", {}).get("depth_frames") or 0) > 40
             and ((_status(sock) or {}).get("recording", {}).get("durable_annotations") or 0) > 0,
             what="frames being recorded and annotated")
    return Path(r["directory"]) / "sig.mcap"


def test_sigterm_finishes_the_open_file(daemon) -> None:
    proc, sock, tmp = daemon
    path = _record_a_while(sock)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 0, (tmp / "daemon.log").read_text()
    report = inspect_recording([path])
    assert report["ok"], report["integrity"]  # summary and index written: a whole file
    assert report["depth"]["frames"] > 40
    assert report["frames"]["annotations"] > 0
    assert not sock.exists()  # the socket is removed on the way out


def test_sigkill_then_recover(daemon) -> None:
    proc, sock, tmp = daemon
    path = _record_a_while(sock)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    broken = inspect_recording([path])
    assert not broken["ok"]  # no summary: the process died mid-file
    out = tmp / "recovered.mcap"
    rep = recover_file(path, out).to_dict()
    assert rep["messages_recovered"] > 0
    fixed = inspect_recording([out])
    assert fixed["ok"]
    assert fixed["depth"]["frames"] >= 30
    assert fixed["frames"]["annotations"] > 0
