"""The tracker system: one or two trakSTAR units, six logical sensors, one reader thread per unit.

What it adds on top of ``unit.py``:

- a mapping from (unit, port) to the logical sensors S1..S6 (S1 thumb, S2 index, S3 middle, S4 ring,
  S5 little, S6 palm), validated at construction;
- one reader thread per unit that never blocks on the consumer: records go into a bounded hand-off;
  when it is full the batch is dropped and counted (``stats.overflow_records``), never silently;
- fault handling that never hangs a reader: a USB disconnect or a silent/garbled line ends the stream,
  is reported as a ``TrackerEvent`` with the error, and the unit is reopened with exponential backoff;
  the gap is reported (``kind="gap"``, with its length in ns) and the first record after it carries
  ``SensorFlags.AFTER_RECONNECT``. A fatal error code fails the unit (no retry: it needs a reset); the
  consumer gets the typed error from ``get_batch`` once the records before it are consumed.
- a raw tap ``on_raw(unit, direction, host_ns, data)`` seeing every transport read and every command
  written, so a recording can keep the exact bytes (DESIGN.md 8).

``UnitReader`` offers the same per-unit logic without threads, for a caller that runs its own reader
thread per device (the service's ``DeviceThread``): ``open()``, ``read(timeout_s)`` -> ``UnitRead``
(raw reads with their arrival ns, commands sent, records), ``close()``.

Every record leaves with unit, port, a per-unit report counter (monotonic across reconnects: after a
gap it is advanced by the number of reports the gap's length implies, and flagged) and the host
CLOCK_MONOTONIC ns of the read that delivered it. Two units joined by the sync cable share measurement
cycles; their records are delivered per unit in arrival order, and merging them by time is the timing
layer's job (DESIGN.md 3, 5).
"""

from __future__ import annotations

import collections
import functools
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

from drivers.trakstar.decoder import orientation_words, record_with
from drivers.trakstar.errors import (
    TrakstarError,
    TrakstarFatalError,
    TrakstarProtocolError,
    TrakstarTimeoutError,
)
from drivers.trakstar.transport import (
    ClockNs,
    Direction,
    TappedTransport,
    Transport,
    TransportError,
    TransportTimeout,
)
from drivers.trakstar.selftest import SelfTestReport, run_selftest
from drivers.trakstar.types import SensorFlags, TrackerRecord
from drivers.trakstar.unit import (
    RECORDS_PER_CYCLE,
    ConfigurationError,
    StreamStats,
    TrakstarUnit,
    UnitConfig,
    UnitHealth,
    UnitIdentity,
)

_log = logging.getLogger(__name__)

_ZERO_POSITION = (0.0, 0.0, 0.0)

def _event_level(kind: EventKind, routine: bool) -> int:
    """The log level of an event: routine ones (a planned health check's gap) at DEBUG."""
    if routine:
        return logging.DEBUG
    return logging.ERROR if kind == "failed" else logging.INFO if kind in ("connected", "selftest") else logging.WARNING



SENSOR_NAMES: tuple[str, ...] = ("S1", "S2", "S3", "S4", "S5", "S6")
SENSOR_ROLES: dict[str, str] = {
    "S1": "thumb", "S2": "index", "S3": "middle", "S4": "ring", "S5": "little", "S6": "palm",
}
"""Logical sensors of the BigHand2.2M glove: one per nail, one on the back of the palm."""

OnRaw = Callable[[int, Direction, int, bytes], None]
"""``on_raw(unit, direction, host_ns, data)``: every transport read ("in") and write ("out")."""

EventKind = Literal["connected", "disconnected", "gap", "warning", "silent", "garbage", "failed", "overflow",
                    "selftest"]


class TrackerError(TrakstarError):
    """A unit of the tracker failed for good; ``unit`` names it, ``__cause__`` is the typed device error."""

    def __init__(self, unit: int, message: str) -> None:
        super().__init__(message)
        self.unit = unit


class SilentLineError(TrakstarTimeoutError):
    """A streaming unit sent nothing for longer than the silence limit (and did not answer a probe)."""


class GarbageError(TrakstarProtocolError):
    """A unit sends bytes that decode to no valid record (wrong format/baud, a faulty cable or unit)."""


@dataclass(frozen=True, slots=True)
class TrackerEvent:
    """Something the operator must know about, with the typed error when there is one."""

    kind: EventKind
    unit: int
    host_ns: int
    message: str
    error: BaseException | None = None
    gap_ns: int | None = None  # kind="gap": time from the last record before to the first after


@dataclass(frozen=True, slots=True)
class UnitSpec:
    """How to reach and set up one unit.

    ``open_transport`` is called at start and at every reconnect (USB: ``UsbTransport.open`` with the
    unit's serial number; serial: ``SerialTransport``). ``clock_ns``/``wait_s`` are the time source and
    the way to let time pass (backoff, reset settling); tests pass a virtual clock's.
    """

    open_transport: Callable[[], Transport]
    config: UnitConfig = field(default_factory=UnitConfig)
    line_bytes_per_s: float | None = None
    clock_ns: ClockNs = time.monotonic_ns
    wait_s: Callable[[float], None] | None = None
    name: str = ""
    # the first-contact self-test (drivers.trakstar.selftest) at every connect (start and replug);
    # ``auto_conventions``: read the orientation words as it found (config.quaternion_convention and
    # matrix_convention are then only the fallback; records are flagged CONVENTION_UNKNOWN while it
    # could not tell and the format carries them)
    selftest: bool = False
    selftest_stream_s: float = 2.0
    auto_quaternion: bool = False
    auto_matrix: bool = False


@dataclass(frozen=True, slots=True)
class TrackerOptions:
    """Tuning of readers and fault handling (defaults suit a capture day)."""

    read_timeout_s: float = 0.1  # one transport read; also how often a reader checks for stop
    silence_limit_s: float = 0.5  # streaming: no byte for this long is a silent line
    garbage_limit_bytes: int = 4096  # this many bytes discarded with no valid record: garbage
    backoff_initial_s: float = 0.1
    backoff_max_s: float = 5.0
    max_reconnect_attempts: int | None = None  # None: keep trying until stop()
    queue_capacity_records: int = 100_000  # ~23 s of 6 sensors at 720 Hz
    poll_health_every: int = 720  # polling mode: read health every N poll rounds
    health_check_interval_s: float | None = None  # streaming: probe health this often (each costs a gap)


@dataclass
class UnitStats:
    """Per-unit counters, for status reporting."""

    records: int = 0
    reads: int = 0
    bytes_in: int = 0
    reconnects: int = 0
    connect_failures: int = 0  # failed (re)connect attempts, each followed by a backoff wait
    gaps: int = 0
    gap_ns_total: int = 0
    overflow_records: int = 0
    phase_errors: int = 0
    bytes_discarded: int = 0
    records_lost: int = 0
    state: str = "idle"  # idle, connecting, streaming, polling, reconnecting, failed, stopped
    last_error: str | None = None
    identity: UnitIdentity | None = None
    health: UnitHealth | None = None
    selftest: SelfTestReport | None = None  # the last first-contact self-test
    config: UnitConfig | None = None  # as configured at the last connect (with the conventions in use)
    conventions_unknown: bool = False  # the format's orientation words could not be read: records flagged


def build_sensor_map(
    mapping: Mapping[str, tuple[int, int]], n_units: int
) -> dict[tuple[int, int], str]:
    """Validate ``{"S1": (unit, port), ...}`` and invert it to ``{(unit, port): "S1"}``.

    Names must be S1..S6, each (unit, port) used once, units within range, ports 0..3.
    """
    inverse: dict[tuple[int, int], str] = {}
    for name, where in mapping.items():
        if name not in SENSOR_NAMES:
            raise ConfigurationError(f"unknown logical sensor {name!r}; expected one of {', '.join(SENSOR_NAMES)}")
        try:
            unit, port = (int(where[0]), int(where[1]))
        except (TypeError, ValueError, IndexError):
            raise ConfigurationError(f"sensor {name}: expected (unit, port), got {where!r}") from None
        if not 0 <= unit < n_units:
            raise ConfigurationError(f"sensor {name}: unit {unit} does not exist ({n_units} unit(s) configured)")
        if not 0 <= port < 4:
            raise ConfigurationError(f"sensor {name}: port {port} out of range 0..3")
        if (unit, port) in inverse:
            raise ConfigurationError(f"sensors {inverse[(unit, port)]} and {name} both map to unit {unit} port {port}")
        inverse[(unit, port)] = name
    return inverse


class _Handoff:
    """Bounded, non-blocking-for-the-producer hand-off of record batches to one consumer.

    Why not queue.Queue: it bounds items, not records, and a full put either blocks or raises per item;
    here a reader pushes one batch per read and a full hand-off drops that batch and counts its records.
    Built on ``queue.SimpleQueue`` (C: a put and a blocking get cost a fraction of a
    ``threading.Condition`` round trip, which at 1440 pushes/s was a visible share of the readers'
    CPU) plus a lock for the record count. ``wake`` puts an empty batch, which ends a consumer's wait.
    """

    def __init__(self, capacity_records: int) -> None:
        self.capacity = capacity_records
        self._queue: queue.SimpleQueue[list[TrackerRecord]] = queue.SimpleQueue()
        self._count = 0
        self._lock = threading.Lock()
        self.overflow_records = 0

    def push(self, batch: list[TrackerRecord]) -> bool:
        n = len(batch)
        with self._lock:
            if self._count + n > self.capacity:
                self.overflow_records += n
                return False
            self._count += n
        self._queue.put(batch)
        return True

    def pop_all(self, timeout_s: float | None, wake: Callable[[], bool]) -> list[TrackerRecord]:
        q = self._queue
        try:
            if timeout_s == 0 or wake():
                first = q.get_nowait()
            else:
                first = q.get(timeout=timeout_s)
        except queue.Empty:
            return []
        out = list(first)
        while True:
            try:
                out += q.get_nowait()
            except queue.Empty:
                break
        if out:
            with self._lock:
                self._count -= len(out)
        return out

    def wake(self) -> None:
        self._queue.put([])

    def __len__(self) -> int:
        with self._lock:
            return self._count


class _UnitRunner:
    """State of one unit's reader thread (private: the Tracker drives it)."""

    def __init__(self, index: int, spec: UnitSpec, tracker: Tracker | UnitReader) -> None:
        self.index = index
        self.spec = spec
        self.tracker = tracker
        self.unit: TrakstarUnit | None = None
        self.stats = UnitStats()
        self.thread: threading.Thread | None = None
        self.counter_offset = 0
        self.last_counter = -1
        self.last_record_ns: int | None = None
        self.flag_next = SensorFlags.NONE
        self.port_flags: dict[int, SensorFlags] = {}
        self.any_port_flags = False  # any(port_flags.values()), kept by set_port_flags
        self.absent_ports: dict[int, bool] = {}  # port -> flagged NOT_ATTACHED/TRANSMITTER_NOT_ATTACHED
        self.failure: TrackerError | None = None
        self.failure_reported = False
        self.retired = StreamStats()  # counters of units closed by reconnects
        self.bytes_since_record = 0
        self.discarded_at_record = 0
        self.last_byte_ns: int | None = None
        self.poll_rounds = 0
        self.last_probe_ns = 0
        # set once the unit's first connection attempt sequence ends: connected, failed or stopped
        # (Tracker.wait_connected waits on it)
        self.settled = threading.Event()

    @property
    def config(self) -> UnitConfig:
        """The configuration in effect (the spec's, with what the self-test settled)."""
        return self.stats.config or self.spec.config

    # -- connection ------------------------------------------------------------------------------

    def connect(self) -> None:
        spec = self.spec
        transport = spec.open_transport()
        on_raw = self.tracker.on_raw
        if on_raw is not None:
            idx = self.index
            # partial, not a lambda: one Python frame less on every read
            transport = TappedTransport(transport, functools.partial(on_raw, idx), clock_ns=spec.clock_ns)
        unit = TrakstarUnit(transport, unit_index=self.index, clock_ns=spec.clock_ns,
                            wait_s=spec.wait_s or time.sleep, line_bytes_per_s=spec.line_bytes_per_s)
        try:
            config = self.run_selftest(unit) if spec.selftest else spec.config
            self.stats.identity = unit.open()
            health = unit.configure(config)
            self.stats.config = config
            self.apply_health(unit, health)
            if config.mode == "stream":
                unit.start_streaming()
        except BaseException:
            unit.close()
            raise
        self.unit = unit
        self.bytes_since_record = 0
        self.sync_unit_stats()
        self.discarded_at_record = self.stats.bytes_discarded
        self.last_byte_ns = spec.clock_ns()
        self.last_probe_ns = self.last_byte_ns
        self.stats.state = "streaming" if self.config.mode == "stream" else "polling"

    def run_selftest(self, unit: TrakstarUnit) -> UnitConfig:
        """The self-test, on the untapped transport (its reads are not the stream); the config to use.

        Its report is logged and kept in the stats; where the spec asks for "auto" conventions the
        finding is used, and a format whose words it could not settle leaves its records flagged.
        """
        spec = self.spec
        probe = TrakstarUnit(unit.transport.inner if isinstance(unit.transport, TappedTransport) else unit.transport,
                             unit_index=self.index, clock_ns=spec.clock_ns, wait_s=spec.wait_s or time.sleep,
                             line_bytes_per_s=spec.line_bytes_per_s)
        report = run_selftest(probe, rate_hz=spec.config.rate_hz, stream_s=spec.selftest_stream_s)
        self.stats.selftest = report
        kind: EventKind = "selftest" if report.ok else "warning"
        self.tracker.emit(kind, self.index, f"unit {self.index}: " + report.to_text())
        config = spec.config
        words = orientation_words(config.fmt)
        unknown = False
        if spec.auto_quaternion:
            if report.quaternion is not None:
                config = replace(config, quaternion_convention=report.quaternion)
            unknown |= words == "quaternion" and report.quaternion is None
        if spec.auto_matrix:
            if report.matrix is not None:
                config = replace(config, matrix_convention=report.matrix)
            unknown |= words == "matrix" and report.matrix is None
        self.stats.conventions_unknown = unknown
        if config.mode == "stream" and report.recommended_mode == "poll":
            config = replace(config, mode="poll")
            self.tracker.emit("warning", self.index, f"unit {self.index}: group-mode streaming does not deliver on "
                              "this unit (self-test): polling each sensor with POINT instead")
        if unknown:
            self.tracker.emit("warning", self.index,
                              f"unit {self.index}: the self-test could not settle how this unit sends "
                              f"{config.fmt.name} orientations: its records are flagged CONVENTION_UNKNOWN and get "
                              "no annotation (the raw bytes are recorded; replay can re-annotate them) until the "
                              "self-test is conclusive or tracker.quaternion_convention / matrix_convention pin it")
        return config

    def apply_health(self, unit: TrakstarUnit, health: UnitHealth) -> None:
        self.stats.health = health
        for problem in health.problems():
            self.tracker.emit("warning", self.index, f"unit {self.index}: {problem}")
        extra = SensorFlags.CONVENTION_UNKNOWN if self.stats.conventions_unknown else SensorFlags.NONE
        self.set_port_flags({p: health.port_flags(p) | extra for p in unit.active_ports})

    def set_port_flags(self, port_flags: dict[int, SensorFlags]) -> None:
        """The health flags every following record of each port leaves with (and what they imply)."""
        self.port_flags = port_flags
        self.any_port_flags = any(port_flags.values())
        absent = SensorFlags.NOT_ATTACHED | SensorFlags.TRANSMITTER_NOT_ATTACHED
        self.absent_ports = {p: bool(f & absent) for p, f in port_flags.items()}

    def disconnect(self) -> None:
        if self.unit is not None:
            self.sync_unit_stats()
            self.retired.add(self.unit.stats)
            self.unit.close()
            self.unit = None

    # -- records ---------------------------------------------------------------------------------

    def deliver(self, records: list[TrackerRecord]) -> None:
        if not records:
            return
        out = records
        if self.counter_offset or self.flag_next or self.any_port_flags:
            # re-stamp: a counter continued across a reconnect, health flags, AFTER_RECONNECT
            out = []
            append = out.append
            first_counter = records[0].counter
            offset = self.counter_offset
            flag_next = self.flag_next
            port_flags = self.port_flags
            none = SensorFlags.NONE
            for r in records:
                flags = r.flags
                pflags = port_flags.get(r.port, none)
                if pflags:
                    flags = flags | pflags
                if flag_next and r.counter == first_counter:  # every port of the first report
                    flags = flags | flag_next
                append(record_with(r, r.counter + offset, flags))
            self.flag_next = SensorFlags.NONE
        last = out[-1]
        self.last_counter = last.counter
        self.last_record_ns = last.host_ns
        self.stats.records += len(out)
        if not self.tracker.handoff.push(out):
            self.stats.overflow_records += len(out)
            self.tracker.emit_overflow(self.index, len(out))

    def sync_unit_stats(self) -> None:
        """Counters across every connection: those of closed units + the open unit's."""
        stats, retired, unit = self.stats, self.retired, self.unit
        if unit is None:
            stats.reads = retired.reads
            stats.bytes_in = retired.bytes_in
            stats.phase_errors = retired.phase_errors
            stats.bytes_discarded = retired.bytes_discarded
            stats.records_lost = retired.records_lost
            return
        cur = unit.stats
        stats.reads = retired.reads + cur.reads
        stats.bytes_in = retired.bytes_in + cur.bytes_in
        stats.phase_errors = retired.phase_errors + cur.phase_errors
        stats.bytes_discarded = retired.bytes_discarded + cur.bytes_discarded
        stats.records_lost = retired.records_lost + cur.records_lost

    # -- the thread ------------------------------------------------------------------------------

    def wait(self, seconds: float) -> bool:
        """Let ``seconds`` pass unless stopping; True when the tracker is still running."""
        if self.spec.wait_s is not None:
            if self.tracker.stopping.is_set():
                return False
            self.spec.wait_s(seconds)
            return not self.tracker.stopping.is_set()
        return not self.tracker.stopping.wait(seconds)

    def run(self) -> None:
        opts = self.tracker.options
        try:
            if not self.connect_with_backoff(first=True):
                return
            while not self.tracker.stopping.is_set():
                try:
                    if self.config.mode == "stream":
                        self.stream_once(opts)
                    else:
                        self.poll_once(opts)
                except TrakstarFatalError as exc:
                    self.fail(exc)
                    return
                except (TransportError, TrakstarProtocolError, TrakstarTimeoutError) as exc:
                    kind: EventKind = ("silent" if isinstance(exc, TrakstarTimeoutError)
                                       else "garbage" if isinstance(exc, TrakstarProtocolError)
                                       else "disconnected")
                    self.tracker.emit(kind, self.index, _about(self.index, exc), error=exc)
                    self.stats.last_error = str(exc)
                    self.disconnect()
                    if not self.connect_with_backoff(first=False):
                        return
        except Exception as exc:  # a bug must not kill the reader silently
            _log.exception("unit %d reader crashed", self.index)
            self.fail(exc)
        finally:
            self.disconnect()
            if self.stats.state != "failed":
                self.stats.state = "stopped"
            self.settled.set()

    def fail(self, exc: BaseException) -> None:
        advice = ""
        if isinstance(exc, TrakstarFatalError):
            advice = ("; the unit stopped measuring: power-cycle it or send RESET, then check the sensors "
                      "and transmitter (`bighand-capture devices` probes it)")
        err = TrackerError(self.index, f"unit {self.index} failed: {exc}{advice}")
        err.__cause__ = exc
        self.failure = err
        self.stats.state = "failed"
        self.stats.last_error = str(exc)
        self.tracker.emit("failed", self.index, str(err), error=exc)
        self.settled.set()
        self.disconnect()
        self.tracker.handoff.wake()

    def connect_with_backoff(self, *, first: bool) -> bool:
        opts = self.tracker.options
        delay = opts.backoff_initial_s
        attempts = 0
        self.stats.state = "connecting" if first else "reconnecting"
        while not self.tracker.stopping.is_set():
            attempts += 1
            try:
                self.connect()
            except TrakstarFatalError as exc:
                self.fail(exc)
                return False
            except ConfigurationError as exc:
                self.fail(exc)
                return False
            except (TransportError, TrakstarProtocolError, TrakstarTimeoutError) as exc:
                self.stats.last_error = str(exc)
                self.stats.connect_failures += 1
                limit = opts.max_reconnect_attempts
                if limit is not None and attempts >= limit:
                    self.fail(exc)
                    return False
                _log.info("unit %d: connect attempt %d failed (%s); retrying in %.2f s",
                          self.index, attempts, exc, delay)
                if not self.wait(delay):
                    return False
                delay = min(delay * 2, opts.backoff_max_s)
                continue
            if not first:
                self.after_reconnect()
            self.tracker.emit("connected", self.index,
                              f"unit {self.index}: streaming on {self.unit.description}" if self.unit else "")
            self.settled.set()
            return True
        return False

    def after_reconnect(self) -> None:
        """Counter continuity and the gap report after a reconnect."""
        self.stats.reconnects += 1
        self.stream_gap("reconnected")

    def stream_gap(self, what: str, *, routine: bool = False) -> None:
        """A new stream begins: continue the counter across the gap, flag the next record, report."""
        now = self.spec.clock_ns()
        cfg = self.config
        report_period_ns = 1e9 / (RECORDS_PER_CYCLE * cfg.rate_hz)
        gap_ns = now - self.last_record_ns if self.last_record_ns is not None else 0
        # the new stream restarts its counter at 0: continue from the last one, advanced by the reports
        # the gap's length implies (an estimate; the AFTER_RECONNECT flag says so to the timing layer)
        skipped = max(1, round(gap_ns / report_period_ns)) if self.last_record_ns is not None else 1
        self.counter_offset = self.last_counter + skipped
        self.flag_next = SensorFlags.AFTER_RECONNECT
        self.stats.gaps += 1
        self.stats.gap_ns_total += gap_ns
        self.tracker.emit("gap", self.index,
                          f"unit {self.index}: {what}; gap of {gap_ns / 1e6:.1f} ms since the last record "
                          f"(about {skipped - 1} reports lost); next record flagged AFTER_RECONNECT",
                          gap_ns=gap_ns, routine=routine)

    def stream_once(self, opts: TrackerOptions) -> None:
        unit = self.unit
        assert unit is not None
        clock = self.spec.clock_ns
        try:
            # = unit.read_stream(opts.read_timeout_s), without its frame (this runs 720 times/s per unit)
            data, host_ns = unit.transport.read(4096, opts.read_timeout_s)
        except TransportTimeout:
            now = clock()
            assert self.last_byte_ns is not None
            if now - self.last_byte_ns >= opts.silence_limit_s * 1e9:
                self.on_silence(now)
            return
        records = unit.feed(data, host_ns)
        now = self.last_byte_ns = clock()
        self.sync_unit_stats()
        if records:
            self.bytes_since_record = 0
            self.discarded_at_record = self.stats.bytes_discarded
            interval = opts.health_check_interval_s
            if self.health_changed(records):
                self.probe_and_restart("a sensor's pose dropped to or came back from zero", records)
            elif interval is not None and now - self.last_probe_ns >= interval * 1e9:
                self.probe_and_restart("periodic health check", records, quick=True)
            else:
                self.deliver(records)
        else:
            dec = unit._decoder
            pending = dec.pending_bytes if dec is not None else 0
            self.bytes_since_record = self.stats.bytes_discarded - self.discarded_at_record + pending
            if self.bytes_since_record >= opts.garbage_limit_bytes:
                raise GarbageError(
                    f"unit {self.index} sent {self.bytes_since_record} bytes since its last valid record "
                    f"that decode to no valid {self.config.fmt.name} record "
                    f"({self.stats.phase_errors} phase errors in all); wrong output format, range or baud "
                    "rate, or a faulty cable")

    def health_changed(self, records: list[TrackerRecord]) -> bool:
        """True when a port's zero-pose state differs from the one the last health read saw.

        Why: the wire records carry no health bits, and a pose of exactly (0, 0, 0) (the transmitter's
        centre, where no sensor can be) is what the emulator sends for a missing sensor or transmitter;
        what a trakSTAR sends then is unpublished. Only the serial numbers and error code say what
        happened, so a change triggers a health probe; a zero pose that outlasts a probe that found the
        sensor attached does not trigger another (its records stay flagged ZERO_POSE by the decoder).
        """
        absent = self.absent_ports
        zero = _ZERO_POSITION
        for r in records:
            position = r.position_mm
            if position is None:
                continue
            if (position == zero) != absent.get(r.port, False):
                return True
        return False

    def probe_and_restart(self, reason: str, held: list[TrackerRecord], *, quick: bool = False) -> None:
        """Stop the stream, read the unit's health, deliver ``held`` flagged by it, stream again.

        ``held`` are the records that prompted the probe: they leave with the flags the probe found.
        Costs a gap (stop, drain, EXAMINEs, restart; ``bench/health_probe.py`` measures it), reported like
        a reconnect gap. ``quick`` (the periodic check): only the error code is read when it is 0 and the
        unit was healthy before (one answer instead of a dozen); anything else reads the full health. A
        fatal code raises.
        """
        unit = self.unit
        assert unit is not None
        unit.stop_streaming()
        first = unit.error_code()
        before = self.stats.health
        if quick and first[0] == 0 and before is not None and before.error is None:
            self.last_probe_ns = self.spec.clock_ns()
            self.deliver(held)
            unit.start_streaming()
            self.stream_gap(f"stream restarted after a health probe ({reason}: no error)", routine=True)
            return
        health = unit.health(first_error=first)
        self.last_probe_ns = self.spec.clock_ns()
        if health.error is not None and health.error.fatal:
            self.deliver(held)
            raise TrakstarFatalError(health.error.code, health.error_address or None)
        self.apply_health(unit, health)
        for r in held:  # the zero-pose state this probe explained
            if r.position_mm is not None:
                self.absent_ports[r.port] = r.position_mm == _ZERO_POSITION
        self.deliver(held)
        unit.start_streaming()
        self.stream_gap(f"stream restarted after a health probe ({reason})")

    def on_silence(self, now_ns: int) -> None:
        """A streaming unit went quiet: ask it why; a fatal code fails, otherwise reconnect."""
        unit = self.unit
        assert unit is not None
        silent_s = (now_ns - (self.last_byte_ns or now_ns)) / 1e9
        try:
            unit.stop_streaming()
            code_info = unit.check_error()  # raises TrakstarFatalError
        except TrakstarFatalError:
            raise
        except TrakstarError as exc:
            err = SilentLineError(f"unit {self.index} ({unit.transport.description}) sent nothing for "
                                  f"{silent_s:.2f} s and does not answer ({exc})")
            raise err from exc
        detail = f"; it reports {code_info.code}: {code_info.text}" if code_info else ""
        raise SilentLineError(f"unit {self.index} ({unit.transport.description}) stopped streaming for "
                              f"{silent_s:.2f} s{detail}; restarting the stream")

    def poll_once(self, opts: TrackerOptions) -> None:
        unit = self.unit
        assert unit is not None
        self.poll_rounds += 1
        if opts.poll_health_every and self.poll_rounds % opts.poll_health_every == 0:
            health = unit.health()
            if health.error is not None and health.error.fatal:
                raise TrakstarFatalError(health.error.code, health.error_address)
            self.apply_health(unit, health)
        records = unit.poll()
        self.sync_unit_stats()
        self.deliver(records)


class Tracker:
    """One or two trakSTAR units read by one thread each, delivering records to a consumer.

    Typical use::

        tracker = Tracker([UnitSpec(open_usb_0), UnitSpec(open_usb_1)],
                          sensors={"S1": (0, 0), "S2": (0, 1), "S3": (0, 2),
                                   "S4": (1, 0), "S5": (1, 1), "S6": (1, 2)})
        tracker.start()
        try:
            while running:
                for record in tracker.get_batch(timeout_s=0.1):
                    name = tracker.sensor_name(record)  # "S1".."S6"
        finally:
            tracker.stop()
    """

    def __init__(
        self,
        units: Sequence[UnitSpec],
        sensors: Mapping[str, tuple[int, int]],
        *,
        options: TrackerOptions = TrackerOptions(),
        on_raw: OnRaw | None = None,
        on_event: Callable[[TrackerEvent], None] | None = None,
    ) -> None:
        if not 1 <= len(units) <= 2:
            raise ConfigurationError(f"a tracker has one or two units, got {len(units)}")
        self.sensor_map = build_sensor_map(sensors, len(units))
        for (u, port), name in self.sensor_map.items():
            ports = units[u].config.ports
            if ports is not None and port not in ports:
                raise ConfigurationError(f"sensor {name} maps to unit {u} port {port}, which is not among "
                                         f"that unit's configured ports {list(ports)}")
        self.options = options
        self.on_raw = on_raw
        self.on_event = on_event
        self.handoff = _Handoff(options.queue_capacity_records)
        self.stopping = threading.Event()
        self._runners = [_UnitRunner(i, spec, self) for i, spec in enumerate(units)]
        self._events: collections.deque[TrackerEvent] = collections.deque(maxlen=1000)
        self._events_lock = threading.Lock()
        self._started = False

    # -- lifecycle -------------------------------------------------------------------------------

    def start(self) -> None:
        """Start one reader thread per unit (they connect, configure and stream on their own)."""
        if self._started:
            raise RuntimeError("tracker already started")
        self._started = True
        for r in self._runners:
            r.thread = threading.Thread(target=r.run, name=f"trakstar-unit{r.index}", daemon=True)
            r.thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop and join every reader thread (each notices within one read timeout)."""
        self.stopping.set()
        self.handoff.wake()
        for r in self._runners:
            if r.thread is not None:
                r.thread.join(timeout_s)
                if r.thread.is_alive():
                    raise TrakstarError(f"unit {r.index} reader did not stop within {timeout_s} s")

    def wait_connected(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for every unit to connect; True when all stream (or poll) now.

        Why: ``start()`` returns at once and an absent unit is retried with backoff for ever, so a start-up
        check needs a bounded wait that tells "here and configured" from "not there". False when a unit
        failed, is still (re)connecting at the deadline, or the tracker stopped; ``unit_stats()[i]`` then
        says which unit and ``last_error`` why. The tracker keeps running either way (stop it if unwanted).
        """
        if not self._started:
            raise RuntimeError("wait_connected before start(): start the tracker first")
        deadline = time.monotonic() + max(0.0, timeout_s)
        for r in self._runners:
            if not r.settled.wait(max(0.0, deadline - time.monotonic())):
                return False
        return all(r.stats.state in ("streaming", "polling") for r in self._runners)

    def __enter__(self) -> Tracker:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- consumer side ---------------------------------------------------------------------------

    def get_batch(self, timeout_s: float | None = 0.1) -> list[TrackerRecord]:
        """Every record delivered so far (possibly none after ``timeout_s``).

        Raises ``TrackerError`` (cause: the typed device error) once per failed unit, after all records
        delivered before the failure have been returned; later calls go on returning the other unit's
        records. ``failures()`` lists every failure.
        """
        batch = self.handoff.pop_all(timeout_s, self._unreported_failure)
        if not batch:
            for r in self._runners:
                if r.failure is not None and not r.failure_reported:
                    r.failure_reported = True
                    raise r.failure
        return batch

    def failures(self) -> list[TrackerError]:
        """The failure of every unit that failed for good (reported or not)."""
        return [r.failure for r in self._runners if r.failure is not None]

    def raise_if_failed(self) -> None:
        """Raise the first unit failure, if any (whether or not ``get_batch`` reported it already)."""
        for failure in self.failures():
            raise failure

    def _unreported_failure(self) -> bool:
        return self.stopping.is_set() or any(r.failure is not None and not r.failure_reported
                                             for r in self._runners)

    def sensor_name(self, record: TrackerRecord) -> str | None:
        """The logical sensor (S1..S6) of a record, or None for an unmapped port."""
        return self.sensor_map.get((record.unit, record.port))

    def events(self) -> list[TrackerEvent]:
        """Events so far (the last 1000), oldest first."""
        with self._events_lock:
            return list(self._events)

    def unit_stats(self) -> list[UnitStats]:
        """Per-unit counters and state."""
        return [r.stats for r in self._runners]

    def port_flags(self, unit: int) -> dict[int, SensorFlags]:
        """The health flags the records of ``unit`` currently leave with, per port (from its last health
        read; empty before the first). For a consumer that decodes the raw stream itself."""
        return dict(self._runners[unit].port_flags)

    @property
    def overflow_records(self) -> int:
        """Records dropped because the consumer fell behind (hand-off full)."""
        return self.handoff.overflow_records

    # -- internal --------------------------------------------------------------------------------

    def emit(self, kind: EventKind, unit: int, message: str, *, error: BaseException | None = None,
             gap_ns: int | None = None, routine: bool = False) -> None:
        """Record and log an event; ``routine`` ones (a planned health check's gap) are logged at DEBUG."""
        clock = self._runners[unit].spec.clock_ns if unit < len(self._runners) else time.monotonic_ns
        event = TrackerEvent(kind=kind, unit=unit, host_ns=clock(), message=message, error=error, gap_ns=gap_ns)
        _log.log(_event_level(kind, routine), "%s", message)
        with self._events_lock:
            self._events.append(event)
        if self.on_event is not None:
            try:
                self.on_event(event)
            except Exception:  # a consumer's callback must not kill the reader
                _log.exception("on_event callback raised")

    def emit_overflow(self, unit: int, n: int) -> None:
        # one event per overflow episode would flood; count always, report the first of each run
        r = self._runners[unit]
        if r.stats.overflow_records == n:
            self.emit("overflow", unit, f"unit {unit}: consumer too slow, {n} records dropped (counted)")


@dataclass(frozen=True, slots=True)
class UnitRead:
    """What one ``UnitReader.read`` call saw: every transport read and command, and the records."""

    reads: list[tuple[int, bytes]]  # (host_ns, data) of each transport read, in order
    sent: list[tuple[int, bytes]]  # (host_ns, data) of each command written
    records: list[TrackerRecord]

    @property
    def host_ns(self) -> int | None:
        """Arrival ns of the last read (None when nothing was read)."""
        return self.reads[-1][0] if self.reads else None


class UnitReader:
    """One unit, driven synchronously by a caller's own reader thread (the service's ``DeviceThread``).

    The same fault handling as the ``Tracker`` (health probes on zero poses, periodic probes, silence,
    garbage, typed fatal errors, counter continuity and AFTER_RECONNECT across re-opens), without its
    threads, backoff or hand-off: ``open()`` makes one attempt and raises the typed error; ``read()``
    does one stream read (or one poll round) and returns a ``UnitRead`` (None when nothing arrived), or
    raises ``TransportDisconnected``/``SilentLineError``/``GarbageError``/``TrakstarFatalError``, after
    which the unit is closed and ``open()`` may be called again (the caller's backoff).
    """

    def __init__(self, spec: UnitSpec, *, index: int = 0, options: TrackerOptions = TrackerOptions(),
                 on_event: Callable[[TrackerEvent], None] | None = None) -> None:
        self.options = options
        self.on_event = on_event
        self.stopping = threading.Event()  # never set: the caller owns the loop
        self.handoff = self
        self._reads: list[tuple[int, bytes]] = []
        self._sent: list[tuple[int, bytes]] = []
        self._records: list[TrackerRecord] = []
        self._runner = _UnitRunner(index, spec, self)
        self._opened_before = False
        self._opts_by_timeout: dict[float, TrackerOptions] = {}  # read(timeout_s) -> options with it
        self._opts_base = options
        self.events: collections.deque[TrackerEvent] = collections.deque(maxlen=1000)

    # the host interface _UnitRunner uses
    def on_raw(self, unit: int, direction: Direction, host_ns: int, data: bytes) -> None:
        (self._reads if direction == "in" else self._sent).append((host_ns, data))

    def push(self, batch: list[TrackerRecord]) -> bool:
        self._records.extend(batch)
        return True

    def wake(self) -> None:
        return None

    def emit(self, kind: EventKind, unit: int, message: str, *, error: BaseException | None = None,
             gap_ns: int | None = None, routine: bool = False) -> None:
        event = TrackerEvent(kind=kind, unit=unit, host_ns=self._runner.spec.clock_ns(), message=message,
                             error=error, gap_ns=gap_ns)
        _log.log(_event_level(kind, routine), "%s", message)
        self.events.append(event)
        if self.on_event is not None:
            self.on_event(event)

    def emit_overflow(self, unit: int, n: int) -> None:
        return None

    # the caller's interface
    @property
    def stats(self) -> UnitStats:
        return self._runner.stats

    @property
    def identity(self) -> UnitIdentity | None:
        return self._runner.stats.identity

    def open(self) -> UnitRead:
        """Connect, configure and start streaming (one attempt); returns the exchange it took."""
        self._take()
        self._runner.connect()
        if self._opened_before:
            self._runner.after_reconnect()
        self._opened_before = True
        return self._take()

    def read(self, timeout_s: float | None = None) -> UnitRead | None:
        """One stream read (or poll round). Typed errors close the unit; ``open()`` again to go on."""
        runner = self._runner
        if runner.unit is None:
            raise TrakstarError(f"unit {runner.index}: not open")
        opts = self.options
        if timeout_s is not None and timeout_s != opts.read_timeout_s:
            # the caller asks with the same timeout every time: derive the options once, not per read
            if self._opts_base is not self.options:  # options replaced since: the cache is stale
                self._opts_by_timeout.clear()
                self._opts_base = self.options
            opts = self._opts_by_timeout.get(timeout_s)
            if opts is None:
                if len(self._opts_by_timeout) > 16:
                    self._opts_by_timeout.clear()
                opts = self._opts_by_timeout[timeout_s] = replace(self.options, read_timeout_s=timeout_s)
        try:
            if runner.config.mode == "stream":
                runner.stream_once(opts)
            else:
                runner.poll_once(opts)
        except BaseException:
            runner.stats.state = "disconnected"
            runner.disconnect()
            raise
        got = self._take()
        return got if (got.reads or got.sent or got.records) else None

    def close(self) -> UnitRead:
        """Stop streaming and close the transport (idempotent)."""
        self._runner.disconnect()
        self._runner.stats.state = "stopped"
        return self._take()

    def _take(self) -> UnitRead:
        out = UnitRead(self._reads, self._sent, self._records)
        self._reads, self._sent, self._records = [], [], []
        return out


def usb_unit_spec(
    *, serial_number: str | None = None, location: str | None = None, config: UnitConfig | None = None,
    backend: object = None, name: str = "",
) -> UnitSpec:
    """A ``UnitSpec`` for a unit on USB, chosen by USB serial string or ``BUS-PORT.PORT`` location.

    ``backend`` is a pyusb backend (None: libusb-1.0; tests pass ``emulator.usb_backend``'s).
    """
    from drivers.trakstar.usb_transport import UsbTransport

    def open_transport() -> Transport:
        return UsbTransport.open(serial_number=serial_number, location=location, backend=backend)

    return UnitSpec(open_transport, config=config or UnitConfig(),
                    name=name or serial_number or location or "usb")


def serial_unit_spec(
    port: str, baud: int = 115200, *, rtscts: bool = False, xonxoff: bool = False,
    rts_level: bool | None = False, config: UnitConfig | None = None, name: str = "",
) -> UnitSpec:
    """A ``UnitSpec`` for a unit on RS-232; the line's capacity is checked against ``config``.

    The default config measures at 40 Hz (120 records/s per sensor), which 115200 baud carries for up
    to six sensors in POSITION/QUATERNION with group mode (10.8 of 11.5 kB/s).
    """
    from drivers.trakstar.serial_transport import SerialTransport, bytes_per_s

    def open_transport() -> Transport:
        return SerialTransport(port, baud, rtscts=rtscts, xonxoff=xonxoff, rts_level=rts_level)

    return UnitSpec(open_transport, config=config or UnitConfig(rate_hz=40.0),
                    line_bytes_per_s=bytes_per_s(baud), name=name or port)


def _about(unit: int, exc: BaseException) -> str:
    """``unit N: <error>`` without repeating the prefix when the error text already starts with it."""
    text = str(exc)
    return text if text.startswith(f"unit {unit}") else f"unit {unit}: {text}"


def records_by_sensor(tracker: Tracker, records: Iterable[TrackerRecord]) -> dict[str, list[TrackerRecord]]:
    """Group records by logical sensor name (unmapped ports under their ``u{unit}p{port}`` key)."""
    out: dict[str, list[TrackerRecord]] = {}
    for r in records:
        name = tracker.sensor_name(r) or f"u{r.unit}p{r.port}"
        out.setdefault(name, []).append(r)
    return out
