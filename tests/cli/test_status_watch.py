"""`status --watch` as an operator leaves it running: it survives a service restart, waits for a
service not started yet, says since when it is away, prints when stdout is not a terminal, and refuses
an interval that would spin."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from bighand_capture.cli.control import _Watcher
from bighand_capture.cli.main import main
from bighand_capture.control.socket_protocol import ControlServer

STATUS = {"service": {"state": "running", "pid": 1}}


def _server(sock: Path) -> ControlServer:
    server = ControlServer(sock, lambda request: STATUS if request.get("cmd") == "status" else {})
    server.start()
    return server


def test_watch_survives_a_restart_of_the_service(tmp_path: Path) -> None:
    sock = tmp_path / "control.sock"
    watcher = _Watcher(argparse.Namespace(socket=str(sock), config=None, interval=1.0))
    try:
        assert watcher.snapshot() is None and watcher.down_since is not None  # not started yet
        first_down = watcher.down_since
        assert watcher.snapshot() is None and watcher.down_since == first_down  # away since then
        server = _server(sock)
        assert watcher.snapshot() == STATUS and watcher.down_since is None
        server.stop()  # the service restarts ...
        assert watcher.snapshot() is None
        assert "since_utc" in watcher.unreachable()["service"]
        server = _server(sock)  # ... and is back: the same watch reconnects
        try:
            assert watcher.snapshot() == STATUS
        finally:
            server.stop()
    finally:
        watcher.close()


def test_watch_without_a_service_keeps_reporting_and_exits_1_after_count(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sock = str(tmp_path / "none.sock")
    assert main(["status", "--socket", sock, "--watch", "--json", "--count", "3", "--interval", "0.01"]) == 1
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["service"]["state"] for x in lines] == ["unreachable"] * 3
    assert len({x["service"]["since_utc"] for x in lines}) == 1
    # not a terminal (captured): every snapshot is printed, here the "not reachable" line
    assert main(["status", "--socket", sock, "--watch", "--count", "2", "--interval", "0.01"]) == 1
    assert capsys.readouterr().out.count("service not reachable since") == 2


def test_watch_json_lines_from_a_live_service(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sock = tmp_path / "control.sock"
    server = _server(sock)
    try:
        assert main(["status", "--socket", str(sock), "--watch", "--json", "--count", "2",
                     "--interval", "0.01"]) == 0
    finally:
        server.stop()
    assert [json.loads(x) for x in capsys.readouterr().out.splitlines()] == [STATUS, STATUS]


@pytest.mark.parametrize(("argv", "message"), [
    (["--watch", "--interval", "0"], "--interval must be a positive number of seconds, got 0"),
    (["--watch", "--interval", "-1"], "--interval must be a positive number of seconds, got -1"),
    (["--count", "2"], "--count goes with --watch"),
])
def test_bad_watch_options_are_bad_usage(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["status", "--socket", "/nonexistent.sock", *argv]) == 2
    assert message in capsys.readouterr().err
