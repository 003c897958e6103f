"""Each fact the public record corrects (docs/HARDWARE.md), checked through the real unit control and the
real USB transport against an emulator that behaves as the record says."""

from __future__ import annotations

from drivers.trakstar import commands as C
from drivers.trakstar.commands import FbbDeviceStatus, Hemisphere, Param
from drivers.trakstar.emulator import DeviceBehaviour, EmulatedUnit
from drivers.trakstar.emulator.usb_backend import EmulatedUsbBackend, EmulatedUsbDevice, VirtualClock
from drivers.trakstar.errors import error_info
from drivers.trakstar.types import RecordFormat, SensorFlags
from drivers.trakstar.unit import TrakstarUnit, UnitConfig
from drivers.trakstar.usb_transport import UsbTransport

from .rig import usb_rig


def _logged_unit(**rig_kw: object) -> tuple[TrakstarUnit, object, list[tuple[int, bytes]]]:
    rig = usb_rig(1, 3, **rig_kw)
    clock = rig.clocks[0]
    emu = rig.system.units[0]
    log: list[tuple[int, bytes]] = []
    receive = emu.receive

    def logged(data: bytes, now_ns: int | None = None) -> None:
        log.append((clock(), bytes(data)))
        receive(data, now_ns)

    emu.receive = logged  # type: ignore[method-assign]
    t = UsbTransport.open(backend=rig.backend, clock_ns=clock)
    return TrakstarUnit(t, clock_ns=clock, wait_s=clock.sleep_s), rig, log


def test_fbb_auto_config_comes_first_with_600_ms_either_side() -> None:
    unit, _rig, log = _logged_unit()
    try:
        unit.open()
        log.clear()
        unit.configure(UnitConfig(fmt=RecordFormat.POSITION_QUATERNION))
        i = next(k for k, (_, b) in enumerate(log) if b == C.fbb_auto_config())
        assert C.fbb_auto_config() == bytes((0x50, 0x32, 0x01))  # the data byte public trakSTAR code sends
        formats = [k for k, (_, b) in enumerate(log) if b[-1:] == bytes((RecordFormat.POSITION_QUATERNION.value,))]
        assert formats and min(formats) > i  # the ports are set up after it (it resets their formats)
        assert log[i][0] - log[i - 1][0] >= 600_000_000 and log[i + 1][0] - log[i][0] >= 600_000_000
        # the emulator resets formats at auto-config: the stream is what was asked for
        unit.start_streaming()
        records = []
        while len(records) < 6:
            records += unit.read_stream(0.1)
        unit.stop_streaming()
        assert all(r.quaternion_wxyz is not None and r.angles_deg is None for r in records)
    finally:
        unit.close()


def test_hemisphere_is_set_so_that_it_can_be_examined() -> None:
    unit, _rig, log = _logged_unit()
    try:
        unit.open()
        unit.configure(UnitConfig(hemisphere=Hemisphere.UPPER))  # 'L' alone would EXAMINE as FORWARD
        assert C.set_hemisphere_value(Hemisphere.UPPER, 0) in [b for _, b in log]
    finally:
        unit.close()


def test_reconfiguring_to_another_format_polls_with_a_fresh_decoder() -> None:
    unit, _rig, _log = _logged_unit()
    try:
        unit.open()
        unit.configure(UnitConfig(fmt=RecordFormat.POSITION_ANGLES, mode="poll"))
        assert all(r.angles_deg is not None for r in unit.poll())
        unit.configure(UnitConfig(fmt=RecordFormat.POSITION_MATRIX, mode="poll"))
        assert all(r.matrix is not None for r in unit.poll())
    finally:
        unit.close()


def test_revision_major_is_the_first_byte() -> None:
    unit, rig, _log = _logged_unit()
    try:
        assert unit.identity().revision == (3, 71)  # the emulator sends 03 47
        assert C.examine(Param.REVISION) == b"O\x01"
    finally:
        unit.close()


def test_presence_comes_from_serial_numbers_and_the_ert_bit_is_no_transmitter() -> None:
    clock = VirtualClock(1_000_000_000)
    emu = EmulatedUnit(3, sensor_serials=(2011, 0, 2013), clock=clock)  # FBB status says 3 sensors
    dev = EmulatedUsbDevice(emu, "TS1", clock=clock)
    t = UsbTransport.open(backend=EmulatedUsbBackend([dev]), clock_ns=clock)
    unit = TrakstarUnit(t, clock_ns=clock, wait_s=clock.sleep_s)
    try:
        health = unit.health()
        assert health.attached_ports == (0, 2)
        assert health.port_flags(1) & SensorFlags.NOT_ATTACHED
        assert health.fbb_disagrees == ["FBB status shows sensors on ports [0, 1, 2], serial numbers on [0, 2]"]
    finally:
        unit.close()
    assert not FbbDeviceStatus(1, 0x80 | 0x10).transmitter_attached  # bit 4: "transmitter is an ERT"
    assert FbbDeviceStatus(1, 0x80 | 0x10).extended_range_transmitter
    assert FbbDeviceStatus(1, 0x81).transmitter_attached


def test_a_halted_in_endpoint_is_cleared_at_open() -> None:
    unit, rig, _log = _logged_unit(in_halted_at_open=True)
    try:
        assert unit.open().model == "TRAKSTAR"
        assert rig.devices[0].clear_halt_calls >= 1 and rig.devices[0].altsetting_calls >= 1
    finally:
        unit.close()


def test_transmitter_off_at_power_on_is_selected_and_switched_off_at_close() -> None:
    unit, rig, log = _logged_unit(behaviour=DeviceBehaviour(transmitter_on_at_power_on=False))
    unit.open()
    unit.configure(UnitConfig(mode="poll"))
    assert len(unit.poll()) == 3
    assert C.next_transmitter(0) in [b for _, b in log]
    assert any("NEXT TRANSMITTER 0 started it" in n for n in unit.notes)
    unit.close()
    assert log[-1][1] == b"\x30\xff" and not rig.system.units[0].transmitter_running


def test_cpu_error_texts_and_flag_values_follow_the_sources() -> None:
    assert "overflow" in error_info(20).text and "array bounds" in error_info(21).text
    assert "unused opcode" in error_info(22).text and "ESC opcode" in error_info(23).text
    assert all("reserved" in error_info(c).text for c in (24, 25, 26))
    assert "numeric coprocessor" in error_info(27).text
    assert all(error_info(c).fatal for c in (1, 2, 15, 16, *range(20, 28)))
    assert SensorFlags.TRANSMITTER_NOT_ATTACHED == 0x800 and SensorFlags.NON_EXISTENT == 0x20
    assert SensorFlags.ZERO_POSE.unhealthy and SensorFlags.CONVENTION_UNKNOWN.unhealthy
    assert C.RANGES_IN == (36, 72, 144)
