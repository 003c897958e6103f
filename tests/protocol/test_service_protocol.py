"""The protocol in the running service (mock devices playing the demo session, everything above them real):
live coverage in the status and on the control socket, transition markers and /protocol/coverage in the
recording, the subject's coverage saved beside the recordings, rebuilt equal from the file, and kept
across a service restart."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from rich.console import Console

from bighand_capture.protocol.coverage import SubjectCoverage, coverage_path
from bighand_capture.protocol.rebuild import add_recording
from bighand_capture.recording import schemas as S
from bighand_capture.recording.reader import RecordingReader
from bighand_capture.checks.startup import run_checks
from bighand_capture.service.config import load_config
from bighand_capture.control.socket_protocol import ControlClient, ControlClientError
from bighand_capture.service.factory import Built, build_service
from bighand_capture.sim.demo_session import EXTREMAL_SEQUENCE, FIXTURE_SPEC
from bighand_capture.cli.main import main
from bighand_capture.dashboard.view import render
from tests.e2e.conftest import demo_config_text, wait_for


@pytest.fixture
def services(tmp_path: Path):
    started: list[Built] = []
    cfg = tmp_path / "config.toml"
    cfg.write_text(demo_config_text(tmp_path))

    def make() -> Built:
        config = load_config(cfg)
        _, loaded = run_checks(config)
        b = build_service(config, loaded.shape, loaded.calibration)
        assert b.world is not None
        b.world.hold()  # the session plays once the take started: the recording holds all of it
        b.service.start()
        started.append(b)
        return b

    yield make
    for b in started:
        if b.service.state != "stopped":
            b.service.shutdown()


def _take(built: Built, session: str) -> tuple[dict[str, Any], dict[str, Any]]:
    with ControlClient(built.service.config.control.socket) as c:
        c.call("record.start", subject="s01", session=session, mode="schemed")
        assert built.world is not None
        built.world.release()
        wait_for(lambda: built.pipeline.wait_drained(0.2), what="the session to play to its end")
        assert built.pipeline.flush()
        built.service.tick(log_alerts=False)  # one status round: /protocol/coverage into the recording
        live = c.call("protocol")
        status = c.call("status")
        assert main(["protocol", "next", "--socket", str(built.service.config.control.socket)]) == 0
        stopped = c.call("record.stop")
    assert status["protocol"]["session"] == session
    console = Console(width=140, record=True)
    console.print(render(status))  # the dashboard of `status --watch`
    panel = console.export_text()
    assert "capture protocol" in panel and f"{status['protocol']['pairs_done']}/496" in panel
    assert status["protocol"]["next"]["prompt"][:40] in panel.replace("\n", "")
    return live, stopped


def test_live_coverage_markers_persistence_and_restart(services, capsys) -> None:
    built = services()
    with ControlClient(built.service.config.control.socket) as c:
        with pytest.raises(ControlClientError, match="name a subject"):
            c.call("protocol")
        assert c.call("protocol", subject="s01")["transitions"] == 0  # nothing saved yet
    live, stopped = _take(built, "take1")
    printed = capsys.readouterr().out.splitlines()
    assert printed[0] == live["next"]["prompt"] and printed[1].startswith(f"s01: pairs {live['pairs_done']}/496")
    # the demo session scripts these extremal-pose transitions (sim/demo_session.py)
    scripted = list(zip(EXTREMAL_SEQUENCE[:-1], EXTREMAL_SEQUENCE[1:], strict=True))
    path = Path(stopped["files"][0])
    markers = [json.loads(m.text) for _, _, m, _ in RecordingReader(path).iter_messages([S.TOPIC_MARKERS])
               if m.kind == "transition"]
    got = [(m["a"], m["b"]) for m in markers]
    spec = FIXTURE_SPEC  # the fixture's length holds this many whole transition + hold steps
    assert got == scripted[: int(spec.duration_s // (spec.transition_s + spec.hold_s))] and len(got) >= 4
    assert live["transitions"] == len(got) and live["active"] and live["pairs_done"] == len(set(map(frozenset, got)))
    assert live["next"]["prompt"].startswith(("Move naturally", "Make pose"))
    snaps = [json.loads(m.values_json) for _, _, m, _ in RecordingReader(path).iter_messages([S.TOPIC_PROTOCOL_COVERAGE])]
    assert snaps and snaps[-1]["subject"] == "s01" and snaps[-1]["transitions"] == len(got)
    # saved beside the recordings at stop, equal to a recount from the file
    saved = SubjectCoverage.load(coverage_path(built.service.config.recording.directory, "s01"))
    rebuilt, _ = add_recording(None, path)
    assert saved.sessions["take1"].to_dict() == rebuilt.sessions["take1"].to_dict()
    exported = path.parent / "dataset"  # export writes the take's coverage manifest and the merged one
    assert main(["export", str(path), "-o", str(exported)]) == 0
    per_file = json.loads((exported / path.stem / "coverage.json").read_text())
    merged = json.loads((exported / "coverage.json").read_text())["subjects"]["s01"]
    assert per_file["summary"]["transitions"] == merged["summary"]["transitions"] == len(got)
    out = path.parent / "report"  # the report of the demo take, with its plots
    assert main(["coverage", str(path), "--out", str(out)]) == 0
    man = json.loads((out / "s01" / "manifest.json").read_text())
    assert man["summary"]["pairs_done"] == live["pairs_done"] and all((out / "s01" / p["file"]).is_file()
                                                                      for p in man["plots"].values())
    built.service.shutdown()
    # a new service process: the subject's coverage is loaded, the next take adds to it
    again = services()
    with ControlClient(again.service.config.control.socket) as c:
        assert c.call("protocol", subject="s01")["transitions"] == len(got)
    live2, _ = _take(again, "take2")
    assert live2["transitions"] == 2 * len(got) and live2["sessions"] == ["take1", "take2"]
