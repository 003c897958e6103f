"""Control of one trakSTAR unit over any transport: identity, health, configuration, streaming, polling.

This is the layer that turns the sans-I/O codec (``commands.py``, ``decoder.py``) into a working device
session on a ``Transport`` (USB or RS-232): it sends command bytes, waits for exactly the answer size the
codec says, validates answers (a unit that answers garbage gets a ``TrakstarProtocolError`` naming the
bytes, a silent one a ``TrakstarTimeoutError``), and checks the unit's error code after configuring,
raising ``TrakstarFatalError`` for fatal codes.

Rates (DESIGN.md 3): the unit measures at 20-255 Hz and reports three records per measurement cycle, so
``rate_hz=240`` gives 720 records/s per sensor. ``check_line_capacity`` refuses a configuration that a
serial line cannot carry, with the numbers (RS-232 at 115200 baud: 11.5 kB/s, six sensors at 720 Hz in
POSITION/QUATERNION with group mode need 64.8 kB/s).

Threading: a ``TrakstarUnit`` is used by one thread at a time (the tracker's reader thread owns it once
streaming starts).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Literal, TypeVar

from drivers.trakstar import commands
from drivers.trakstar.commands import FbbDeviceStatus, Hemisphere, Param, StatusWord
from drivers.trakstar.errors import (
    ErrorCodeInfo,
    TrakstarError,
    TrakstarFatalError,
    TrakstarProtocolError,
    TrakstarTimeoutError,
    error_info,
)
from drivers.trakstar.transport import ClockNs, Transport, TransportTimeout
from drivers.trakstar.types import (
    DEFAULT_MATRIX_CONVENTION,
    DEFAULT_QUATERNION_CONVENTION,
    MatrixConvention,
    QuaternionConvention,
    RecordFormat,
    SensorFlags,
    TrackerRecord,
)

_log = logging.getLogger(__name__)

RECORDS_PER_CYCLE = 3
"""Records the unit reports per measurement cycle (DESIGN.md 3): rate 240 Hz -> 720 records/s/sensor."""

TRAKSTAR_PORTS = 4
"""Sensor ports on one trakSTAR electronics unit."""

RECORD_SIZES: dict[RecordFormat, int] = {
    RecordFormat.POSITION: 6,
    RecordFormat.ANGLES: 6,
    RecordFormat.MATRIX: 18,
    RecordFormat.POSITION_ANGLES: 12,
    RecordFormat.POSITION_MATRIX: 24,
    RecordFormat.QUATERNION: 8,
    RecordFormat.POSITION_QUATERNION: 14,
}
"""Wire bytes of one record per format, without the group-mode address byte or button byte."""

RESET_SETTLE_S = 6.0
"""How long a unit needs after RESET before it answers again: henrykrumb/atc3dg-linux resets with
``atc_reset(700); atc_sleep(6000);`` (its ``atc_reset`` defaults to 6000 ms); flock.c waits 2 s after an
RTS reset of the Flock."""

TRANSMITTER_SELECT_WAIT_S = 7.0
"""Longest wait for the transmitter to run after NEXT TRANSMITTER (atc3dg-linux: ``atc_select_tx(int tx,
int delay=7000)``)."""

_TRANSMITTER_POLL_S = 0.5

Mode = Literal["stream", "poll"]
_T = TypeVar("_T")


class ConfigurationError(TrakstarError, ValueError):
    """A requested configuration is impossible (bad value, or more data than the line can carry)."""


def records_per_s_per_sensor(rate_hz: float) -> float:
    """Records per second each sensor delivers at measurement rate ``rate_hz``."""
    return RECORDS_PER_CYCLE * rate_hz


def record_wire_size(fmt: RecordFormat, *, group_mode: bool, button: bool = False) -> int:
    """Bytes of one record on the wire: format size + button byte + group-mode address byte."""
    return RECORD_SIZES[fmt] + (1 if button else 0) + (1 if group_mode else 0)


def stream_bytes_per_s(rate_hz: float, n_sensors: int, fmt: RecordFormat, *, group_mode: bool = True,
                       button: bool = False) -> float:
    """Bytes per second a streaming unit sends for ``n_sensors`` at ``rate_hz``."""
    return records_per_s_per_sensor(rate_hz) * n_sensors * record_wire_size(fmt, group_mode=group_mode,
                                                                            button=button)


def check_line_capacity(
    *, rate_hz: float, n_sensors: int, fmt: RecordFormat, line_bytes_per_s: float | None,
    group_mode: bool = True, button: bool = False, description: str = "the line",
) -> float:
    """Refuse a configuration whose data rate exceeds what the line carries; returns the needed bytes/s.

    ``line_bytes_per_s=None`` means unlimited (USB). The message gives both rates and the highest
    measurement rate that would fit, so the operator can choose.
    """
    need = stream_bytes_per_s(rate_hz, n_sensors, fmt, group_mode=group_mode, button=button)
    if line_bytes_per_s is not None and need > line_bytes_per_s:
        per_cycle = RECORDS_PER_CYCLE * n_sensors * record_wire_size(fmt, group_mode=group_mode, button=button)
        fit_hz = line_bytes_per_s / per_cycle
        advice = (
            f"at most {fit_hz:.1f} Hz ({RECORDS_PER_CYCLE * fit_hz:.0f} records/s per sensor) fits"
            if fit_hz >= commands.MIN_RATE_HZ
            else f"even {commands.MIN_RATE_HZ:g} Hz does not fit; use fewer sensors or a smaller format"
        )
        raise ConfigurationError(
            f"{description} carries {line_bytes_per_s / 1000:.1f} kB/s but {n_sensors} sensor(s) at "
            f"{rate_hz:g} Hz ({records_per_s_per_sensor(rate_hz):.0f} records/s each) in {fmt.name} "
            f"({record_wire_size(fmt, group_mode=group_mode, button=button)} bytes/record) need "
            f"{need / 1000:.1f} kB/s; {advice}. Use USB for 720 records/s per sensor."
        )
    return need


@dataclass(frozen=True, slots=True)
class UnitConfig:
    """How to set up one unit. ``ports=None`` streams every port that has a sensor attached."""

    rate_hz: float = 240.0
    range_in: int = 36
    hemisphere: Hemisphere = Hemisphere.FORWARD
    fmt: RecordFormat = RecordFormat.POSITION_QUATERNION
    ports: tuple[int, ...] | None = None
    mode: Mode = "stream"
    button: bool = False
    fbb_auto_config_value: int = commands.DEFAULT_FBB_AUTO_CONFIG_VALUE
    quaternion_convention: QuaternionConvention = DEFAULT_QUATERNION_CONVENTION  # how to read the words
    matrix_convention: MatrixConvention = DEFAULT_MATRIX_CONVENTION

    def __post_init__(self) -> None:
        if not commands.MIN_RATE_HZ <= self.rate_hz <= commands.MAX_RATE_HZ:
            raise ConfigurationError(
                f"measurement rate must be {commands.MIN_RATE_HZ:g}..{commands.MAX_RATE_HZ:g} Hz, got "
                f"{self.rate_hz:g} (240 Hz gives 720 records/s per sensor)")
        if self.range_in not in (36, 72):
            raise ConfigurationError(f"range must be 36 or 72 inch, got {self.range_in}")
        if self.mode not in ("stream", "poll"):
            raise ConfigurationError(f"mode must be 'stream' or 'poll', got {self.mode!r}")
        if self.fmt not in RECORD_SIZES:
            raise ConfigurationError(f"unsupported record format {self.fmt!r}")
        if self.ports is not None:
            if not self.ports or len(set(self.ports)) != len(self.ports):
                raise ConfigurationError(f"ports must be distinct and non-empty, got {self.ports}")
            for p in self.ports:
                if not 0 <= p < TRAKSTAR_PORTS:
                    raise ConfigurationError(f"sensor port must be 0..{TRAKSTAR_PORTS - 1}, got {p}")


@dataclass(frozen=True, slots=True)
class UnitIdentity:
    """Who the unit is: model string, serial numbers (unit, transmitter, each attached sensor)."""

    model: str
    unit_serial: int
    transmitter_serial: int | None
    sensor_serials: dict[int, int]  # port -> serial number
    revision: tuple[int, int] | None = None

    def to_json(self) -> dict[str, object]:
        return {
            "model": self.model,
            "unit_serial": self.unit_serial,
            "transmitter_serial": self.transmitter_serial,
            "sensor_serials": {str(p): s for p, s in sorted(self.sensor_serials.items())},
            "revision": list(self.revision) if self.revision else None,
        }


@dataclass(frozen=True, slots=True)
class UnitHealth:
    """Everything the unit reports about its state, decoded.

    Presence comes from serial numbers, as public trakSTAR drivers detect it (ChristophJud/ATC3DGTracker
    ``sensorAttached``: EXAMINE 0x1A on 0xF1+port, "if( datain[0] || datain[1] ) return true";
    ``transmitterAttached`` the same with 0x1B); the FBB status (``ports``, Flock guide p.129) is kept
    as a second opinion, unverified on a trakSTAR. ``error_address`` is the slave address of error 13
    only (guide p.121). ``port_status`` holds each active port's own status word (the Flock keeps one per
    Bird; its use here, to tell which sensor a sensor condition belongs to, is unverified).
    """

    status: StatusWord
    error: ErrorCodeInfo | None
    error_address: int | None
    ports: tuple[FbbDeviceStatus, ...]
    earlier_error: ErrorCodeInfo | None = None  # a warning pending from before, no longer raised
    sensor_serials: dict[int, int] | None = None  # port -> serial number (0: no sensor); None: not read
    transmitter_serial: int | None = None  # 0: no transmitter; None: not read
    port_status: dict[int, StatusWord] | None = None

    @property
    def attached_ports(self) -> tuple[int, ...]:
        if self.sensor_serials is not None:
            return tuple(sorted(p for p, serial in self.sensor_serials.items() if serial))
        return tuple(p.port for p in self.ports if p.sensor_attached)

    @property
    def transmitter_attached(self) -> bool:
        if self.transmitter_serial is not None:
            return self.transmitter_serial != 0
        return any(p.transmitter_attached for p in self.ports)

    @property
    def fbb_disagrees(self) -> list[str]:
        """Where the FBB status (second opinion) contradicts the serial numbers: one line each."""
        if self.sensor_serials is None:
            return []
        fbb = {p.port for p in self.ports if p.sensor_attached}
        serial = set(self.attached_ports)
        out = []
        if fbb != serial:
            out.append(f"FBB status shows sensors on ports {sorted(fbb)}, serial numbers on {sorted(serial)}")
        if self.transmitter_serial is not None and any(p.transmitter_attached for p in self.ports) != (
                self.transmitter_serial != 0):
            out.append("FBB status and the transmitter serial number disagree on the transmitter")
        return out

    @property
    def flags(self) -> SensorFlags:
        """Record flags implied by this health (error code + missing transmitter)."""
        f = SensorFlags.NONE
        if self.error is not None:
            f |= self.error.flags
        if not self.transmitter_attached:
            f |= SensorFlags.TRANSMITTER_NOT_ATTACHED
        return f

    def _error_ports(self) -> tuple[set[int], str] | None:
        """The ports a pending sensor condition belongs to, when the unit says which; None: all of them.

        A port's own status word with its error bit set names it (unverified on a trakSTAR); error 5
        ("sensor not connected") belongs to the ports whose sensor serial number reads 0.
        """
        if self.port_status is not None:
            flagged = {p for p, sw in self.port_status.items() if sw.error}
            if flagged and len(flagged) < len(self.port_status):
                return flagged, "by their status words"
        if self.error is not None and self.error.flags & SensorFlags.NOT_ATTACHED and self.sensor_serials:
            absent = {p for p, serial in self.sensor_serials.items() if not serial}
            if absent:
                return absent, "by their sensor serial numbers"
        return None

    def port_flags(self, port: int) -> SensorFlags:
        """Flags for one port's records.

        An error code flags every port of the unit (the expanded error byte names no sensor, Flock
        guide p.121), unless the ports' own status words single out the ports it belongs to. A port
        without a sensor gets NOT_ATTACHED, a missing transmitter TRANSMITTER_NOT_ATTACHED everywhere.
        """
        absent = SensorFlags.NOT_ATTACHED | SensorFlags.TRANSMITTER_NOT_ATTACHED
        f = SensorFlags.NONE
        if self.error is not None:
            which = self._error_ports()
            if which is None or port in which[0]:
                f |= self.error.flags & ~absent  # presence comes from the serial numbers, which are current
        if not self.transmitter_attached:
            f |= SensorFlags.TRANSMITTER_NOT_ATTACHED
        if port not in self.attached_ports:
            f |= SensorFlags.NOT_ATTACHED
        return f

    def problems(self) -> list[str]:
        """Human lines, one per problem, for the status CLI and logs."""
        out = []
        if self.earlier_error is not None:
            out.append(f"earlier warning {self.earlier_error.code}: {self.earlier_error.text} (cleared)")
        if self.error is not None:
            which = self._error_ports()
            where = (f" (slave at FBB address {self.error_address})" if self.error_address else
                     f" (port(s) {sorted(which[0])}, {which[1]})" if which else "")
            out.append(f"{'fatal error' if self.error.fatal else 'warning'} {self.error.code}{where}: "
                       f"{self.error.text}")
        if not self.transmitter_attached:
            out.append("transmitter not attached")
        if self.status.sleeping:
            out.append("unit is asleep (SLEEP); send RUN")
        return out

    def to_json(self) -> dict[str, object]:
        s = self.status
        return {
            "status_word": f"0x{s.raw:04x}",
            "status": {
                "master": s.master, "initialized": s.initialized, "error": s.error, "running": s.running,
                "host_sync": s.host_sync, "expanded_addressing": s.expanded_addressing,
                "no_sync": s.no_sync, "factory_test": s.factory_test, "xoff": s.xoff,
                "sleeping": s.sleeping, "streaming": s.streaming,
                "format": s.record_format.name if s.record_format else None,
            },
            "error_code": self.error.code if self.error else 0,
            "error_text": self.error.text if self.error else None,
            "error_fatal": self.error.fatal if self.error else False,
            "error_address": self.error_address,
            "attached_ports": list(self.attached_ports),
            "sensor_serials": ({str(p): v for p, v in sorted(self.sensor_serials.items())}
                               if self.sensor_serials is not None else None),
            "transmitter_attached": self.transmitter_attached,
            "transmitter_serial": self.transmitter_serial,
            "fbb_status": [f"0x{p.raw:02x}" for p in self.ports],
            "fbb_disagrees": self.fbb_disagrees,
            "problems": self.problems(),
        }


@dataclass
class StreamStats:
    """Counters of one unit's streams and polls since it was opened (read by the status CLI)."""

    bytes_in: int = 0
    reads: int = 0
    records: int = 0
    phase_errors: int = 0
    bytes_discarded: int = 0
    records_lost: int = 0

    def add(self, other: StreamStats) -> None:
        """Accumulate ``other`` into these counters."""
        for name in ("bytes_in", "reads", "records", "phase_errors", "bytes_discarded", "records_lost"):
            setattr(self, name, getattr(self, name) + getattr(other, name))


_DECODER_COUNTERS = ("phase_errors", "bytes_discarded", "records_lost")


WaitS = Callable[[float], None]


class TrakstarUnit:
    """One trakSTAR electronics unit (up to four sensor ports) on an open transport.

    ``clock_ns`` must be the clock the transport stamps reads with (deadlines of answers are measured
    on it); ``wait_s`` is how the unit lets time pass (reset settling): ``time.sleep`` in production, a
    virtual clock's ``sleep_s`` in tests. ``line_bytes_per_s`` is the transport's capacity (serial) or
    None (USB).
    """

    def __init__(
        self,
        transport: Transport,
        *,
        unit_index: int = 0,
        clock_ns: ClockNs = time.monotonic_ns,
        wait_s: WaitS = time.sleep,
        response_timeout_s: float = 1.0,
        line_bytes_per_s: float | None = None,
        n_ports: int = TRAKSTAR_PORTS,
    ) -> None:
        self.transport = transport
        self.unit_index = unit_index
        self._clock_ns = clock_ns
        self._wait_s = wait_s
        self.response_timeout_s = response_timeout_s
        self.line_bytes_per_s = line_bytes_per_s
        self.n_ports = n_ports
        self.config: UnitConfig | None = None
        self.active_ports: tuple[int, ...] = ()
        self.streaming = False
        self.stats = StreamStats()
        self._retired = StreamStats()  # decoder counters of finished streams
        self._decoder = None  # RecordDecoder while streaming
        self._seen_bytes_discarded = 0  # the decoder's counters as last copied into stats
        self._seen_records_lost = 0
        self._poll_counter = 0
        self._poll_decoders: dict[int, object] = {}
        self.transmitter_selected = False  # NEXT TRANSMITTER 0x30 0x00 was sent (0x30 0xFF at close)
        self.notes: list[str] = []  # what configure() found that the self-test and the log should say
        self.status_word_shows_format: bool | None = None  # the Flock status word layout held at configure()

    @property
    def description(self) -> str:
        return f"unit {self.unit_index} ({self.transport.description})"

    def now_ns(self) -> int:
        """The unit's clock (the one its transport stamps reads with)."""
        return self._clock_ns()

    # -- low-level exchange ----------------------------------------------------------------------

    def send(self, data: bytes) -> None:
        """Write command bytes."""
        self.transport.write(data, self.response_timeout_s)

    def _read_exact(self, n: int, what: str, timeout_s: float | None = None) -> tuple[bytes, int]:
        """Exactly ``n`` answer bytes (and the arrival ns of the last); extra bytes are a protocol error."""
        timeout = self.response_timeout_s if timeout_s is None else timeout_s
        deadline = self._clock_ns() + int(timeout * 1e9)
        buf = bytearray()
        host_ns = 0
        while len(buf) < n:
            left_s = (deadline - self._clock_ns()) / 1e9
            if left_s <= 0:
                break
            try:
                # ask for more than the answer: bytes beyond it in the same transfer are detected
                data, host_ns = self.transport.read(4096, left_s)
            except TransportTimeout:
                break
            buf += data
        if len(buf) < n:
            raise TrakstarTimeoutError(
                f"{self.description}: no complete answer to {what} within {timeout:.3f} s "
                f"(got {len(buf)} of {n} bytes{': ' + buf.hex() if buf else ''}); is the unit on, "
                "awake and at this baud rate?")
        if len(buf) > n:
            raise TrakstarProtocolError(
                f"{self.description}: {what} answered {len(buf)} bytes, expected {n}: {bytes(buf).hex()} "
                "(still streaming, or garbage on the line)")
        return bytes(buf), host_ns

    def examine(self, param: Param, port: int | None = None) -> bytes:
        """EXAMINE VALUE: send the request, return the raw answer of ``response_size(param)`` bytes."""
        if self.streaming:
            raise ConfigurationError(f"{self.description}: stop the stream before EXAMINE VALUE "
                                     "(its answer would be lost among the records)")
        self.send(commands.examine(param, port))
        where = f" of port {port}" if port is not None else ""
        data, _ = self._read_exact(commands.response_size(param), f"EXAMINE {Param(param).name}{where}")
        return data

    def _parse(self, param: Param, parse: Callable[[bytes], _T], port: int | None = None) -> _T:
        data = self.examine(param, port)
        try:
            return parse(data)
        except ValueError as exc:
            raise TrakstarProtocolError(f"{self.description}: garbage answer to EXAMINE {param.name}: {exc}") from exc

    def change(self, param: Param, data: bytes, port: int | None = None) -> None:
        """CHANGE VALUE (no answer on the wire)."""
        self.send(commands.change(param, data, port))

    # -- session ---------------------------------------------------------------------------------

    def open(self) -> UnitIdentity:
        """Bring the unit to a known state: stop any stream, drop stale bytes, read who it is.

        Raises ``TrakstarFatalError`` when the unit reports a fatal error code (reset it), a timeout
        when it does not answer, a protocol error when its answer is not a model name.
        """
        self.send(commands.stop_stream())
        self.streaming = False
        self.drain()
        identity = self.identity()
        self.check_error()
        return identity

    def reset(self, settle_s: float = RESET_SETTLE_S) -> None:
        """RESET 'b', wait for the unit to come back, drop what it sent while resetting."""
        self.send(commands.reset())
        self.streaming = False
        self._retire_decoder()
        self.config = None  # the unit is back at its power-on settings: configure() again
        self.active_ports = ()
        self._poll_decoders.clear()
        self._wait_s(settle_s)
        self.drain()

    def model_id(self) -> str:
        """The unit's model string (EXAMINE 0x0F; 10 bytes, Flock guide p.120; a trakSTAR's is unpublished)."""
        model = self._parse(Param.MODEL_ID, commands.parse_model_id)
        if not model or not model.isprintable():
            raise TrakstarProtocolError(f"{self.description}: model id {model!r} is not a model name")
        return model

    def identity(self) -> UnitIdentity:
        """Model, revision, unit/transmitter serial numbers and the serial number of each attached sensor."""
        model = self.model_id()
        revision = self._parse(Param.REVISION, commands.parse_revision)
        unit_serial = self._parse(Param.BIRD_SERIAL_NUMBER, commands.parse_serial_number)
        tx_serial = self._parse(Param.TRANSMITTER_SERIAL_NUMBER, commands.parse_serial_number)
        sensors = {p: v for p, v in self.sensor_serials().items() if v}
        return UnitIdentity(model=model, unit_serial=unit_serial, transmitter_serial=tx_serial or None,
                            sensor_serials=sensors, revision=revision)

    def status(self) -> StatusWord:
        """The decoded status word (EXAMINE 0x00)."""
        s = self._parse(Param.STATUS, commands.parse_status_word)
        return s

    def error_code(self) -> tuple[int, int | None]:
        """(error code, slave address for error 13 else None) from EXAMINE 0x10; code 0 = no error."""
        value = self._parse(Param.EXPANDED_ERROR_CODE, commands.parse_expanded_error_code)
        return value

    def sensor_serials(self) -> dict[int, int]:
        """Serial number of the sensor on each port (EXAMINE 0x1A on 0xF1+port); 0 = no sensor."""
        return {port: self._parse(Param.SENSOR_SERIAL_NUMBER, commands.parse_serial_number, port)
                for port in range(self.n_ports)}

    def transmitter_serial(self) -> int:
        """Serial number of the transmitter (EXAMINE 0x1B); 0 = no transmitter."""
        return self._parse(Param.TRANSMITTER_SERIAL_NUMBER, commands.parse_serial_number)

    def fbb_status(self) -> tuple[FbbDeviceStatus, ...]:
        """FBB status of each of the unit's ports (accessible, running, sensor present, transmitter)."""
        return tuple(self._parse(Param.FBB_STATUS, commands.parse_fbb_status)[: self.n_ports])

    def attached_ports(self) -> tuple[int, ...]:
        """The 0-based ports with a sensor plugged in (non-zero sensor serial number)."""
        return tuple(p for p, serial in self.sensor_serials().items() if serial)

    def health(self, first_error: tuple[int, int | None] | None = None) -> UnitHealth:
        """Status word, pending error code and port states, decoded (reading the error clears it).

        ``first_error``: an error code the caller has just read (``error_code()``), so that reading it
        here again does not lose a warning that the first read cleared.
        """
        status = self.status()
        code, address = first_error if first_error is not None else self.error_code()
        earlier = None
        if code and not error_info(code).fatal:
            # A warning stays pending until read, so the first read may describe a condition that has
            # since ended; a condition that lasts is raised again, so the second read is the current one.
            earlier = error_info(code)
            code, address = self.error_code()
            if code and code == earlier.code:
                earlier = None
        ports = self.fbb_status()
        serials = self.sensor_serials()
        port_status = None
        if code and self.active_ports:
            port_status = {p: self._parse(Param.STATUS, commands.parse_status_word, p) for p in self.active_ports}
        return UnitHealth(status=status, error=error_info(code) if code else None,
                          error_address=address if code else None, ports=ports, earlier_error=earlier,
                          sensor_serials=serials, transmitter_serial=self.transmitter_serial(),
                          port_status=port_status)

    def check_error(self) -> ErrorCodeInfo | None:
        """Read the pending error code; raise ``TrakstarFatalError`` for a fatal one, return a warning."""
        code, address = self.error_code()
        if code == 0:
            return None
        info = error_info(code)
        if info.fatal:
            raise TrakstarFatalError(code, address)
        _log.warning("%s: warning %d: %s", self.description, code, info.text)
        return info

    def rate_hz(self) -> float:
        """The measurement rate in Hz (EXAMINE 0x07)."""
        value = self._parse(Param.MEASUREMENT_RATE, commands.parse_rate_hz)
        return value

    def range_in(self) -> int:
        """The position range in inch (36 or 72)."""
        value = self._parse(Param.POSITION_SCALING, commands.parse_range_in)
        return value

    # -- configuration ---------------------------------------------------------------------------

    def configure(self, config: UnitConfig, *, fbb_auto_config: bool = True) -> UnitHealth:
        """Apply ``config`` and verify it took: FBB set-up, transmitter, rate, range, hemisphere, format.

        The order follows the public record: FBB auto-config first, with 600 ms before and after it
        (Flock guide p.130; flock.c resets its cached formats after it, so the ports are set up after
        it); the transmitter selected when the status word does not show it running (atc3dg-linux
        sends NEXT TRANSMITTER 0x30 0x00 at start); hemisphere by CHANGE VALUE so it can be examined
        (guide p.123); each port's format proven by one POINT record of the right size, not by the
        status word, whose meaning on a trakSTAR is unverified. Group mode (streaming) reports every
        attached sensor, so the configured ports must be exactly the attached ones.

        ``fbb_auto_config=False`` skips the FBB set-up (and its 1.2 s): for a unit this session already
        configured, changing only formats or mode. Refuses (``ConfigurationError``) a port without a
        sensor, no sensor at all, a missing transmitter, or a stream the line cannot carry; raises
        ``TrakstarFatalError`` for a fatal error code. Returns the health read after configuring.
        """
        if self.streaming:
            self.stop_streaming()
        self._poll_decoders.clear()  # decoders of the previous format would misread the new records
        self.notes = []
        health = self.health()
        if health.error is not None and health.error.fatal:
            raise TrakstarFatalError(health.error.code, health.error_address)
        if not health.transmitter_attached:
            raise ConfigurationError(f"{self.description}: no transmitter attached (its serial number, EXAMINE "
                                     "0x1B, reads 0); plug in the transmitter and power-cycle the unit")
        attached = health.attached_ports
        ports = config.ports if config.ports is not None else attached
        if not ports:
            raise ConfigurationError(f"{self.description}: no sensor attached to any port (every sensor "
                                     "serial number, EXAMINE 0x1A, reads 0)")
        missing = [p for p in ports if p not in attached]
        if missing:
            raise ConfigurationError(f"{self.description}: no sensor on port(s) {missing}; attached: "
                                     f"{list(attached)}")
        group = config.mode == "stream"
        if group:
            extra = [p for p in attached if p not in ports]
            if extra:
                raise ConfigurationError(
                    f"{self.description}: group mode streams every attached sensor, but port(s) {extra} "
                    f"have a sensor the configuration does not stream ({list(ports)}); unplug them or add "
                    "them to the configuration")
            active = tuple(sorted(ports))
            check_line_capacity(rate_hz=config.rate_hz, n_sensors=len(active), fmt=config.fmt,
                                line_bytes_per_s=self.line_bytes_per_s, group_mode=True,
                                button=config.button, description=self.transport.description)
        else:
            active = tuple(ports)
        if fbb_auto_config:
            self._wait_s(commands.FBB_AUTO_CONFIG_WAIT_S)
            self.send(commands.fbb_auto_config(config.fbb_auto_config_value))
            self._wait_s(commands.FBB_AUTO_CONFIG_WAIT_S)
        self._ensure_transmitter_running()
        self.send(commands.set_rate_hz(config.rate_hz))
        for port in active:
            self.send(commands.set_range_in(config.range_in, port))
            self.send(commands.set_hemisphere_value(config.hemisphere, port))
            self.send(commands.select_format(config.fmt, port))
            self.send(commands.set_button_mode(config.button, port))
        self.send(commands.set_group_mode(False))
        got_rate = self.rate_hz()
        if abs(got_rate - config.rate_hz) > 1.0 / 256 + 1e-9:
            raise TrakstarProtocolError(f"{self.description}: asked for {config.rate_hz:g} Hz, the unit "
                                        f"reports {got_rate:g} Hz")
        got_range = self._parse(Param.POSITION_SCALING, commands.parse_range_in, active[0])
        if got_range != config.range_in:
            raise TrakstarProtocolError(f"{self.description}: asked for a {config.range_in} in range, the "
                                        f"unit reports {got_range} in")
        got_hemisphere = self._parse(Param.HEMISPHERE, commands.parse_hemisphere, active[0])
        if got_hemisphere != config.hemisphere:
            raise TrakstarProtocolError(f"{self.description}: asked for hemisphere {config.hemisphere.name}, "
                                        f"the unit reports {got_hemisphere.name}")
        self.config = replace(config, mode="poll")  # group mode is off until the end: plain POINT answers
        self.active_ports = active
        counter = self._poll_counter
        try:
            for port in active:
                self.poll((port,))  # one record of exactly the format's size, or a protocol error naming it
        finally:
            self._poll_decoders.clear()
            self._poll_counter = counter
            self.config = None
        status = self._parse(Param.STATUS, commands.parse_status_word, active[0])
        self.status_word_shows_format = status.record_format is config.fmt
        if not self.status_word_shows_format:
            self.notes.append(
                f"port {active[0]} answers POINT in {config.fmt.name} but its status word 0x{status.raw:04x} "
                f"shows format {status.record_format.name if status.record_format else '?'}: the status word "
                "does not follow the Flock layout on this unit")
        if group:
            self.send(commands.set_group_mode(True))
        self.check_error()
        self.config = config
        self.active_ports = active
        for note in self.notes:
            _log.warning("%s: %s", self.description, note)
        return self.health()

    def _ensure_transmitter_running(self) -> None:
        """Select transmitter 0 (NEXT TRANSMITTER 0x30 0x00) when the status word shows it not running.

        atc3dg-linux sends it at start and waits up to 7 s; every API-level driver selects a
        transmitter before tracking; ChristophJud/ATC3DGTracker works without. The RUNNING bit's
        meaning on a trakSTAR is unverified, so a unit that still shows it clear is noted, not refused:
        the POINT check that follows proves whether records come.
        """
        if self.status().running:
            return
        self.send(commands.next_transmitter(0))
        self.transmitter_selected = True
        waited = 0.0
        while waited < TRANSMITTER_SELECT_WAIT_S:
            self._wait_s(_TRANSMITTER_POLL_S)
            waited += _TRANSMITTER_POLL_S
            if self.status().running:
                self.notes.append(f"the transmitter was not running; NEXT TRANSMITTER 0 started it "
                                  f"(within {waited:.1f} s)")
                return
        self.notes.append(f"the status word's RUNNING bit stays clear {TRANSMITTER_SELECT_WAIT_S:g} s after "
                          "NEXT TRANSMITTER 0 (its meaning on a trakSTAR is unverified)")

    # -- streaming and polling -------------------------------------------------------------------

    def _new_decoder(self, ports: Sequence[int], group_mode: bool):  # -> RecordDecoder
        from drivers.trakstar.decoder import (
            RecordDecoder,  # the codec module of the same package
        )

        if self.config is None:
            raise ConfigurationError(f"{self.description}: configure() first")
        return RecordDecoder(self.config.fmt, unit=self.unit_index, group_mode=group_mode,
                             ports=tuple(ports), range_in=self.config.range_in, button=self.config.button,
                             quaternion_convention=self.config.quaternion_convention,
                             matrix_convention=self.config.matrix_convention)

    def start_streaming(self) -> None:
        """STREAM '@' in group mode: records of every active port until ``stop_streaming``."""
        if self.config is None:
            raise ConfigurationError(f"{self.description}: configure() before start_streaming()")
        self._retire_decoder()
        self._decoder = self._new_decoder(self.active_ports, group_mode=True)
        self._sync_decoder_stats()
        self.send(commands.stream())
        self.streaming = True

    def stop_streaming(self) -> None:
        """Stop the stream (0x3F) and drop the records still in flight."""
        self.send(commands.stop_stream())
        self.streaming = False
        self._sync_decoder_stats()
        self._retire_decoder()
        self.drain()

    def drain(self, quiet_s: float = 0.02, max_s: float = 2.0) -> int:
        """Read and discard until the line has been quiet for ``quiet_s``; returns bytes discarded.

        Why not only ``flush_input``: after a stop command, records already in the unit's output queue
        keep arriving for a moment; a flush alone would leave them to corrupt the next answer.
        """
        discarded = self.transport.flush_input()
        deadline = self._clock_ns() + int(max_s * 1e9)
        while self._clock_ns() < deadline:
            try:
                data, _ = self.transport.read(4096, quiet_s)
            except TransportTimeout:
                return discarded
            discarded += len(data)
        raise TrakstarProtocolError(f"{self.description}: the unit kept sending for {max_s:g} s after "
                                    f"the stop command ({discarded} bytes); it does not obey commands")

    def feed(self, data: bytes, host_ns: int) -> list[TrackerRecord]:
        """Decode bytes read from a streaming unit into records (counted in ``stats``)."""
        dec = self._decoder
        if dec is None:
            raise ConfigurationError(f"{self.description}: not streaming")
        stats = self.stats
        stats.bytes_in += len(data)
        stats.reads += 1
        records = dec.feed(data, host_ns)
        stats.records += len(records)
        # the decoder's loss counters: copied only when they moved (rare; a phase error always discards
        # bytes, so bytes_discarded and records_lost together cover all three)
        if dec.bytes_discarded != self._seen_bytes_discarded or dec.records_lost != self._seen_records_lost:
            self._sync_decoder_stats()
        return records

    def _sync_decoder_stats(self) -> None:
        """Decoder counters = those of earlier streams (retired decoders) + the current decoder's."""
        dec = self._decoder
        stats, retired = self.stats, self._retired
        if dec is not None:
            phase_errors, discarded, lost = int(dec.phase_errors), int(dec.bytes_discarded), int(dec.records_lost)
        else:
            phase_errors = discarded = lost = 0
        self._seen_bytes_discarded, self._seen_records_lost = discarded, lost
        stats.phase_errors = retired.phase_errors + phase_errors
        stats.bytes_discarded = retired.bytes_discarded + discarded
        stats.records_lost = retired.records_lost + lost

    def _retire_decoder(self) -> None:
        dec = self._decoder
        if dec is not None:
            for name in _DECODER_COUNTERS:
                setattr(self._retired, name, getattr(self._retired, name) + int(getattr(dec, name, 0)))
        self._decoder = None

    def read_stream(self, timeout_s: float, max_bytes: int = 4096) -> list[TrackerRecord]:
        """One transport read of the stream, decoded. Raises the transport's typed errors."""
        data, host_ns = self.transport.read(max_bytes, timeout_s)
        return self.feed(data, host_ns)

    def poll(self, ports: Sequence[int] | None = None) -> list[TrackerRecord]:
        """POINT per sensor: one record from each port, in port order; one poll round = one counter.

        Group mode is off in polling mode, so each answer is exactly one record of the addressed port.
        """
        if self.config is None:
            raise ConfigurationError(f"{self.description}: configure() before poll()")
        if self.streaming:
            raise ConfigurationError(f"{self.description}: stop the stream before polling")
        ports = tuple(ports) if ports is not None else self.active_ports
        group = self.config.mode == "stream"  # configured for streaming: answers carry the address byte
        size = record_wire_size(self.config.fmt, group_mode=group, button=self.config.button)
        counter = self._poll_counter
        self._poll_counter += 1
        out: list[TrackerRecord] = []
        for port in ports:
            dec = self._poll_decoders.get(port)
            if dec is None:
                dec = self._poll_decoders[port] = self._new_decoder((port,), group_mode=group)
            self.send(commands.point(port))
            data, host_ns = self._read_exact(size, f"POINT of port {port}")
            self.stats.bytes_in += len(data)
            self.stats.reads += 1
            records = dec.feed(data, host_ns)
            if len(records) != 1:
                raise TrakstarProtocolError(f"{self.description}: POINT of port {port} answered {data.hex()}, "
                                            f"which is not one {self.config.fmt.name} record")
            out.append(replace(records[0], unit=self.unit_index, port=port, counter=counter))
        self.stats.records += len(out)
        return out

    def close(self) -> None:
        """Stop streaming if needed, switch off a transmitter this unit selected, close; never raises."""
        try:
            if self.streaming:
                self.send(commands.stop_stream())
            if self.transmitter_selected:
                self.send(commands.next_transmitter(0xFF))  # atc3dg-linux: atc_select_tx(0xFF) at close
                self.transmitter_selected = False
        except TrakstarError as exc:
            _log.debug("%s: stop at close failed (%s)", self.description, exc)
        self.streaming = False
        self.transport.close()
