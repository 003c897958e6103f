"""The watchdog is fed only while every service thread proves it still turns (not only that it exists)."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import pytest

from bighand_capture.service.config import load_config
from bighand_capture.control.socket_protocol import ControlServer
from bighand_capture.service.daemon import Service

DEMO = Path(__file__).resolve().parents[2] / "fixtures" / "demo"


class StubPipeline:
    """The pipeline surface the main loop's liveness check reads (healthy, heartbeat, recorder health)."""

    def __init__(self) -> None:
        self.ok = True
        self.sync_error: str | None = None
        self.sync_beat_ns = time.monotonic_ns()

    def healthy(self) -> bool:
        return self.ok

    def check_recorder(self) -> None:
        return None


class SpyNotifier:
    def __init__(self) -> None:
        self.pings = 0

    def watchdog(self) -> bool:
        self.pings += 1
        return True


@pytest.fixture
def service(monkeypatch: pytest.MonkeyPatch) -> Service:
    monkeypatch.setenv("WATCHDOG_USEC", "30000000")  # WatchdogSec=30: ping every 15 s, stall limit 15 s
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    svc = Service(load_config(DEMO / "config.toml"), StubPipeline(), notifier=SpyNotifier(),  # type: ignore[arg-type]
                  control=False)
    svc._next_status = float("inf")  # no status snapshot: only the liveness part of tick()
    return svc


def test_stall_limit_follows_watchdog_usec(service: Service, monkeypatch: pytest.MonkeyPatch) -> None:
    assert Service.stall_limit_s() == 15.0
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    assert Service.stall_limit_s() == 5.0  # never below the loops' own periods


def test_fed_while_alive_and_withheld_when_the_sync_thread_is_stuck(service: Service,
                                                                    caplog: pytest.LogCaptureFixture) -> None:
    pipe: Any = service.pipeline
    notifier: Any = service.notifier
    service.tick()
    assert notifier.pings == 1
    pipe.sync_beat_ns = time.monotonic_ns() - 20_000_000_000  # alive but not turned for 20 s
    service.tick()
    service.tick()
    assert notifier.pings == 1
    assert "sync/IK thread has not turned" in (service.not_alive() or "")
    assert sum("not feeding the systemd watchdog" in r.message for r in caplog.records) == 1  # logged once
    pipe.sync_beat_ns = time.monotonic_ns()
    service.tick()
    assert notifier.pings == 2


def test_withheld_when_the_sync_thread_died(service: Service) -> None:
    pipe: Any = service.pipeline
    pipe.ok, pipe.sync_error = False, "ValueError: boom"
    service.tick()
    assert service.notifier.pings == 0  # type: ignore[attr-defined]
    assert "ValueError: boom" in (service.not_alive() or "")


def test_control_thread_beats_when_idle_and_a_stuck_handler_is_seen(service: Service, tmp_path: Path) -> None:
    release = threading.Event()
    entered = threading.Event()

    def handler(req: dict[str, Any]) -> dict[str, Any]:
        entered.set()
        release.wait(30)
        return {}

    server = ControlServer(tmp_path / "c.sock", handler)
    service.control = server
    server.start()
    try:
        first = server.beat_ns
        deadline = time.monotonic() + 30
        while server.beat_ns == first and time.monotonic() < deadline:  # idle: select times out and beats
            time.sleep(0.05)
        assert server.beat_ns != first
        assert service.not_alive() is None
        import socket

        with socket.socket(socket.AF_UNIX) as s:
            s.connect(str(server.path))
            s.sendall(b'{"cmd":"status"}\n')
            assert entered.wait(30)
            later = server.beat_ns + int(16e9)  # as seen 16 s later with the handler still stuck
            service.pipeline.sync_beat_ns = later  # type: ignore[attr-defined]  # (the sync thread is fine)
            assert "control thread has not turned" in (service.not_alive(now_ns=later) or "")
            release.set()
    finally:
        release.set()
        server.stop()
