"""`[camera] backend = "realsense"` with `path = "x.db3"` (or .bag): the service's camera plays that
librealsense recording, every frame, and at its end the camera is "ended", not failed."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import drivers.depth.realsense as rsmod
from bighand_capture.checks.startup import check_devices
from bighand_capture.service.config import ConfigError, load_config
from bighand_capture.devices.sources import EndOfSession
from bighand_capture.devices.hardware import HardwareDepthSource
from tests.depth.conftest import D435_BAG, needs_rs

pytestmark = needs_rs

CAMERA = '''[camera]
backend = "realsense"
path = "{path}"
width = 64
height = 48
fps = 30
'''


def _config(make_config, tmp_path: Path, camera: str) -> Path:
    text = make_config().read_text().replace('mode = "mock"', 'mode = "real"')
    start = text.index("[camera]")
    end = text.index("[sync]")
    cfg = tmp_path / "config.toml"
    cfg.write_text(text[:start] + camera + "\n" + text[end:])
    return cfg


def test_realsense_path_plays_the_recording_then_ends(make_config, tmp_path: Path) -> None:
    """The real D435 recording (2 frames at 6 fps), played at its own pace as a camera would deliver it."""
    shutil.copy(D435_BAG, tmp_path / "take.bag")
    camera = CAMERA.format(path="take.bag").replace("width = 64", "width = 640").replace(
        "height = 48", "height = 480").replace("fps = 30", "fps = 6")
    config = load_config(_config(make_config, tmp_path, camera))  # the path is relative to the config
    assert config.camera.path == str(tmp_path / "take.bag")
    assert [r.ok for r in check_devices(config) if r.name == "camera"] == [True]
    with rsmod.RealSenseReader(str(D435_BAG)) as reference:  # what the recording holds, read directly
        want = list(reference)
    cam = HardwareDepthSource(config)
    cam.open()
    got = []
    try:
        with pytest.raises(EndOfSession, match=r"take.bag played to its end \(2 frames\)"):
            while True:
                f = cam.read(5.0)
                assert f is not None, "a played frame did not come within 5 s"
                got.append(f)
    finally:
        cam.close()
    assert [f.sequence for f in got] == [f.sequence for f in want] == [169, 170]
    assert all(np.array_equal(a.depth, b.depth) for a, b in zip(got, want, strict=True))
    assert [f.device_time_ns for f in got] == [f.device_time_ns for f in want]


def test_realsense_recording_that_is_missing_or_ambiguous_is_named(make_config, tmp_path: Path) -> None:
    config = load_config(_config(make_config, tmp_path, CAMERA.format(path="missing.db3")))
    [cam] = [r for r in check_devices(config) if r.name == "camera"]
    assert not cam.ok and f"recording {tmp_path / 'missing.db3'} not found" in cam.message
    with pytest.raises(ConfigError, match="not both"):
        load_config(_config(make_config, tmp_path, CAMERA.format(path="x.db3") + 'serial = "1234"\n'))
