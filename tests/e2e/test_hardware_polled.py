"""A unit the first-contact self-test moves to POINT polling, recorded by the service and replayed.

Two emulated trakSTARs whose '@' ignores group mode (``DeviceBehaviour(group_stream=False)``: one port's
records, no address bytes) on the real USB transport, the V4L2 reader on the fake uvcvideo layer (the
machinery of test_hardware_usb_v4l2.py). The self-test finds that group streaming does not deliver and
the driver polls each sensor with POINT; the service decodes the tapped answers by the POINT commands
before them (``drivers.trakstar.polled``), records them, and replay of the raw channels (reads and
commands) gives the same samples and annotations.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from bighand_capture.checks.startup import run_checks
from bighand_capture.control.socket_protocol import ControlError
from bighand_capture.devices.hardware import HardwareTrackerSource
from bighand_capture.recording.inspection import inspect_recording
from bighand_capture.recording.reader import RecordingReader
from bighand_capture.service.config import load_config
from bighand_capture.service.factory import build_service
from bighand_capture.service.replay import replay_recording
from drivers.trakstar.emulator import DeviceBehaviour
from drivers.trakstar.emulator.system import EmulatedSystem
from drivers.trakstar.emulator.usb_backend import EmulatedUsbBackend, EmulatedUsbDevice, RealClock
from drivers.trakstar.motion import HeldMotion, SyntheticMotion
from drivers.trakstar.polled import point_port
from drivers.trakstar.types import SensorFlags
from tests.e2e.conftest import wait_for
from tests.e2e.test_hardware_usb_v4l2 import (
    STARVATION_TOLERANT_STALL_NS,
    PacedFakeV4L2,
    annotations,
    depth_frames,
    hardware_config,
    record_take,
)

POLLING = DeviceBehaviour(group_stream=False)


def _usb_units(behaviour: DeviceBehaviour) -> EmulatedUsbBackend:
    system = EmulatedSystem(2, (4, 2), origin_ns=time.monotonic_ns(), behaviour=behaviour,
                            motion=HeldMotion(SyntheticMotion(6), hold_ns=40_000_000_000))
    return EmulatedUsbBackend([EmulatedUsbDevice(system.units[i], f"DEMO-UNIT-{i}", clock=RealClock(), address=2 + i,
                                                 port_numbers=(i + 1,)) for i in range(2)])


@pytest.fixture
def camera_layer() -> PacedFakeV4L2:
    from drivers.depth.fake_v4l2 import FakeCamera

    cam = FakeCamera(path="/dev/video0", meta_path=None)
    cam.play(*depth_frames(60 * 120))
    return PacedFakeV4L2(cam)


def _samples(path: Path) -> list[tuple[Any, ...]]:
    """Every recorded tracker sample: (unit, port, counter, arrival, capture, flags), in file order."""
    out = []
    for _, _, m, _ in RecordingReader(path).iter_messages(["/tracker/samples"]):
        out += list(zip(m.unit, m.port, m.counter, m.arrival_ns, m.capture_ns, m.flags, strict=True))
    return out


def _points(path: Path) -> dict[tuple[int, int], list[int]]:
    """Send ns of every recorded POINT command, per (unit, port)."""
    out: dict[tuple[int, int], list[int]] = {}
    for _, _, m, _ in RecordingReader(path).iter_messages(["/tracker/*"]):
        if hasattr(m, "sent_ns") and point_port(bytes(m.data)) is not None:
            out.setdefault((m.unit, point_port(bytes(m.data))), []).append(m.sent_ns)
    return out


def _timing_locked(serialized: bytes) -> bool:
    from bighand_capture.recording.proto import HandAnnotation

    msg = HandAnnotation()
    msg.ParseFromString(serialized)
    return not msg.timing_unlocked


def _start_is_refused_for_polled_timing(built: Any) -> None:
    """Once the camera clock is warm, a record start without --force is refused for the polled units: no
    warm-up would ever make their times meet the figure, and the refusal says so (not "warming up")."""
    wait_for(lambda: built.pipeline.timing_readiness() == (False, 0.0), what="the camera clock to lock")
    with pytest.raises(ControlError) as refused:
        built.service.handle({"cmd": "record.start", "subject": "s01", "session": "poll"})
    assert refused.value.code == "polled_timing", refused.value
    assert "tracker0, tracker1 polled" in refused.value.message and "--force" in refused.value.message


def test_a_polled_unit_is_recorded_and_replays_to_the_same_annotations(make_config, camera_layer,
                                                                       tmp_path: Path) -> None:
    usb = _usb_units(POLLING)
    path = hardware_config(make_config, tmp_path)
    # the emulated units are polled at a few dozen records/s per sensor (Python round trips): a bound of
    # 40 ms lets frames pair, so that replay is compared on annotations with joints, not only rejections
    # and the camera clock needs no warm-up, so that the record start refusal below is the polled units'
    text = path.read_text().replace("bound_us = 2500", "bound_us = 40000")
    path.write_text(text.replace("latency_us = 9000.0", "latency_us = 9000.0\nclock_warmup_s = 0.0"))
    config = load_config(path)
    _, loaded = run_checks(config, usb_backend=usb, v4l2_os_layer=camera_layer)
    built = build_service(config, loaded.shape, loaded.calibration, usb_backend=usb, v4l2_os_layer=camera_layer,
                          merge_stall_ns=STARVATION_TOLERANT_STALL_NS)
    assert isinstance(built.pipeline.devices[0].source, HardwareTrackerSource)
    st, summary, late = record_take(built, "poll", 60, before_record=_start_is_refused_for_polled_timing)
    dev = st["devices"][0]
    assert dev["unit0_state"] == "polling" and dev["unit1_state"] == "polling", dev
    assert dev["unit0_mode"] == "poll" == dev["unit1_mode"]
    # the status shows the polled rate, not the configured 240/s: what to expect is what the self-test
    # measured polling, and the timing streams say polled, never locked, at their real rate
    poll_hz = min(dev["unit0_selftest_poll_hz"], dev["unit1_selftest_poll_hz"])
    assert dev["expected_hz"] == pytest.approx(poll_hz, abs=0.1) and dev["expected_hz"] < config.tracker.records_per_s
    timing = {s["name"]: s for s in st["timing"]["streams"]}
    for name in ("tracker0", "tracker1"):
        assert timing[name]["polled"] and timing[name]["locked"] is False and timing[name]["records_per_s"] > 0
        assert timing[name]["uncertainty_us"] > timing[name]["half_round_trip_us"] > 0
    assert st["timing"]["polled_units"] == [0, 1] and st["timing"]["ready"] is False
    path = Path(summary["files"][0])
    report = inspect_recording([path])
    assert report["ok"] and report["tracker_samples"] > 0
    samples = _samples(path)
    assert samples and all(f & SensorFlags.POLLED for *_, f in samples)
    assert {(u, p) for u, p, *_ in samples} == {(m.unit, m.port) for m in config.tracker.sensors.values()}
    # each sample's capture time is the midpoint of its POINT's round trip (the recorded command's sent_ns
    # and the answer's arrival_ns)
    points = _points(path)
    for u, port, _c, arrival, capture, _f in samples:
        sent = max(t for t in points[(u, port)] if t < arrival)
        assert capture == (sent + arrival) // 2
    recorded = annotations(path)
    assert not any(_timing_locked(m) for _, m in recorded)  # a polled unit's frames never claim the figure
    assert report["frames"]["by_sync_class"].get("paired", 0) > 0, report["frames"]
    assert len(recorded) == report["depth"]["frames"] > 60
    out = tmp_path / "replayed.mcap"
    res = replay_recording(path, out)
    assert late == 0  # the premise of bit-for-bit: the live merge was the arrival order
    assert res.frames == len(recorded)
    assert _samples(out) == samples
    assert annotations(out) == recorded
    reader = RecordingReader(path)
    reader.load_head()
    assert reader.metadata["session"]["device.tracker.unit0.mode"] == "poll"
