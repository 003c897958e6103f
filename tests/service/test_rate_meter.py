"""The device rate the status shows: not lowered by the moment it is asked, lowered by a silent device."""

from __future__ import annotations

import pytest

from bighand_capture.service.status import RateMeter

MS = 1_000_000


def fed_at_720_hz(meter: RateMeter, until_ns: int, read_ns: int = 10 * MS) -> int:
    """Reads of 7.2 records every 10 ms (as whole records: 7 or 8), as a unit streaming 720 Hz delivers
    them; returns the time of the last read."""
    t, sent = 0, 0
    while t <= until_ns:
        due = round(t * 720 / 1e9)
        meter.add(t, due - sent)
        sent = due
        t += read_ns
    return t - read_ns


def test_a_status_taken_while_the_reader_waits_for_the_cpu_reads_the_true_rate() -> None:
    meter = RateMeter()
    last = fed_at_720_hz(meter, 5_000 * MS)
    # asked 40 ms after the last read (the reader thread was off the CPU): still 720 Hz
    assert meter.rate_hz(last + 40 * MS) == pytest.approx(720, rel=0.005)


def test_a_silent_device_falls_in_rate() -> None:
    meter = RateMeter()
    last = fed_at_720_hz(meter, 5_000 * MS)
    assert meter.rate_hz(last + 1_000 * MS) < 720 * 0.6  # a second with nothing: counted up to now
    assert meter.rate_hz(last + 3_000 * MS) == 0.0  # the window holds nothing any more
