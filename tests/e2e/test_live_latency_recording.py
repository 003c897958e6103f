"""The live residual-latency estimate through the real pipeline: a rendered demo session with 3 ms more
camera latency than its configuration knows (truth: the simulator's), the service recording it (the
estimate is in every /status message), replay recomputing it.

One 18 s session, written once for the module (~20 s of rendering): 8 blocks of 2 s make the first
estimate, so a shorter one would only ever be warming up.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from bighand_capture.checks.startup import run_checks
from bighand_capture.cli.main import main
from bighand_capture.recording import schemas as S
from bighand_capture.recording.reader import RecordingReader
from bighand_capture.service.config import load_config
from bighand_capture.service.factory import build_service
from bighand_capture.service.replay import ReplayError, replay_recording
from bighand_capture.sim.demo_fixture import FIXTURE_SPEC, write_demo_fixture
from bighand_capture.sim.live_latency import stream_estimates
from tests.e2e.conftest import DEMO, demo_config_text, wait_for

INJECTED_NS = 3_000_000
SPEC = replace(FIXTURE_SPEC, duration_s=18.0, injected_latency_ns=INJECTED_NS)
KEYS = {"state", "residual_latency_us", "ci95_us", "disagrees", "threshold_us", "window_s", "blocks",
        "motion_mm_s", "samples", "gated", "unusable", "frames_without_depth", "at_capture_ns"}


@pytest.fixture(scope="module")
def fixture_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    fx = tmp_path_factory.mktemp("live-latency") / "demo"
    write_demo_fixture(fx, SPEC)
    return fx


def test_replay_recovers_the_injected_latency_and_agrees_with_the_stream_path(
        fixture_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(fixture_dir / "session.mcap"), "--out", str(tmp_path / "out.mcap"),
                 "--config", str(fixture_dir / "config.toml"), "--live-latency", "--json"]) == 0
    live = json.loads(capsys.readouterr().out)["live_latency"]
    assert set(live) == KEYS
    assert live["state"] == "disagrees", json.dumps(live) and live["disagrees"] is True
    assert abs(live["residual_latency_us"] - INJECTED_NS / 1e3) < 400.0
    assert live["ci95_us"][0] > 500.0
    assert live["frames_without_depth"] == 0  # every image joined its metadata
    # the cheap path the bench's hour runs on sees the same session alike
    stream = stream_estimates(SPEC)[-1]
    assert abs(stream["residual_latency_us"] - live["residual_latency_us"]) < 400.0
    # without --live-latency the estimate is not computed
    plain = replay_recording(fixture_dir / "session.mcap", tmp_path / "plain.mcap",
                             config=fixture_dir / "config.toml")
    assert plain.status["timing"]["live_latency"] is None


def test_replay_refuses_live_latency_when_the_config_turns_it_off(fixture_dir: Path, tmp_path: Path) -> None:
    cfg = fixture_dir / "config-live-latency-off.toml"  # beside the files its relative paths name
    text = (fixture_dir / "config.toml").read_text()
    assert "[camera]\n" in text
    cfg.write_text(text.replace("[camera]\n", "[camera]\nlive_latency = false\n", 1))
    with pytest.raises(ReplayError, match="live_latency = false"):
        replay_recording(fixture_dir / "session.mcap", tmp_path / "o.mcap", config=cfg, live_latency=True)


def _statuses(path: Path) -> list[dict[str, Any]]:
    return [json.loads(m.values_json) for _, _, m, _ in RecordingReader(path).iter_messages([S.TOPIC_STATUS])]


def test_the_recording_carries_the_estimate_and_replay_reproduces_it(fixture_dir: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "config.toml"
    cfg.write_text(demo_config_text(tmp_path).replace(str(DEMO), str(fixture_dir)))
    config = load_config(cfg)
    _, loaded = run_checks(config)
    # live pace: at fast pace the sync queue overflows on a quiet machine (frames recorded, not annotated)
    built = build_service(config, loaded.shape, loaded.calibration, pace="realtime")
    built.world.hold()  # the session plays once the take started: the recording holds all of it (18 s: the
    # estimate needs 16 s, and at fast pace a late record start would leave it warming up)
    built.service.start()
    try:
        built.service.handle({"cmd": "record.start", "subject": "s01", "session": "live-latency"})
        built.world.release()
        wait_for(lambda: built.pipeline.wait_drained(0.2), timeout_s=300.0, what="the session to play to its end")
        assert built.pipeline.flush()
        live = built.pipeline.processor_status()["timing"]["live_latency"]
        built.service.tick(log_alerts=False)  # one status round: /status into the recording
        summary = built.pipeline.stop_recording()
    finally:
        built.service.shutdown()
    path = Path(summary["files"][0])
    recorded = [s["timing"]["live_latency"] for s in _statuses(path)]
    assert recorded and all(set(r) == KEYS for r in recorded)
    assert recorded[-1] == live, (recorded[-1], live)
    assert live["state"] == "disagrees", json.dumps(live)
    assert any(a["key"] == "timing.live_latency" for a in _statuses(path)[-1]["alerts"])
    # replay from the raw channels, images decoded: the same estimate, to the last counter
    res = replay_recording(path, tmp_path / "replayed.mcap", live_latency=True)
    assert res.status["timing"]["live_latency"] == live
