"""Shared fixtures for the depth-reader tests."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from drivers.depth.fake_v4l2 import FakeCamera, FakeV4L2

FIXTURES = pathlib.Path(__file__).resolve().parents[2] / "fixtures" / "depth"
PNG_DIR = FIXTURES / "png_sequence"
D435_BAG = FIXTURES / "single_depth_color_640x480.bag"


def _realsense_skip_reason() -> str:
    """Why the librealsense tests cannot run here ("" when they can): pyrealsense2 or libusb missing."""
    import drivers.depth.realsense as rsmod
    from drivers.depth.errors import RealSenseUnavailableError

    try:
        rsmod.import_pyrealsense2()
    except RealSenseUnavailableError as exc:
        return f"pyrealsense2 cannot be imported here: {exc}"
    return ""


SKIP_REALSENSE = _realsense_skip_reason()
needs_rs = pytest.mark.skipif(bool(SKIP_REALSENSE), reason=SKIP_REALSENSE or "ok")


@pytest.fixture
def fake() -> FakeV4L2:
    return FakeV4L2()


@pytest.fixture
def sr300(fake: FakeV4L2) -> FakeCamera:
    return fake.add(FakeCamera())


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


def depth_images(rng: np.random.Generator, n: int, h: int = 480, w: int = 640) -> list[np.ndarray]:
    return [rng.integers(0, 65535, (h, w), dtype=np.uint16) for _ in range(n)]
