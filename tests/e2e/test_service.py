"""End to end through the service (in process): control socket, recording, faults, replay.

The devices are the mock devices playing fixtures/demo/session.mcap (raw tracker bytes through the real
decoder, depth frames as delivered), fast-paced; everything above the device layer is production code.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import pytest
from rich.console import Console

from bighand_capture.recording import schemas as S
from bighand_capture.recording.inspection import inspect_recording
from bighand_capture.recording.reader import RecordingReader
from bighand_capture.checks.startup import run_checks
from bighand_capture.service.config import load_config
from bighand_capture.dashboard.view import render
from bighand_capture.control.socket_protocol import ControlClient
from bighand_capture.service.factory import Built, build_service
from bighand_capture.service.replay import replay_recording
from drivers.depth.frame import FrameFlags
from drivers.trakstar.types import SensorFlags
from tests.e2e.conftest import wait_for


def start(config_path: Path, faults: Any = None, **kw: Any) -> Built:
    config = load_config(config_path)
    _, loaded = run_checks(config, disk_free_bytes=kw.get("disk_free_bytes"))
    built = build_service(config, loaded.shape, loaded.calibration, **kw)
    if faults is not None:
        faults(built.world)
    built.service.start()
    return built


def play_to_end(built: Built) -> None:
    wait_for(lambda: built.pipeline.wait_drained(0.2), what="the session to play to its end")
    assert built.pipeline.flush()


def annotations(path: Path) -> list[tuple[int, bytes]]:
    return [(t, m.SerializeToString()) for _, t, m, _ in RecordingReader(path).iter_messages(["/hand/annotation"])]


def faulted_take(service_built: Any, faults: Any, session: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """A take of the whole mock session with ``faults`` injected: (the service status at its end, the stop
    summary)."""
    built = service_built(faults=faults)
    built.service.handle({"cmd": "record.start", "subject": "s01", "session": session})
    play_to_end(built)
    st = built.service.status()
    return st, built.pipeline.stop_recording()


@pytest.fixture
def service_built(make_config):
    built_list: list[Built] = []

    def make(faults: Any = None, config_kw: dict[str, Any] | None = None, **kw: Any) -> Built:
        b = start(make_config(**(config_kw or {})), faults, **kw)
        built_list.append(b)
        return b

    yield make
    for b in built_list:
        if b.service.state != "stopped":
            b.service.shutdown()


def test_record_mark_stop_inspect_and_replay(service_built, tmp_path: Path) -> None:
    built = service_built()
    sock = built.service.config.control.socket
    with ControlClient(sock) as c:
        assert c.call("status")["service"]["state"] == "running"
        started = c.call("record.start", subject="s01", session="take1", mode="egocentric")
        assert started["directory"].endswith("s01/take1")
        c.call("mark", text="index sensor re-taped")
        play_to_end(built)
        st = c.call("status")
        assert st["recording"]["active"] and st["sync"]["frames"] > 0
        stopped = c.call("record.stop")
    path = Path(stopped["files"][0])
    report = inspect_recording([path])
    assert report["ok"]
    assert report["metadata"]["subject"] == "s01" and report["metadata"]["mode"] == "egocentric"
    assert {"hand.toml", "calibration.toml", "config.toml"} <= set(report["attachments"])
    frames = report["depth"]["frames"]
    assert frames > 100
    assert report["frames"]["annotations"] == frames  # every recorded frame has its fate written
    assert report["frames"]["by_sync_class"]["paired"] >= frames - 10
    markers = [m.text for _, _, m, _ in RecordingReader(path).iter_messages(["/session/markers"])]
    assert "index sensor re-taped" in markers
    # replay from the raw channels with the recording's own config and files: bit for bit
    out = tmp_path / "replayed.mcap"
    res = replay_recording(path, out)
    assert res.frames == frames
    assert annotations(out) == annotations(path)
    # the replayed file is as complete as the recorded one: it replays again, to the same annotations
    rec, rep = RecordingReader(path), RecordingReader(out)
    rec.load_head()
    rep.load_head()
    assert rep.attachments["config.toml"] == rec.attachments["config.toml"]
    assert set(rec.attachments) <= set(rep.attachments)
    recorded, replayed = rec.metadata["session"], rep.metadata["session"]
    own = ("config.replay.", "first_file")  # what replay adds, and the name of the file itself
    assert {k: v for k, v in replayed.items() if not k.startswith(own)} == {
        k: v for k, v in recorded.items() if not k.startswith(own)}
    assert replayed["config.replay.source"] == str(path)
    again = tmp_path / "replayed-again.mcap"
    assert replay_recording(out, again).frames == frames  # no --config needed
    assert annotations(again) == annotations(path)
    # an override is what the output ran with: replaying it again keeps it
    interp = tmp_path / "interpolated.mcap"
    replay_recording(path, interp, sync_mode="interpolate")
    assert annotations(interp) != annotations(path)
    replay_recording(interp, tmp_path / "interpolated-again.mcap")
    assert annotations(tmp_path / "interpolated-again.mcap") == annotations(interp)


def test_control_errors_leave_the_service_running(service_built) -> None:
    built = service_built()
    sock = built.service.config.control.socket
    with ControlClient(sock) as c:
        bad = [
            (b"{nope", "bad_json"),
            (b'{"cmd": "format_disk"}', "unknown_command"),
            (b'{"cmd": "record.start", "subject": "../../etc"}', "bad_request"),
            (b'{"cmd": "record.start", "subject": "s1", "session": "a/b"}', "bad_request"),
            (b'{"cmd": "record.start", "subject": "s1", "mode": "freestyle"}', "bad_request"),
            (b'{"cmd": "record.start", "subject": "s1", "colour": "red"}', "bad_request"),
            (b'{"cmd": "record.stop"}', "not_recording"),
            (b'{"cmd": "mark", "text": "x"}', "not_recording"),
            (b'{"cmd": "mark", "text": ""}', "bad_request"),
        ]
        for line, code in bad:
            r = c.send_raw(line)
            assert r["ok"] is False and r["error"]["code"] == code, (line, r)
        c.call("record.start", subject="s1", session="a")
        r = c.send_raw(b'{"cmd": "record.start", "subject": "s1", "session": "b"}')
        assert r["error"]["code"] == "already_recording"
        c.call("record.stop")
        r = c.send_raw(b'{"cmd": "record.start", "subject": "s1", "session": "a"}')
        assert r["error"]["code"] == "session_exists"
        assert c.call("status")["service"]["state"] == "running"
    assert not any(p.name.startswith("..") for p in built.service.config.recording.directory.rglob("*"))


def test_unplug_replug_gap_is_marked_and_recording_goes_on(service_built) -> None:
    built = service_built(faults=lambda w: w.unplug("tracker0", at_s=1.5, duration_s=0.4))
    p = built.pipeline
    built.service.handle({"cmd": "record.start", "subject": "s01", "session": "unplug"})
    play_to_end(built)
    st = p.status()
    summary = p.stop_recording()
    dev = {d["name"]: d for d in st["devices"]}
    assert dev["tracker0"]["disconnects"] == 1 and dev["tracker0"]["reconnects"] == 1
    rejected = st["sync"]["rejected"]
    assert rejected["tracker_gap"] + rejected["tracker_stalled"] >= 20  # ~24 frames in 0.4 s lost their pairing
    path = Path(summary["files"][0])
    logs = [m.message for _, _, m, _ in RecordingReader(path).iter_messages(["/log"])]
    assert any("tracker0: disconnected" in m for m in logs) and any("tracker0: reconnected" in m for m in logs)
    gaps = [m.text for _, _, m, _ in RecordingReader(path).iter_messages([S.TOPIC_MARKERS]) if m.kind == "gap"]
    assert len(gaps) == 1 and gaps[0].startswith("tracker0: nothing for") and dev["tracker0"]["gaps"] == 1
    flags = [f for _, _, m, _ in RecordingReader(path).iter_messages(["/tracker/samples"]) for f in m.flags]
    assert any(f & SensorFlags.AFTER_RECONNECT for f in flags)
    assert inspect_recording([path])["frames"]["by_sync_class"]["paired"] > 150  # before and after the gap


def test_a_camera_stall_is_flagged_counted_marked_and_replayed(service_built) -> None:
    # the camera sends nothing for a second and then goes on numbering its frames as if nothing happened
    st, summary = faulted_take(service_built, lambda w: w.stall(at_s=1.5, duration_s=1.0), "stall")
    camera = {d["name"]: d for d in st["devices"]}["camera"]
    assert camera["gaps"] == 1 and camera["drops"] == 0
    assert 1000 <= camera["longest_gap_ms"] <= 1050
    assert camera["gaps_recent"] == 1 and any(a["key"] == "devices.camera.gaps" for a in st["alerts"])
    path = Path(summary["files"][0])
    reader = RecordingReader(path)
    flagged = [m.sequence for _, _, m, _ in reader.iter_messages([S.TOPIC_DEPTH_META])
               if m.flags & FrameFlags.STALLED_BEFORE]
    assert len(flagged) == 1
    markers = [m for _, _, m, _ in reader.iter_messages([S.TOPIC_MARKERS]) if m.kind == "gap"]
    assert len(markers) == 1 and f"before sequence {flagged[0]}" in markers[0].text
    logs = [m.message for _, _, m, _ in reader.iter_messages(["/log"])]
    assert any("camera: no frame for" in m and "stalled" in m for m in logs)
    assert inspect_recording([path])["depth"]["stalls"] == 1
    out = path.with_name("replayed.mcap")
    replay_recording(path, out)
    assert annotations(out) == annotations(path)


def test_unhealthy_sensor_flags_its_frames(service_built) -> None:
    st, summary = faulted_take(service_built, lambda w: w.sensor_flags(0, 1, SensorFlags.NOT_ATTACHED, at_s=1.0,
                                                                    duration_s=0.5), "unhealthy")
    s2 = {s["name"]: s for s in st["sensors"]}["S2"]
    assert s2["unhealthy_records"] > 300  # 0.5 s at 720 Hz
    assert st["sync"]["rejected"]["sensor_unhealthy"] >= 25
    path = Path(summary["files"][0])
    report = inspect_recording([path])
    assert report["frames"]["rejected_by_reason"]["sensor_unhealthy"] == st["sync"]["rejected"]["sensor_unhealthy"]
    # the flag changes are in the file before the reads they apply to: the replay flags the same frames
    assert report["channels"].get("/tracker/unit0/port_flags", 0) == 2  # on, and off again
    out = path.with_name("replayed.mcap")
    replay_recording(path, out)
    assert annotations(out) == annotations(path)


def test_disk_nearly_full_stops_the_recording_cleanly(service_built) -> None:
    free = {"bytes": 10 * 10**9}

    def disk_free(_path: Path) -> int:
        return free["bytes"]

    built = service_built(disk_free_bytes=disk_free, config_kw={"min_free_disk_mb": 500.0})
    p = built.pipeline
    built.service.handle({"cmd": "record.start", "subject": "s01", "session": "full"})
    path = p.session.directory / "full.mcap"
    wait_for(lambda: p.recorder is not None and p.recorder.writer.stats.depth_frames > 20, what="frames written")
    free["bytes"] = 100 * 10**6  # below the 500 MB minimum
    wait_for(lambda: p.check_recorder() is not None or p.recorder is None, what="the writer to stop on low disk")
    assert p.recorder is None
    assert "free" in (p.last_session or {}).get("stop_reason", "")
    report = inspect_recording([path])
    assert report["ok"]  # finished with summary and index
    kinds = [m.kind for _, _, m, _ in RecordingReader(path).iter_messages(["/session/markers"])]
    assert "disk_low" in kinds
    assert built.service.status()["service"]["state"] == "running"  # the service itself goes on


def test_an_error_stop_stays_said_until_the_next_record_start(service_built) -> None:
    """Issue 14 item 10c: after the writer stopped the recording on its own (disk nearly full), status and
    dashboard keep a red alert with the reason; the next record start clears it."""
    free = {"bytes": 10 * 10**9}
    built = service_built(disk_free_bytes=lambda _p: free["bytes"], config_kw={"min_free_disk_mb": 500.0})
    p, svc = built.pipeline, built.service
    svc.handle({"cmd": "record.start", "subject": "s01", "session": "full"})
    wait_for(lambda: p.recorder is not None and p.recorder.writer.stats.depth_frames > 5, what="frames written")
    free["bytes"] = 100 * 10**6
    wait_for(lambda: p.check_recorder() is not None or p.recorder is None, what="the writer to stop on low disk")
    reason = p.last_session["stop_reason"]
    assert "free" in reason
    for _ in range(2):  # not a one-off: every snapshot until the next start says it
        alerts = {a["key"]: a for a in svc.status()["alerts"]}
        assert alerts["recording.stopped_on_error"]["level"] == "red"
        assert reason in alerts["recording.stopped_on_error"]["message"]
        assert "s01/full" in alerts["recording.stopped_on_error"]["message"]
    for height in (24, None):  # the compact (80x24) and the full dashboard say it
        console = Console(width=200 if height is None else 80, record=True, file=io.StringIO())
        console.print(render(svc.status(), height=height))
        text = " ".join(console.export_text().replace("│", " ").split())  # the reason, wrapped in its panel
        assert "stopped on an error" in text and "only 0.10 GB free" in text
    free["bytes"] = 10 * 10**9
    svc.handle({"cmd": "record.start", "subject": "s01", "session": "again"})
    assert "recording.stopped_on_error" not in {a["key"] for a in svc.status()["alerts"]}
    p.stop_recording()
    # a normal stop is no error: nothing said
    assert "recording.stopped_on_error" not in {a["key"] for a in svc.status()["alerts"]}


class _SlowFile:
    """A file object whose writes are slow: the writer thread falls behind the producers."""

    def __init__(self, path: Path) -> None:
        self.f = open(path, "wb", buffering=0)

    def write(self, b: Any) -> int:
        import time

        time.sleep(0.02)  # the mocked disk's latency, not a synchronisation
        return self.f.write(b)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.f, name)


def test_writer_behind_overflow_is_counted_and_shown(service_built) -> None:
    built = service_built(open_file=_SlowFile, config_kw={"writer_messages": 16})
    p = built.pipeline
    built.service.handle({"cmd": "record.start", "subject": "s01", "session": "slow"})
    play_to_end(built)
    st = built.service.status()
    assert st["recording"]["overflow"] > 0
    assert st["queues"]["writer"]["overflow"] == st["recording"]["overflow"]
    assert any(a["key"] == "queues.writer.overflow" and a["level"] == "red" for a in st["alerts"])
    # the device readers were never blocked: every frame was read and handed on to the synchroniser
    cam = {d["name"]: d for d in st["devices"]}["camera"]
    assert cam["items"] == built.world.counts["camera"] and cam["overflow"] == 0
    assert st["queues"]["sync"]["overflow"] == 0
    p.stop_recording()


def test_recording_started_mid_stream_replays_bit_for_bit(service_built, tmp_path: Path) -> None:
    """Live capture: the service has been running before record start and keeps running after stop."""
    # a reader thread starved by a loaded machine must not be taken for a stalled device (100 ms by
    # default): the live merge would then differ from replay's for reasons of scheduling
    built = service_built(config_kw={"pace": "realtime", "loop": True}, merge_stall_ns=30_000_000_000)
    p = built.pipeline
    wait_for(lambda: p.status()["devices"][2]["items"] > 30, what="the devices to stream")
    built.service.handle({"cmd": "record.start", "subject": "s01", "session": "mid"})
    wait_for(lambda: (p.status()["recording"].get("depth_frames") or 0) > 90, what="1.5 s of recording")
    summary = p.stop_recording()
    late = p.status()["queues"]["sync"]["late"]
    path = Path(summary["files"][0])
    recorded = annotations(path)
    report = inspect_recording([path])
    assert report["frames"]["without_annotation"] == 0  # the stop decided and wrote every pending frame
    assert len(recorded) == report["depth"]["frames"] > 90
    # the clocks' observations before the start are in the file: the replay starts from the same state
    prerolls = [msg for _t, _lt, msg, _p in RecordingReader([path]).iter_messages([S.TOPIC_CLOCK_PREROLL])]
    assert len(prerolls) == 1 and len(prerolls[0].host_ns) > 30 and prerolls[0].camera_domain
    out = tmp_path / "replayed.mcap"
    res = replay_recording(path, out)
    assert late == 0  # the premise of bit-for-bit: the live merge was the arrival order
    assert annotations(out) == recorded
    # the recording's clocks carried on from the pre-roll: no tracker counter reset at its start (the
    # sources restart their counters at 0 there; the pre-roll's are renumbered to end at -1)
    assert res.status["timing"]["preroll_s"] > 0
    assert all(s["resets"] == 0 for s in res.status["timing"]["streams"] if s["name"].startswith("tracker"))
    assert report["channels"][S.TOPIC_CLOCK_PREROLL] == inspect_recording([out])["channels"][S.TOPIC_CLOCK_PREROLL] == 1


def test_every_log_record_at_info_and_above_goes_to_the_recordings_log(service_built) -> None:
    """Foxglove's Log panel shows the take's story: warnings and errors of the service and the drivers,
    not only "recording started"; DEBUG stays out, and nothing is written twice."""
    import logging

    built = service_built()
    sock = built.service.config.control.socket
    with ControlClient(sock) as c:
        c.call("record.start", subject="s01", session="logs")
        logging.getLogger("bighand_capture.service.test").warning("sensor S3 saturated for 2 s")
        logging.getLogger("drivers.trakstar.test").error("unit 1: reconnected after 0.4 s")
        logging.getLogger("bighand_capture.service.test").debug("a debug line")
        logging.getLogger("someone.else").warning("not ours")
        stopped = c.call("record.stop")
    logging.getLogger("bighand_capture.service.test").warning("after the take")
    logs = [(m.level, m.name, m.message)
            for _, _, m, _ in RecordingReader(Path(stopped["files"][0])).iter_messages([S.TOPIC_LOG])]
    texts = [text for _, _, text in logs]
    assert texts.count("recording started: s01/logs (schemed)") == 1
    assert (3, "bighand_capture.service.test", "sensor S3 saturated for 2 s") in logs  # foxglove.Log WARNING
    assert (4, "drivers.trakstar.test", "unit 1: reconnected after 0.4 s") in logs  # ERROR
    assert "a debug line" not in texts and "not ours" not in texts and "after the take" not in texts
    assert not any("depth codec" in t for t in texts)  # INFO noise of every take, gone
