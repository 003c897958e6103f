"""trakSTAR command encoders and EXAMINE/CHANGE VALUE response decoders (sans-I/O).

Every function here turns typed arguments into the exact bytes to write, or exact bytes read into typed
values; none does I/O, so the unit-control code, the emulator and the tests share one command table.

The command set is the Ascension Flock of Birds RS-232 set, which the trakSTAR keeps on RS-232 and on
USB (the same bytes travel in bulk transfers). Sources: DESIGN.md 3; the public Flock of Birds C
libraries (Atamai ``flock.h``/``flock.c``, IGSTK ``igstkFlockOfBirdsCommandInterpreter``), whose
parameter-size table (``examine_change_len_table``) is the basis of :data:`RESPONSE_SIZES`.
Facts marked *unverified* below come from the Flock manual/libraries and have not been checked on a
trakSTAR.

Addressing: a command for sensor port ``i`` (0-based) is prefixed with the byte ``0xF1 + i`` (the
Flock "RS232 TO FBB" command for FBB address ``i + 1``); system commands (STREAM, stop, RUN, SLEEP,
RESET, group mode, FBB auto-config) have no prefix.

EXAMINE VALUE answers are plain 8-bit bytes (no phasing bit), multi-byte values least significant byte
first. :func:`response_size` says how many bytes to wait for.
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.trakstar.types import RecordFormat

__all__ = [
    "ADDRESS_PREFIX_BASE",
    "CHANGE_SIZES",
    "MAX_PORTS",
    "MAX_RATE_HZ",
    "MIN_RATE_HZ",
    "RESPONSE_SIZES",
    "Command",
    "FbbDeviceStatus",
    "Hemisphere",
    "Param",
    "StatusWord",
    "address_prefix",
    "change",
    "change_size",
    "encode_fbb_status",
    "encode_model_id",
    "encode_range_in",
    "encode_rate_hz",
    "encode_revision",
    "encode_serial_number",
    "encode_status_word",
    "encode_word",
    "examine",
    "fbb_auto_config",
    "next_transmitter",
    "parse_error_code",
    "parse_expanded_error_code",
    "parse_fbb_status",
    "parse_group_mode",
    "parse_hemisphere",
    "parse_model_id",
    "parse_range_in",
    "parse_rate_hz",
    "parse_revision",
    "parse_serial_number",
    "parse_status_word",
    "parse_word",
    "point",
    "reset",
    "response_size",
    "run",
    "select_format",
    "set_button_mode",
    "set_group_mode",
    "set_hemisphere",
    "set_hemisphere_value",
    "set_range_in",
    "set_rate_hz",
    "sleep",
    "stop_stream",
    "stream",
]

ADDRESS_PREFIX_BASE = 0xF1
"""Prefix byte of sensor port 0; port i uses ADDRESS_PREFIX_BASE + i (FBB address i + 1)."""

MAX_PORTS = 14
"""Highest number of FBB addresses in normal addressing mode (prefix 0xF1..0xFE). A trakSTAR has 4 ports."""

MIN_RATE_HZ = 20.0
MAX_RATE_HZ = 255.0


class Command(enum.IntEnum):
    """Single-byte commands of the Flock of Birds set (the byte value is the command)."""

    POINT = 0x42  # 'B': one record per addressed sensor (in group mode: one per attached sensor)
    STREAM = 0x40  # '@': continuous records until stopped
    STOP_STREAM = 0x3F  # '?': STREAM STOP (Flock guide p.102; also in henrykrumb/atc3dg-linux's USB traces)
    RUN = 0x46  # 'F': leave SLEEP, start measuring
    SLEEP = 0x47  # 'G': transmitter off
    RESET = 0x62  # 'b': reset the unit (trakSTAR; the Flock uses RTS or FBB RESET '/')
    EXAMINE_VALUE = 0x4F  # 'O' + param
    CHANGE_VALUE = 0x50  # 'P' + param + data
    HEMISPHERE = 0x4C  # 'L' + 2 bytes (axis, sign)
    BUTTON_MODE = 0x4D  # 'M' + 1 byte (0 off, 1 append button byte)
    BUTTON_READ = 0x4E  # 'N': one button byte
    FBB_RESET = 0x2F  # '/'
    NEXT_TRANSMITTER = 0x30  # '0' + 1 byte: select transmitter (flock.h FB_NEXT_TRANSMITTER; 0x00 on, 0xFF off
    # in henrykrumb/atc3dg-linux, "extracted from USB sniffing records")
    XOFF = 0x13
    XON = 0x11
    # output formats (same values as RecordFormat)
    POSITION = 0x56  # 'V'
    ANGLES = 0x57  # 'W'
    MATRIX = 0x58  # 'X'
    POSITION_ANGLES = 0x59  # 'Y'
    POSITION_MATRIX = 0x5A  # 'Z'
    QUATERNION = 0x5C  # '\\'
    POSITION_QUATERNION = 0x5D  # ']'


FORMAT_COMMANDS = frozenset(int(f.value) for f in RecordFormat)


class Param(enum.IntEnum):
    """EXAMINE/CHANGE VALUE parameter numbers (Flock of Birds numbering)."""

    STATUS = 0x00  # 2 bytes: StatusWord
    REVISION = 0x01  # 2 bytes: software revision, INT (major) first, FRA (minor) second
    CRYSTAL_SPEED = 0x02  # 2 bytes: MHz
    POSITION_SCALING = 0x03  # 2 bytes: 0 = 36 in, 1 = 72 in (144 in: the extended-range transmitter)
    FILTER = 0x04  # 2 bytes: filter on/off bits
    ALPHA_MIN = 0x05  # 14 bytes: 7 words
    RATE_COUNT = 0x06  # 2 bytes
    MEASUREMENT_RATE = 0x07  # 2 bytes: Hz x 256, LSB first
    DATA_READY = 0x08  # 1 byte
    DATA_READY_CHAR = 0x09  # 1 byte
    ERROR_CODE = 0x0A  # 1 byte: 0 = no error
    ERROR_BEHAVIOR = 0x0B  # 1 byte
    VM = 0x0C  # 14 bytes
    ALPHA_MAX = 0x0D  # 14 bytes
    SUDDEN_OUTPUT_CHANGE = 0x0E  # 1 byte
    MODEL_ID = 0x0F  # 10 ASCII bytes, space padded
    EXPANDED_ERROR_CODE = 0x10  # 2 bytes: error code, expanded byte (an address only for error 13)
    REFERENCE_FRAME = 0x11  # 1 byte
    TRANSMITTER_MODE = 0x12  # 1 byte
    FBB_ADDRESS_MODE = 0x13  # 1 byte: 0 normal, 1 expanded, 3 super-expanded
    LINE_FILTER = 0x14  # 1 byte
    FBB_ADDRESS = 0x15  # 1 byte
    HEMISPHERE = 0x16  # 2 bytes: axis, sign (as the 'L' command)
    ANGLE_ALIGN2 = 0x17  # 6 bytes
    REFERENCE_FRAME2 = 0x18  # 6 bytes
    BIRD_SERIAL_NUMBER = 0x19  # 2 bytes (the electronics unit)
    SENSOR_SERIAL_NUMBER = 0x1A  # 2 bytes (address a port)
    TRANSMITTER_SERIAL_NUMBER = 0x1B  # 2 bytes
    FBB_HOST_DELAY = 0x20  # 2 bytes
    GROUP_MODE = 0x23  # 1 byte: 1 = one address byte appended to every record
    FBB_STATUS = 0x24  # 14 bytes in normal addressing: one FbbDeviceStatus byte per FBB address
    FBB_AUTO_CONFIG = 0x32  # change: 1 byte (trakSTAR code sends 1 or 0); examine: 5 bytes


RESPONSE_SIZES: dict[int, int] = {
    Param.STATUS: 2,
    Param.REVISION: 2,
    Param.CRYSTAL_SPEED: 2,
    Param.POSITION_SCALING: 2,
    Param.FILTER: 2,
    Param.ALPHA_MIN: 14,
    Param.RATE_COUNT: 2,
    Param.MEASUREMENT_RATE: 2,
    Param.DATA_READY: 1,
    Param.DATA_READY_CHAR: 1,
    Param.ERROR_CODE: 1,
    Param.ERROR_BEHAVIOR: 1,
    Param.VM: 14,
    Param.ALPHA_MAX: 14,
    Param.SUDDEN_OUTPUT_CHANGE: 1,
    Param.MODEL_ID: 10,
    Param.EXPANDED_ERROR_CODE: 2,
    Param.REFERENCE_FRAME: 1,
    Param.TRANSMITTER_MODE: 1,
    Param.FBB_ADDRESS_MODE: 1,
    Param.LINE_FILTER: 1,
    Param.FBB_ADDRESS: 1,
    Param.HEMISPHERE: 2,
    Param.ANGLE_ALIGN2: 6,
    Param.REFERENCE_FRAME2: 6,
    Param.BIRD_SERIAL_NUMBER: 2,
    Param.SENSOR_SERIAL_NUMBER: 2,
    Param.TRANSMITTER_SERIAL_NUMBER: 2,
    Param.FBB_HOST_DELAY: 2,
    Param.GROUP_MODE: 1,
    Param.FBB_STATUS: 14,
    Param.FBB_AUTO_CONFIG: 5,
}
"""Bytes the unit answers to EXAMINE VALUE of each parameter (Flock table; FBB_STATUS assumes normal
addressing; FBB_AUTO_CONFIG's 5 bytes are unverified)."""

_READ_ONLY = frozenset(
    {
        Param.STATUS,
        Param.REVISION,
        Param.CRYSTAL_SPEED,
        Param.MODEL_ID,
        Param.ERROR_CODE,
        Param.EXPANDED_ERROR_CODE,
        Param.FBB_ADDRESS_MODE,
        Param.FBB_ADDRESS,
        Param.BIRD_SERIAL_NUMBER,
        Param.SENSOR_SERIAL_NUMBER,
        Param.TRANSMITTER_SERIAL_NUMBER,
        Param.FBB_STATUS,
    }
)

CHANGE_SIZES: dict[int, int] = {
    p: n for p, n in RESPONSE_SIZES.items() if p not in _READ_ONLY and p != Param.FBB_AUTO_CONFIG
}
CHANGE_SIZES[Param.FBB_AUTO_CONFIG] = 1
"""Data bytes CHANGE VALUE takes for each writable parameter."""

_SYSTEM_PARAMS = frozenset({Param.GROUP_MODE, Param.FBB_AUTO_CONFIG, Param.FBB_STATUS})


class Hemisphere(enum.IntEnum):
    """Operating hemisphere (the 'L' command's two bytes as one word, LSB = axis, MSB = sign)."""

    FORWARD = 0x0000
    AFT = 0x0100
    UPPER = 0x010C
    LOWER = 0x000C
    LEFT = 0x0106
    RIGHT = 0x0006


def _param(param: int | Param) -> Param:
    try:
        return Param(param)
    except ValueError:
        raise ValueError(f"unknown trakSTAR parameter 0x{int(param):02X}") from None


def address_prefix(port: int | None) -> bytes:
    """The addressing prefix for sensor ``port`` (0-based): b'' for None, else bytes([0xF1 + port])."""
    if port is None:
        return b""
    if not isinstance(port, int) or not 0 <= port < MAX_PORTS:
        raise ValueError(f"sensor port must be 0..{MAX_PORTS - 1} (0-based), got {port!r}")
    return bytes((ADDRESS_PREFIX_BASE + port,))


def point(port: int | None = None) -> bytes:
    """POINT 'B': ask for one record (of ``port``, or of every sensor when group mode is on)."""
    return address_prefix(port) + b"B"


def stream() -> bytes:
    """STREAM '@': start continuous output (a system command: no prefix)."""
    return b"@"


def stop_stream() -> bytes:
    """Stop streaming with 0x3F (POINT 'B' also stops a stream)."""
    return b"\x3f"


# Commands that read the unit or start/stop its output and leave what it measures, and how often, alone
# (Flock guide p.100-102: STREAM and POINT "output" records; EXAMINE VALUE reads a parameter; BUTTON READ a
# byte). Everything else (CHANGE VALUE, formats, RUN/SLEEP, resets, transmitter, hemisphere) may change it.
_OUTPUT_ONLY = frozenset((Command.STREAM, Command.STOP_STREAM, Command.POINT, Command.EXAMINE_VALUE,
                          Command.BUTTON_READ))


def leaves_measurement_running(command: bytes) -> bool:
    """True when ``command`` (one command's bytes, with or without its address prefix) only reads the unit
    or starts or stops its output: a stream started after only such commands continues the measurement
    cycle the unit was in (what a health probe's stop, examine, stream does)."""
    if not command:
        return False
    i = 1 if ADDRESS_PREFIX_BASE <= command[0] < ADDRESS_PREFIX_BASE + MAX_PORTS else 0
    return i < len(command) and command[i] in _OUTPUT_ONLY


def run() -> bytes:
    """RUN 'F': wake from SLEEP and start measuring."""
    return b"F"


def sleep() -> bytes:
    """SLEEP 'G': turn the transmitter off."""
    return b"G"


def reset() -> bytes:
    """RESET 'b': reset the unit (clears fatal errors; the unit needs a few seconds to come back)."""
    return b"b"


def examine(param: int | Param, port: int | None = None) -> bytes:
    """EXAMINE VALUE 'O' + param (for ``port`` when given); the answer has ``response_size(param)`` bytes."""
    p = _param(param)
    if port is not None and p in _SYSTEM_PARAMS:
        raise ValueError(f"parameter {p.name} is a system parameter: examine it without a port")
    return address_prefix(port) + bytes((Command.EXAMINE_VALUE, p))


def change(param: int | Param, data: bytes, port: int | None = None) -> bytes:
    """CHANGE VALUE 'P' + param + data; ``data`` must have ``change_size(param)`` bytes."""
    p = _param(param)
    expected = change_size(p)
    if len(data) != expected:
        raise ValueError(f"CHANGE VALUE {p.name} takes {expected} data bytes, got {len(data)}")
    if port is not None and p in _SYSTEM_PARAMS:
        raise ValueError(f"parameter {p.name} is a system parameter: change it without a port")
    return address_prefix(port) + bytes((Command.CHANGE_VALUE, p)) + bytes(data)


def select_format(fmt: RecordFormat, port: int | None = None) -> bytes:
    """The output-format command for ``fmt`` ('V' 'W' 'X' 'Y' 'Z' 0x5C ']')."""
    if not isinstance(fmt, RecordFormat):
        raise TypeError(f"expected a RecordFormat, got {fmt!r}")
    return address_prefix(port) + bytes((fmt.value,))


def set_hemisphere(hemisphere: Hemisphere, port: int | None = None) -> bytes:
    """HEMISPHERE 'L' + axis byte + sign byte."""
    h = Hemisphere(hemisphere)
    return address_prefix(port) + b"L" + struct.pack("<H", h)


def set_button_mode(enabled: bool, port: int | None = None) -> bytes:
    """BUTTON MODE 'M' + 1 byte: when on, every record gets one button byte (before the address byte)."""
    return address_prefix(port) + b"M" + bytes((1 if enabled else 0,))


def set_group_mode(enabled: bool) -> bytes:
    """CHANGE VALUE group mode: every record then carries its sensor's FBB address as a last byte."""
    return change(Param.GROUP_MODE, bytes((1 if enabled else 0,)))


def set_rate_hz(rate_hz: float) -> bytes:
    """CHANGE VALUE measurement rate (20..255 Hz; the unit reports 3 records per measurement cycle)."""
    return change(Param.MEASUREMENT_RATE, encode_rate_hz(rate_hz))


def set_range_in(range_in: int, port: int | None = None) -> bytes:
    """CHANGE VALUE position scaling: 36 (scaling 0) or 72 (scaling 1) inch full scale."""
    return change(Param.POSITION_SCALING, encode_range_in(range_in), port)


FBB_AUTO_CONFIG_WAIT_S = 0.7
"""How long to wait before and after FBB auto-config: the Flock guide (p.130) says "you must wait at least
600 milliseconds" (ChristophJud/ATC3DGTracker: ``usleep( 600000 ); // delay 600 ms after
auto-configuration``; henrykrumb/atc3dg-linux: ``atc_autoconfig(0); atc_sleep(600);``); 100 ms more
covers the time the command spends on its way (the wait starts when the host has written it)."""

DEFAULT_FBB_AUTO_CONFIG_VALUE = 1
"""The data byte of FBB auto-config. The Flock guide (p.130) says it is "the number of Bird electronic
units"; a trakSTAR is one unit, and ChristophJud/ATC3DGTracker and aforren1/toon send 1
(henrykrumb/atc3dg-linux sends 0). No public source sends the sensor count."""


def fbb_auto_config(value: int = DEFAULT_FBB_AUTO_CONFIG_VALUE) -> bytes:
    """CHANGE VALUE FBB auto-config with data byte ``value`` (0..14; see DEFAULT_FBB_AUTO_CONFIG_VALUE).

    The unit forgets its per-port set-up (flock.c's fbFBBAutoConfig resets its cached formats), so send
    it before the output formats, and wait FBB_AUTO_CONFIG_WAIT_S before and after it.
    """
    if not 0 <= value <= MAX_PORTS:
        raise ValueError(f"FBB auto-config takes a data byte of 0..{MAX_PORTS}, got {value}")
    return change(Param.FBB_AUTO_CONFIG, bytes((value,)))


def next_transmitter(transmitter: int = 0) -> bytes:
    """NEXT TRANSMITTER 0x30 + id: 0x00 switches transmitter 0 on, 0xFF off (atc3dg-linux's USB traces).

    atc3dg-linux waits up to 7 s after it (``atc_select_tx(int tx, int delay=7000)``).
    """
    if not 0 <= transmitter <= 0xFF:
        raise ValueError(f"transmitter id must be 0..255 (0xFF = off), got {transmitter}")
    return bytes((Command.NEXT_TRANSMITTER, transmitter))


def set_hemisphere_value(hemisphere: Hemisphere, port: int | None = None) -> bytes:
    """CHANGE VALUE 0x16 hemisphere: unlike the 'L' command, a value set this way can be EXAMINEd.

    Flock guide p.123, note 3: such values "can only be EXAMINED with this command if they were
    previously CHANGED by this command".
    """
    return change(Param.HEMISPHERE, struct.pack("<H", Hemisphere(hemisphere)), port)


def response_size(param: int | Param) -> int:
    """Number of bytes the unit answers to EXAMINE VALUE ``param``."""
    return RESPONSE_SIZES[_param(param)]


def change_size(param: int | Param) -> int:
    """Number of data bytes CHANGE VALUE ``param`` takes; ValueError for read-only parameters."""
    p = _param(param)
    try:
        return CHANGE_SIZES[p]
    except KeyError:
        raise ValueError(f"parameter {p.name} (0x{int(p):02X}) is read-only") from None


# ---------------------------------------------------------------------------------------------------
# response / parameter codecs


def _check(data: bytes, param: Param) -> bytes:
    n = RESPONSE_SIZES[param]
    if len(data) != n:
        raise ValueError(f"EXAMINE {param.name} answer must be {n} bytes, got {len(data)}: {bytes(data).hex()}")
    return bytes(data)


def parse_word(data: bytes) -> int:
    """Unsigned 16-bit value from two bytes, LSB first."""
    if len(data) != 2:
        raise ValueError(f"a word is 2 bytes, got {len(data)}")
    return data[0] | (data[1] << 8)


def encode_word(value: int) -> bytes:
    """Two bytes, LSB first, of an unsigned 16-bit value."""
    if not 0 <= value <= 0xFFFF:
        raise ValueError(f"word value must be 0..65535, got {value}")
    return struct.pack("<H", value)


@dataclass(frozen=True, slots=True)
class StatusWord:
    """The unit's status word (EXAMINE 0x00), bit layout of the Flock of Birds (flock.h).

    ``format_code`` (bits 1-4) is the output format: 1 POSITION ... 5 POSITION/MATRIX, 7 QUATERNION,
    8 POSITION/QUATERNION (``record_format``). The bits' meaning on a trakSTAR is unverified.
    """

    raw: int

    @property
    def streaming(self) -> bool:
        return bool(self.raw & 0x0001)

    @property
    def format_code(self) -> int:
        return (self.raw >> 1) & 0xF

    @property
    def record_format(self) -> RecordFormat | None:
        try:
            return RecordFormat(0x55 + self.format_code)
        except ValueError:
            return None

    @property
    def sleeping(self) -> bool:
        return bool(self.raw & 0x0020)

    @property
    def xoff(self) -> bool:
        return bool(self.raw & 0x0040)

    @property
    def factory_test(self) -> bool:
        return bool(self.raw & 0x0080)

    @property
    def no_sync(self) -> bool:
        return bool(self.raw & 0x0100)

    @property
    def expanded_addressing(self) -> bool:
        return bool(self.raw & 0x0400)

    @property
    def host_sync(self) -> bool:
        return bool(self.raw & 0x0800)

    @property
    def running(self) -> bool:
        return bool(self.raw & 0x1000)

    @property
    def error(self) -> bool:
        """The unit has an error code pending (read it with EXAMINE 0x0A / 0x10)."""
        return bool(self.raw & 0x2000)

    @property
    def initialized(self) -> bool:
        return bool(self.raw & 0x4000)

    @property
    def master(self) -> bool:
        return bool(self.raw & 0x8000)

    @classmethod
    def build(
        cls,
        *,
        streaming: bool = False,
        fmt: RecordFormat = RecordFormat.POSITION_ANGLES,
        sleeping: bool = False,
        running: bool = True,
        error: bool = False,
        initialized: bool = True,
        master: bool = True,
    ) -> StatusWord:
        """A status word from its fields (the emulator's encoder)."""
        raw = (
            (0x0001 if streaming else 0)
            | ((fmt.value - 0x55) & 0xF) << 1
            | (0x0020 if sleeping else 0)
            | (0x1000 if running else 0)
            | (0x2000 if error else 0)
            | (0x4000 if initialized else 0)
            | (0x8000 if master else 0)
        )
        return cls(raw)


def parse_status_word(data: bytes) -> StatusWord:
    """Decode EXAMINE 0x00 (2 bytes, LSB first)."""
    return StatusWord(parse_word(_check(data, Param.STATUS)))


def encode_status_word(status: StatusWord) -> bytes:
    """The 2 answer bytes of a status word."""
    return encode_word(status.raw)


def parse_rate_hz(data: bytes) -> float:
    """Decode EXAMINE 0x07: measurement rate in Hz (wire value = Hz x 256, LSB first)."""
    return parse_word(_check(data, Param.MEASUREMENT_RATE)) / 256.0


def encode_rate_hz(rate_hz: float) -> bytes:
    """The 2 bytes of a measurement rate (Hz x 256, rounded, LSB first); 20..255 Hz."""
    if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
        raise ValueError(f"measurement rate must be {MIN_RATE_HZ:g}..{MAX_RATE_HZ:g} Hz, got {rate_hz}")
    return encode_word(round(rate_hz * 256))


def parse_model_id(data: bytes) -> str:
    """Decode EXAMINE 0x0F: the 10-byte ASCII model name (e.g. 'TRAKSTAR'), padding stripped."""
    raw = _check(data, Param.MODEL_ID)
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise ValueError(f"model id is not ASCII: {raw.hex()}") from None
    return text.strip(" \x00")


def encode_model_id(model: str) -> bytes:
    """The 10 answer bytes of a model name (space padded)."""
    raw = model.encode("ascii")
    if len(raw) > 10:
        raise ValueError(f"model id has at most 10 characters, got {model!r}")
    return raw.ljust(10, b" ")


RANGES_IN = (36, 72, 144)
"""Full-scale position ranges in inch: scaling 0 -> 36, 1 -> 72 (Flock guide p.113); 144 is the
extended-range transmitter's (guide p.88, "(signed int * 144) / 32768"; ATC3DG MAXIMUM_RANGE; pytrak:
"valid values (in inches): 36.0, 72.0, 144.0"), selected by the transmitter, not by a scaling code."""


def parse_range_in(data: bytes) -> int:
    """Decode EXAMINE 0x03: full-scale position range in inch (0 -> 36, 1 -> 72)."""
    value = parse_word(_check(data, Param.POSITION_SCALING))
    if value not in (0, 1):
        raise ValueError(f"position scaling must be 0 (36 in) or 1 (72 in), got {value}")
    return 72 if value else 36


def encode_range_in(range_in: int) -> bytes:
    """The 2 bytes of position scaling for a 36 or 72 inch range (144 in has no scaling code)."""
    if range_in not in (36, 72):
        raise ValueError(f"position scaling selects 36 or 72 inch, got {range_in}"
                         + (" (144 in comes with the extended-range transmitter)" if range_in == 144 else ""))
    return encode_word(1 if range_in == 72 else 0)


def parse_error_code(data: bytes) -> int:
    """Decode EXAMINE 0x0A: the pending error code (0 = none; reading clears it on the Flock)."""
    return _check(data, Param.ERROR_CODE)[0]


ERROR_NO_FBB_RESPONSE = 13


def parse_expanded_error_code(data: bytes) -> tuple[int, int | None]:
    """Decode EXAMINE 0x10: (error code, FBB address of the slave that did not respond, or None).

    Flock guide p.121: "Expanded error information is only useful when the first byte, the error code,
    is 13 ... least significant 4 bits of the second byte contain the address ... of the Slave which did
    not respond"; the remaining bits are factory diagnostics. So the address is read for code 13 only.
    """
    raw = _check(data, Param.EXPANDED_ERROR_CODE)
    code = raw[0]
    return code, (raw[1] & 0x0F) if code == ERROR_NO_FBB_RESPONSE else None


def parse_serial_number(data: bytes) -> int:
    """Decode EXAMINE 0x19/0x1A/0x1B: a serial number (unsigned word, LSB first)."""
    if len(data) != 2:
        raise ValueError(f"serial number answer must be 2 bytes, got {len(data)}")
    return parse_word(data)


def encode_serial_number(serial: int) -> bytes:
    """The 2 answer bytes of a serial number."""
    return encode_word(serial)


def parse_group_mode(data: bytes) -> bool:
    """Decode EXAMINE 0x23 (1 byte: 0 off, 1 on)."""
    value = _check(data, Param.GROUP_MODE)[0]
    if value not in (0, 1):
        raise ValueError(f"group mode must be 0 or 1, got {value}")
    return bool(value)


def parse_hemisphere(data: bytes) -> Hemisphere:
    """Decode EXAMINE 0x16 (axis byte, sign byte)."""
    value = parse_word(_check(data, Param.HEMISPHERE))
    try:
        return Hemisphere(value)
    except ValueError:
        raise ValueError(f"unknown hemisphere code 0x{value:04X}") from None


def parse_revision(data: bytes) -> tuple[int, int]:
    """Decode EXAMINE 0x01: (major, minor) software revision.

    Flock guide p.112: "The value of the most significant byte returned is FRA. The value of the least
    significant byte returned is INT", and the least significant byte comes first; IGSTK's
    igstkFlockOfBirdsCommandInterpreter swaps the word's bytes to compare with ``(3 << 8) + 33``. So the
    major number (INT) is the first byte.
    """
    raw = _check(data, Param.REVISION)
    return raw[0], raw[1]


def encode_revision(major: int, minor: int) -> bytes:
    """The 2 answer bytes of a software revision (INT first, FRA second)."""
    return bytes((major, minor))


@dataclass(frozen=True, slots=True)
class FbbDeviceStatus:
    """One byte of EXAMINE 0x24 (FBB system status), for one FBB address (= sensor port + 1).

    Bit layout of the Flock guide p.129: 0x80 accessible, 0x40 running, 0x20 "device has a sensor",
    0x10 "transmitter is an ERT" (a type flag, not presence), 0x01-0x08 transmitter present. Unverified
    on a trakSTAR: public trakSTAR drivers detect presence by serial numbers (EXAMINE 0x1A/0x1B), and so
    does ``TrakstarUnit``; this is the second opinion.
    """

    address: int
    raw: int

    @property
    def port(self) -> int:
        return self.address - 1

    @property
    def accessible(self) -> bool:
        return bool(self.raw & 0x80)

    @property
    def running(self) -> bool:
        return bool(self.raw & 0x40)

    @property
    def sensor_attached(self) -> bool:
        return bool(self.raw & 0x20)

    @property
    def transmitter_attached(self) -> bool:
        return bool(self.raw & 0x0F)

    @property
    def extended_range_transmitter(self) -> bool:
        return bool(self.raw & 0x10)


def parse_fbb_status(data: bytes) -> list[FbbDeviceStatus]:
    """Decode EXAMINE 0x24: one FbbDeviceStatus per FBB address 1..14."""
    raw = _check(data, Param.FBB_STATUS)
    return [FbbDeviceStatus(address=i + 1, raw=b) for i, b in enumerate(raw)]


def encode_fbb_status(
    attached_ports: Sequence[int], n_ports: int, *, running: bool = True, transmitter: bool = True
) -> bytes:
    """The 14 answer bytes of FBB status for a unit with ``n_ports`` ports (the emulator's encoder).

    Port 0 carries the transmitter bit (transmitter 0 on the first board) when ``transmitter``.
    """
    out = bytearray(RESPONSE_SIZES[Param.FBB_STATUS])
    for port in range(n_ports):
        b = 0x80 | (0x40 if running else 0)
        if port in attached_ports:
            b |= 0x20
        if port == 0 and transmitter:
            b |= 0x01
        out[port] = b
    return bytes(out)
