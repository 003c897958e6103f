"""librealsense reader: software_device + recorder + playback round trips, and the real D435 recording."""

from __future__ import annotations

import importlib
import pathlib

import numpy as np
import pytest

import drivers.depth.realsense as rsmod
from drivers.depth.errors import EndOfStream, NoSuchDeviceError, RealSenseUnavailableError, UnsupportedFormatError
from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain

from .conftest import D435_BAG, needs_rs


def make_frames(domain: TimestampDomain, sequences: list[int], scale: float = 0.000125) -> list[DepthFrame]:
    rng = np.random.default_rng(99)
    t0 = 1_700_000_000_000_000 if domain is TimestampDomain.GLOBAL else 123_456_789_000
    return [
        DepthFrame(rng.integers(0, 65535, (48, 64), dtype=np.uint16), scale, 64, 48, "Z16 ",
                   t0 + (s - sequences[0]) * 16_667_000, domain, s, 0)
        for s in sequences
    ]


@needs_rs
@pytest.mark.parametrize("domain", [TimestampDomain.HARDWARE, TimestampDomain.GLOBAL, TimestampDomain.SYSTEM])
def test_software_device_round_trip(tmp_path: pathlib.Path, domain: TimestampDomain) -> None:
    frames = make_frames(domain, [100, 101, 102, 105, 106])
    path = tmp_path / f"rt{rsmod.recording_extension()}"
    rsmod.write_software_recording(
        path, frames, metadata=lambda f: {"frame_timestamp": f.device_time_ns // 1000, "frame_counter": f.sequence})
    with rsmod.RealSenseReader(str(path)) as r:
        back = list(r)
        with pytest.raises(EndOfStream):
            r.read(0.1)
    assert len(back) == len(frames)
    for a, b in zip(frames, back):
        assert np.array_equal(a.depth, b.depth)
        assert (b.device_time_ns, b.domain, b.sequence, b.width, b.height, b.pixel_format) == (
            a.device_time_ns, a.domain, a.sequence, 64, 48, "Z16 ")
        assert b.depth_scale_m == 0.000125
        assert b.metadata["rs_frame_timestamp_us"] == a.device_time_ns // 1000
        assert b.metadata["rs_frame_counter"] == a.sequence
    assert back[3].flags & FrameFlags.DROPPED_BEFORE and back[3].dropped_before == 2
    assert r.stats.frames == 5 and r.stats.drops == 2


@needs_rs
def test_a_stall_without_a_sequence_gap_is_flagged(tmp_path: pathlib.Path) -> None:
    frames = make_frames(TimestampDomain.HARDWARE, list(range(6)))
    for f in frames[3:]:
        f.device_time_ns += 1_000_000_000  # the camera sent nothing for a second, and lost no frame number
    path = tmp_path / f"stall{rsmod.recording_extension()}"
    rsmod.write_software_recording(path, frames)
    with rsmod.RealSenseReader(str(path)) as r:
        back = list(r)
    assert [bool(f.flags & FrameFlags.STALLED_BEFORE) for f in back] == [False, False, False, True, False, False]
    assert abs(back[3].metadata["stall_ns"] - 1_016_667_000) < 1_000_000  # ms precision in the recording
    assert r.stats.stalls == 1 and r.stats.drops == 0


@needs_rs
def test_playback_keeps_every_frame_with_a_tiny_queue(tmp_path: pathlib.Path) -> None:
    frames = make_frames(TimestampDomain.HARDWARE, list(range(40)))
    path = tmp_path / f"many{rsmod.recording_extension()}"
    rsmod.write_software_recording(path, frames)
    with rsmod.RealSenseReader(str(path), queue_size=1) as r:
        back = list(r)
    assert [f.sequence for f in back] == list(range(40))
    assert r.stats.drops == 0 and r.stats.queue_overflows == 0


@needs_rs
def test_real_d435_recording() -> None:
    with rsmod.RealSenseReader(str(D435_BAG)) as r:
        frames = list(r)
    assert (r.device_name, r.serial, r.firmware) == ("Intel RealSense D435", "728612070259", "05.09.14.00")
    assert [f.sequence for f in frames] == [169, 170]
    for f in frames:
        assert f.depth.shape == (480, 640) and f.depth.dtype == np.uint16
        assert f.depth_scale_m == 0.001 and f.domain is TimestampDomain.HARDWARE
        assert f.device_time_ns == f.metadata["rs_frame_timestamp_us"] * 1000
        for k in ("rs_sensor_timestamp_us", "rs_time_of_arrival_ms", "rs_backend_timestamp_ms", "rs_frame_counter"):
            assert k in f.metadata
        assert f.metadata["rs_frame_counter"] == f.sequence
    assert frames[0].metadata["rs_time_of_arrival_ms"] == 1534232519732
    assert int((frames[0].depth > 0).sum()) > 1000


@needs_rs
def test_profile_and_device_errors() -> None:
    with pytest.raises(UnsupportedFormatError, match=r"no depth profile 1280x720@\* z16; offered: 640x480@6 z16"):
        rsmod.RealSenseReader(str(D435_BAG), width=1280, height=720).open()
    with pytest.raises(NoSuchDeviceError, match="recording not found"):
        rsmod.RealSenseReader("/nonexistent/x.bag").open()
    with pytest.raises(NoSuchDeviceError, match="no librealsense device with serial 000"):
        rsmod.RealSenseReader("000").open()


def test_import_error_says_how_to_install_libusb(monkeypatch: pytest.MonkeyPatch) -> None:
    """Runs without pyrealsense2: the import is made to fail the way the wheel fails without libusb."""
    real_import = importlib.import_module

    def failing(name: str, *a: object):
        if name == "pyrealsense2":
            raise ImportError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")
        return real_import(name, *a)

    monkeypatch.setattr(rsmod, "_rs_module", None)
    monkeypatch.setattr(importlib, "import_module", failing)
    with pytest.raises(RealSenseUnavailableError, match=r"apt-get install libusb-1\.0-0"):
        rsmod.import_pyrealsense2()

    def missing(name: str, *a: object):
        if name == "pyrealsense2":
            raise ModuleNotFoundError("No module named 'pyrealsense2'")
        return real_import(name, *a)

    monkeypatch.setattr(importlib, "import_module", missing)
    with pytest.raises(RealSenseUnavailableError, match=r"bighand-capture\[realsense\].*2\.54\.2"):
        rsmod.RealSenseReader(str(D435_BAG)).open()


@needs_rs
def test_unplug_raises_and_start_reconnects(tmp_path: pathlib.Path) -> None:
    """The hot-plug path, exercised on a playback reader by delivering librealsense's 'removed' event."""
    from drivers.depth.errors import DeviceUnpluggedError

    frames = make_frames(TimestampDomain.HARDWARE, list(range(6)))
    path = tmp_path / f"u{rsmod.recording_extension()}"
    rsmod.write_software_recording(path, frames)

    class Removed:
        def was_removed(self, _dev: object) -> bool:
            return True

    r = rsmod.RealSenseReader(str(path), queue_size=2)
    r.start()
    r._on_devices_changed(Removed())
    got = []
    with pytest.raises(DeviceUnpluggedError, match="unplugged mid-stream"):
        for _ in range(10):
            got.append(r.read(1.0))
    assert r.stats.unplugs == 1 and len(got) <= len(frames)  # frames queued before the event still come
    r.start()  # what the service's device thread does after a DeviceDisconnected
    first = r.read(1.0)
    assert first.flags & FrameFlags.AFTER_RECONNECT and r.stats.reconnects == 1
    r.close()
