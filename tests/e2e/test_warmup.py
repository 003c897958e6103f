"""The clock warm-up as the operator meets it: record start waits for "ready" (or --force), the bundled
session starts locked (its clock pre-roll) and loops without a loss, the demo ends green."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bighand_capture.cli.main import main
from bighand_capture.recording.inspection import inspect_recording
from bighand_capture.control.socket_protocol import ControlError
from tests.e2e.conftest import wait_for
from tests.e2e.test_service import play_to_end, start


def test_record_start_during_the_warm_up_is_refused_with_how_long_unless_forced(make_config) -> None:
    built = start(make_config(), session_preroll=False)  # cold: the session's pre-roll is not used
    try:
        assert built.world is not None
        with pytest.raises(ControlError) as refused:
            built.service.handle({"cmd": "record.start", "subject": "s01", "session": "cold"})
        assert refused.value.code == "warming_up"
        assert "s to go" in str(refused.value) and "--force" in str(refused.value)
        assert "tracker0 10 s" in str(refused.value)  # which clock, how long
        with pytest.raises(ControlError, match="force must be true or false"):
            built.service.handle({"cmd": "record.start", "subject": "s01", "session": "cold", "force": "yes"})
        built.service.handle({"cmd": "record.start", "subject": "s01", "session": "cold", "force": True})
        play_to_end(built)
        session = built.pipeline.stop_recording("test")
    finally:
        built.service.shutdown()
    rep = inspect_recording([Path(session["files"][0])])
    assert rep["frames"]["timing_unlocked"] == rep["depth"]["frames"] > 200  # the forced take says so


def test_the_bundled_session_starts_locked_and_loops_without_a_loss(make_config) -> None:
    built = start(make_config(loop=True))
    try:
        assert built.world is not None
        st = built.service.status()
        assert st["timing"]["ready"], st["timing"]  # from the session's clock pre-roll, before any frame
        # two loops played and their frames decided (the sync thread may trail the playback on a loaded machine)
        wait_for(lambda: built.world.loops_done >= 2 and built.service.status()["sync"]["decided"] > 400,
                 what="two loops of the session, decided")
        st = built.service.status()
        assert st["timing"]["ready"] and st["timing"]["frames_timing_unlocked"] == 0
        devices = {d["name"]: d for d in st["devices"]}
        assert all(d["drops"] == 0 for d in devices.values()), devices
        assert all(devices[f"tracker{u}"]["records_lost"] == 0 for u in (0, 1))
        assert st["sync"]["paired"] == st["sync"]["decided"] > 400
        assert not [a for a in st["alerts"] if a["key"].startswith(("timing", "devices", "sync"))], st["alerts"]
        built.service.handle({"cmd": "record.start", "subject": "s01", "session": "warm"})  # no refusal
        n = built.world.loops_done  # the take started somewhere in pass n (how far in depends on the machine)
        wait_for(lambda: built.world.loops_done >= n + 2, what="a whole loop recorded")
        session = built.pipeline.stop_recording("test")
        for _ in range(2):  # right after the stop (the next epoch's clocks being warmed) and a loop later
            st = built.service.status()
            assert st["timing"]["ready"], st["timing"]
            assert not [a for a in st["alerts"] if a["key"].startswith(("timing", "sync"))], st["alerts"]
            n = built.world.loops_done
            wait_for(lambda: built.world.loops_done >= n + 1, what="a loop after the stop")
    finally:
        built.service.shutdown()
    rep = inspect_recording([Path(p) for p in session["files"]])
    assert rep["frames"]["timing_unlocked"] == 0 and rep["depth"]["frames"] > 200


def test_the_demo_ends_green_and_the_cold_demo_is_labelled(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["demo", "--out", str(tmp_path / "warm"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["start"] == "clock pre-roll" and s["frames_timing_unlocked"] == 0
    assert all(t["locked"] for t in s["timing"].values()) and s["paired"] == s["frames"] > 200
    assert all(v == 0 for v in s["tracker_records_lost"].values()) and not s["rejected"]
    assert main(["demo", "--out", str(tmp_path / "cold"), "--cold"]) == 0
    out = capsys.readouterr().out
    assert "(cold start)" in out and "timing_unlocked" in out and "warming up" in out
