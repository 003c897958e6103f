"""systemd integration of the service: READY/STATUS/WATCHDOG/STOPPING notifications, SIGHUP reload."""

from __future__ import annotations

import socket
from pathlib import Path

from bighand_capture.checks.startup import run_checks
from bighand_capture.service.config import load_config
from bighand_capture.service.factory import build_service
from bighand_capture.service.sdnotify import SdNotifier
from tests.e2e.conftest import wait_for


def test_notifications_and_reload(make_config, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "200000")  # ping at least every 0.1 s
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(str(tmp_path / "notify"))
    server.settimeout(10)
    cfg_path = make_config(pace="realtime", loop=True)
    config = load_config(cfg_path)
    _, loaded = run_checks(config)
    built = build_service(config, loaded.shape, loaded.calibration)
    svc = built.service
    svc.notifier = SdNotifier(str(tmp_path / "notify"))
    reloaded = []
    svc.on_reload = lambda new: reloaded.append(new.service.log_level)
    import threading

    t = threading.Thread(target=svc.run, name="test-service-main")
    t.start()
    try:
        got: list[str] = []

        def seen(prefix: str) -> bool:
            try:
                while True:
                    server.settimeout(0.05)
                    got.append(server.recv(4096).decode())
            except (TimeoutError, BlockingIOError):
                pass
            return any(m.startswith(prefix) for m in got)

        wait_for(lambda: seen("READY=1"), what="READY=1")
        wait_for(lambda: seen("WATCHDOG=1"), what="a watchdog ping")
        wait_for(lambda: seen("STATUS=running"), what="a STATUS line")
        cfg_path.write_text(cfg_path.read_text().replace('log_level = "INFO"', 'log_level = "DEBUG"'))
        svc.request_reload()  # what SIGHUP does
        wait_for(lambda: reloaded == ["DEBUG"], what="the reload")
        assert seen("RELOADING=1")
        assert svc.config.service.log_level == "DEBUG"
        svc.request_stop("test")
        t.join(30)
        assert not t.is_alive()
        assert seen("STOPPING=1")
    finally:
        if t.is_alive():
            svc.request_stop("test cleanup")
            t.join(30)
        server.close()
        import logging

        logging.getLogger().setLevel(logging.WARNING)
