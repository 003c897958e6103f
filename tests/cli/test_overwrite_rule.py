"""One rule for every command that writes a named output file: an existing one is kept unless --force
(exit 1, the message says so); with --force it is replaced."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from bighand_capture.cli.main import main

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "fixtures" / "demo"
sys.path.insert(0, str(REPO / "tests" / "recording"))
from helpers import write_session  # noqa: E402

OLD = b"an earlier result that must survive\n"


def _existing(tmp_path: Path, name: str) -> Path:
    out = tmp_path / name
    out.write_bytes(OLD)
    return out


def test_replay_keeps_an_existing_output_unless_force(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = _existing(tmp_path, "replayed.mcap")
    argv = ["replay", str(DEMO / "session.mcap"), "-o", str(out), "--config", str(DEMO / "config.toml")]
    assert main(argv) == 1
    assert f"{out} exists (pass --force to overwrite it)" in capsys.readouterr().err
    assert out.read_bytes() == OLD
    assert main([*argv, "--force"]) == 0
    assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"  # replaced by the replayed recording


def test_recover_keeps_an_existing_output_unless_force(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    src = tmp_path / "cut.mcap"
    write_session(src, n_frames=4)
    src.write_bytes(src.read_bytes()[:-200])  # cut by a crash
    out = _existing(tmp_path, "fixed.mcap")
    assert main(["recover", str(src), "-o", str(out)]) == 1
    assert f"{out} exists (pass --force to overwrite it)" in capsys.readouterr().err
    assert out.read_bytes() == OLD
    assert main(["recover", str(src), "-o", str(out), "--force"]) == 0
    assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_hand_make_and_calibrate_follow_the_same_rule(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = _existing(tmp_path, "h.toml")
    assert main(["hand", "make", "--template", "-o", str(out)]) == 1
    assert f"{out} exists (pass --force to overwrite it)" in capsys.readouterr().err
    assert out.read_bytes() == OLD
    assert main(["hand", "make", "--template", "-o", str(out), "--force"]) == 0
    assert out.read_bytes() != OLD
    cal = _existing(tmp_path, "calibration.toml")
    assert main(["calibrate", "--intrinsics", "sr300", "-o", str(cal), "--from-recording",
                 str(DEMO / "session.mcap"), "--sensor", "S6"]) == 1
    assert f"{cal} exists (pass --force to overwrite it)" in capsys.readouterr().err
    assert cal.read_bytes() == OLD


def test_an_output_that_is_a_directory_is_named(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    argv = ["replay", str(DEMO / "session.mcap"), "-o", str(tmp_path), "--config", str(DEMO / "config.toml")]
    assert main([*argv, "--force"]) == 2
    assert f"{tmp_path} is a directory: name the output file" in capsys.readouterr().err
