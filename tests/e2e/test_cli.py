"""The commands as a user types them: demo, run (start-up failures), status/record/mark over the socket."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from typing import Any

import pytest

from bighand_capture.cli.main import main
from bighand_capture.checks.startup import run_checks
from bighand_capture.service.config import load_config
from bighand_capture.control.socket_protocol import ControlClient
from bighand_capture.service.factory import build_service
from tests.e2e.conftest import wait_for


def test_demo_records_and_states_the_error_against_the_truth(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["demo", "--out", str(tmp_path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] > 200 and s["paired"] >= s["frames"] - 8
    assert s["ik_valid_pct"] == 100.0
    assert s["error_vs_truth_mm"]["mean"] < 0.5
    assert s["writer"]["annotations"] == s["frames"]
    assert Path(s["files"][0]).is_file() and Path(s["files"][0]).is_relative_to(tmp_path)


def test_run_refuses_a_bad_config_naming_the_key(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    p = tmp_path / "c.toml"
    p.write_text((Path(__file__).resolve().parents[2] / "systemd" / "bighand-capture.toml").read_text()
                 .replace('mode = "nearest"', 'mode = "closest"'))
    assert main(["run", "--config", str(p)]) == 2
    assert "sync.mode" in capsys.readouterr().err


def test_run_start_up_checks_say_what_to_fix(make_config, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    cfg = make_config()
    text = cfg.read_text().replace(str(Path(__file__).resolve().parents[2] / "fixtures" / "demo" / "hand.toml"),
                                   str(tmp_path / "missing-hand.toml"))
    cfg.write_text(text)
    assert main(["run", "--config", str(cfg)]) == 1
    err = capsys.readouterr().err
    assert "hand model" in err and "missing-hand.toml not found" in err


def _live_service(make_config) -> tuple[Path, Any, Any]:
    """The demo service in this process, paced in real time and looping: (config path, config, built)."""
    cfg_path = make_config(pace="realtime", loop=True)
    config = load_config(cfg_path)
    _, loaded = run_checks(config)
    built = build_service(config, loaded.shape, loaded.calibration)
    built.service.start()
    return cfg_path, config, built


def test_status_record_mark_commands(make_config, capsys: pytest.CaptureFixture) -> None:
    cfg_path, config, built = _live_service(make_config)
    try:
        c = ["--config", str(cfg_path)]
        assert main(["record", "start", *c, "--subject", "../s02"]) == 2  # a name the service refuses: bad usage
        assert "subject: '../s02' is not allowed" in capsys.readouterr().err
        assert main(["record", "start", *c, "--subject", "s02", "--session", "cli", "--mode", "random"]) == 0
        assert "recording s02/cli (random)" in capsys.readouterr().out
        assert main(["mark", *c, "sensor", "slipped"]) == 0
        assert re.fullmatch(r"marked at \d\d:\d\d:\d\d\.\d{3} \(-?\d+\.\d s into s02/cli\): sensor slipped\n",
                            capsys.readouterr().out)
        # the marker is stamped with the client's key-press time (CLOCK_MONOTONIC), not the arrival time
        at = time.monotonic_ns() - 30_000_000_000
        before = time.monotonic_ns()
        with ControlClient(config.control.socket) as client:
            r = client.call("mark", text="pressed 30 s ago", at_ns=at)
            future = client.send_raw(json.dumps({"cmd": "mark", "text": "x", "at_ns": time.monotonic_ns()
                                                 + 10**12}).encode() + b"\n")
        spread = time.monotonic_ns() - before  # both clock reads of the mapping happen inside this span
        assert at - spread <= r["time_ns"] <= at + spread
        assert future["error"]["code"] == "bad_request" and "at_ns" in future["error"]["message"]
        wait_for(lambda: (built.pipeline.status()["recording"].get("depth_frames") or 0) > 5, what="frames")
        before = time.time_ns()
        assert main(["status", *c, "--json"]) == 0
        after = time.time_ns()
        st = json.loads(capsys.readouterr().out)
        assert before <= st["service"]["time_ns"] <= after  # stamped when taken
        assert st["service"]["time_utc"].endswith("Z") and st["service"]["time_utc"][:4].isdigit()
        assert st["recording"]["active"] and st["recording"]["subject"] == "s02"
        assert {d["name"] for d in st["devices"]} == {"tracker0", "tracker1", "camera"}
        assert main(["status", "--socket", str(config.control.socket)]) == 0  # the rich dashboard, once
        assert "sensors" in capsys.readouterr().out
        assert main(["record", "start", *c, "--subject", "s02"]) == 1
        assert "already recording" in capsys.readouterr().err
        assert main(["record", "stop", *c]) == 0
        out = capsys.readouterr().out
        assert "stopped s02/cli" in out
    finally:
        built.service.shutdown()
    assert main(["status", "--config", str(cfg_path)]) == 1
    assert "is the service running" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["file", "too-long"])
def test_demo_out_that_cannot_be_used_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                       kind: str) -> None:
    if kind == "file":
        out = tmp_path / "a-file"
        out.write_text("x")
        want = "exists and is not a directory"
    else:
        out = tmp_path / ("d" * 110)  # the control socket inside it would pass sun_path's 108 bytes
        want = "a Unix socket path has at most 107"
    assert main(["demo", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert want in err and "Traceback" not in err


def test_record_start_with_the_subjects_hand_model(make_config, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    """Switching subjects without editing the service's config: `record start --hand FILE`; a hand model of
    another subject than the recording's is said."""
    from bighand_capture.recording.reader import RecordingReader

    demo_hand = (Path(__file__).resolve().parents[2] / "fixtures" / "demo" / "hand.toml").read_text()
    assert 'subject = "S01"' in demo_hand
    s05 = tmp_path / "s05.toml"
    s05.write_text(demo_hand.replace('subject = "S01"', 'subject = "s05"'))
    bad = tmp_path / "bad.toml"
    bad.write_text(demo_hand.replace("[palm]", "palm_widht_mm = 58.0\n[palm]"))
    cfg_path, config, built = _live_service(make_config)
    try:
        c = ["--config", str(cfg_path)]
        assert main(["record", "start", *c, "--subject", "s05", "--session", "h1", "--hand", str(bad)]) == 2
        assert "palm_widht_mm" in capsys.readouterr().err
        assert main(["record", "start", *c, "--subject", "s05", "--session", "h1", "--hand", str(s05)]) == 0
        out = capsys.readouterr()
        assert "hand model of subject s05" in out.out and "warning" not in out.err
        s07 = tmp_path / "s07.toml"
        s07.write_text(demo_hand.replace('subject = "S01"', 'subject = "s07"'))
        # refused while recording, and the running take keeps its model
        assert main(["record", "start", *c, "--subject", "s07", "--session", "h9", "--hand", str(s07)]) == 1
        assert "already recording s05/h1" in capsys.readouterr().err
        assert main(["record", "stop", *c]) == 0
        first = next((config.recording.directory / "s05" / "h1").glob("*.mcap"))
        capsys.readouterr()
        # the model stays until another is given: a recording of s06 with it is warned about
        assert main(["record", "start", *c, "--subject", "s06", "--session", "h2"]) == 0
        assert "warning: the hand model is for subject 's05', not 's06'" in capsys.readouterr().err
        assert main(["record", "stop", *c]) == 0
    finally:
        built.service.shutdown()
    reader = RecordingReader(first)
    reader.load_head()
    assert reader.attachments["hand.toml"] == s05.read_bytes()  # the recording carries the model it used
