"""The virtual trakSTAR on a virtual clock: answers, streaming rate, group mode, sync, every fault."""

from __future__ import annotations

import errno

import pytest

from drivers.trakstar import commands as C
from drivers.trakstar.commands import Param
from drivers.trakstar.decoder import RecordDecoder, encode_record, record_size
from drivers.trakstar.emulator import (
    CycleClock,
    EmulatedSystem,
    EmulatedUnit,
    EmulatedUnitGone,
    FaultEvent,
    FaultKind,
    FaultPlan,
)
from drivers.trakstar.motion import CsvMotion, Pose, StaticMotion, SyntheticMotion
from drivers.trakstar.types import RecordFormat, SensorFlags

MS = 1_000_000
S = 1_000_000_000
F = RecordFormat.POSITION_ANGLES


def examine(unit: EmulatedUnit, param: Param, port: int | None = None, t: int = 0) -> bytes:
    unit.receive(C.examine(param, port), t)
    out = unit.read(1000, t)
    assert len(out) == C.response_size(param), (param, out)
    return out


def start_group_stream(unit: EmulatedUnit, fmt: RecordFormat = F, t: int = 0, rate: float = 240) -> None:
    unit.receive(C.set_rate_hz(rate) + C.select_format(fmt) + C.set_group_mode(True) + C.stream(), t)


def test_every_parameter_answers_with_its_size() -> None:
    unit = EmulatedUnit(4)
    for p in Param:
        examine(unit, p)
        if p not in (Param.GROUP_MODE, Param.FBB_AUTO_CONFIG, Param.FBB_STATUS):
            for port in range(4):
                examine(unit, p, port)


def test_identity_answers() -> None:
    unit = EmulatedUnit(3, serial_number=4242, sensor_serials=(11, 12, 13), transmitter_serial=77)
    assert C.parse_model_id(examine(unit, Param.MODEL_ID)) == "TRAKSTAR"
    assert C.parse_serial_number(examine(unit, Param.BIRD_SERIAL_NUMBER)) == 4242
    assert C.parse_serial_number(examine(unit, Param.SENSOR_SERIAL_NUMBER, 2)) == 13
    assert C.parse_serial_number(examine(unit, Param.TRANSMITTER_SERIAL_NUMBER)) == 77
    assert C.parse_rate_hz(examine(unit, Param.MEASUREMENT_RATE)) == 80.0
    assert C.parse_error_code(examine(unit, Param.ERROR_CODE)) == 0
    status = C.parse_status_word(examine(unit, Param.STATUS))
    assert status.running and not status.streaming and not status.error
    fbb = C.parse_fbb_status(examine(unit, Param.FBB_STATUS))
    assert [e.sensor_attached for e in fbb[:4]] == [True, True, True, False]


def test_change_then_examine_round_trips() -> None:
    unit = EmulatedUnit(2)
    unit.receive(C.set_rate_hz(240) + C.set_range_in(72, port=1) + C.set_group_mode(True)
                 + C.set_hemisphere_value(C.Hemisphere.LOWER, port=0) + C.change(Param.FILTER, b"\x02\x00")
                 + C.set_hemisphere(C.Hemisphere.UPPER, port=1), 0)
    assert C.parse_rate_hz(examine(unit, Param.MEASUREMENT_RATE)) == 240.0
    assert C.parse_range_in(examine(unit, Param.POSITION_SCALING, 1)) == 72
    assert C.parse_range_in(examine(unit, Param.POSITION_SCALING, 0)) == 36
    assert C.parse_group_mode(examine(unit, Param.GROUP_MODE)) is True
    assert C.parse_hemisphere(examine(unit, Param.HEMISPHERE, 0)) is C.Hemisphere.LOWER
    # Flock guide p.123 note 3: a value set by 'L' (not CHANGE VALUE) cannot be EXAMINEd
    assert C.parse_hemisphere(examine(unit, Param.HEMISPHERE, 1)) is C.Hemisphere.FORWARD
    assert examine(unit, Param.FILTER) == b"\x02\x00"


def test_commands_split_across_writes() -> None:
    unit = EmulatedUnit(2)
    msg = C.examine(Param.SENSOR_SERIAL_NUMBER, 1) + C.set_rate_hz(100)
    for b in msg:
        unit.receive(bytes([b]), 0)
    assert C.parse_serial_number(unit.read(10, 0)) == unit.sensor_serials[1]
    assert unit.rate_hz == 100.0


def test_point_answers_one_record_per_port() -> None:
    unit = EmulatedUnit(3, motion=StaticMotion([Pose((1, 2, 3), (10, 20, 30))] * 3))
    unit.receive(C.point(2), 0)
    (rec,) = RecordDecoder(F, ports=(2,)).feed(unit.read(100, 0), 0)
    assert rec.position_mm == pytest.approx((1, 2, 3), abs=0.06)
    unit.receive(C.set_group_mode(True) + C.point(), 0)
    recs = RecordDecoder(F, group_mode=True, ports=(0, 1, 2)).feed(unit.read(100, 0), 0)
    assert [r.port for r in recs] == [0, 1, 2]


@pytest.mark.parametrize("fmt", list(RecordFormat))
def test_stream_rate_three_reports_per_cycle(fmt: RecordFormat) -> None:
    unit = EmulatedUnit(3)
    start_group_stream(unit, fmt, t=0, rate=240)
    dec = RecordDecoder(fmt, group_mode=True, ports=(0, 1, 2))
    recs = []
    for t in range(0, S, 10 * MS):  # poll every 10 ms for one virtual second
        recs += dec.feed(unit.read(1 << 16, t + 10 * MS - 1), t)
    # reports at 0, 1/720 s, ... < 1 s: exactly 720 per sensor
    assert len(recs) == 3 * 720 and dec.phase_errors == 0
    assert [r.counter for r in recs[::3]] == list(range(720))


def test_report_times_on_the_grid() -> None:
    cc = CycleClock(origin_ns=5)
    w = 240 * 256
    assert [cc.report_time_ns(k, w) for k in range(4)] == [5, 5 + 1388888, 5 + 2777777, 5 + 4166666]
    assert cc.first_report_at_or_after(5, w) == 0
    assert cc.first_report_at_or_after(6, w) == 1
    assert cc.first_report_at_or_after(5 + 2777777, w) == 2


def test_stream_stops_on_0x3f_and_on_point() -> None:
    unit = EmulatedUnit(1)
    unit.receive(C.set_rate_hz(240) + C.stream(), 0)
    assert len(unit.read(1 << 16, 10 * MS)) == 8 * 12  # reports at 0 .. 9.72 ms
    unit.receive(C.stop_stream(), 10 * MS)
    assert unit.read(1 << 16, 100 * MS) == b""
    unit.receive(C.stream(), 100 * MS)
    assert len(unit.read(1 << 16, 101 * MS)) == 12
    unit.receive(C.point(), 102 * MS)
    assert len(unit.read(1 << 16, 200 * MS)) == 12 + 12  # the report at 101.39 ms, then the POINT answer


def test_answers_come_after_reports_due_before_them() -> None:
    unit = EmulatedUnit(1, rate_hz=240)
    unit.receive(C.stream(), 0)
    unit.receive(C.stop_stream() + C.examine(Param.ERROR_CODE), 3 * MS)
    out = unit.read(1 << 16, 3 * MS)
    assert len(out) == 3 * 12 + 1 and out[-1] == 0


def test_two_units_on_the_sync_cable_share_report_times() -> None:
    system = EmulatedSystem(2, 3, rate_hz=240, motion=SyntheticMotion(6))
    for u in system.units:
        start_group_stream(u, t=123)
    assert system[0].next_report_ns() == system[1].next_report_ns()
    decs = [RecordDecoder(F, unit=i, group_mode=True, ports=(0, 1, 2)) for i in range(2)]
    n = [len(decs[i].feed(system[i].read(1 << 16, 50 * MS), 0)) for i in range(2)]
    assert n[0] == n[1] == 3 * 36
    assert system[0].next_report_ns() == system[1].next_report_ns()


def test_csv_motion_drives_the_records(head_csv) -> None:
    motion = CsvMotion(head_csv)
    system = EmulatedSystem(2, 3, rate_hz=240, motion=motion)
    start_group_stream(system[1], RecordFormat.POSITION_ANGLES)
    recs = RecordDecoder(F, group_mode=True, ports=(0, 1, 2)).feed(system[1].read(1 << 16, 0), 0)
    row0 = motion.pose(3, 0)  # unit 1 port 0 shows recording sensor 4 (index 3)
    assert recs[0].position_mm == pytest.approx(row0.position_mm, abs=0.06)
    assert recs[0].angles_deg == pytest.approx(row0.angles_deg, abs=0.011)


def test_csv_motion_repeats_rows_at_720_per_s(head_csv) -> None:
    motion = CsvMotion(head_csv)
    assert [motion.row_index(k * S // 720) for k in range(7)] == [0, 0, 0, 1, 1, 1, 2]
    assert motion.row_index(motion.n_rows * S // 240 + 1) == 0  # loops


def test_csv_motion_rejects_a_bad_file(tmp_path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n")
    with pytest.raises(ValueError, match="expected 49 columns"):
        CsvMotion(bad)


def test_rate_change_while_streaming() -> None:
    unit = EmulatedUnit(1)
    unit.receive(C.set_rate_hz(240) + C.stream(), 0)
    unit.read(1 << 16, 10 * MS)
    unit.receive(C.set_rate_hz(20), 10 * MS)
    out = unit.read(1 << 16, 10 * MS + S)
    assert len(out) // 12 == 60  # 3 x 20 reports per second after the change


def test_unknown_command_and_bad_address_raise_errors() -> None:
    unit = EmulatedUnit(2)
    unit.receive(b"\x01", 0)
    assert C.parse_expanded_error_code(examine(unit, Param.EXPANDED_ERROR_CODE)) == (6, None)
    assert C.parse_error_code(examine(unit, Param.ERROR_CODE)) == 0  # a warning clears when read
    unit.receive(C.point(3), 0)  # the unit has ports 0 and 1
    assert C.parse_expanded_error_code(examine(unit, Param.EXPANDED_ERROR_CODE)) == (13, 4)


# ---------------------------------------------------------------------------------------------- faults


def test_fault_phase_errors_are_resynced() -> None:
    plan = FaultPlan(events=[FaultEvent(3, FaultKind.PHASE_ERROR), FaultEvent(7, FaultKind.PHASE_ERROR)], seed=3)
    unit = EmulatedUnit(3, faults=plan)
    start_group_stream(unit)
    dec = RecordDecoder(F, group_mode=True, ports=(0, 1, 2))
    recs = dec.feed(unit.read(1 << 16, 20 * MS), 0)
    assert unit.phase_errors_injected == 2 and dec.phase_errors == 2
    assert len(recs) == 3 * 15 - 2  # exactly the two corrupted records are missing
    flagged = [r for r in recs if SensorFlags.RECORDS_LOST_BEFORE in r.flags]
    assert len(flagged) == 2
    assert sorted({r.counter for r in recs}) == list(range(15))


def test_fault_random_phase_errors_and_drops_are_seeded() -> None:
    def run() -> list:
        unit = EmulatedUnit(2, faults=FaultPlan(phase_error_rate=0.05, drop_rate=0.05, seed=11))
        start_group_stream(unit)
        return RecordDecoder(F, group_mode=True, ports=(0, 1)).feed(unit.read(1 << 20, S), 0)

    a, b = run(), run()
    assert a == b and 0 < len(a) < 2 * 720


def test_fault_dropped_report_is_invisible_on_the_wire() -> None:
    unit = EmulatedUnit(3, faults=FaultPlan(events=[FaultEvent(4, FaultKind.DROP_REPORT, duration_reports=2)]))
    start_group_stream(unit)
    dec = RecordDecoder(F, group_mode=True, ports=(0, 1, 2))
    recs = dec.feed(unit.read(1 << 16, 20 * MS), 0)
    assert unit.reports_dropped == 2 and len(recs) == 3 * 13 and dec.phase_errors == 0


def test_fault_fatal_error_stops_measuring_until_reset() -> None:
    unit = EmulatedUnit(1)
    unit.receive(C.set_rate_hz(240) + C.stream(), 0)
    unit.read(1 << 16, 5 * MS)
    unit.inject_error(16)
    assert unit.read(1 << 16, 50 * MS) == b""
    unit.receive(C.stop_stream(), 50 * MS)
    assert C.parse_error_code(examine(unit, Param.ERROR_CODE, t=50 * MS)) == 16
    assert C.parse_error_code(examine(unit, Param.ERROR_CODE, t=50 * MS)) == 16  # fatal: stays
    assert C.parse_status_word(examine(unit, Param.STATUS, t=50 * MS)).error
    unit.receive(C.point(), 50 * MS)
    assert unit.read(100, 50 * MS) == b""
    unit.receive(C.reset(), 60 * MS)
    assert C.parse_error_code(examine(unit, Param.ERROR_CODE, t=60 * MS)) == 0
    assert C.parse_rate_hz(examine(unit, Param.MEASUREMENT_RATE, t=60 * MS)) == 80.0  # power-on default


def test_fault_scheduled_warning_code() -> None:
    unit = EmulatedUnit(1, faults=FaultPlan(events=[FaultEvent(2, FaultKind.ERROR_CODE, code=35)]))
    unit.receive(C.set_rate_hz(240) + C.stream(), 0)
    assert len(unit.read(1 << 16, 10 * MS)) == 8 * 12  # a warning does not stop the stream
    unit.receive(C.stop_stream(), 10 * MS)
    assert C.parse_error_code(examine(unit, Param.ERROR_CODE, t=10 * MS)) == 35
    assert C.parse_error_code(examine(unit, Param.ERROR_CODE, t=10 * MS)) == 0


def test_fault_sensor_unplugged() -> None:
    unit = EmulatedUnit(3)
    start_group_stream(unit)
    unit.read(1 << 16, 2 * MS)
    unit.unplug_sensor(1)
    recs = RecordDecoder(F, group_mode=True, ports=(0, 1, 2)).feed(unit.read(1 << 16, 10 * MS), 0)
    assert all(r.position_mm == (0.0, 0.0, 0.0) for r in recs if r.port == 1)
    assert all(r.position_mm != (0.0, 0.0, 0.0) for r in recs if r.port != 1)
    assert [SensorFlags.ZERO_POSE in r.flags for r in recs] == [r.port == 1 for r in recs]
    assert C.parse_serial_number(examine(unit, Param.SENSOR_SERIAL_NUMBER, 1, t=10 * MS)) == 0
    unit.receive(C.stop_stream(), 10 * MS)
    assert C.parse_expanded_error_code(examine(unit, Param.EXPANDED_ERROR_CODE, t=10 * MS)) == (5, None)
    # the condition re-raises the warning as long as it lasts
    assert C.parse_status_word(examine(unit, Param.STATUS, 1, t=10 * MS)).error
    assert C.parse_error_code(examine(unit, Param.ERROR_CODE, t=10 * MS)) == 5
    fbb = C.parse_fbb_status(examine(unit, Param.FBB_STATUS, t=10 * MS))
    assert [e.sensor_attached for e in fbb[:3]] == [True, False, True]
    unit.replug_sensor(1)
    assert C.parse_error_code(examine(unit, Param.ERROR_CODE, t=11 * MS)) == 0
    assert not C.parse_status_word(examine(unit, Param.STATUS, 1, t=11 * MS)).error


def test_fault_sensor_saturated_and_transmitter_missing() -> None:
    unit = EmulatedUnit(2)
    unit.set_saturated(0)
    assert C.parse_expanded_error_code(examine(unit, Param.EXPANDED_ERROR_CODE)) == (32, None)
    unit.set_saturated(0, False)
    unit.set_transmitter_attached(False)
    unit.receive(C.set_group_mode(True) + C.point(), 0)
    recs = RecordDecoder(F, group_mode=True, ports=(0, 1)).feed(unit.read(100, 0), 0)
    assert [r.position_mm for r in recs] == [(0.0, 0.0, 0.0)] * 2
    assert C.parse_error_code(examine(unit, Param.ERROR_CODE)) == 4
    assert not C.parse_fbb_status(examine(unit, Param.FBB_STATUS))[0].transmitter_attached
    assert C.parse_serial_number(examine(unit, Param.TRANSMITTER_SERIAL_NUMBER)) == 0


def test_fault_unit_unplugged_raises_enodev_until_replug() -> None:
    unit = EmulatedUnit(1, faults=FaultPlan(events=[FaultEvent(5, FaultKind.UNPLUG_UNIT)]))
    unit.receive(C.set_rate_hz(240) + C.stream(), 0)
    with pytest.raises(EmulatedUnitGone) as exc:
        unit.read(1 << 16, 10 * MS)
    assert exc.value.errno == errno.ENODEV
    with pytest.raises(OSError):
        unit.receive(C.point(), 10 * MS)
    unit.replug(20 * MS)
    assert C.parse_status_word(examine(unit, Param.STATUS, t=20 * MS)).streaming is False


def test_fault_silence_and_garbage() -> None:
    unit = EmulatedUnit(1)
    unit.go_silent()
    unit.receive(C.examine(Param.MODEL_ID), 0)
    assert unit.read(100, S) == b""
    unit.go_silent(False)
    unit.set_garbage()
    unit.receive(C.examine(Param.MODEL_ID), S)
    out = unit.read(100, S)
    assert len(out) == 10
    with pytest.raises(ValueError):
        C.parse_model_id(out)
    unit.receive(C.set_rate_hz(240) + C.stream(), S)
    dec = RecordDecoder(F)
    recs = dec.feed(unit.read(1 << 16, S + 100 * MS), 0)
    assert dec.bytes_discarded > 0 and len(recs) < 10


def test_scheduled_silence_ends() -> None:
    unit = EmulatedUnit(1, faults=FaultPlan(events=[FaultEvent(2, FaultKind.SILENCE, duration_reports=5)]))
    unit.receive(C.set_rate_hz(240) + C.stream(), 0)
    assert len(unit.read(1 << 16, 10 * MS)) == (8 - 5) * 12


def test_buffer_overflow_is_counted() -> None:
    unit = EmulatedUnit(1, max_buffer_bytes=120)
    unit.receive(C.set_rate_hz(240) + C.stream(), 0)
    out = unit.read(1 << 16, S - 1)
    assert len(out) == 120 and unit.overflow_bytes == 720 * 12 - 120


def test_emulator_records_are_the_codec_in_reverse() -> None:
    pose = Pose((100.0, -20.0, 35.5), (12.0, -33.0, 150.0))
    unit = EmulatedUnit(1, motion=StaticMotion([pose]))
    unit.receive(C.select_format(RecordFormat.POSITION_MATRIX) + C.point(), 0)
    assert unit.read(100, 0) == encode_record(RecordFormat.POSITION_MATRIX, position_mm=pose.position_mm,
                                              angles_deg=pose.angles_deg)
    assert record_size(RecordFormat.POSITION_MATRIX) == 24


def test_constructor_errors() -> None:
    with pytest.raises(ValueError, match="1..4 sensor ports"):
        EmulatedUnit(5)
    with pytest.raises(ValueError, match="motion sensor 7"):
        EmulatedUnit(1, motion=SyntheticMotion(2), motion_sensors=[7])
