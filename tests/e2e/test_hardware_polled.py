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
from drivers.trakstar.types import SensorFlags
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


def test_a_polled_unit_is_recorded_and_replays_to_the_same_annotations(make_config, camera_layer,
                                                                       tmp_path: Path) -> None:
    usb = _usb_units(POLLING)
    config = load_config(hardware_config(make_config, tmp_path))
    _, loaded = run_checks(config, usb_backend=usb, v4l2_os_layer=camera_layer)
    built = build_service(config, loaded.shape, loaded.calibration, usb_backend=usb, v4l2_os_layer=camera_layer,
                          merge_stall_ns=STARVATION_TOLERANT_STALL_NS)
    assert isinstance(built.pipeline.devices[0].source, HardwareTrackerSource)
    st, summary, late = record_take(built, "poll", 60)
    dev = st["devices"][0]
    assert dev["unit0_state"] == "polling" and dev["unit1_state"] == "polling", dev
    path = Path(summary["files"][0])
    report = inspect_recording([path])
    assert report["ok"] and report["tracker_samples"] > 0
    samples = _samples(path)
    assert samples and all(f & SensorFlags.POLLED for *_, f in samples)
    assert {(u, p) for u, p, *_ in samples} == {(m.unit, m.port) for m in config.tracker.sensors.values()}
    recorded = annotations(path)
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
