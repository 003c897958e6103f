"""Command encoders and EXAMINE/CHANGE codecs: exact bytes, sizes, round trips, clear errors."""

from __future__ import annotations

import pytest

from drivers.trakstar import commands as C
from drivers.trakstar.commands import Hemisphere, Param
from drivers.trakstar.types import RecordFormat


def test_system_commands_are_single_flock_bytes() -> None:
    assert C.point() == b"B"
    assert C.stream() == b"@"
    assert C.stop_stream() == b"\x3f"
    assert C.run() == b"F"
    assert C.sleep() == b"G"
    assert C.reset() == b"b"


def test_port_prefix_is_0xf1_plus_port() -> None:
    assert C.point(0) == b"\xf1B"
    assert C.point(3) == b"\xf4B"
    assert C.examine(Param.SENSOR_SERIAL_NUMBER, port=2) == b"\xf3O\x1a"
    with pytest.raises(ValueError, match="sensor port"):
        C.point(-1)
    with pytest.raises(ValueError, match="sensor port"):
        C.point(14)


@pytest.mark.parametrize(
    ("fmt", "byte"),
    [
        (RecordFormat.POSITION, b"V"),
        (RecordFormat.ANGLES, b"W"),
        (RecordFormat.MATRIX, b"X"),
        (RecordFormat.POSITION_ANGLES, b"Y"),
        (RecordFormat.POSITION_MATRIX, b"Z"),
        (RecordFormat.QUATERNION, b"\\"),
        (RecordFormat.POSITION_QUATERNION, b"]"),
    ],
)
def test_format_commands(fmt: RecordFormat, byte: bytes) -> None:
    assert C.select_format(fmt) == byte
    assert C.select_format(fmt, port=1) == b"\xf2" + byte


def test_examine_and_change_bytes() -> None:
    assert C.examine(Param.STATUS) == b"O\x00"
    assert C.examine(Param.MODEL_ID) == b"O\x0f"
    assert C.set_rate_hz(240) == b"P\x07" + bytes((0x00, 0xF0))  # 240 * 256 = 0xF000, LSB first
    assert C.set_rate_hz(80) == b"P\x07\x00\x50"
    assert C.set_range_in(72) == b"P\x03\x01\x00"
    assert C.set_range_in(36, port=0) == b"\xf1P\x03\x00\x00"
    assert C.set_group_mode(True) == b"P\x23\x01"
    assert C.set_group_mode(False) == b"P\x23\x00"
    assert C.fbb_auto_config(3) == b"P\x32\x03"
    assert C.set_hemisphere(Hemisphere.FORWARD) == b"L\x00\x00"
    assert C.set_hemisphere(Hemisphere.UPPER) == b"L\x0c\x01"
    assert C.set_hemisphere(Hemisphere.AFT, port=1) == b"\xf2L\x00\x01"
    assert C.set_button_mode(True) == b"M\x01"


def test_change_validates_size_and_writability() -> None:
    with pytest.raises(ValueError, match="takes 2 data bytes, got 1"):
        C.change(Param.MEASUREMENT_RATE, b"\x00")
    with pytest.raises(ValueError, match="read-only"):
        C.change(Param.MODEL_ID, b"0123456789")
    with pytest.raises(ValueError, match="unknown trakSTAR parameter 0x7E"):
        C.examine(0x7E)
    with pytest.raises(ValueError, match="system parameter"):
        C.change(Param.GROUP_MODE, b"\x01", port=1)


def test_rate_limits() -> None:
    for bad in (19.9, 255.5, 0, -1):
        with pytest.raises(ValueError, match="20..255 Hz"):
            C.encode_rate_hz(bad)
    assert C.parse_rate_hz(C.encode_rate_hz(240)) == 240.0
    assert C.parse_rate_hz(C.encode_rate_hz(103.3)) == pytest.approx(103.3, abs=1 / 512)


def test_response_sizes_cover_design_parameters() -> None:
    expected = {
        Param.STATUS: 2, Param.POSITION_SCALING: 2, Param.MEASUREMENT_RATE: 2, Param.ERROR_CODE: 1,
        Param.MODEL_ID: 10, Param.EXPANDED_ERROR_CODE: 2, Param.BIRD_SERIAL_NUMBER: 2,
        Param.SENSOR_SERIAL_NUMBER: 2, Param.TRANSMITTER_SERIAL_NUMBER: 2, Param.GROUP_MODE: 1,
        Param.HEMISPHERE: 2, Param.FBB_STATUS: 14,
    }  # fmt: skip
    for p, n in expected.items():
        assert C.response_size(p) == n
        assert C.response_size(int(p)) == n
    assert set(C.RESPONSE_SIZES) == set(Param)


def test_parsers_round_trip_and_reject_bad_sizes() -> None:
    assert C.parse_model_id(C.encode_model_id("TRAKSTAR")) == "TRAKSTAR"
    assert C.parse_range_in(C.encode_range_in(72)) == 72
    assert C.parse_range_in(C.encode_range_in(36)) == 36
    assert C.parse_serial_number(C.encode_serial_number(51234)) == 51234
    assert C.parse_group_mode(b"\x01") is True
    assert C.parse_hemisphere(b"\x0c\x00") is Hemisphere.LOWER
    assert C.parse_error_code(b"\x05") == 5
    # Flock guide p.121: the second byte is a slave address (its low 4 bits) for error 13 only
    assert C.parse_expanded_error_code(b"\x05\x02") == (5, None)
    assert C.parse_expanded_error_code(b"\x0d\x93") == (13, 3)
    # Flock guide p.112: INT (major) is the least significant byte, which comes first
    assert C.parse_revision(bytes((3, 71))) == (3, 71)
    assert C.parse_revision(C.encode_revision(3, 12)) == (3, 12)
    with pytest.raises(ValueError, match="MODEL_ID answer must be 10 bytes, got 3"):
        C.parse_model_id(b"abc")
    with pytest.raises(ValueError, match="not ASCII"):
        C.parse_model_id(b"\xff" * 10)
    with pytest.raises(ValueError, match="position scaling must be 0"):
        C.parse_range_in(b"\x05\x00")
    with pytest.raises(ValueError, match="group mode must be 0 or 1"):
        C.parse_group_mode(b"\x07")
    with pytest.raises(ValueError, match="unknown hemisphere"):
        C.parse_hemisphere(b"\x55\x55")


def test_status_word_bits() -> None:
    sw = C.StatusWord.build(streaming=True, fmt=RecordFormat.POSITION_QUATERNION, error=True)
    parsed = C.parse_status_word(C.encode_status_word(sw))
    assert parsed.streaming and parsed.error and parsed.running and parsed.master and parsed.initialized
    assert not parsed.sleeping
    assert parsed.record_format is RecordFormat.POSITION_QUATERNION
    assert C.parse_status_word(b"\x00\x00").record_format is None


def test_fbb_status_reports_attached_sensors() -> None:
    raw = C.encode_fbb_status([0, 2], 3)
    entries = C.parse_fbb_status(raw)
    assert len(entries) == 14
    assert [e.sensor_attached for e in entries[:4]] == [True, False, True, False]
    assert [e.accessible for e in entries[:4]] == [True, True, True, False]
    assert entries[0].transmitter_attached and not entries[1].transmitter_attached
    assert entries[2].port == 2
