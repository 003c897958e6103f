"""Two emulated units x three sensors through the real USB code path (pyusb on the emulated backend)."""

from __future__ import annotations

import pytest

from drivers.trakstar.emulator import FaultEvent, FaultKind, FaultPlan
from drivers.trakstar.errors import TrakstarFatalError, TrakstarProtocolError, TrakstarTimeoutError
from drivers.trakstar.tracker import GarbageError, SilentLineError, Tracker, TrackerError
from drivers.trakstar.transport import TransportDisconnected
from drivers.trakstar.types import RecordFormat, SensorFlags
from drivers.trakstar.unit import UnitConfig

from .rig import SIX_SENSORS, START_NS, collect, collect_until_failure, options, usb_rig

REPORTS_30_S = 30 * 720


def test_six_sensors_720_hz_for_30_virtual_seconds_without_loss() -> None:
    rig = usb_rig()
    raw: list[tuple[int, str, int, int]] = []
    tracker = Tracker([rig.spec(0, UnitConfig(rate_hz=240)), rig.spec(1, UnitConfig(rate_hz=240))], SIX_SENSORS,
                      options=options(), on_raw=lambda u, d, ns, data: raw.append((u, d, ns, len(data))))
    tracker.start()
    try:
        got = collect(tracker, {0: 3 * REPORTS_30_S, 1: 3 * REPORTS_30_S})
    finally:
        tracker.stop()
    for unit, records in got.items():
        first = records[: 3 * REPORTS_30_S]
        # every report 0..21599 with all three ports, in order, nothing flagged
        assert [(r.counter, r.port) for r in first] == [(k, p) for k in range(REPORTS_30_S) for p in range(3)]
        assert all(r.flags == SensorFlags.NONE and r.unit == unit for r in first)
        assert all(a.host_ns <= b.host_ns for a, b in zip(first, first[1:], strict=False))
        span_s = (first[-1].host_ns - first[0].host_ns) / 1e9
        assert 29.99 <= span_s <= 30.01  # 21600 reports at 720/s span 30 s of (virtual) time
        per_sensor = {tracker.sensor_name(r) for r in first}
        assert per_sensor == ({"S1", "S2", "S3"} if unit == 0 else {"S4", "S5", "S6"})
    stats = tracker.unit_stats()
    assert tracker.overflow_records == 0
    assert [s.phase_errors for s in stats] == [0, 0] and [s.gaps for s in stats] == [0, 0]
    assert [s.state for s in stats] == ["stopped", "stopped"]
    # the raw tap saw every read: its "in" bytes are at least all the records' bytes (15 per record)
    for unit in (0, 1):
        assert sum(n for u, d, _, n in raw if u == unit and d == "in") >= 15 * 3 * REPORTS_30_S
        assert any(d == "out" for u, d, _, _ in raw if u == unit)


def test_sync_cable_units_report_on_the_same_cycle_grid() -> None:
    rig = usb_rig()
    tracker = Tracker([rig.spec(0, UnitConfig(rate_hz=240)), rig.spec(1, UnitConfig(rate_hz=240))], SIX_SENSORS,
                      options=options())
    with tracker:
        got = collect(tracker, {0: 300, 1: 300})
    # both units' records come from one motion source at shared cycle instants: the emulator's grid
    assert rig.system.units[0].cycle_clock is rig.system.units[1].cycle_clock
    assert got[0][0].counter == got[1][0].counter == 0


def _one_unit(faults: FaultPlan, config: UnitConfig | None = None, **opts: object):
    rig = usb_rig(1, 3, faults=[faults])
    events = []
    tracker = Tracker([rig.spec(0, config or UnitConfig(rate_hz=240))], {"S1": (0, 0), "S2": (0, 1), "S3": (0, 2)},
                      options=options(**opts), on_event=events.append)
    return rig, tracker, events


def test_fatal_error_code_mid_stream_fails_the_unit_with_the_typed_error() -> None:
    rig, tracker, events = _one_unit(FaultPlan(events=[FaultEvent(300, FaultKind.ERROR_CODE, code=1)]))
    tracker.start()
    try:
        got, failure = collect_until_failure(tracker)
        with pytest.raises(TrackerError) as info:
            raise failure
    finally:
        tracker.stop()
    assert isinstance(info.value.__cause__, TrakstarFatalError)
    assert info.value.__cause__.code == 1
    assert "unit 0 failed: trakSTAR fatal error 1: system RAM failure" in str(info.value)
    assert len(got[0]) >= 3 * 290  # the records before the fault were all delivered
    assert tracker.unit_stats()[0].state == "failed"
    assert [e.kind for e in events][-1] == "failed"


def test_sensor_unplugged_mid_stream_flags_its_records_and_warns() -> None:
    plan = FaultPlan(events=[FaultEvent(200, FaultKind.UNPLUG_SENSOR, port=1),
                             FaultEvent(600, FaultKind.REPLUG_SENSOR, port=1)])
    rig, tracker, events = _one_unit(plan)
    with tracker:
        records = collect(tracker, {0: 3 * 900})[0]
    port1 = [r for r in records if r.port == 1]
    flagged = [r for r in port1 if r.flags & SensorFlags.NOT_ATTACHED]
    assert flagged, "records of the unplugged sensor must be flagged"
    assert all(r.position_mm == (0.0, 0.0, 0.0) for r in flagged)
    assert all(r.flags.unhealthy for r in flagged)
    # every zero-pose record of port 1 is flagged, and the other ports are not
    assert all(r.flags & SensorFlags.NOT_ATTACHED for r in port1 if r.position_mm == (0.0, 0.0, 0.0))
    assert not any(r.flags & SensorFlags.NOT_ATTACHED for r in records if r.port != 1)
    warnings = [e.message for e in events if e.kind == "warning"]
    assert any("warning 5 (port(s) [1], by their status words): sensor calibration data corrupt or sensor not connected" in w
               for w in warnings)
    # after the replug the sensor's records are healthy again
    assert port1[-1].flags == SensorFlags.NONE and port1[-1].position_mm != (0.0, 0.0, 0.0)
    gaps = [e for e in events if e.kind == "gap"]
    assert len(gaps) == 2 and all(e.gap_ns is not None for e in gaps)
    assert any(r.flags & SensorFlags.AFTER_RECONNECT for r in records)


def test_saturated_sensor_is_flagged_after_a_health_probe() -> None:
    plan = FaultPlan(events=[FaultEvent(100, FaultKind.SATURATE, port=2)])
    rig, tracker, events = _one_unit(plan, health_check_interval_s=0.25)
    with tracker:
        records = collect(tracker, {0: 3 * 720})[0]
    sat = [r for r in records if r.flags & SensorFlags.SATURATED]
    assert sat and {r.port for r in sat} == {2}
    assert all(r.flags.unhealthy for r in sat)
    assert any("warning 32 (port(s) [2], by their status words): sensor saturated" in e.message for e in events if e.kind == "warning")


def test_transmitter_missing_mid_stream_flags_every_port() -> None:
    plan = FaultPlan(events=[FaultEvent(200, FaultKind.TRANSMITTER_OFF)])
    rig, tracker, events = _one_unit(plan)
    with tracker:
        records = collect(tracker, {0: 3 * 600})[0]
    tail = records[-3:]
    assert {r.port for r in tail} == {0, 1, 2}
    assert all(r.flags & SensorFlags.TRANSMITTER_NOT_ATTACHED for r in tail)
    assert any("transmitter not attached" in e.message for e in events if e.kind == "warning")


def test_transmitter_missing_at_start_is_a_clear_failure() -> None:
    rig, tracker, events = _one_unit(FaultPlan())
    rig.system.units[0].set_transmitter_attached(False)
    tracker.start()
    try:
        _, failure = collect_until_failure(tracker)
        with pytest.raises(TrackerError, match="no transmitter attached"):
            raise failure
    finally:
        tracker.stop()


def test_usb_disconnect_mid_stream_reconnects_with_backoff_and_reports_the_gap() -> None:
    rig, tracker, events = _one_unit(FaultPlan())
    dev = rig.devices[0]
    dev.schedule_unplug(START_NS + 2_000_000_000, replug_at_ns=START_NS + 2_700_000_000)
    with tracker:
        records = collect(tracker, {0: 3 * 3000})[0]
    kinds = [e.kind for e in events]
    assert "disconnected" in kinds and "gap" in kinds
    disc = next(e for e in events if e.kind == "disconnected")
    assert isinstance(disc.error, TransportDisconnected)
    assert "unit disconnected during read" in disc.message and "Errno 19" in disc.message
    gap = next(e for e in events if e.kind == "gap")
    # unplugged 0.7 s; the reconnect then sets the unit up again, FBB auto-config's 2 x 0.7 s included
    assert gap.gap_ns is not None and 700_000_000 <= gap.gap_ns <= 3_500_000_000
    after = [i for i, r in enumerate(records) if r.flags & SensorFlags.AFTER_RECONNECT]
    assert [records[i].port for i in after] == [0, 1, 2]  # every port of the first report after the gap
    assert len({records[i].counter for i in after}) == 1
    i = after[0]
    before, first = records[i - 1], records[i]
    assert first.counter > before.counter + 1  # the counter jumps over the gap (reports lost)
    assert first.host_ns - before.host_ns == gap.gap_ns or first.host_ns >= START_NS + 2_700_000_000
    counters = [r.counter for r in records]
    assert counters == sorted(counters)
    stats = tracker.unit_stats()[0]
    assert stats.reconnects == 1
    # unplugged for 700 ms with backoff 0.1, 0.2, 0.4 s: three attempts fail before the replug is seen
    assert stats.connect_failures == 3
    assert dev.generation == 1  # it really re-enumerated


def test_usb_unplugged_for_good_fails_after_the_attempts() -> None:
    rig, tracker, events = _one_unit(FaultPlan(), max_reconnect_attempts=3)
    rig.devices[0].schedule_unplug(START_NS + 1_500_000_000)
    tracker.start()
    try:
        _, failure = collect_until_failure(tracker)
        with pytest.raises(TrackerError, match="no trakSTAR unit with serial TS1001"):
            raise failure
    finally:
        tracker.stop()


def test_silent_unit_is_reported_and_fails_when_it_stays_silent() -> None:
    plan = FaultPlan(events=[FaultEvent(300, FaultKind.SILENCE, duration_reports=0)])
    rig, tracker, events = _one_unit(plan, max_reconnect_attempts=2)
    tracker.start()
    try:
        _, failure = collect_until_failure(tracker)
        with pytest.raises(TrackerError) as info:
            raise failure
    finally:
        tracker.stop()
    silent = [e for e in events if e.kind == "silent"]
    assert silent and isinstance(silent[0].error, SilentLineError)
    assert "sent nothing for" in silent[0].message and "does not answer" in silent[0].message
    assert isinstance(info.value.__cause__, TrakstarTimeoutError)
    assert "no complete answer to EXAMINE STOP" not in str(info.value)


def test_garbage_stream_is_a_typed_error_not_records() -> None:
    plan = FaultPlan(events=[FaultEvent(300, FaultKind.GARBAGE, duration_reports=0)], seed=7)
    rig, tracker, events = _one_unit(plan, max_reconnect_attempts=2)
    tracker.start()
    try:
        got, failure = collect_until_failure(tracker)
        with pytest.raises(TrackerError) as info:
            raise failure
    finally:
        tracker.stop()
    garbage = [e for e in events if e.kind == "garbage"]
    assert garbage and isinstance(garbage[0].error, (GarbageError, TrakstarProtocolError))
    assert isinstance(info.value.__cause__, TrakstarProtocolError)
    # nothing invalid left as a sample: every delivered record has a unit quaternion
    for r in got[0]:
        w, x, y, z = r.quaternion_wxyz
        assert abs(w * w + x * x + y * y + z * z - 1) < 1e-6


def test_phase_errors_are_counted_and_flag_the_next_record() -> None:
    plan = FaultPlan(events=[FaultEvent(k, FaultKind.PHASE_ERROR) for k in (100, 250, 400)])
    rig, tracker, events = _one_unit(plan)
    with tracker:
        records = collect(tracker, {0: 3 * 600})[0]
    assert tracker.unit_stats()[0].phase_errors == 3
    assert sum(1 for r in records if r.flags & SensorFlags.RECORDS_LOST_BEFORE) >= 3


def test_polling_mode_point_per_sensor() -> None:
    rig, tracker, events = _one_unit(FaultPlan(), UnitConfig(rate_hz=240, mode="poll"))
    with tracker:
        records = collect(tracker, {0: 3 * 50})[0][: 3 * 50]
    assert [(r.counter, r.port) for r in records] == [(k, p) for k in range(50) for p in range(3)]
    assert all(r.flags == SensorFlags.NONE and r.position_mm is not None for r in records)


def test_one_failed_unit_is_reported_once_and_the_other_keeps_streaming() -> None:
    plan = FaultPlan(events=[FaultEvent(100, FaultKind.ERROR_CODE, code=2)])
    rig = usb_rig(2, 3, faults=[plan, None])
    tracker = Tracker([rig.spec(0, UnitConfig(rate_hz=240)), rig.spec(1, UnitConfig(rate_hz=240))], SIX_SENSORS,
                      options=options())
    tracker.start()
    try:
        seen_failure = None
        unit1 = 0
        while unit1 < 3 * 2000:
            try:
                batch = tracker.get_batch(timeout_s=1.0)
            except TrackerError as exc:
                assert seen_failure is None, "a failure is raised once"
                seen_failure = exc
                continue
            unit1 += sum(1 for r in batch if r.unit == 1)
    finally:
        tracker.stop()
    assert seen_failure is not None and seen_failure.unit == 0
    assert "trakSTAR fatal error 2: non-volatile storage write failure; the unit stopped measuring" in str(seen_failure)
    assert [s.state for s in tracker.unit_stats()] == ["failed", "stopped"]
    assert len(tracker.failures()) == 1


def test_raw_tap_is_enough_to_replay_the_stream_exactly() -> None:
    from drivers.trakstar.decoder import RecordDecoder

    raw: list[tuple[str, int, bytes]] = []
    rig = usb_rig(1, 3)
    tracker = Tracker([rig.spec(0, UnitConfig(rate_hz=240))], {"S1": (0, 0), "S2": (0, 1), "S3": (0, 2)},
                      options=options(), on_raw=lambda u, d, ns, data: raw.append((d, ns, data)))
    with tracker:
        live = collect(tracker, {0: 3 * 500})[0]
    # the stream starts after the last STREAM command; replay every read after it through a fresh decoder
    start = max(i for i, (d, _, data) in enumerate(raw) if d == "out" and data == b"@")
    decoder = RecordDecoder(UnitConfig().fmt, unit=0, group_mode=True, ports=(0, 1, 2), range_in=36)
    replayed = []
    for d, ns, data in raw[start + 1:]:
        if d == "in":
            replayed += decoder.feed(data, ns)
    n = min(len(live), len(replayed))
    assert n >= 3 * 500
    assert replayed[:n] == live[:n]


def test_usb_unit_spec_on_the_real_clock() -> None:
    import time

    from drivers.trakstar.emulator import EmulatedSystem
    from drivers.trakstar.emulator.usb_backend import EmulatedUsbBackend, EmulatedUsbDevice, RealClock
    from drivers.trakstar.tracker import usb_unit_spec

    system = EmulatedSystem(1, 2, origin_ns=time.monotonic_ns())
    backend = EmulatedUsbBackend([EmulatedUsbDevice(system.units[0], "RT1", clock=RealClock())])
    tracker = Tracker([usb_unit_spec(serial_number="RT1", config=UnitConfig(rate_hz=240), backend=backend)],
                      {"S1": (0, 0), "S6": (0, 1)})
    with tracker:
        records = collect(tracker, {0: 2 * 360})[0][: 2 * 360]
    assert [(r.counter, r.port) for r in records] == [(k, p) for k in range(360) for p in range(2)]
    assert {tracker.sensor_name(r) for r in records} == {"S1", "S6"}


def test_polling_mode_reads_health_and_flags_a_saturated_sensor() -> None:
    rig, tracker, events = _one_unit(FaultPlan(), UnitConfig(rate_hz=240, mode="poll"), poll_health_every=20)
    rig.system.units[0].set_saturated(1)
    with tracker:
        records = collect(tracker, {0: 3 * 60})[0]
    flagged = [r for r in records if r.flags & SensorFlags.SATURATED]
    assert flagged and {r.port for r in flagged} == {1}
    assert any("warning 32 (port(s) [1], by their status words): sensor saturated" in e.message for e in events)


def test_unit_reader_for_a_callers_own_thread() -> None:
    from drivers.trakstar.tracker import UnitReader

    rig = usb_rig(1, 3)
    reader = UnitReader(rig.spec(0, UnitConfig(rate_hz=240)), options=options())
    opened = reader.open()
    assert any(data == b"@" for _, data in opened.sent) and reader.identity.model == "TRAKSTAR"
    records = []
    while len(records) < 3 * 200:
        got = reader.read(0.1)
        if got is not None:
            assert got.reads and got.host_ns == got.reads[-1][0]
            records += got.records
    rig.devices[0].unplug()
    with pytest.raises(TransportDisconnected):
        while True:
            reader.read(0.1)
    rig.devices[0].replug()
    reader.open()
    after = []
    while not after:
        got = reader.read(0.1)
        after = got.records if got else []
    assert all(r.flags & SensorFlags.AFTER_RECONNECT for r in after[:3])
    assert after[0].counter > records[-1].counter
    reader.close()


def test_stop_interrupts_a_long_backoff_wait() -> None:
    import threading
    import time

    from drivers.trakstar.emulator import EmulatedSystem
    from drivers.trakstar.emulator.usb_backend import EmulatedUsbBackend, EmulatedUsbDevice, RealClock
    from drivers.trakstar.tracker import TrackerOptions, usb_unit_spec

    system = EmulatedSystem(1, 1, origin_ns=time.monotonic_ns())
    device = EmulatedUsbDevice(system.units[0], "RT1", clock=RealClock())
    backend = EmulatedUsbBackend([device])
    waiting = threading.Event()

    def on_event(e) -> None:  # noqa: ANN001
        if e.kind == "disconnected":
            waiting.set()

    tracker = Tracker([usb_unit_spec(serial_number="RT1", config=UnitConfig(rate_hz=240), backend=backend)],
                      {"S1": (0, 0)}, options=TrackerOptions(backoff_initial_s=3600.0), on_event=on_event)
    tracker.start()
    try:
        collect(tracker, {0: 10})
        device.unplug()
        assert waiting.wait(30.0)
    finally:
        tracker.stop()  # raises if the reader did not stop: it must not sit out the hour of backoff
    assert tracker.unit_stats()[0].state == "stopped"


def test_the_periodic_health_check_reads_only_the_error_code_while_healthy() -> None:
    """Its cost is one answer, not the full health read (bench/health_probe.py measures the gap); a
    condition makes it read everything, so a saturated sensor is still found."""
    from drivers.trakstar import commands as C

    rig, tracker, events = _one_unit(FaultPlan(events=[FaultEvent(1500, FaultKind.SATURATE, port=2)]),
                                     health_check_interval_s=0.5)
    emu = rig.system.units[0]
    sent: list[bytes] = []
    receive = emu.receive
    emu.receive = lambda data, now_ns=None: (sent.append(bytes(data)), receive(data, now_ns))[1]  # type: ignore[method-assign]
    with tracker:
        records = collect(tracker, {0: 3 * 720 * 4})[0]
    # each check: STOP, EXAMINE 0x10, STREAM while healthy
    stops = [i for i, b in enumerate(sent) if b == C.stop_stream()]
    quick = [i for i in stops if i + 2 < len(sent) and sent[i + 1] == C.examine(C.Param.EXPANDED_ERROR_CODE)
             and sent[i + 2] == C.stream()]
    assert len(quick) >= 2
    assert {r.port for r in records if r.flags & SensorFlags.SATURATED} == {2}
    probe_gaps = [e for e in events if e.kind == "gap" and "health probe" in e.message]
    assert any("no error" in e.message for e in probe_gaps) and any("no error" not in e.message for e in probe_gaps)


def test_the_service_turns_the_periodic_health_check_on(tmp_path) -> None:
    from bighand_capture.service.config import load_config
    from bighand_capture.devices.hardware import HardwareTrackerSource
    from tests.e2e.conftest import demo_config_text

    text = demo_config_text(tmp_path).replace('mode = "mock"', 'mode = "real"')
    p = tmp_path / "c.toml"
    p.write_text(text.replace("[tracker]\n", "[tracker]\nhealth_check_interval_s = 2.5\n"))
    src = HardwareTrackerSource(load_config(p), RecordFormat.POSITION_ANGLES)
    assert src.tracker_options().health_check_interval_s == 2.5
    p.write_text(text.replace("[tracker]\n", "[tracker]\nhealth_check_interval_s = 0\n"))
    assert HardwareTrackerSource(load_config(p), RecordFormat.POSITION_ANGLES).tracker_options().health_check_interval_s is None
    p.write_text(text)  # the default: saturation is looked for every minute
    assert HardwareTrackerSource(load_config(p), RecordFormat.POSITION_ANGLES).tracker_options().health_check_interval_s == 60.0
