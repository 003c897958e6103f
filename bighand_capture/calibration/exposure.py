"""Which instant a depth frame's timestamp marks, and the shift to mid-exposure (docs/DEPTH.md).

A tracker record is a measurement at one instant; a depth image integrates light over its exposure, so
the instant it shows is the middle of the exposure. Readers stamp other instants:

- V4L2 (uvcvideo): the buffer timestamp, flagged start of exposure (``metadata["timestamp_source"] ==
  "soe"``) or end of frame (``"eof"``). uvcvideo really takes it when the first packet of the frame
  arrives, a constant delay after the exposure's start that the latency calibration measures; what the
  metadata can correct is the part that moves with the exposure time: with ``metadata["exposure_us"]``
  (a reader or the UVC metadata that gives it) the shift is +exposure/2 for "soe", -exposure/2 for "eof".
  Without an exposure time no shift is made: keep the exposure fixed (auto-exposure off) and calibrate
  the latency at the setting used.
- librealsense: ``device_time_ns`` is the frame timestamp (start of the frame's transfer);
  ``rs_sensor_timestamp_us`` is mid-exposure on the same device clock (microseconds, 32 bits). With both,
  the shift is their difference (wrapped to +-2^31 us); with only ``rs_actual_exposure_us`` it is
  -exposure/2 (the transfer starts after the exposure ends).
- anything else (PNG replay, mocks without these keys): no shift.

The shift is added to the clock-mapped capture time (after the camera clock, whose line is fitted on
the raw timestamps: an exposure change must not look like a clock step to it).
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = ["mid_exposure_shift_ns"]

_WRAP_US = 1 << 32


def _number(md: Mapping[str, object], key: str) -> float | None:
    v = md.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v)


def mid_exposure_shift_ns(metadata: Mapping[str, object] | None) -> int:
    """ns to add to a frame's capture time so that it marks mid-exposure (0 when the metadata cannot tell)."""
    if not metadata:
        return 0
    sensor_us = _number(metadata, "rs_sensor_timestamp_us")
    frame_us = _number(metadata, "rs_frame_timestamp_us")
    if sensor_us is not None and frame_us is not None:
        d = (sensor_us - frame_us) % _WRAP_US
        if d >= _WRAP_US / 2:
            d -= _WRAP_US
        return int(round(d * 1000.0))
    rs_exposure = _number(metadata, "rs_actual_exposure_us")
    if rs_exposure is not None and rs_exposure > 0:
        return -int(round(rs_exposure * 500.0))
    exposure = _number(metadata, "exposure_us")
    source = metadata.get("timestamp_source")
    if exposure is None or exposure <= 0:
        return 0
    if source == "soe":
        return int(round(exposure * 500.0))
    if source == "eof":
        return -int(round(exposure * 500.0))
    return 0
