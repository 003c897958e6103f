"""The virtual trakSTAR unit: command parser, parameter store, report generator, fault injection.

See the package docstring (``drivers.trakstar.emulator``) for the API contract. Everything here is
deterministic given the input bytes, the times passed in and the FaultPlan's seed.
"""

from __future__ import annotations

import enum
import errno
import random
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from drivers.trakstar import commands
from drivers.trakstar.commands import (
    ADDRESS_PREFIX_BASE,
    CHANGE_SIZES,
    RESPONSE_SIZES,
    Command,
    Hemisphere,
    Param,
    StatusWord,
)
from drivers.trakstar.decoder import pack_words, quantize_words
from drivers.trakstar.errors import error_info
from drivers.trakstar.motion import MotionSource, Pose, SyntheticMotion
from drivers.trakstar.types import (
    DEFAULT_MATRIX_CONVENTION,
    DEFAULT_QUATERNION_CONVENTION,
    MatrixConvention,
    QuaternionConvention,
    RecordFormat,
)

__all__ = [
    "RECORDS_PER_CYCLE",
    "CycleClock",
    "DeviceBehaviour",
    "EmulatedUnit",
    "EmulatedUnitGone",
    "FaultEvent",
    "FaultKind",
    "FaultPlan",
]

RECORDS_PER_CYCLE = 3
"""The unit reports three records per measurement cycle: rate 240 Hz -> 720 reports/s (opensurgsim, at
the ATC3DG API level; ``DeviceBehaviour.records_per_cycle`` models the raw wire's open question)."""

MAX_EMULATED_PORTS = 4
DEFAULT_RATE_HZ = 80.0
DEFAULT_MODEL_ID = "TRAKSTAR"  # the real unit's 10-character model string is unpublished
REVISION = (3, 71)  # (INT, FRA) as the unit sends them: major first (Flock guide p.112)
FBB_CONFIG_BUSY_NS = 600_000_000  # the guide's 600 ms after FBB auto-config (p.130)


@dataclass(frozen=True)
class DeviceBehaviour:
    """How the emulated unit behaves where no public source settles what a trakSTAR does.

    The defaults are what the public record says (the evidence table in docs/HARDWARE.md); every
    field is a switch the tests run both ways, so that the self-test is shown to tell them apart.
    """

    quaternion_convention: QuaternionConvention = DEFAULT_QUATERNION_CONVENTION
    matrix_convention: MatrixConvention = DEFAULT_MATRIX_CONVENTION
    group_stream: bool = True  # False: '@' ignores group mode (one port's records, no address bytes)
    records_per_cycle: int = RECORDS_PER_CYCLE  # 3 (API level, opensurgsim) or 1 (the Flock's rate)
    status_word: str = "flock"  # "flock": the Flock guide's bit layout (p.111-112); "zero": always 0x0000
    transmitter_on_at_power_on: bool = True  # False: nothing is measured until NEXT TRANSMITTER 0x30 0x00
    fbb_config_busy_ns: int = FBB_CONFIG_BUSY_NS  # input ignored this long after FBB auto-config
    # "continuous": the measurement cycle runs on through a stream stop (the sync cable's grid); "restart":
    # each STREAM starts the unit's cycle afresh at the command's instant (no public source says which)
    cycle_on_stream: str = "continuous"

    def __post_init__(self) -> None:
        if self.records_per_cycle not in (1, 3):
            raise ValueError(f"records_per_cycle must be 1 or 3, got {self.records_per_cycle}")
        if self.cycle_on_stream not in ("continuous", "restart"):
            raise ValueError(f"cycle_on_stream must be 'continuous' or 'restart', got {self.cycle_on_stream!r}")
        if self.status_word not in ("flock", "zero"):
            raise ValueError(f"status_word must be 'flock' or 'zero', got {self.status_word!r}")
        QuaternionConvention(self.quaternion_convention)
        MatrixConvention(self.matrix_convention)

    def to_json(self) -> dict[str, object]:
        return {
            "quaternion_convention": QuaternionConvention(self.quaternion_convention).value,
            "matrix_convention": MatrixConvention(self.matrix_convention).value,
            "group_stream": self.group_stream,
            "records_per_cycle": self.records_per_cycle,
            "status_word": self.status_word,
            "transmitter_on_at_power_on": self.transmitter_on_at_power_on,
            "cycle_on_stream": self.cycle_on_stream,
        }
_NS_PER_S_X256 = 256_000_000_000  # 1 s in ns x 256 (the rate word is Hz x 256)

ERR_INVALID_COMMAND = 6
ERR_NO_FBB_RESPONSE = 13
ERR_NO_SENSORS = 8
ERR_TRANSMITTER = 4
ERR_SENSOR = 5
ERR_SATURATED = 32


class EmulatedUnitGone(OSError):
    """The emulated unit was unplugged: every call fails with errno ENODEV until ``replug()``."""

    def __init__(self, name: str) -> None:
        super().__init__(errno.ENODEV, f"emulated trakSTAR {name} is unplugged")


class CycleClock:
    """The measurement-cycle grid shared by units on one sync cable.

    Report ``k`` of a unit at rate word ``w`` (Hz x 256) is due at ``origin_ns + k * 256e9 // (3 w)``
    (integer ns, no drift). Two units at the same rate with the same CycleClock report at the same
    instants, which is what the sync cable does; the motion time of a report is ``t - origin_ns``.
    """

    def __init__(self, origin_ns: int = 0) -> None:
        self.origin_ns = int(origin_ns)

    def report_time_ns(self, k: int, rate_word: int, per_cycle: int = RECORDS_PER_CYCLE) -> int:
        return self.origin_ns + (k * _NS_PER_S_X256) // (per_cycle * rate_word)

    def first_report_at_or_after(self, t_ns: int, rate_word: int, per_cycle: int = RECORDS_PER_CYCLE) -> int:
        """Smallest k whose report time is >= t_ns."""
        dt = t_ns - self.origin_ns
        k = -((-dt * per_cycle * rate_word) // _NS_PER_S_X256)
        while self.report_time_ns(k, rate_word, per_cycle) < t_ns:  # integer-division rounding guard
            k += 1
        while k > 0 and self.report_time_ns(k - 1, rate_word, per_cycle) >= t_ns:
            k -= 1
        return k


class FaultKind(enum.Enum):
    """Faults a FaultEvent can schedule (see EmulatedUnit's inject methods for their effect)."""

    PHASE_ERROR = "phase_error"  # corrupt one byte of the report (bit 7 set after byte 0 / cleared on byte 0)
    DROP_REPORT = "drop_report"  # the device skips this cycle: no bytes
    ERROR_CODE = "error_code"  # set error ``code`` (fatal codes stop measuring until RESET)
    UNPLUG_SENSOR = "unplug_sensor"
    REPLUG_SENSOR = "replug_sensor"
    SATURATE = "saturate"
    UNSATURATE = "unsaturate"
    TRANSMITTER_OFF = "transmitter_off"
    TRANSMITTER_ON = "transmitter_on"
    UNPLUG_UNIT = "unplug_unit"
    SILENCE = "silence"  # no output and no answers for ``duration_reports`` report slots (0 = forever)
    GARBAGE = "garbage"  # random bytes instead of records/answers for ``duration_reports`` slots (0 = forever)


@dataclass(frozen=True, slots=True)
class FaultEvent:
    """A fault applied when the unit reaches streaming report slot ``at_report`` (0-based, counting
    every report slot since power-on, dropped ones included)."""

    at_report: int
    kind: FaultKind
    port: int | None = None
    code: int = 0
    duration_reports: int = 1


@dataclass
class FaultPlan:
    """Scheduled faults plus random ones (``phase_error_rate``/``drop_rate`` per report, seeded)."""

    events: list[FaultEvent] = field(default_factory=list)
    phase_error_rate: float = 0.0
    drop_rate: float = 0.0
    seed: int = 0


@dataclass
class _PortState:
    fmt: RecordFormat = RecordFormat.POSITION_ANGLES
    range_in: int = 36
    hemisphere: Hemisphere = Hemisphere.FORWARD
    hemisphere_changed: Hemisphere | None = None  # set by CHANGE VALUE 0x16: the only value EXAMINE shows
    button: bool = False


class EmulatedUnit:
    """One virtual trakSTAR electronics unit with 1-4 sensor ports.

    ``receive(data, now_ns=None)`` takes host->device bytes; ``read(max_bytes, now_ns=None)`` returns
    device->host bytes produced by ``now_ns``. A missing ``now_ns`` means ``clock()`` when a clock was
    given, else the latest time the unit has seen. Thread-safe (one internal lock).
    """

    def __init__(
        self,
        n_ports: int = 1,
        *,
        rate_hz: float = DEFAULT_RATE_HZ,  # power-on measurement rate (the real unit's default is 80)
        motion: MotionSource | None = None,
        motion_sensors: Sequence[int] | None = None,
        cycle_clock: CycleClock | None = None,
        clock: Callable[[], int] | None = None,
        faults: FaultPlan | None = None,
        name: str = "unit0",
        serial_number: int = 1001,
        sensor_serials: Sequence[int] | None = None,
        transmitter_serial: int = 5001,
        model_id: str = DEFAULT_MODEL_ID,
        reset_settle_ns: int = 0,
        max_buffer_bytes: int = 1 << 20,
        behaviour: DeviceBehaviour | None = None,
    ) -> None:
        if not 1 <= n_ports <= MAX_EMULATED_PORTS:
            raise ValueError(f"an emulated trakSTAR has 1..{MAX_EMULATED_PORTS} sensor ports, got {n_ports}")
        self.name = name
        self.n_ports = n_ports
        self.behaviour = behaviour if behaviour is not None else DeviceBehaviour()
        self._per_cycle = self.behaviour.records_per_cycle
        self.motion: MotionSource = motion if motion is not None else SyntheticMotion(max(n_ports, 1))
        sensors = tuple(motion_sensors) if motion_sensors is not None else tuple(range(n_ports))
        if len(sensors) != n_ports:
            raise ValueError(f"motion_sensors needs one motion sensor per port ({n_ports}), got {sensors}")
        for s in sensors:
            if not 0 <= s < self.motion.n_sensors:
                raise ValueError(f"motion sensor {s} is not in the motion source (0..{self.motion.n_sensors - 1})")
        self.motion_sensors = sensors
        self.cycle_clock = cycle_clock if cycle_clock is not None else CycleClock(0)
        self._grid = self.cycle_clock  # the report instants: the shared grid, or this unit's since its STREAM
        self.clock = clock
        self.faults = faults if faults is not None else FaultPlan()
        self.serial_number = serial_number
        self.sensor_serials = tuple(sensor_serials) if sensor_serials is not None else tuple(
            2001 + 10 * (serial_number % 100) + p for p in range(n_ports)
        )
        self.transmitter_serial = transmitter_serial
        self.model_id = model_id
        self.reset_settle_ns = reset_settle_ns
        self.max_buffer_bytes = max_buffer_bytes
        self._lock = threading.RLock()
        self._rng = random.Random(self.faults.seed)
        self._events: dict[int, list[FaultEvent]] = {}
        for ev in self.faults.events:
            self._events.setdefault(ev.at_report, []).append(ev)
        # hardware conditions (survive RESET)
        self.connected = True
        self.attached = [True] * n_ports
        self.saturated = [False] * n_ports
        self.transmitter_attached = True
        # statistics
        self.reports_sent = 0
        self.records_sent = 0
        self.reports_dropped = 0
        self.phase_errors_injected = 0
        self.overflow_bytes = 0
        self.corruption_log: list[tuple[int, int]] = []  # (report slot, byte offset in the report) per phase error
        self.report_slot = 0  # streaming report slots since power-on (FaultEvent.at_report counts these)
        self._now_ns = clock() if clock is not None else 0
        self._encode_cache: dict[tuple, bytes] = {}
        self._report_cache: dict[tuple, bytes] = {}
        self._config_version = 0  # bumped by anything that changes report bytes (commands, conditions)
        self._report_cache_version = -1
        self._default_rate_word = int(commands.parse_word(commands.encode_rate_hz(rate_hz)))
        self._power_on(self._now_ns)

    # ----------------------------------------------------------------------------------------------
    # state

    def _power_on(self, now_ns: int) -> None:
        self._ports = [_PortState() for _ in range(self.n_ports)]
        self.rate_word = self._default_rate_word
        self.group_mode = False
        self.active_ports = list(range(self.n_ports))
        # group mode reports the ports that had a sensor at power-on or at the last FBB auto-config (a
        # sensor pulled later stays in the report, with a zero pose)
        self.group_ports = [q for q in range(self.n_ports) if self.attached[q]]
        self.streaming = False
        self.stream_port = 0
        self.sleeping = False
        self.transmitter_running = self.behaviour.transmitter_on_at_power_on
        self._fatal = 0
        self._error: tuple[int, int] | None = None
        self._params: dict[int, bytes] = {}
        self._in = bytearray()
        self._out = bytearray()
        self._next_k = 0
        self._silent_until: int | None = None  # report slot; -1 = forever
        self._garbage_until: int | None = None
        self._settle_until_ns = now_ns
        self._corrupt_next = 0
        self._drop_next = 0

    def set_rate_hz(self, rate_hz: float) -> None:
        """Set the measurement rate directly (as CHANGE VALUE 0x07 would)."""
        with self._lock:
            self._set_rate_word(int(commands.parse_word(commands.encode_rate_hz(rate_hz))), self._now_ns)

    @property
    def rate_hz(self) -> float:
        return self.rate_word / 256.0

    @property
    def report_period_ns(self) -> float:
        return _NS_PER_S_X256 / (self._per_cycle * self.rate_word)

    @property
    def measuring(self) -> bool:
        """The transmitter runs and the unit produces poses (not asleep, no fatal error)."""
        return self.transmitter_running and not self.sleeping and not self._fatal

    def _set_rate_word(self, word: int, now_ns: int) -> None:
        self.rate_word = word
        if self.streaming:
            self._next_k = self._grid.first_report_at_or_after(now_ns, word, self._per_cycle)

    # ----------------------------------------------------------------------------------------------
    # fault injection (immediate); FaultPlan events call the same methods

    def inject_error(self, code: int, port: int | None = None) -> None:
        """Raise error ``code`` (fatal codes stop measuring until RESET); readable via EXAMINE 0x0A/0x10."""
        info = error_info(code)
        with self._lock:
            if info.fatal:
                self._fatal = code
                self._error = (code, 0 if port is None else port + 1)
            else:
                self._error = (code, 0 if port is None else port + 1)

    def unplug_sensor(self, port: int) -> None:
        """The sensor of ``port`` is pulled: its records carry a zero pose, error 5 is raised."""
        with self._lock:
            self.attached[self._check_port(port)] = False
            self._config_version += 1

    def replug_sensor(self, port: int) -> None:
        with self._lock:
            self.attached[self._check_port(port)] = True
            self._config_version += 1

    def set_saturated(self, port: int, saturated: bool = True) -> None:
        """The sensor of ``port`` saturates (too close to the transmitter / metal): error 32 is raised."""
        with self._lock:
            self.saturated[self._check_port(port)] = saturated

    def set_transmitter_attached(self, attached: bool) -> None:
        """Without a transmitter every record carries a zero pose and error 4 is raised."""
        with self._lock:
            self.transmitter_attached = attached
            self._config_version += 1

    def unplug(self) -> None:
        """The whole unit disappears: receive/read raise EmulatedUnitGone (errno ENODEV)."""
        with self._lock:
            self.connected = False

    def replug(self, now_ns: int | None = None) -> None:
        """The unit comes back, freshly powered on (default settings, not streaming)."""
        with self._lock:
            now = self._time(now_ns)
            self.connected = True
            self._power_on(now)
            self._config_version += 1

    def go_silent(self, silent: bool = True) -> None:
        """Stop answering and streaming (a hung unit / a cut serial line) until called with False."""
        with self._lock:
            self._silent_until = -1 if silent else None

    def set_garbage(self, garbage: bool = True) -> None:
        """Answer and stream random bytes instead of valid data until called with False."""
        with self._lock:
            self._garbage_until = -1 if garbage else None

    def corrupt_next_reports(self, n: int = 1) -> None:
        """Corrupt one byte in each of the next ``n`` streamed reports (phase errors)."""
        with self._lock:
            self._corrupt_next += n

    def drop_next_reports(self, n: int = 1) -> None:
        """Skip the next ``n`` measurement reports (the device misses cycles)."""
        with self._lock:
            self._drop_next += n

    def _check_port(self, port: int) -> int:
        if not 0 <= port < self.n_ports:
            raise ValueError(f"{self.name} has ports 0..{self.n_ports - 1}, got {port}")
        return port

    # ----------------------------------------------------------------------------------------------
    # the two-call interface

    def receive(self, data: bytes, now_ns: int | None = None) -> None:
        """Bytes from the host; commands take effect at ``now_ns`` (after the reports due by then)."""
        with self._lock:
            if not self.connected:
                raise EmulatedUnitGone(self.name)
            now = self._time(now_ns)
            self._advance(now)
            if not self.connected:  # unplugged by a scheduled fault just now
                raise EmulatedUnitGone(self.name)
            if self._silent_until is not None or now < self._settle_until_ns:
                return  # a silent or resetting unit ignores input
            self._in += data
            self._parse_input(now)

    def read(self, max_bytes: int, now_ns: int | None = None) -> bytes:
        """Up to ``max_bytes`` of what the unit has produced by ``now_ns`` (oldest first)."""
        with self._lock:
            if not self.connected:
                raise EmulatedUnitGone(self.name)
            now = self._time(now_ns)
            self._advance(now)
            if not self.connected:  # unplugged by a scheduled fault just now: the transfer fails
                raise EmulatedUnitGone(self.name)
            n = min(max_bytes, len(self._out))
            chunk = bytes(self._out[:n])
            del self._out[:n]
            return chunk

    def pending_output(self, now_ns: int | None = None) -> int:
        """Bytes ready to read by ``now_ns``."""
        with self._lock:
            if not self.connected:
                return 0
            self._advance(self._time(now_ns))
            return len(self._out)

    def next_report_ns(self) -> int | None:
        """When the next streamed report is due (None when not streaming): a reader's wake-up time."""
        with self._lock:
            if not self.streaming or not self.connected:
                return None
            return self._grid.report_time_ns(self._next_k, self.rate_word, self._per_cycle)

    def _time(self, now_ns: int | None) -> int:
        if now_ns is None:
            now_ns = self.clock() if self.clock is not None else self._now_ns
        self._now_ns = max(self._now_ns, now_ns)
        return now_ns

    # ----------------------------------------------------------------------------------------------
    # output

    def _emit(self, data: bytes) -> None:
        self._out += data
        excess = len(self._out) - self.max_buffer_bytes
        if excess > 0:  # the device's buffer overflows: oldest bytes are lost (counted)
            del self._out[:excess]
            self.overflow_bytes += excess

    def _advance(self, now_ns: int) -> None:
        """Generate every streamed report due by ``now_ns``."""
        if not self.streaming:
            return
        rw = self.rate_word
        cc = self._grid
        per_cycle = self._per_cycle
        while True:
            t = cc.report_time_ns(self._next_k, rw, per_cycle)
            if t > now_ns:
                break
            self._next_k += 1
            self._stream_report(t)
            if not self.streaming:
                return

    def _stream_report(self, t_ns: int) -> None:
        slot = self.report_slot
        self.report_slot += 1
        for ev in self._events.pop(slot, ()):
            self._apply_event(ev, slot, t_ns)
        if not self.streaming:
            return
        if self._silent_until is not None:
            if self._silent_until == -1 or slot < self._silent_until:
                return
            self._silent_until = None
        if not self.measuring or t_ns < self._settle_until_ns:
            return
        drop = False
        if self._drop_next:
            self._drop_next -= 1
            drop = True
        elif self.faults.drop_rate and self._rng.random() < self.faults.drop_rate:
            drop = True
        if drop:
            self.reports_dropped += 1
            return
        if self.group_mode and self.behaviour.group_stream:
            report = self._report_bytes(t_ns, None)
        else:  # no group mode, or a unit that ignores it while streaming: one port, no address bytes
            report = self._report_bytes(t_ns, self.stream_port, group=False)
        if not report:
            return
        if self._garbage_until is not None:
            if self._garbage_until == -1 or slot < self._garbage_until:
                report = bytes(self._rng.randrange(256) for _ in range(len(report)))
            else:
                self._garbage_until = None
        corrupt = False
        if self._corrupt_next:
            self._corrupt_next -= 1
            corrupt = True
        elif self.faults.phase_error_rate and self._rng.random() < self.faults.phase_error_rate:
            corrupt = True
        if corrupt:
            report = self._corrupt(report, slot)
        self.reports_sent += 1
        self._emit(report)

    def _corrupt(self, report: bytes, slot: int) -> bytes:
        """Break phasing in one byte: set bit 7 on a non-first byte, or clear it on a first byte."""
        self.phase_errors_injected += 1
        b = bytearray(report)
        i = self._rng.randrange(len(b))
        self.corruption_log.append((slot, i))
        b[i] ^= 0x80  # a first byte loses its phasing bit, any other byte gains one
        return bytes(b)

    def _apply_event(self, ev: FaultEvent, slot: int, t_ns: int) -> None:
        k = ev.kind
        if k is FaultKind.PHASE_ERROR:
            self._corrupt_next += 1
        elif k is FaultKind.DROP_REPORT:
            self._drop_next += max(ev.duration_reports, 1)
        elif k is FaultKind.ERROR_CODE:
            self.inject_error(ev.code, ev.port)
        elif k is FaultKind.UNPLUG_SENSOR:
            self.unplug_sensor(ev.port or 0)
        elif k is FaultKind.REPLUG_SENSOR:
            self.replug_sensor(ev.port or 0)
        elif k is FaultKind.SATURATE:
            self.set_saturated(ev.port or 0, True)
        elif k is FaultKind.UNSATURATE:
            self.set_saturated(ev.port or 0, False)
        elif k is FaultKind.TRANSMITTER_OFF:
            self.set_transmitter_attached(False)
        elif k is FaultKind.TRANSMITTER_ON:
            self.set_transmitter_attached(True)
        elif k is FaultKind.UNPLUG_UNIT:
            self.connected = False
            self.streaming = False
        elif k is FaultKind.SILENCE:
            self._silent_until = -1 if ev.duration_reports == 0 else slot + ev.duration_reports
        elif k is FaultKind.GARBAGE:
            self._garbage_until = -1 if ev.duration_reports == 0 else slot + ev.duration_reports

    def _assert_conditions(self, ports: Sequence[int]) -> None:
        """Hardware conditions keep (re)raising their warning while they last."""
        if self._error is not None:
            return
        if not self.transmitter_attached:
            self._error = (ERR_TRANSMITTER, 0)
            return
        for p in ports:
            if not self.attached[p]:
                self._error = (ERR_SENSOR, p + 1)
                return
        for p in ports:
            if self.saturated[p]:
                self._error = (ERR_SATURATED, p + 1)
                return

    def _report_bytes(self, t_ns: int, port: int | None, group: bool | None = None) -> bytes:
        """One report: the record of ``port``, or (port None, group mode) of every attached port."""
        group = self.group_mode if group is None else group
        ports = self.group_ports if port is None else [port]
        self._assert_conditions(ports)
        self.records_sent += len(ports)
        t_motion = t_ns - self.cycle_clock.origin_ns
        row = self.motion.row_index(t_motion)
        if row is not None:  # a recording repeats each row for several reports: reuse the bytes
            key = (row, port, group)
            if self._report_cache_version != self._config_version:
                self._report_cache.clear()
                self._report_cache_version = self._config_version
            cached = self._report_cache.get(key)
            if cached is not None:
                return cached
        report = b"".join(self._record_bytes(p, t_motion, row, group) for p in ports)
        if row is not None:
            if len(self._report_cache) > 100_000:
                self._report_cache.clear()
            self._report_cache[key] = report
        return report

    def _record_bytes(self, port: int, t_motion_ns: int, row: int | None, group: bool) -> bytes:
        ps = self._ports[port]
        zero = not (self.attached[port] and self.transmitter_attached)
        sensor = self.motion_sensors[port]
        key = (sensor, row, ps.fmt, ps.range_in, ps.button, zero) if row is not None or zero else None
        b = self.behaviour
        body = self._encode_cache.get(key) if key is not None else None
        if body is None:
            if zero:
                pose = Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            else:
                pose = self.motion.pose(sensor, t_motion_ns)
            words = quantize_words(ps.fmt, position_mm=pose.position_mm, angles_deg=pose.angles_deg,
                                   range_in=ps.range_in, quaternion_convention=b.quaternion_convention,
                                   matrix_convention=b.matrix_convention)
            body = pack_words(words, button=0 if ps.button else None)
            if key is not None:
                if len(self._encode_cache) > 200_000:
                    self._encode_cache.clear()
                self._encode_cache[key] = body
        return body + bytes((port + 1,)) if group else body

    # ----------------------------------------------------------------------------------------------
    # input

    def _parse_input(self, now_ns: int) -> None:
        buf = self._in
        i = 0
        n = len(buf)
        while i < n:
            j = i
            port: int | None = None
            b = buf[j]
            if ADDRESS_PREFIX_BASE <= b <= 0xFE:
                port = b - ADDRESS_PREFIX_BASE
                j += 1
                if j >= n:
                    break
                b = buf[j]
            need = self._arg_len(b, buf, j)
            if need is None:
                break  # wait for the rest of the command
            args = bytes(buf[j + 1 : j + 1 + need])
            i = j + 1 + need
            if port is not None and port >= self.n_ports:
                if port < MAX_EMULATED_PORTS and b == Command.EXAMINE_VALUE and args[:1] == bytes(
                        (Param.SENSOR_SERIAL_NUMBER,)):
                    self._emit(commands.encode_serial_number(0))  # a trakSTAR's empty port: serial 0
                    continue
                self._error = (ERR_NO_FBB_RESPONSE, port + 1)
                continue
            self._execute(b, port, args, now_ns)
            if not self.connected or now_ns < self._settle_until_ns:
                i = n  # a reset discards what follows in the same write
                break
        del buf[:i]

    @staticmethod
    def _arg_len(cmd: int, buf: bytearray, j: int) -> int | None:
        """Argument bytes after command byte buf[j]; None when more bytes are needed to know/complete."""
        avail = len(buf) - j - 1
        if cmd == Command.EXAMINE_VALUE:
            need = 1
        elif cmd == Command.CHANGE_VALUE:
            if avail < 1:
                return None
            need = 1 + CHANGE_SIZES.get(buf[j + 1], 0)
        elif cmd == Command.HEMISPHERE:
            need = 2
        elif cmd in (Command.BUTTON_MODE, Command.NEXT_TRANSMITTER):
            need = 1
        else:
            need = 0
        return need if avail >= need else None

    def _ports_for(self, port: int | None) -> list[int]:
        return list(range(self.n_ports)) if port is None else [port]

    def _execute(self, cmd: int, port: int | None, args: bytes, now_ns: int) -> None:
        self._config_version += 1  # any command may change what a report looks like
        if self._garbage_until is not None and cmd in (Command.EXAMINE_VALUE, Command.POINT, Command.BUTTON_READ):
            size = self._answer_size(cmd, port, args)
            self._emit(bytes(self._rng.randrange(128, 256) for _ in range(size)))
            return
        if cmd == Command.POINT:
            self.streaming = False
            if not self.measuring:
                return
            p = None if (self.group_mode and port is None) else (port if port is not None else 0)
            self._emit(self._report_bytes(now_ns, p))
        elif cmd == Command.STREAM:
            if self._fatal:
                return
            self.streaming = True
            self.stream_port = port if port is not None else 0
            if self.behaviour.cycle_on_stream == "restart":
                self._grid = CycleClock(now_ns)
            self._next_k = self._grid.first_report_at_or_after(now_ns, self.rate_word, self._per_cycle)
        elif cmd == Command.STOP_STREAM:
            self.streaming = False
        elif cmd == Command.RUN:
            self.sleeping = False
        elif cmd == Command.SLEEP:
            self.sleeping = True
        elif cmd == Command.NEXT_TRANSMITTER:
            self.transmitter_running = args[0] != 0xFF
        elif cmd == Command.RESET:
            hw = (self.attached, self.saturated, self.transmitter_attached)
            self._power_on(now_ns)
            self.attached, self.saturated, self.transmitter_attached = hw
            self._settle_until_ns = now_ns + self.reset_settle_ns
        elif cmd in commands.FORMAT_COMMANDS:
            for p in self._ports_for(port):
                self._ports[p].fmt = RecordFormat(cmd)
        elif cmd == Command.HEMISPHERE:
            try:
                h = Hemisphere(commands.parse_word(args))
            except ValueError:
                self._error = (ERR_INVALID_COMMAND, 0)
                return
            for p in self._ports_for(port):
                self._ports[p].hemisphere = h
        elif cmd == Command.BUTTON_MODE:
            for p in self._ports_for(port):
                self._ports[p].button = bool(args[0])
        elif cmd == Command.BUTTON_READ:
            self._emit(b"\x00")
        elif cmd == Command.EXAMINE_VALUE:
            self._examine(args[0], port)
        elif cmd == Command.CHANGE_VALUE:
            self._change(args[0], args[1:], port, now_ns)
        elif cmd in (Command.XON, Command.XOFF, Command.FBB_RESET):
            pass  # no flow control / FBB bus to emulate
        else:
            self._error = (ERR_INVALID_COMMAND, 0)

    def _answer_size(self, cmd: int, port: int | None, args: bytes) -> int:
        if cmd == Command.EXAMINE_VALUE:
            return RESPONSE_SIZES.get(args[0], 1)
        if cmd == Command.BUTTON_READ:
            return 1
        ports = self.group_ports if (self.group_mode and port is None) else [port or 0]
        ps = self._ports[ports[0]]
        from drivers.trakstar.decoder import record_size

        return len(ports) * record_size(ps.fmt, self.group_mode, ps.button)

    def _examine(self, param: int, port: int | None) -> None:
        try:
            p = Param(param)
        except ValueError:
            self._error = (ERR_INVALID_COMMAND, 0)
            return
        ps = self._ports[port if port is not None else 0]
        if p is Param.STATUS:
            if port is None:
                self._assert_conditions(self.active_ports)
                err = bool(self._fatal) or self._error is not None
            else:  # a port's own word: its own conditions (the Flock keeps one status word per Bird)
                err = bool(self._fatal) or not self.attached[port] or self.saturated[port] or not self.transmitter_attached
            sw = StatusWord.build(
                streaming=self.streaming,
                fmt=ps.fmt,
                sleeping=self.sleeping,
                running=self.measuring,
                error=err,
                master=port in (None, 0),
            )
            out = commands.encode_status_word(sw) if self.behaviour.status_word == "flock" else bytes(2)
        elif p is Param.REVISION:
            out = commands.encode_revision(*REVISION)
        elif p is Param.CRYSTAL_SPEED:
            out = commands.encode_word(40)
        elif p is Param.POSITION_SCALING:
            out = commands.encode_range_in(ps.range_in)
        elif p is Param.MEASUREMENT_RATE:
            out = commands.encode_word(self.rate_word)
        elif p in (Param.ERROR_CODE, Param.EXPANDED_ERROR_CODE):
            self._assert_conditions(self.active_ports)
            code, addr = self._error if self._error is not None else (0, 0)
            if self._fatal:
                code, addr = self._fatal, self._error[1] if self._error else 0
            elif self._error is not None:
                self._error = None  # reading a warning clears it
            # the expanded byte: the slave address for error 13, factory diagnostics otherwise (guide p.121);
            # the emulator puts the port there too, which a driver must not read as an address
            out = bytes((code,)) if p is Param.ERROR_CODE else bytes((code, addr))
        elif p is Param.MODEL_ID:
            out = commands.encode_model_id(self.model_id)
        elif p is Param.FBB_ADDRESS:
            out = bytes(((port or 0) + 1,))
        elif p is Param.HEMISPHERE:
            # guide p.123 note 3: only a value CHANGEd by CHANGE VALUE can be EXAMINEd ('L' sets it unseen)
            shown = ps.hemisphere_changed if ps.hemisphere_changed is not None else Hemisphere.FORWARD
            out = commands.encode_word(int(shown))
        elif p is Param.BIRD_SERIAL_NUMBER:
            out = commands.encode_serial_number(self.serial_number)
        elif p is Param.SENSOR_SERIAL_NUMBER:  # 0 without a sensor: how trakSTAR drivers detect presence
            out = commands.encode_serial_number(self.sensor_serials[port or 0] if self.attached[port or 0] else 0)
        elif p is Param.TRANSMITTER_SERIAL_NUMBER:
            out = commands.encode_serial_number(self.transmitter_serial if self.transmitter_attached else 0)
        elif p is Param.GROUP_MODE:
            out = bytes((1 if self.group_mode else 0,))
        elif p is Param.FBB_STATUS:
            attached = [q for q in range(self.n_ports) if self.attached[q]]
            out = commands.encode_fbb_status(
                attached, self.n_ports, running=not self.sleeping and not self._fatal, transmitter=self.transmitter_attached
            )
        elif p is Param.FBB_AUTO_CONFIG:
            out = bytes((0, len(self.group_ports), 0, 0, 0))  # layout unverified (see commands.Param)
        else:
            out = self._params.get(p, bytes(RESPONSE_SIZES[p]))
        assert len(out) == RESPONSE_SIZES[p], (p, out)
        self._emit(out)

    def _change(self, param: int, data: bytes, port: int | None, now_ns: int) -> None:
        try:
            p = Param(param)
            commands.change_size(p)
        except ValueError:
            self._error = (ERR_INVALID_COMMAND, 0)
            return
        if p is Param.MEASUREMENT_RATE:
            word = commands.parse_word(data)
            if not commands.MIN_RATE_HZ * 256 <= word <= commands.MAX_RATE_HZ * 256:
                self._error = (ERR_INVALID_COMMAND, 0)
                return
            self._set_rate_word(word, now_ns)
        elif p is Param.POSITION_SCALING:
            value = commands.parse_word(data)
            if value not in (0, 1):
                self._error = (ERR_INVALID_COMMAND, 0)
                return
            for q in self._ports_for(port):
                self._ports[q].range_in = 72 if value else 36
        elif p is Param.GROUP_MODE:
            self.group_mode = bool(data[0])
        elif p is Param.FBB_AUTO_CONFIG:
            # the unit re-reads its bus: every port back to POSITION/ANGLES, no button (flock.c resets its
            # cached formats after it), and it takes 600 ms (guide p.130) during which input is lost
            if data[0] > MAX_EMULATED_PORTS:
                self._error = (ERR_NO_SENSORS, 0)
                return
            for ps in self._ports:
                ps.fmt = RecordFormat.POSITION_ANGLES
                ps.button = False
            self.group_ports = [q for q in range(self.n_ports) if self.attached[q]]
            self._settle_until_ns = max(self._settle_until_ns, now_ns + self.behaviour.fbb_config_busy_ns)
        elif p is Param.HEMISPHERE:
            try:
                h = Hemisphere(commands.parse_word(data))
            except ValueError:
                self._error = (ERR_INVALID_COMMAND, 0)
                return
            for q in self._ports_for(port):
                self._ports[q].hemisphere = h
                self._ports[q].hemisphere_changed = h
        else:
            self._params[p] = bytes(data)

    # ----------------------------------------------------------------------------------------------
    # convenience

    @classmethod
    def realtime(cls, n_ports: int = 1, **kwargs) -> EmulatedUnit:
        """A unit on the real monotonic clock (dry runs): cycle grid anchored at now."""
        now = time.monotonic_ns()
        kwargs.setdefault("cycle_clock", CycleClock(now))
        return cls(n_ports, clock=time.monotonic_ns, **kwargs)
