"""The stall detector on its own: which clock it trusts, and what a lost frame explains."""

from __future__ import annotations

import numpy as np

from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain
from drivers.depth.reader import StallDetector

PERIOD_NS = 16_666_667  # 60 fps


def frame(host_ns: int, device_ns: int | None, *, sequence: int = 0, dropped: int = 0,
          flags: FrameFlags = FrameFlags.NONE) -> DepthFrame:
    return DepthFrame(depth=np.zeros((2, 2), np.uint16), depth_scale_m=0.001, width=2, height=2,
                      pixel_format="Z16 ", device_time_ns=device_ns, domain=TimestampDomain.HARDWARE,
                      sequence=sequence, host_ns=host_ns, flags=flags, dropped_before=dropped)


def test_device_time_sees_a_short_stall_that_host_scheduling_would_hide() -> None:
    det = StallDetector()
    assert det.check(frame(0, 0), 60) == 0
    # 100 ms between frames on the device clock, no frame lost: a stall, even though the host got it on time
    late = frame(PERIOD_NS, 100_000_000, sequence=1)
    assert det.check(late, 60) == 100_000_000
    assert late.flags & FrameFlags.STALLED_BEFORE and late.metadata["stall_ns"] == 100_000_000
    # one and a half intervals late on the device clock is jitter (an exposure change), not a stall
    ok = frame(2 * PERIOD_NS, 100_000_000 + 5 * PERIOD_NS // 2, sequence=2)
    assert det.check(ok, 60) == 0 and not ok.flags & FrameFlags.STALLED_BEFORE


def test_lost_frames_explain_their_time() -> None:
    det = StallDetector()
    det.check(frame(0, 0), 60)
    after_drop = frame(0, 31 * PERIOD_NS, sequence=31, dropped=30, flags=FrameFlags.DROPPED_BEFORE)
    assert det.check(after_drop, 60) == 0
    # a drop of 2 frames does not excuse a second of silence
    long = frame(0, 31 * PERIOD_NS + 1_000_000_000, sequence=34, dropped=2, flags=FrameFlags.DROPPED_BEFORE)
    assert det.check(long, 60) > 0 and long.flags & FrameFlags.STALLED_BEFORE


def test_without_trusted_device_time_host_arrival_decides_with_a_wider_limit() -> None:
    det = StallDetector()
    untrusted = FrameFlags.TIMESTAMP_UNTRUSTED
    det.check(frame(0, 0, flags=untrusted), 60)
    # host arrival 200 ms later: a scheduling delay on a loaded PC is that long, not flagged
    assert det.check(frame(200_000_000, 17_000_000, sequence=1, flags=untrusted), 60) == 0
    stalled = frame(1_300_000_000, 0, sequence=2, flags=untrusted)
    assert det.check(stalled, 60) == 1_100_000_000
    det2 = StallDetector()
    det2.check(frame(0, None), 60)
    assert det2.check(frame(400_000_000, None, sequence=1), 60) == 400_000_000


def test_the_frame_after_a_reconnect_or_a_reset_is_not_checked() -> None:
    det = StallDetector()
    det.check(frame(0, 0), 60)
    assert det.check(frame(0, 5_000_000_000, sequence=1, flags=FrameFlags.AFTER_RECONNECT), 60) == 0
    det.reset()
    assert det.check(frame(0, 9_000_000_000, sequence=2), 60) == 0
    assert det.check(frame(0, 9_000_000_000 + PERIOD_NS, sequence=3), 60) == 0
