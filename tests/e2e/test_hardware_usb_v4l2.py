"""The service end to end through the REAL device code paths: two emulated trakSTAR units on the real USB
transport (the pyusb backend is the emulated one, the lowest layer) and the real V4L2 depth reader on the
fake uvcvideo system-call layer. Records while the devices stream, stops, inspects the file and replays it
from its raw channels: bit for bit (the recorded raw stream is self-describing, see
``bighand_capture.devices.hardware.HardwareTrackerSource``).

Pacing: the emulated units run on the real clock (``RealClock``) and the fake camera serves a frame per
frame period of real time (``PacedFakeV4L2``), so tracker and depth host times are on one clock, as on a
capture PC. That pacing is the devices' behaviour, not test synchronisation: the test waits on counters.
"""

from __future__ import annotations

import json

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bighand_capture.recording.inspection import inspect_recording
from bighand_capture.recording.reader import RecordingReader
from bighand_capture.checks.startup import run_checks
from bighand_capture.service.config import load_config
from bighand_capture.service.factory import build_service
from bighand_capture.devices.hardware import HardwareTrackerSource
from bighand_capture.service.replay import replay_recording
from drivers.depth.fake_v4l2 import FakeCamera, FakeFrame, FakeV4L2
from drivers.trakstar.decoder import RecordDecoder, encode_record
from drivers.trakstar.emulator import DeviceBehaviour
from drivers.trakstar.emulator.system import EmulatedSystem
from drivers.trakstar.motion import HeldMotion, SyntheticMotion
from drivers.trakstar.emulator.usb_backend import (
    EmulatedUsbBackend,
    EmulatedUsbDevice,
    RealClock,
)
from drivers.trakstar.types import MatrixConvention, QuaternionConvention, RecordFormat, SensorFlags
from tests.e2e.conftest import wait_for

RATE_HZ = 80  # measurement rate: 240 reports/s per sensor (keeps two Python-emulated units cheap)


class PacedFakeV4L2(FakeV4L2):
    """The fake uvcvideo layer on CLOCK_MONOTONIC: a frame is served when its frame period has passed.

    ``FakeV4L2`` runs its camera on a simulated clock that jumps ahead (right for driver unit tests); here
    its host times must be on the tracker's clock, so ``select`` waits for the frame's time like the
    kernel's poll would. A camera whose reader was away (start-up, a reconnect) resumes at the present.
    """

    def __init__(self, cam: FakeCamera) -> None:
        super().__init__(start_ns=time.monotonic_ns())
        self.cam = self.add(cam)

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)

    def select(self, rlist: list[int], timeout_s: float | None) -> list[int]:
        q = self.cam.video_q
        if q.streaming and not q.done and not self.cam.unplugged:
            period = self.cam.frame_period_ns
            now = time.monotonic_ns()
            if self.now_ns < now - 2 * period:
                self.now_ns = now - period  # nobody was streaming: the camera's frames start now
            wait_s = (self.now_ns + period - now) / 1e9
            limit = timeout_s if timeout_s is not None else 1.0
            if wait_s > limit:
                time.sleep(limit)  # the device's pace (no frame due within the timeout), like poll()
                return []
            if wait_s > 0:
                time.sleep(wait_s)
        return super().select(rlist, timeout_s)


STARVATION_TOLERANT_STALL_NS = 30_000_000_000  # 30 s of stream time (pipeline.MERGE_STALL_NS is 100 ms)

def depth_frames(n: int) -> list[FakeFrame]:
    """``n`` frames of a seeded scene (a tilted plane with invalid pixels), two images alternating."""
    rng = np.random.default_rng(11)
    yy, xx = np.mgrid[0:480, 0:640]
    images = []
    for k in range(2):
        img = (4800 + 2 * xx + yy + rng.integers(-3, 4, (480, 640)) + 8 * k).astype(np.uint16)
        img[rng.random((480, 640)) < 0.05] = 0
        images.append(img)
    return [FakeFrame(depth=images[i % 2]) for i in range(n)]


@pytest.fixture(params=[DeviceBehaviour(), DeviceBehaviour(quaternion_convention=QuaternionConvention.HAMILTON,
                                                             matrix_convention=MatrixConvention.TRANSPOSED)],
                ids=["public-record", "hamilton-transposed"])
def usb_units(request: pytest.FixtureRequest) -> EmulatedUsbBackend:
    # held still for the service's first-contact self-test, then moving (tracker.quaternion_convention
    # is "auto": the annotations depend on what the self-test finds)
    system = EmulatedSystem(2, (4, 2), origin_ns=time.monotonic_ns(), behaviour=request.param,
                            motion=HeldMotion(SyntheticMotion(6), hold_ns=15_000_000_000))
    devices = [EmulatedUsbDevice(system.units[i], f"DEMO-UNIT-{i}", clock=RealClock(), address=2 + i,
                                 port_numbers=(i + 1,)) for i in range(2)]
    backend = EmulatedUsbBackend(devices)
    backend.behaviour = request.param  # type: ignore[attr-defined]  # what the self-test must find
    return backend


@pytest.fixture
def camera_layer() -> PacedFakeV4L2:
    cam = FakeCamera(path="/dev/video0", meta_path=None)
    cam.play(*depth_frames(60 * 120))  # more than the test can use: the script never runs dry
    return PacedFakeV4L2(cam)


def hardware_config(make_config: Any, tmp_path: Path) -> Path:
    text = make_config(pace="realtime", loop=True).read_text()
    for a, b in (('mode = "mock"', 'mode = "real"'),
                 ("measurement_rate_hz = 240.0", f"measurement_rate_hz = {RATE_HZ}"),
                 ("bound_us = 700", "bound_us = 2500"),  # half a report period at 240 reports/s, and some
                 ('path = "/dev/null-demo-camera"', 'path = "/dev/video0"'),
                 # real units: what the first-contact self-test finds (the demo pins its session's)
                 ('quaternion_convention = "conjugate"', 'quaternion_convention = "auto"')):
        assert a in text, a
        text = text.replace(a, b)
    p = tmp_path / "hw-usb.toml"
    p.write_text(text)
    return p


def annotations(path: Path) -> list[tuple[int, bytes]]:
    return [(t, m.SerializeToString()) for _, t, m, _ in RecordingReader(path).iter_messages(["/hand/annotation"])]


def record_take(built: Any, session: str, min_frames: int, before_record: Any = None
                ) -> tuple[dict[str, Any], dict[str, Any], int]:
    """Start the built service, record a take of more than ``min_frames`` depth frames once both units and
    the camera deliver (``before_record(built)`` called then), stop, shut down; returns (status while
    recording, the stop summary, late merges)."""
    p = built.pipeline
    built.service.start()
    try:
        # streaming for a while before the recording starts: the decoders must restart at record start
        wait_for(lambda: p.status()["devices"][0]["items"] > 200 and p.status()["devices"][1]["items"] > 30,
                 what="both units and the camera to stream")
        if before_record is not None:
            before_record(built)
        # a cold start on emulated hardware: the clocks are still warming up (the take is flagged)
        built.service.handle({"cmd": "record.start", "subject": "s01", "session": session, "force": True})
        wait_for(lambda: (p.status()["recording"].get("depth_frames") or 0) > min_frames,
                 what=f"{min_frames} depth frames recorded")
        st = built.service.status()
        summary = p.stop_recording()
        late = p.status()["queues"]["sync"]["late"]
    finally:
        built.service.shutdown()
    return st, summary, late


def test_usb_units_and_v4l2_camera_record_pair_and_replay_bit_for_bit(
        make_config, usb_units, camera_layer, tmp_path: Path) -> None:
    config = load_config(hardware_config(make_config, tmp_path))
    results, loaded = run_checks(config, usb_backend=usb_units, v4l2_os_layer=camera_layer)
    assert {r.name for r in results} >= {"tracker unit 0", "tracker unit 1", "tracker unit 0 connects",
                                         "tracker unit 1 connects", "camera"}
    # a reader thread starved by a loaded machine must not be taken for a stalled unit (100 ms by default):
    # the live merge would then differ from replay's for reasons of scheduling, not of the code under test
    built = build_service(config, loaded.shape, loaded.calibration, usb_backend=usb_units,
                          v4l2_os_layer=camera_layer, merge_stall_ns=STARVATION_TOLERANT_STALL_NS)
    assert isinstance(built.pipeline.devices[0].source, HardwareTrackerSource)
    st, summary, late = record_take(built, "usb", 90)
    dev = st["devices"][0]
    assert dev["unit0_state"] == "streaming" and dev["unit1_state"] == "streaming"
    # the self-test ran at first contact and found what the emulator sends (the public record's default)
    assert dev["unit0_selftest"] == "ok" and dev["unit1_selftest"] == "ok", dev
    want = usb_units.behaviour
    assert dev["unit0_quaternion_convention"] == want.quaternion_convention.value == dev["unit1_quaternion_convention"]
    assert dev["unit0_matrix_convention"] == want.matrix_convention.value == dev["unit1_matrix_convention"]
    assert st["devices"][1]["state"] == "streaming"
    path = Path(summary["files"][0])
    report = inspect_recording([path])
    assert report["ok"]
    ch = report["channels"]
    assert ch.get("/tracker/unit0/raw", 0) > 0 and ch.get("/tracker/unit1/raw", 0) > 0
    assert report["tracker_samples"] > 0
    frames = report["depth"]["frames"]
    assert frames > 90
    assert report["frames"]["annotations"] == frames and report["frames"]["without_annotation"] == 0
    # how many pair depends on how promptly the emulator threads ran (a loaded machine delivers late):
    # the test asserts that frames pair and that every other frame carries a reason, not a fraction
    assert report["frames"]["by_sync_class"].get("paired", 0) > 0, report["frames"]
    assert sum(report["frames"]["rejected_by_reason"].values()) == report["frames"]["by_sync_class"].get("rejected", 0)
    recorded = annotations(path)
    assert len(recorded) == frames
    # the raw channels alone re-run decode, timing, sync and IK: and give the very same annotations
    out = tmp_path / "replayed.mcap"
    res = replay_recording(path, out)
    assert res.frames == frames and res.reads > 0
    assert late == 0  # the premise of bit-for-bit: the live merge was the arrival order
    assert annotations(out) == recorded
    reader = RecordingReader(path)
    reader.load_head()
    meta = reader.metadata["session"]
    assert meta["device.tracker.unit0.quaternion_convention"] == want.quaternion_convention.value
    assert json.loads(meta["device.tracker.unit1.selftest"])["matrix_convention"] == want.matrix_convention.value


# -- the decoder restart at a recording's boundary, deterministic (no threads, no devices) ----------------


def _stream(n_reports: int, ports: tuple[int, ...]) -> bytes:
    fmt = RecordFormat.POSITION_QUATERNION
    return b"".join(encode_record(fmt, position_mm=(10.0 * k, 1.0 * p, 100.0), quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
                                  port=p)
                    for k in range(n_reports) for p in ports)


def test_rebase_carries_a_cut_record_into_the_new_epoch(make_config, tmp_path: Path) -> None:
    """A record cut by the recording's start is neither lost nor mis-counted: its head goes in front of
    the epoch's first chunk, which a fresh decoder (replay) decodes to the same records as live."""
    config = load_config(hardware_config(make_config, tmp_path))
    src = HardwareTrackerSource(config, RecordFormat.POSITION_QUATERNION)
    ports = (0, 1, 2, 3)
    data = _stream(6, ports)
    cut = len(data) // 2 + 5  # mid-record
    src._tracker = object()  # reads come from the tap below; no driver needed for this
    src._tap(0, "in", 1_000, data[:cut])
    before = src._next_tapped()
    assert before is not None and before.data == data[:cut]
    src.rebase()  # record start
    src._tap(0, "out", 1_500, b"B")  # a command written in the new epoch travels with its chunk
    src._tap(0, "in", 2_000, data[cut:])
    first = src._next_tapped()
    assert first is not None and first.sent == [(1_500, b"B")]
    held = first.data[: len(first.data) - len(data[cut:])]
    assert held and first.data.endswith(data[cut:]) and data[:cut].endswith(held)
    replayed = RecordDecoder(RecordFormat.POSITION_QUATERNION, unit=0, group_mode=True, ports=ports)
    assert replayed.feed(first.data, 2_000) == first.records
    n_before = len(before.records)
    assert len(first.records) + n_before == 6 * len(ports)  # nothing lost at the boundary
    assert first.records[0].counter == 0  # counting restarts with the recording, as replay's does


class _ProbedTracker:
    """Stands in for the tracker driver in the health-flag tests: the one call the source makes while
    decoding is ``Tracker.port_flags``; unit 0 reports ``flags``, unit 1 nothing."""

    def __init__(self) -> None:
        self.flags: dict[int, SensorFlags] = {}

    def port_flags(self, unit: int) -> dict[int, SensorFlags]:
        return dict(self.flags) if unit == 0 else {}


def test_health_flags_of_the_driver_reach_the_records(make_config, tmp_path: Path) -> None:
    """A sensor the unit reports unhealthy (the driver's health probe) leaves flagged from the next read on."""
    config = load_config(hardware_config(make_config, tmp_path))
    src = HardwareTrackerSource(config, RecordFormat.POSITION_QUATERNION)
    ports = (0, 1, 2, 3)
    data = _stream(4, ports)
    half = len(data) // 2
    probed = src._tracker = _ProbedTracker()
    src._tap(0, "in", 1_000, data[:half])
    ok = src._next_tapped()
    assert ok is not None and ok.records and not any(r.flags & SensorFlags.SATURATED for r in ok.records)
    probed.flags = {1: SensorFlags.SATURATED}
    src._tap(0, "in", 2_000, data[half:])
    flagged = src._next_tapped()
    assert flagged is not None and flagged.records
    assert {r.port for r in flagged.records if r.flags & SensorFlags.SATURATED} == {1}


# -- the driver's health flags in the recording: replayed at the very read they were set before ------------


def _record_through_hardware_source(config_path: Path, out_dir: Path, flag_from_read: int,
                                    flags: dict[int, Any], seconds: float = 3.0,
                                    restart_before_read: int | None = None,
                                    restart_commands: tuple[bytes, ...] = (b"@",), warm: bool = False) -> Path:
    """The sync thread's work without its threads: the demo session's raw reads are tapped into a
    ``HardwareTrackerSource`` (the driver stand-in flags unit 0's ports from its ``flag_from_read``-th read
    on), decoded there, merged with the depth frames by arrival, annotated, and recorded by the service's
    own recorder (attachments included: ``replay_recording`` needs nothing else). Returns the file."""
    from bighand_capture.calibration.file import load_calibration
    from bighand_capture.hand.shape import load_hand_shape
    from bighand_capture.recording.reader import DepthEvent, TrackerRead
    from bighand_capture.devices.sources import TrackerChunk
    from bighand_capture.service.merge import ArrivalMerger
    from bighand_capture.service.sessions import SessionInfo
    from tests.e2e.conftest import DEMO

    # the demo config pins the convention its session was made with (what a self-test would have found)
    config = load_config(config_path)
    assert config.tracker.quaternion_convention == "conjugate"
    built = build_service(config, load_hand_shape(config.hand.shape), load_calibration(config.hand.calibration),
                          control=False)  # mock devices, never started: only its processor and recorder are used
    src = HardwareTrackerSource(config, RecordFormat[config.tracker.record_format])
    probed = src._tracker = _ProbedTracker()
    processor = built.processor
    merger = ArrivalMerger(len(config.tracker.units) + 1)
    rec = built.pipeline.recorder_factory(SessionInfo("s01", "flags", "test", out_dir, 0, time.time()))

    def process(items: list[Any]) -> None:
        for it in items:
            res = processor.add_tracker(it) if isinstance(it, TrackerChunk) else processor.add_depth(it)
            assert rec.put_results(res)

    if warm:  # the session's clock pre-roll, as a recording started after the warm-up carries (replay too)
        from bighand_capture.recording import schemas as S

        (pre,) = [m for _, _, m, _ in RecordingReader(DEMO / "session.mcap").iter_messages([S.TOPIC_CLOCK_PREROLL])]
        preroll = S.preroll_from_proto(pre)
        processor.warm_clocks(preroll)
        assert rec.put_clock_preroll(int(preroll.host_ns[-1]), preroll)
    first_ns: int | None = None
    unit0_reads = 0
    for ev in RecordingReader(DEMO / "session.mcap").iter_raw():
        t = ev.arrival_ns if isinstance(ev, TrackerRead) else ev.frame.host_ns if isinstance(ev, DepthEvent) else None
        if t is None:
            continue
        first_ns = t if first_ns is None else first_ns
        if t - first_ns > seconds * 1e9:
            break
        if isinstance(ev, TrackerRead):
            if ev.unit == 0:
                if unit0_reads == flag_from_read:
                    probed.flags = dict(flags)  # the driver's health probe found the sensor unhealthy
                if unit0_reads == restart_before_read:  # the driver started a new stream after these commands
                    for k, cmd in enumerate(restart_commands):
                        src._tap(0, "out", ev.arrival_ns - len(restart_commands) + k, cmd)
                unit0_reads += 1
            src._tap(ev.unit, "in", ev.arrival_ns, ev.data)
            chunk = src._next_tapped()
            assert chunk is not None
            assert rec.put_tracker_raw(chunk)
            process(merger.push(chunk.unit, chunk.host_ns, chunk))
        else:
            assert rec.put_depth(ev.frame)
            process(merger.push(len(config.tracker.units), ev.frame.host_ns, ev.frame))
    process(merger.flush())
    process(processor.flush())
    summary = rec.close("test end")
    assert rec.puts_refused == 0 and not summary["dropped"]
    return Path(summary["files"][0])


def _samples(path: Path) -> list[tuple[int, int, int, int]]:
    """(unit, port, counter, flags) of every recorded tracker sample, in file order."""
    out = []
    for _, _, m, _ in RecordingReader(path).iter_messages(["/tracker/samples"]):
        out.extend(zip(m.unit, m.port, m.counter, m.flags, strict=True))
    return out


def test_a_sensor_the_driver_flags_mid_recording_replays_bit_for_bit(make_config, tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """The driver's health probe flags a sensor mid-recording: the change is recorded with the read it was
    set before (/tracker/unit0/port_flags), replay sets it on its decoder before that read, and the
    annotations come out bit for bit. Without those messages the same replay differs."""
    from bighand_capture.recording import proto
    from bighand_capture.service import replay as replay_module
    config_path = make_config(writer_messages=1 << 20)  # the loop outruns the writer: nothing may be refused
    flag_from = 600  # of unit 0's reads: past the clocks' warm-up, so frames pair before and after
    path = _record_through_hardware_source(config_path, tmp_path / "rec", flag_from, {1: SensorFlags.SATURATED})
    recorded = annotations(path)
    assert recorded

    # the change is in the file, once, at the read it was applied before, with every port of the unit
    changes = [m for _, _, m, _ in RecordingReader(path).iter_messages(["/tracker/unit0/port_flags"])]
    assert len(changes) == 1
    raw0 = [a for _, _, m, _ in RecordingReader(path).iter_messages(["/tracker/unit0/raw"]) for a in m.arrival_ns]
    assert changes[0].before_read_ns == raw0[flag_from]
    assert list(changes[0].port) == [0, 1, 2, 3]
    assert list(changes[0].flags) == [0, int(SensorFlags.SATURATED), 0, 0]
    assert isinstance(changes[0], proto.TrackerPortFlags)

    samples = _samples(path)
    flagged = [s for s in samples if s[3] & SensorFlags.SATURATED]
    assert flagged and {(u, p) for u, p, _, _ in flagged} == {(0, 1)}
    # the recording's annotations show it: frames after the change are rejected as unhealthy
    reasons = [proto.HandAnnotation.FromString(b).sync_reason for _, b in recorded]
    assert "sensor_unhealthy" in reasons and reasons[0] != "sensor_unhealthy"

    out = tmp_path / "replayed.mcap"
    replay_recording(path, out)
    assert annotations(out) == recorded
    assert _samples(out) == samples  # flags on exactly the records (reads) they were on live
    # the replay's output keeps the change: it is replayable in its turn
    assert [m.SerializeToString() for _, _, m, _ in RecordingReader(out).iter_messages(["/tracker/unit0/port_flags"])] \
        == [changes[0].SerializeToString()]

    # the same replay blind to the change (what replay did before it was recorded) does not reproduce it
    original = replay_module._iter_input

    def without_port_flags(*args: Any, **kwargs: Any) -> Any:
        for ev in original(*args, **kwargs):
            if ev[0] != "port_flags" and not (ev[0] == "copy" and ev[1].endswith("/port_flags")):
                yield ev

    monkeypatch.setattr(replay_module, "_iter_input", without_port_flags)
    blind = tmp_path / "blind.mcap"
    replay_recording(path, blind)
    assert not any(s[3] & SensorFlags.SATURATED for s in _samples(blind))
    assert annotations(blind) != recorded


def test_a_recording_that_starts_flagged_gets_the_flags_with_its_first_read(make_config, tmp_path: Path) -> None:
    """A flag change travels with the read it was applied before, once; a rebase (record start) clears the
    decoder's flags as a fresh replay decoder has none, so the first read of the new epoch carries them."""
    config = load_config(hardware_config(make_config, tmp_path))
    src = HardwareTrackerSource(config, RecordFormat.POSITION_QUATERNION)
    probed = src._tracker = _ProbedTracker()
    data = _stream(4, (0, 1, 2, 3))
    q = len(data) // 4
    none, sat = SensorFlags.NONE, SensorFlags.SATURATED
    chunks = []
    for k in range(4):
        if k == 1:
            probed.flags = {2: sat}
        if k == 3:
            src.rebase()
        src._tap(0, "in", 1_000 * (k + 1), data[k * q: (k + 1) * q])
        chunks.append(src._next_tapped())
    assert [c.port_flags for c in chunks] == [None, {0: none, 1: none, 2: sat, 3: none}, None,
                                              {0: none, 1: none, 2: sat, 3: none}]
    assert all(r.flags & sat for c in chunks[1:] for r in c.records if r.port == 2)


def test_a_stream_restart_is_recorded_flagged_and_replayed_bit_for_bit(make_config, tmp_path: Path) -> None:
    """The driver restarts a unit's stream (a reconnect): the hardware source restarts its decoder (report
    counter 0: a new clock segment, not a counter continued across the gap), flags the first report
    AFTER_RECONNECT, and records the restart with the read it came before; replay does the same."""
    from bighand_capture.recording import proto

    config_path = make_config(writer_messages=1 << 20)
    restart = 500
    path = _record_through_hardware_source(config_path, tmp_path / "rec", 10**9, {}, restart_before_read=restart)
    changes = [m for _, _, m, _ in RecordingReader(path).iter_messages(["/tracker/unit0/port_flags"])]
    raw0 = [a for _, _, m, _ in RecordingReader(path).iter_messages(["/tracker/unit0/raw"]) for a in m.arrival_ns]
    restarts = [c for c in changes if c.stream_restarted]
    assert len(restarts) == 1 and restarts[0].before_read_ns == raw0[restart]
    assert isinstance(restarts[0], proto.TrackerPortFlags)
    samples = _samples(path)
    unit0 = [s for s in samples if s[0] == 0]
    i = next(k for k, s in enumerate(unit0) if s[3] & SensorFlags.AFTER_RECONNECT)
    assert unit0[i][2] == 0 and unit0[i - 1][2] > 0  # the counter restarted with the new stream
    assert {s[1] for s in unit0 if s[3] & SensorFlags.AFTER_RECONNECT} == {0, 1, 2, 3}  # the first report
    recorded = annotations(path)
    out = tmp_path / "replayed.mcap"
    replay_recording(path, out)
    assert _samples(out) == samples and annotations(out) == recorded


def _locked_after(path: Path, t_ns: int) -> list[tuple[int, bool]]:
    """(frame capture ns, timing-locked) of the annotated frames captured after ``t_ns``."""
    out = []
    for _, _, m, _ in RecordingReader(path).iter_messages(["/hand/annotation"]):
        if m.frame_capture_ns > t_ns:
            out.append((m.frame_capture_ns, not m.timing_unlocked))
    return out


@pytest.mark.parametrize("commands, resumed", [
    ((b"?", b"O\x10", b"@"), True),  # a quick health probe: stop, expanded error code, stream
    ((b"?", b"P\x07\x00\x3c", b"@"), False),  # a command that changes the measurement (CHANGE VALUE rate)
])
def test_a_health_probe_restart_is_bridged_and_a_reconfigured_one_is_not(make_config, tmp_path: Path,
                                                                       commands: tuple[bytes, ...],
                                                                       resumed: bool) -> None:
    """A restart after only output/read commands keeps the unit's measurement cycle: the recording says
    so (port flags ``stream_resumed``), the clock bridges the gap (frames unlocked for the bridge's 1 s
    window only, not a 10 s warm-up) or refuses it, and replay gives the same annotations. After a command that may
    change what the unit measures, the restart is a new clock segment, unlocked for its warm-up."""
    from bighand_capture.timing.stream_bridge import BRIDGE_WINDOW_NS

    config_path = make_config(writer_messages=1 << 20)
    restart = 500
    path = _record_through_hardware_source(config_path, tmp_path / "rec", 10**9, {}, seconds=4.0,
                                           restart_before_read=restart, restart_commands=commands, warm=True)
    changes = [m for _, _, m, _ in RecordingReader(path).iter_messages(["/tracker/unit0/port_flags"])]
    restarts = [c for c in changes if c.stream_restarted]
    assert len(restarts) == 1 and restarts[0].stream_resumed is resumed
    t_restart = restarts[0].before_read_ns
    after = _locked_after(path, t_restart)
    assert after and not all(locked for _, locked in after)  # the frames right after the restart are not
    settled = [locked for t, locked in after if t > t_restart + BRIDGE_WINDOW_NS + 200_000_000]
    # resumed: bridged (locked again after the bridge's window) or, where this machine's real scheduling
    # jitter put the new stream's floor beyond the bridge's 20 us tolerance, refused (unlocked for a new
    # segment's warm-up, longer than the take); whether it is accepted is tested on the simulator's clocks
    # (tests/timing/test_stream_bridge.py). Not resumed: never bridged, a new segment's warm-up.
    assert settled
    assert (all(settled) or not any(settled)) if resumed else not any(settled)
    recorded = annotations(path)
    out = tmp_path / "replayed.mcap"
    replay_recording(path, out)
    assert annotations(out) == recorded
