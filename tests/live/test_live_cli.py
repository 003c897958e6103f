"""`bighand-capture run` on the demo config with `[live] enabled = true`: a protocol-level client gets live
depth and skeleton from the daemon process, which stops cleanly on SIGTERM with a client connected."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk) is not installed")
pytest.importorskip("websockets", reason="websockets (dev extra) is not installed")

from bighand_capture.recording import schemas as S  # noqa: E402
from bighand_capture.recording.codecs import decode_depth  # noqa: E402
from tests.e2e.conftest import demo_config_text, wait_for  # noqa: E402
from tests.e2e.test_daemon_signals import _status  # noqa: E402
from tests.live.fgclient import FoxgloveClient  # noqa: E402


def test_run_serves_live_depth_and_skeleton(tmp_path: Path) -> None:
    cfg = tmp_path / "config.toml"
    cfg.write_text(demo_config_text(tmp_path, pace="realtime", loop=True) + "\n[live]\nenabled = true\nport = 0\n")
    sock = tmp_path / "run" / "control.sock"
    with open(tmp_path / "daemon.log", "wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "bighand_capture.cli.main", "run", "--config", str(cfg)],
                                stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "NOTIFY_SOCKET": ""})
        try:
            wait_for(lambda: ((_status(sock) or {}).get("service", {}).get("state") == "running"
                              or proc.poll() is not None), what="the daemon to be running")
            assert proc.poll() is None, (tmp_path / "daemon.log").read_text()
            address = _status(sock)["live"]["address"]  # port 0: the status says which port it took
            assert address.startswith("127.0.0.1:")
            with FoxgloveClient(f"ws://{address}") as c:
                c.wait_channels({S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_SKELETON})
                c.subscribe([S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_SKELETON])
                got = c.collect({S.TOPIC_DEPTH_COMPRESSED: 3, S.TOPIC_SKELETON: 3})
                m = c.decode(S.TOPIC_DEPTH_COMPRESSED, got[S.TOPIC_DEPTH_COMPRESSED][0][1])
                assert decode_depth(m.data, m.codec, m.width, m.height).shape == (480, 640)
                assert len(c.decode(S.TOPIC_SKELETON, got[S.TOPIC_SKELETON][0][1]).entities[0].spheres) == 21
                proc.send_signal(signal.SIGTERM)  # with the client still connected
                assert proc.wait(30) == 0, (tmp_path / "daemon.log").read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(30)
