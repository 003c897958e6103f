"""Exit codes and messages the same for every command: 2 for an input path that names no file, 1 for a
failure, never a traceback (an output pipe closed early included)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from bighand_capture.cli.main import main

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "fixtures" / "demo"

MISSING = "nope.mcap"
COMMANDS_WITH_AN_INPUT = {
    "inspect": ["inspect", MISSING],
    "export": ["export", MISSING, "-o", "{tmp}/ds"],
    "replay": ["replay", MISSING, "-o", "{tmp}/out.mcap"],
    "recover": ["recover", MISSING, "-o", "{tmp}/out.mcap"],
    "hand check": ["hand", "check", MISSING],
    "hand make": ["hand", "make", "--measurements", MISSING, "-o", "{tmp}/h.toml"],
    "calibrate --from-recording": ["calibrate", "--intrinsics", "sr300", "-o", "{tmp}/c.toml",
                                   "--from-recording", MISSING, "--sensor", "S6"],
    "calibrate --correspondences": ["calibrate", "--intrinsics", "sr300", "-o", "{tmp}/c.toml",
                                    "--correspondences", MISSING],
    "trakstar decode": ["trakstar", "decode", MISSING, "--format", "position-quaternion"],
}


@pytest.mark.parametrize("name", sorted(COMMANDS_WITH_AN_INPUT))
def test_an_input_that_does_not_exist_is_bad_usage(name: str, tmp_path: Path, capsys: pytest.CaptureFixture,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in COMMANDS_WITH_AN_INPUT[name]]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{MISSING} does not exist" in err and "Traceback" not in err
    (tmp_path / MISSING).mkdir()
    assert main(argv) == 2
    # inspect takes a session directory (its .mcap files); an empty one is named as such
    want = "is a directory without .mcap files" if name == "inspect" else "is a directory, not a file"
    assert f"{MISSING} {want}" in capsys.readouterr().err


def test_export_to_a_path_that_is_a_file_is_a_message(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    target = tmp_path / "existing-file"
    target.write_text("x")
    assert main(["export", str(DEMO / "session.mcap"), "-o", str(target)]) == 2
    assert f"-o {target} is a file: name a directory" in capsys.readouterr().err
    assert target.read_text() == "x"


def test_live_latency_of_a_batch_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    demo = str(DEMO / "session.mcap")
    assert main(["replay", demo, demo, "--out", str(tmp_path / "batch"), "--live-latency"]) == 2
    assert "--live-latency recomputes the estimate of one file" in capsys.readouterr().err
    assert not (tmp_path / "batch").exists()


def test_output_pipe_closed_early_ends_quietly(tmp_path: Path) -> None:
    """`inspect FILE | head`: the reader is gone before the command writes; no traceback, exit 1."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # every write to write_end now fails with EPIPE: deterministic, no race with a reader
    try:
        proc = subprocess.run([sys.executable, "-m", "bighand_capture.cli.main", "inspect", "--json",
                               str(DEMO / "session.mcap")], stdout=write_end, stderr=subprocess.PIPE,
                              cwd=tmp_path, timeout=120, check=False)
    finally:
        os.close(write_end)
    assert proc.returncode == 1
    assert proc.stderr.decode() == ""


def test_a_bad_option_value_is_bad_usage(capsys: pytest.CaptureFixture) -> None:
    assert main(["devices", "--baud", "0", "--no-probe"]) == 2
    assert "--baud must be positive, got 0" in capsys.readouterr().err
