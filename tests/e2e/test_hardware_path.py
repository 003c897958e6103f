"""The real device layer (drivers.trakstar.tracker over the serial transport) against emulated units on
ptys: unit configuration commands and raw reads reach the recording through the driver's raw tap."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from bighand_capture.recording.inspection import inspect_recording
from bighand_capture.checks.startup import run_checks
from bighand_capture.service.config import load_config
from bighand_capture.service.factory import build_service
from bighand_capture.devices.hardware import HardwareTrackerSource
from bighand_capture.devices.mock import MockWorld
from bighand_capture.service.replay import replay_recording
from drivers.trakstar.emulator.pty_link import PtyLink
from drivers.trakstar.emulator.system import EmulatedSystem
from drivers.trakstar.motion import HeldMotion, SyntheticMotion
from drivers.trakstar.types import RecordFormat
from tests.e2e.conftest import DEMO, wait_for


@pytest.fixture
def pty_units():
    # still while the service's first-contact self-test reads the units, then moving
    system = EmulatedSystem(2, (4, 2), rate_hz=20.0, clock=time.monotonic_ns,
                            motion=HeldMotion(SyntheticMotion(6), hold_ns=20_000_000_000))
    links = [PtyLink(system.units[i]).start() for i in range(2)]
    try:
        yield [link.slave_path for link in links]
    finally:
        for link in links:
            link.stop()


def test_serial_units_record_raw_bytes_and_commands(make_config, pty_units, tmp_path: Path) -> None:
    text = make_config(pace="realtime", loop=True).read_text()
    text = text.replace('mode = "mock"', 'mode = "real"').replace("measurement_rate_hz = 240.0", "measurement_rate_hz = 20")
    text = text.replace('transport = "usb"\nserial = "DEMO-UNIT-0"', f'transport = "serial"\nport = "{pty_units[0]}"')
    text = text.replace('transport = "usb"\nserial = "DEMO-UNIT-1"', f'transport = "serial"\nport = "{pty_units[1]}"')
    text = text.replace('path = "/dev/null-demo-camera"', 'path = "/dev/null"')  # the camera stays a mock below
    cfg_path = tmp_path / "hw.toml"
    cfg_path.write_text(text)
    config = load_config(cfg_path)
    _, loaded = run_checks(config)  # the pty nodes pass the device check like real serial adapters
    world = MockWorld(DEMO / "session.mcap", pace="realtime", loop=True)  # the camera stays a mock
    tracker = HardwareTrackerSource(config, RecordFormat.POSITION_QUATERNION)
    built = build_service(config, loaded.shape, loaded.calibration, trackers=[tracker], camera=world.camera())
    built.service.start()
    try:
        # both units past their self-test (seconds on a serial line) and streaming
        wait_for(lambda: (built.pipeline.status()["devices"][0].get("unit0_state") == "streaming"
                          and built.pipeline.status()["devices"][0].get("unit1_state") == "streaming"
                          and built.pipeline.status()["devices"][0]["items"] > 20), what="tracker records",
                 timeout_s=60)
        # a cold start on emulated hardware: the clocks are still warming up (the take is flagged)
        built.service.handle({"cmd": "record.start", "subject": "s01", "session": "pty", "force": True})
        wait_for(lambda: (built.pipeline.status()["recording"].get("depth_frames") or 0) > 60, what="frames")
        st = built.service.status()
        summary = built.pipeline.stop_recording()
    finally:
        built.service.shutdown()
        world.stop()
    dev = st["devices"][0]
    assert dev["name"] == "tracker" and dev["state"] == "streaming"
    assert dev["unit0_state"] == "streaming" and dev["unit1_state"] == "streaming"
    assert dev["unit0_quaternion_convention"] == "conjugate" and not dev["unit0_conventions_unknown"]
    path = Path(summary["files"][0])
    report = inspect_recording([path])
    assert report["ok"]
    ch = report["channels"]
    assert ch.get("/tracker/unit0/raw", 0) > 0 and ch.get("/tracker/unit1/raw", 0) > 0
    assert report["tracker_samples"] > 0
    assert report["frames"]["annotations"] == report["depth"]["frames"]
    # the raw channels are enough to re-run everything
    res = replay_recording(path, tmp_path / "replayed.mcap")
    assert res.frames == report["depth"]["frames"] and res.reads > 0
    # (not bit for bit: the driver's decoder keeps its report counter from before the recording started;
    # the mock devices rebase theirs at record start, see Pipeline epochs)


def test_service_tracker_refuses_a_stream_the_serial_line_cannot_carry(make_config, pty_units,
                                                                       tmp_path: Path) -> None:
    """The service's own tracker source (not only the start-up checks) applies the RS-232 capacity
    refusal: 4 sensors at 240 Hz on 115200 baud fail the unit with the rate that fits, not stream late."""
    text = make_config().read_text().replace('mode = "mock"', 'mode = "real"')  # 240 Hz as shipped
    text = text.replace('transport = "usb"\nserial = "DEMO-UNIT-0"', f'transport = "serial"\nport = "{pty_units[0]}"')
    text = text.replace('transport = "usb"\nserial = "DEMO-UNIT-1"', f'transport = "serial"\nport = "{pty_units[1]}"')
    cfg_path = tmp_path / "hw.toml"
    cfg_path.write_text(text)
    tracker = HardwareTrackerSource(load_config(cfg_path), RecordFormat.POSITION_QUATERNION)
    tracker.open()
    try:
        assert not tracker.wait_connected(30.0)  # returns at the refusal: the unit failed for good
        counters = tracker.counters()
    finally:
        tracker.close()
    assert counters["unit0_state"] == "failed"
    assert "carries 11.5 kB/s but 4 sensor(s) at 240 Hz" in counters["unit0_last_error"]
    assert "Use USB for 720 records/s per sensor" in counters["unit0_last_error"]
