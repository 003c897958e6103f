"""Capture times of a polled unit (``bighand_capture.timing.polled``) and what the processor makes of them:
the round-trip midpoint, an uncertainty that says what it does not know, never timing-locked."""

from __future__ import annotations

import numpy as np
import pytest

from bighand_capture.devices.sources import TrackerChunk
from bighand_capture.service.processing import FrameProcessor, FrameResult, ProcessorSettings, SampleBatch
from bighand_capture.sim.demo_fixture import demo_calibration
from bighand_capture.sim.demo_session import SENSOR_PORTS, DemoSpec, generate
from bighand_capture.timing.polled import PolledTiming
from drivers.depth.frame import DepthFrame, TimestampDomain
from drivers.trakstar import commands
from drivers.trakstar.decoder import encode_record
from drivers.trakstar.polled import PolledDecoder
from drivers.trakstar.types import RecordFormat, SensorFlags, TrackerRecord

FMT = RecordFormat.POSITION_QUATERNION


def _record(request_ns: int | None, host_ns: int, port: int = 0) -> TrackerRecord:
    return TrackerRecord(0, port, 0, host_ns, (100.0, 0.0, 50.0), (1.0, 0.0, 0.0, 0.0), flags=SensorFlags.POLLED,
                         request_ns=request_ns)


def test_capture_is_the_round_trip_midpoint_and_the_uncertainty_adds_a_cycle() -> None:
    pt = PolledTiming(measurement_rate_hz=250.0, ports=2)
    # round trips of 1, 3 and 2 ms; 4 records over 3 ms of arrivals on 2 sensors
    assert pt.observe(_record(0, 1_000_000)) == 500_000
    assert pt.observe(_record(1_000_000, 4_000_000, 1)) == 2_500_000
    assert pt.observe(_record(2_000_000, 4_000_000)) == 3_000_000
    assert pt.records_per_s() == pytest.approx(2 * 1e9 / 3_000_000 / 2)
    u = pt.uncertainty_ns()
    assert u is not None and 4_000_000 + 1_400_000 < u <= 4_000_000 + 1_500_000  # p99 half round trip + 4 ms
    st = pt.status("tracker0")
    assert st["polled"] and st["locked"] is False and st["warmup_remaining_s"] == 0.0
    assert st["half_round_trip_us"] == pytest.approx(1000.0)
    with pytest.raises(ValueError, match="needs request_ns <= host_ns"):
        pt.observe(_record(None, 5))
    with pytest.raises(ValueError, match="needs request_ns <= host_ns"):
        pt.observe(_record(10, 5))


def test_the_processor_times_polled_records_by_their_round_trip_and_never_locks_them() -> None:
    """A whole demo session's tracker side replaced by POINT answers of the same poses: each record's
    capture time is its round trip's midpoint (not the counter clock's), the unit never reports
    timing-locked and no frame paired with it claims the figure."""
    session = generate(DemoSpec(duration_s=1.0, seed=3))
    ports = {f"S{i + 1}": p for i, p in enumerate(SENSOR_PORTS)}
    proc = FrameProcessor(ProcessorSettings(sensor_ports=ports, camera_warmup_ns=0, bound_ns=5_000_000),
                          session.shape, demo_calibration(session))
    decs = {u: PolledDecoder(FMT, unit=u, ports=tuple(sorted({p for uu, p in SENSOR_PORTS if uu == u})))
            for u in (0, 1)}
    caps: list[int] = []
    want: list[int] = []
    results: list[FrameResult] = []
    t = int(session.frame_host_ns[0]) - 50_000_000
    frames = iter(range(len(session.frame_host_ns)))
    nxt: int | None = next(frames)
    blank = np.zeros((0, 0), np.uint16)
    while nxt is not None:
        for u, dec in decs.items():
            for port in dec.ports:
                sent, t = t, t + 300_000  # a 300 us round trip per POINT
                data = encode_record(FMT, position_mm=(120.0 + port, 10.0 * u, 60.0), quaternion_wxyz=(1, 0, 0, 0))
                chunk = TrackerChunk(u, t, data, dec.feed(data, t, [(sent, commands.point(port))]))
                want.append((sent + t) // 2)
                for r in proc.add_tracker(chunk):
                    if isinstance(r, SampleBatch):
                        caps += list(r.capture_ns)
                    else:
                        results.append(r)
        while nxt is not None and int(session.frame_host_ns[nxt]) <= t:
            f = DepthFrame(blank, 0.000125, 640, 480, "Z16 ", int(session.frame_device_ns[nxt]),
                           TimestampDomain.HARDWARE, int(session.frame_sequence[nxt]), int(session.frame_host_ns[nxt]))
            results += [r for r in proc.add_depth(f) if isinstance(r, FrameResult)]
            nxt = next(frames, None)
    results += [r for r in proc.flush() if isinstance(r, FrameResult)]
    assert caps == want
    st = proc.status()["timing"]
    assert st["polled_units"] == [0, 1] and st["ready"] is False
    assert {s["name"]: s["polled"] for s in st["streams"] if s["name"].startswith("tracker")} == {
        "tracker0": True, "tracker1": True}
    assert results and all(not r.annotation.timing_locked for r in results)
    assert proc.timing_readiness()[0] is False
