"""The emulator's open question of whether a stream stop keeps the unit's measurement cycle, both ways,
and the codec's judgement of which commands leave the unit measuring."""

from __future__ import annotations

import pytest

from drivers.trakstar import commands as C
from drivers.trakstar.commands import Param, leaves_measurement_running
from drivers.trakstar.emulator import DeviceBehaviour, EmulatedUnit


def _report_instants_after_restart(behaviour: DeviceBehaviour, restart_ns: int) -> tuple[int, int]:
    """(the first report instant of the first stream, of a stream started at ``restart_ns``)."""
    unit = EmulatedUnit(1, behaviour=behaviour)
    unit.receive(C.stream(), now_ns=1_000_000)
    first = unit.next_report_ns()
    unit.read(1 << 16, now_ns=50_000_000)
    unit.receive(C.stop_stream(), now_ns=50_000_000)
    unit.receive(C.examine(Param.EXPANDED_ERROR_CODE), now_ns=50_100_000)
    unit.read(1 << 16, now_ns=restart_ns)
    unit.receive(C.stream(), now_ns=restart_ns)
    again = unit.next_report_ns()
    assert first is not None and again is not None
    return first, again


@pytest.mark.parametrize("restart_ns", [81_000_000, 81_700_000])
def test_a_continuous_cycle_reports_on_the_old_grid_after_a_restart(restart_ns: int) -> None:
    first, again = _report_instants_after_restart(DeviceBehaviour(), restart_ns)
    period = EmulatedUnit(1).report_period_ns
    k = (again - first) / period
    assert again >= restart_ns and abs(k - round(k)) * period < 2  # whole periods on (integer-ns grid)


@pytest.mark.parametrize("restart_ns", [81_000_000, 81_700_000])
def test_a_restarting_cycle_reports_from_the_stream_command(restart_ns: int) -> None:
    first, again = _report_instants_after_restart(DeviceBehaviour(cycle_on_stream="restart"), restart_ns)
    period = EmulatedUnit(1).report_period_ns
    assert again == restart_ns  # the new cycle starts at the command, off the old grid by a fraction
    k = (again - first) / period
    assert abs(k - round(k)) * period > 2


def test_cycle_on_stream_names_its_choices() -> None:
    with pytest.raises(ValueError, match="cycle_on_stream"):
        DeviceBehaviour(cycle_on_stream="sometimes")


@pytest.mark.parametrize("command, leaves", [
    (C.stream(), True), (C.stop_stream(), True), (C.point(), True), (C.point(2), True),
    (C.examine(Param.EXPANDED_ERROR_CODE), True), (C.examine(Param.SENSOR_SERIAL_NUMBER, 1), True),
    (b"P\x07\x00\x3c", False),  # CHANGE VALUE (rate)
    (bytes((C.Command.POSITION_ANGLES,)), False), (bytes((C.Command.RESET,)), False),
    (bytes((C.Command.SLEEP,)), False), (b"0\x00", False), (b"", False), (b"\xf1", False),
])
def test_which_commands_leave_the_unit_measuring(command: bytes, leaves: bool) -> None:
    assert leaves_measurement_running(command) is leaves
