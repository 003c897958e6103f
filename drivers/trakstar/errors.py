"""Typed errors of the trakSTAR driver and the unit's error-code table.

The unit reports problems as a one-byte error code (EXAMINE VALUE 0x0A; 0x10 adds the FBB address of
the reporting sensor). Codes 1, 2, 15, 16 and 20-27 are fatal (the unit stops measuring and needs a
reset); 3-14, 17-19 and 28-35 are warnings (the unit keeps running; the affected records are flagged).
The texts follow the Flock of Birds installation and operation guide's error-code list, which the
trakSTAR keeps in its RS-232/USB compatibility protocol; the exact wording for the trakSTAR (and the
meaning of codes 20-27, CPU exceptions of the Flock's 80186) is NOT verified against a trakSTAR manual.

Exceptions are plain Python exceptions with the offending value in the message, so a log line says
what went wrong without a traceback.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.trakstar.types import SensorFlags

__all__ = [
    "ERROR_CODES",
    "ErrorCodeInfo",
    "TrakstarDeviceError",
    "TrakstarDisconnectedError",
    "TrakstarError",
    "TrakstarFatalError",
    "TrakstarProtocolError",
    "TrakstarTimeoutError",
    "error_info",
    "raise_for_error_code",
]


class TrakstarError(Exception):
    """Base class of every error the trakSTAR driver raises."""


class TrakstarProtocolError(TrakstarError):
    """The unit answered something that does not fit the protocol (wrong size, garbage, bad value)."""


class TrakstarTimeoutError(TrakstarError):
    """The unit did not answer (or went silent mid-stream) within the allowed time."""


class TrakstarDisconnectedError(TrakstarError):
    """The transport lost the unit (USB unplug: ENODEV; serial port gone)."""


class TrakstarDeviceError(TrakstarError):
    """The unit reported an error code.

    Attributes: ``code`` (1..255), ``text`` (human description), ``fatal`` (unit stopped),
    ``address`` (FBB address of the reporting sensor from the expanded error code, or None).
    """

    def __init__(self, code: int, address: int | None = None) -> None:
        info = error_info(code)
        self.code = code
        self.text = info.text
        self.fatal = info.fatal
        self.address = address
        where = f" (FBB address {address})" if address is not None else ""
        kind = "fatal error" if info.fatal else "warning"
        super().__init__(f"trakSTAR {kind} {code}{where}: {info.text}")


class TrakstarFatalError(TrakstarDeviceError):
    """A fatal error code: the unit stopped measuring; reset it (RESET 'b') before going on."""


@dataclass(frozen=True, slots=True)
class ErrorCodeInfo:
    """What one error code means: description, whether it is fatal, which record flags it implies."""

    code: int
    text: str
    fatal: bool
    flags: SensorFlags


_FATAL = {1, 2, 15, 16, *range(20, 28)}

_TEXTS: dict[int, str] = {
    1: "system RAM failure",
    2: "non-volatile storage write failure",
    3: "PCB configuration data corrupt",
    4: "transmitter calibration data corrupt or transmitter not connected",
    5: "sensor calibration data corrupt or sensor not connected",
    6: "invalid RS-232 command",
    7: "not an FBB master",
    8: "no sensors accessible in device list",
    9: "sensor is not initialized",
    10: "FBB receive error (intra-unit bus)",
    11: "RS-232 receive overrun or framing error",
    12: "FBB receive error (FBB host bus)",
    13: "no FBB command response",
    14: "invalid FBB host command",
    15: "FBB run-time error",
    16: "invalid CPU speed",
    17: "no data",
    18: "illegal baud rate",
    19: "slave acknowledge error",
    # 20-27: "Intel 80186 CPU Errors", FATAL (Flock of Birds guide Rev B, p.134-135 and p.138-139)
    20: "CPU error: overflow (Unused_INT4)",
    21: "CPU error: array bounds (INT5)",
    22: "CPU error: unused opcode (INT6)",
    23: "CPU error: ESC opcode (INT7)",
    24: "CPU error: reserved (Unused_INT9)",
    25: "CPU error: reserved (Unused_INT10)",
    26: "CPU error: reserved (Unused_INT11)",
    27: "CPU error: numeric coprocessor exception (Unused_INT16)",
    28: "CRT sync error",
    29: "transmitter not accessible",
    30: "extended-range transmitter not attached",
    31: "CPU time overflow",
    32: "sensor saturated",
    33: "slave configuration error",
    34: "watchdog timer error",
    35: "over temperature",
}

_FLAGS: dict[int, SensorFlags] = {
    4: SensorFlags.TRANSMITTER_NOT_ATTACHED,
    29: SensorFlags.TRANSMITTER_NOT_ATTACHED,
    30: SensorFlags.TRANSMITTER_NOT_ATTACHED,
    5: SensorFlags.NOT_ATTACHED,
    32: SensorFlags.SATURATED,
    35: SensorFlags.OVER_TEMPERATURE,
}


def _build_table() -> dict[int, ErrorCodeInfo]:
    table: dict[int, ErrorCodeInfo] = {}
    for code, text in _TEXTS.items():
        fatal = code in _FATAL
        flags = SensorFlags.GLOBAL_ERROR | _FLAGS.get(code, SensorFlags.NONE)
        if fatal:
            flags |= SensorFlags.HARDWARE_FAULT
        table[code] = ErrorCodeInfo(code=code, text=text, fatal=fatal, flags=flags)
    return table


ERROR_CODES: dict[int, ErrorCodeInfo] = _build_table()
"""Every documented error code (1..35) -> its meaning. Code 0 means "no error" and is not listed."""


def error_info(code: int) -> ErrorCodeInfo:
    """The meaning of ``code``; an undocumented nonzero code is reported as a warning with its number.

    Raises ValueError for code 0 (no error) or a value outside one byte.
    """
    if not 0 < code <= 0xFF:
        raise ValueError(f"trakSTAR error code must be 1..255 (0 means no error), got {code}")
    info = ERROR_CODES.get(code)
    if info is None:
        return ErrorCodeInfo(code=code, text=f"undocumented error code {code}", fatal=False, flags=SensorFlags.GLOBAL_ERROR)
    return info


def raise_for_error_code(code: int, address: int | None = None) -> ErrorCodeInfo | None:
    """Raise TrakstarFatalError for a fatal code; return the info of a warning; None for code 0."""
    if code == 0:
        return None
    info = error_info(code)
    if info.fatal:
        raise TrakstarFatalError(code, address)
    return info
