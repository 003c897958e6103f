"""Shared helpers: a service config on the bundled demo session, written into the test's tmp dir."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "fixtures" / "demo"


def demo_config_text(tmp: Path, *, pace: str = "fast", loop: bool = False, writer_messages: int = 4096,
                     min_free_disk_mb: float = 1.0) -> str:
    """The demo config with absolute fixture paths and the recording dir / socket inside ``tmp``."""
    text = (DEMO / "config.toml").read_text()
    repl = {
        'session = "session.mcap"': f'session = "{DEMO / "session.mcap"}"',
        'pace = "realtime"': f'pace = "{pace}"',
        "loop = true": f"loop = {'true' if loop else 'false'}",
        'shape = "hand.toml"': f'shape = "{DEMO / "hand.toml"}"',
        'calibration = "calibration.toml"': f'calibration = "{DEMO / "calibration.toml"}"',
        'directory = "~/.cache/bighand-capture-demo/recordings"': f'directory = "{tmp / "rec"}"',
        'socket = "~/.cache/bighand-capture-demo/control.sock"': f'socket = "{tmp / "run" / "control.sock"}"',
        "min_free_disk_mb = 100": f"min_free_disk_mb = {min_free_disk_mb}",
    }
    for a, b in repl.items():
        assert a in text, f"demo config changed: {a!r} not found"
        text = text.replace(a, b)
    return text + f"\n[queues]\nwriter_messages = {writer_messages}\n"


@pytest.fixture
def make_config(tmp_path: Path) -> Callable[..., Path]:
    def make(**kw: object) -> Path:
        p = tmp_path / "config.toml"
        p.write_text(demo_config_text(tmp_path, **kw))  # type: ignore[arg-type]
        return p
    return make


def wait_for(cond: Callable[[], bool], timeout_s: float = 60.0, what: str = "condition") -> None:
    """Poll ``cond`` until true (a timeout is a test failure, not a timing assertion)."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)
