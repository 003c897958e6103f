"""The one frame type every depth reader delivers."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class TimestampDomain(enum.Enum):
    """Which clock a frame's ``device_time_ns`` is on."""

    HARDWARE = "hardware"  # the camera's own clock (UVC PTS / librealsense hardware clock)
    GLOBAL = "global"  # librealsense global time (hardware clock mapped to host by librealsense)
    SYSTEM = "system"  # host time as stamped by the library at arrival
    V4L2_MONOTONIC = "v4l2_monotonic"  # V4L2 buffer timestamp, CLOCK_MONOTONIC
    REPLAY = "replay"  # the device time recorded in a replayed session


class FrameFlags(enum.IntFlag):
    """Per-frame findings of the reader."""

    NONE = 0
    DROPPED_BEFORE = 0x1  # sequence gap: frames were lost before this one (count in ``dropped_before``)
    CORRUPT = 0x2  # the driver or reader marked the buffer as erroneous
    AFTER_RECONNECT = 0x4  # first frame after an unplug/replug
    TIMESTAMP_UNTRUSTED = 0x8  # device timestamp missing or implausible
    STALLED_BEFORE = 0x10  # no frame for longer than the frames lost explain: the camera stalled (``metadata["stall_ns"]``)


@dataclass(slots=True)
class DepthFrame:
    """One depth image as delivered by a camera, with its timing.

    ``depth`` is kept exactly as delivered (uint16 units of ``depth_scale_m`` metres); conversion to mm
    happens on export, never on capture.
    """

    depth: np.ndarray  # (height, width) uint16, device units
    depth_scale_m: float  # metres per depth unit (SR300 ~1/8 mm = 0.000125; D400 0.001)
    width: int
    height: int
    pixel_format: str  # fourcc as delivered, e.g. "Z16 ", "INZI"
    device_time_ns: int | None  # timestamp on ``domain``'s clock, ns; None when the device gives none
    domain: TimestampDomain
    sequence: int  # device/driver frame sequence number
    host_ns: int  # host CLOCK_MONOTONIC ns when the reader received the frame
    flags: FrameFlags = FrameFlags.NONE
    dropped_before: int = 0  # frames lost between the previous frame and this one
    ir: np.ndarray | None = None  # IR plane when the format carries one (INZI), as delivered
    metadata: dict[str, int | float | str] = field(default_factory=dict)  # reader-specific extras
    # Number of leading pixels (row-major, from depth[0, 0]) that are not depth: cameras such as the SR300
    # can carry an embedded timestamp there. They are kept as delivered; consumers must ignore them.
    untrusted_prefix_px: int = 0

    def trusted_mask(self) -> np.ndarray:
        """Boolean (height, width) mask, False for the ``untrusted_prefix_px`` leading pixels."""
        mask = np.ones((self.height, self.width), dtype=bool)
        if self.untrusted_prefix_px:
            mask.reshape(-1)[: self.untrusted_prefix_px] = False
        return mask
