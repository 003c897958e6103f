"""The demo config's socket and recordings are per user: two users on one machine never drive each
other's service (nor write into each other's recordings)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bighand_capture.service.config import load_config

DEMO_CONFIG = Path(__file__).resolve().parents[2] / "fixtures" / "demo" / "config.toml"


def test_two_users_get_two_sockets_and_two_recording_directories(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    seen = []
    for user in ("alice", "bob"):
        home = tmp_path / user
        monkeypatch.setenv("HOME", str(home))
        cfg = load_config(DEMO_CONFIG)
        assert cfg.control.socket.is_relative_to(home) and cfg.recording.directory.is_relative_to(home)
        seen.append((cfg.control.socket, cfg.recording.directory))
    assert seen[0][0] != seen[1][0] and seen[0][1] != seen[1][1]


def test_the_generator_writes_the_same_paths() -> None:
    from bighand_capture.sim import demo_fixture as demo_fixture

    for line in DEMO_CONFIG.read_text().splitlines():
        if line.startswith(("socket =", "directory =")):
            assert line in demo_fixture.CONFIG_TEMPLATE
