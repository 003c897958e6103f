"""Unit control over the real USB transport against one emulated unit (virtual clock)."""

from __future__ import annotations

import pytest

from drivers.trakstar.commands import Hemisphere, Param
from drivers.trakstar.errors import TrakstarFatalError, TrakstarProtocolError, TrakstarTimeoutError
from drivers.trakstar.types import RecordFormat, SensorFlags
from drivers.trakstar.unit import ConfigurationError, TrakstarUnit, UnitConfig
from drivers.trakstar.usb_transport import UsbTransport

from .rig import usb_rig


def _unit(ports: int = 3) -> tuple[TrakstarUnit, object]:
    rig = usb_rig(1, ports)
    clock = rig.clocks[0]
    t = UsbTransport.open(backend=rig.backend, clock_ns=clock)
    return TrakstarUnit(t, clock_ns=clock, wait_s=clock.sleep_s), rig


def test_open_reads_identity_and_detects_attached_ports() -> None:
    unit, rig = _unit(3)
    emu = rig.system.units[0]
    emu.unplug_sensor(2)
    try:
        ident = unit.open()
        assert ident.model == "TRAKSTAR"
        assert ident.unit_serial == 1001 and ident.transmitter_serial == 5001
        assert ident.sensor_serials == {0: emu.sensor_serials[0], 1: emu.sensor_serials[1]}
        assert unit.attached_ports() == (0, 1)
        health = unit.health()
        assert health.attached_ports == (0, 1) and health.transmitter_attached
        assert health.port_flags(2) & SensorFlags.NOT_ATTACHED and not health.port_flags(0)
        # the expanded error byte names a slave only for error 13 (Flock guide p.121): not an address here;
        # the sensor serial numbers say which port has no sensor
        assert health.error is not None and health.error.code == 5 and health.error_address is None
        assert health.sensor_serials == {0: emu.sensor_serials[0], 1: emu.sensor_serials[1], 2: 0, 3: 0}
        assert health.to_json()["problems"] == [
            "warning 5 (port(s) [2, 3], by their sensor serial numbers): sensor calibration data corrupt or sensor not "
            "connected"]
    finally:
        unit.close()


def test_status_word_is_decoded() -> None:
    unit, rig = _unit()
    try:
        unit.open()
        unit.configure(UnitConfig(rate_hz=240, fmt=RecordFormat.POSITION_MATRIX))
        s = unit.status()
        assert s.master and s.running and s.initialized and not s.error and not s.sleeping
        assert s.record_format is RecordFormat.POSITION_MATRIX and not s.streaming
        unit.send(b"G")  # SLEEP
        h = unit.health()
        assert h.status.sleeping and "unit is asleep (SLEEP); send RUN" in h.problems()
        js = h.to_json()
        assert js["status"]["sleeping"] is True and js["status_word"].startswith("0x")
    finally:
        unit.close()


def test_configure_sets_and_verifies_rate_range_hemisphere_format() -> None:
    unit, rig = _unit()
    emu = rig.system.units[0]
    try:
        unit.open()
        unit.configure(UnitConfig(rate_hz=240, range_in=72, hemisphere=Hemisphere.UPPER,
                                  fmt=RecordFormat.POSITION_ANGLES))
        assert unit.rate_hz() == 240.0 and emu.rate_hz == 240.0
        assert unit.range_in() == 72
        assert unit.examine(Param.HEMISPHERE, 1) == int(Hemisphere.UPPER).to_bytes(2, "little")
        assert emu.group_mode and unit.active_ports == (0, 1, 2)
        unit.start_streaming()
        records = []
        while len(records) < 30:
            records += unit.read_stream(0.1)
        unit.stop_streaming()
        assert all(r.angles_deg is not None and r.position_mm is not None for r in records)
        assert [r.port for r in records[:6]] == [0, 1, 2, 0, 1, 2]
    finally:
        unit.close()


def test_a_port_without_sensor_is_refused() -> None:
    unit, rig = _unit(3)
    rig.system.units[0].unplug_sensor(1)
    try:
        unit.open()
        with pytest.raises(ConfigurationError, match=r"no sensor on port\(s\) \[1\]; attached: \[0, 2\]"):
            unit.configure(UnitConfig(ports=(0, 1)))
        with pytest.raises(ConfigurationError, match=r"group mode streams every attached sensor, but port\(s\) \[0\]"):
            unit.configure(UnitConfig(ports=(2,)))
        unit.configure(UnitConfig(ports=(0, 2), mode="poll"))  # polling addresses each port itself
        assert [r.port for r in unit.poll()] == [0, 2]
    finally:
        unit.close()


def test_fatal_error_at_open_is_typed_and_reset_clears_it() -> None:
    unit, rig = _unit()
    emu = rig.system.units[0]
    emu.inject_error(16)
    try:
        with pytest.raises(TrakstarFatalError, match="trakSTAR fatal error 16: invalid CPU speed") as info:
            unit.open()
        assert info.value.fatal and info.value.code == 16
        unit.reset(settle_s=0.5)
        unit.open()
        assert unit.check_error() is None
    finally:
        unit.close()


def test_garbage_answer_is_a_protocol_error_naming_the_bytes() -> None:
    unit, rig = _unit()
    emu = rig.system.units[0]
    try:
        unit.open()
        emu.set_garbage(True)
        with pytest.raises(TrakstarProtocolError, match="garbage answer to EXAMINE MODEL_ID: model id is not ASCII"):
            unit.model_id()
    finally:
        unit.close()


def test_silent_unit_times_out_with_what_it_waited_for() -> None:
    unit, rig = _unit()
    rig.system.units[0].go_silent()
    try:
        with pytest.raises(TrakstarTimeoutError, match=r"no complete answer to EXAMINE MODEL_ID within 1.000 s "
                                                       r"\(got 0 of 10 bytes\)"):
            unit.open()
    finally:
        unit.close()


def test_extra_bytes_in_an_answer_are_a_protocol_error() -> None:
    unit, rig = _unit()
    try:
        unit.open()
        unit.configure(UnitConfig(rate_hz=240))
        with pytest.raises(ConfigurationError, match="stop the stream before EXAMINE"):
            unit.start_streaming()
            unit.examine(Param.ERROR_CODE)
        unit.stop_streaming()
        unit.send(b"@")  # someone else starts a stream behind the driver's back
        rig.clocks[0].advance(50_000_000)
        with pytest.raises(TrakstarProtocolError, match="still streaming, or garbage on the line"):
            unit.examine(Param.ERROR_CODE)
    finally:
        unit.close()


def test_open_recovers_a_unit_left_streaming_by_an_earlier_run() -> None:
    rig = usb_rig(1, 3)
    clock, emu = rig.clocks[0], rig.system.units[0]
    emu.receive(b"\x50\x23\x01@", clock())  # group mode on, STREAM: as a crashed capture left it
    clock.advance(2_000_000_000)  # two seconds of records queued in the unit
    t = UsbTransport.open(backend=rig.backend, clock_ns=clock)
    unit = TrakstarUnit(t, clock_ns=clock, wait_s=clock.sleep_s)
    try:
        assert t.flushed_at_open > 0
        assert unit.open().model == "TRAKSTAR"
        assert not emu.streaming
    finally:
        unit.close()
