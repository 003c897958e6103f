"""A polled unit's raw reads decoded from the reads and the commands alone (``drivers.trakstar.polled``).

The unit is an emulated trakSTAR on the emulated USB bus polled by the driver's own ``TrakstarUnit.poll``
through the raw tap every recording uses; the decoder sees only what the tap saw (as the live source and
replay do) and must give the driver's records: same ports, same poses, each flagged POLLED and timed by
its POINT. Then the cases the tap of a real line can hold: a health probe's EXAMINE answers between
rounds, an answer split over two reads, a POINT left unanswered, bytes nobody asked for.
"""

from __future__ import annotations

import pytest

from drivers.trakstar import commands
from drivers.trakstar.decoder import encode_record
from drivers.trakstar.motion import Pose, StaticMotion
from drivers.trakstar.polled import PolledDecoder, point_port, polled_capture_ns
from drivers.trakstar.transport import TappedTransport
from drivers.trakstar.types import RecordFormat, SensorFlags
from drivers.trakstar.unit import TrakstarUnit, UnitConfig
from drivers.trakstar.usb_transport import UsbTransport

from .rig import usb_rig

FMT = RecordFormat.POSITION_QUATERNION
TRUTH = [Pose((150.0, -40.0, 80.0), (35.0, 20.0, -50.0)), Pose((160.0, -10.0, 90.0), (-120.0, -35.0, 70.0)),
         Pose((170.0, 20.0, 100.0), (80.0, 60.0, 150.0))]


def _tapped_unit() -> tuple[TrakstarUnit, list[tuple[str, int, bytes]]]:
    rig = usb_rig(1, 3, motion=StaticMotion(TRUTH))
    clock = rig.clocks[0]
    tap: list[tuple[str, int, bytes]] = []
    t = TappedTransport(UsbTransport.open(backend=rig.backend, clock_ns=clock),
                        lambda d, ns, data: tap.append((d, ns, data)), clock_ns=clock)
    return TrakstarUnit(t, clock_ns=clock, wait_s=clock.sleep_s), tap


def _feed_tap(dec: PolledDecoder, tap: list[tuple[str, int, bytes]]) -> list:
    """Feed the tap as the hardware source does: each read with the commands written since the last."""
    out, sent = [], []
    for direction, ns, data in tap:
        if direction == "out":
            sent.append((ns, data))
        else:
            out += dec.feed(data, ns, sent)
            sent = []
    return out


def test_point_port_reads_the_address_prefix() -> None:
    assert [point_port(commands.point(p)) for p in (0, 2, 13)] == [0, 2, 13]
    assert point_port(commands.point()) is None  # unaddressed: not a port's POINT
    assert point_port(commands.stream()) is None and point_port(commands.examine(commands.Param.ERROR_CODE)) is None


def test_a_polled_units_tap_decodes_to_the_drivers_records() -> None:
    unit, tap = _tapped_unit()
    try:
        unit.open()
        unit.configure(UnitConfig(rate_hz=240.0, fmt=FMT, mode="poll"))
        del tap[:]  # from here on: what a recording of the polled unit holds
        driver = []
        for k in range(5):
            driver += unit.poll()
            if k == 2:
                unit.health()  # a probe between rounds: EXAMINE answers in the tap, not records
    finally:
        unit.close()
    dec = PolledDecoder(FMT, ports=(0, 1, 2))
    got = _feed_tap(dec, tap)
    assert [(r.port, r.counter) for r in got] == [(p, k) for k in range(5) for p in range(3)]
    assert [(r.port, r.position_mm, r.quaternion_wxyz) for r in got] == [
        (r.port, r.position_mm, r.quaternion_wxyz) for r in driver]
    assert all(r.flags == SensorFlags.POLLED for r in got)
    assert dec.other_bytes > 0 and dec.bytes_discarded == 0 and dec.unanswered == 0 and dec.records == 15
    # each record is timed by its own POINT: the write, then the answer
    point_ns = [ns for d, ns, data in tap if d == "out" and point_port(data) is not None]
    assert [r.request_ns for r in got] == point_ns
    for r in got:
        cap, half = polled_capture_ns(r)
        assert r.request_ns <= cap <= r.host_ns and half == (r.host_ns - r.request_ns + 1) // 2


def _answer(port: int) -> bytes:
    return encode_record(FMT, position_mm=TRUTH[port].position_mm, quaternion_wxyz=(1.0, 0.0, 0.0, 0.0))


def test_split_answers_unanswered_points_and_stray_bytes_are_counted_not_decoded() -> None:
    dec = PolledDecoder(FMT, ports=(0, 1))
    a0, a1 = _answer(0), _answer(1)
    # an answer in two reads: one record, stamped with the arrival of its last byte
    assert dec.feed(a0[:5], 110, [(100, commands.point(0))]) == []
    (r,) = dec.feed(a0[5:], 120)
    assert (r.port, r.host_ns, r.request_ns) == (0, 120, 100)
    # bytes with no POINT open (after a complete answer): discarded, counted
    assert dec.feed(a1, 130) == [] and dec.bytes_discarded == len(a1)
    # a POINT of port 1 answered by half a record, then the next POINT: counted unanswered, and port 1's
    # next record says records were lost before it
    assert dec.feed(a1[:4], 150, [(140, commands.point(1))]) == []
    assert dec.feed(a0, 170, [(160, commands.point(0))])[0].port == 0
    (r1,) = dec.feed(a1, 190, [(180, commands.point(1))])
    assert dec.unanswered == 1 and r1.flags == SensorFlags.POLLED | SensorFlags.RECORDS_LOST_BEFORE
    assert r1.counter == 1  # port 1 asked again: the second round
    # a POINT of a port the decoder does not read, and any other command: answers, not records
    assert dec.feed(a0, 210, [(200, commands.point(3))]) == [] and dec.other_bytes == len(a0)


def test_reset_is_the_state_a_fresh_decoder_starts_in() -> None:
    """A recording's start (``HardwareTrackerSource.rebase``): a cut answer is dropped and the round counter
    restarts, so a fresh decoder (replay) fed the epoch's reads gives the same records."""
    a0 = _answer(0)
    live = PolledDecoder(FMT, ports=(0,))
    live.feed(a0, 20, [(10, commands.point(0))])
    live.feed(a0[:3], 40, [(30, commands.point(0))])  # cut by the boundary
    live.reset()
    epoch = [(a0[3:], 50, []), (a0, 70, [(60, commands.point(0))])]
    fresh = PolledDecoder(FMT, ports=(0,))
    assert [live.feed(*e) for e in epoch] == [fresh.feed(*e) for e in epoch]
    assert fresh.records == 1 and fresh.bytes_discarded == len(a0) - 3


def test_a_decoder_with_no_ports_is_refused() -> None:
    with pytest.raises(ValueError, match="ports must name at least one sensor port"):
        PolledDecoder(FMT, ports=())
