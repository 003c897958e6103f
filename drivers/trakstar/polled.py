"""Decoding a polled unit's raw reads: one POINT answer per command, attributed by the command.

A unit the first-contact self-test moved to POINT polling (group-mode streaming over '@' does not deliver
every port, ``drivers.trakstar.selftest``) is read by ``TrakstarUnit.poll``: per sensor port p it writes
POINT with the port's FBB address prefix (``commands.point(p)``: 0xF1+p, 'B') and reads exactly one
record, without the group-mode address byte (group mode is off in polling mode). Those reads carry
nothing that says which port they answer; the command before them does. ``PolledDecoder`` is therefore
fed every transport read *with the commands written before it* (what ``TrackerChunk.sent`` and the
recording's /tracker/unitN/commands channel hold), and decodes each answer with a non-group
``RecordDecoder`` of the port its POINT named, so the live source and replay decode the same bytes to
the same records.

Time: a polled record is not at the unit's measurement cadence, so the report-counter clock model does
not apply. Each record keeps ``request_ns`` (when its POINT's write returned) and ``host_ns`` (arrival of
its last byte) and is flagged ``SensorFlags.POLLED``; ``polled_capture_ns`` gives the round-trip
midpoint and its half-width (the consumer's capture time, docs/FORMAT.md).
"""

from __future__ import annotations

from collections.abc import Sequence

from drivers.trakstar import commands
from drivers.trakstar.decoder import RecordDecoder, new_record
from drivers.trakstar.types import (
    DEFAULT_MATRIX_CONVENTION,
    DEFAULT_QUATERNION_CONVENTION,
    MatrixConvention,
    QuaternionConvention,
    RecordFormat,
    SensorFlags,
    TrackerRecord,
)

__all__ = ["PolledDecoder", "point_port", "polled_capture_ns"]


def point_port(command: bytes) -> int | None:
    """The sensor port (0-based) an addressed POINT command asks, or None for any other command.

    An unaddressed POINT (b"B") is None too: in polling mode the driver always addresses the port, and
    which sensor answers an unaddressed POINT without group mode is not settled by any public source."""
    if len(command) == 2 and command[1] == commands.Command.POINT:
        port = command[0] - commands.ADDRESS_PREFIX_BASE
        if 0 <= port < commands.MAX_PORTS:
            return port
    return None


def polled_capture_ns(record: TrackerRecord) -> tuple[int, int]:
    """(capture ns, half-width ns) of a polled record: the midpoint of its POINT's round trip.

    The unit measured the answered pose somewhere between the request and the answer (or, if it answers
    with its latest measurement, up to one measurement cycle before the request: no public source says
    which; docs/HARDWARE.md): the half-width is the round trip's, the cycle is the caller's to add."""
    if record.request_ns is None:
        raise ValueError(f"record of unit {record.unit} port {record.port} has no request_ns: not a polled record")
    return (record.request_ns + record.host_ns) // 2, (record.host_ns - record.request_ns + 1) // 2


class PolledDecoder:
    """Incremental decoder of one polled unit: ``feed(data, host_ns, sent)`` -> the records completed.

    ``sent`` lists the commands (send ns, bytes) written since the previous read, oldest first. Each
    addressed POINT of one of ``ports`` opens an answer of that port; the bytes after it go to that
    port's non-group ``RecordDecoder`` until one record is complete. Bytes after any other command are
    its answer (EXAMINE values of a health probe, ...): counted in ``other_bytes``, not records. Bytes
    beyond a complete answer, or with no command before them, are counted in ``bytes_discarded``; a
    POINT left without its whole answer when the next command goes out counts in ``unanswered`` and the
    port's next record is flagged ``RECORDS_LOST_BEFORE``. ``counter`` is the poll round: it advances
    when a port already asked in the current round is asked again (``TrakstarUnit.poll`` asks every
    port once per round). Every record is flagged ``POLLED`` and carries its POINT's ``request_ns``.

    The same attributes and calls as ``RecordDecoder`` where the hardware source and replay use them
    (``ports``, conventions, ``set_port_flags``, ``reset``, counters), so they can hold either.
    """

    def __init__(
        self,
        fmt: RecordFormat,
        *,
        unit: int = 0,
        ports: Sequence[int] = (0,),
        range_in: int = 36,
        button: bool = False,
        quaternion_convention: QuaternionConvention = DEFAULT_QUATERNION_CONVENTION,
        matrix_convention: MatrixConvention = DEFAULT_MATRIX_CONVENTION,
    ) -> None:
        self.fmt = fmt
        self.unit = unit
        self.ports = tuple(int(p) for p in ports)
        if not self.ports:
            raise ValueError("ports must name at least one sensor port")
        self.group_mode = False
        self._decoders = {p: RecordDecoder(fmt, unit=unit, group_mode=False, ports=(p,), range_in=range_in,
                                           button=button, quaternion_convention=quaternion_convention,
                                           matrix_convention=matrix_convention) for p in self.ports}
        first = self._decoders[self.ports[0]]
        self.quaternion_convention = first.quaternion_convention
        self.matrix_convention = first.matrix_convention
        self._port: int | None = None  # the port whose answer is open
        self._request_ns = 0
        self._done = True  # the open answer (if any) is complete
        self._other = False  # bytes now answer a command that is not an addressed POINT
        self._asked: set[int] = set()
        self._round = -1
        self._lost: set[int] = set()  # ports whose next record follows an unanswered POINT
        self.records = 0
        self.other_bytes = 0
        self.unanswered = 0
        self.extra_bytes = 0

    # -- RecordDecoder's interface (what HardwareTrackerSource and replay use) ----------------------------

    @property
    def record_size(self) -> int:
        """Bytes of one answer."""
        return self._decoders[self.ports[0]].record_size

    @property
    def pending_bytes(self) -> int:
        """Always 0: a cut answer cannot be carried across a boundary (its POINT stays behind)."""
        return 0

    @property
    def phase_errors(self) -> int:
        return sum(d.phase_errors for d in self._decoders.values())

    @property
    def bytes_discarded(self) -> int:
        return sum(d.bytes_discarded for d in self._decoders.values()) + self.extra_bytes

    @property
    def records_lost(self) -> int:
        return sum(d.records_lost for d in self._decoders.values()) + self.unanswered

    def set_port_flags(self, port: int, flags: SensorFlags) -> None:
        """Health flags to put on every following record of ``port``."""
        if port not in self._decoders:
            raise ValueError(f"port {port} is not one of this decoder's ports {self.ports}")
        self._decoders[port].set_port_flags(port, flags)

    def port_flags(self, port: int) -> SensorFlags:
        return self._decoders[port].port_flags(port)

    def reset(self) -> None:
        """A boundary (a recording starts): forget the open answer (a cut one is counted) and restart the
        round counter, so the decoder is in the state a fresh one (replay's) starts in."""
        self._close_answer()
        for d in self._decoders.values():
            d.reset()
        self._port = None
        self._other = False
        self._asked.clear()
        self._round = -1
        self._lost.clear()

    def restart_stream(self, flags: SensorFlags = SensorFlags.AFTER_RECONNECT) -> None:
        """Not used by polling (no '@'); the same as ``reset`` for a caller holding either decoder."""
        self.reset()

    def stats(self) -> dict[str, int]:
        return {"records": self.records, "phase_errors": self.phase_errors, "bytes_discarded": self.bytes_discarded,
                "records_lost": self.records_lost, "unanswered": self.unanswered, "other_bytes": self.other_bytes,
                "pending_bytes": 0}

    # -- decoding ------------------------------------------------------------------------------------------

    def command(self, sent_ns: int, data: bytes) -> None:
        """A command written to the unit (in order): it closes the open answer and may open one."""
        self._close_answer()
        port = point_port(bytes(data))
        if port is None or port not in self._decoders:
            self._port = None
            self._other = True
            return
        if port in self._asked or self._round < 0:
            self._round += 1
            self._asked.clear()
        self._asked.add(port)
        self._port = port
        self._request_ns = int(sent_ns)
        self._done = False
        self._other = False

    def feed(self, data: bytes, host_ns: int, sent: Sequence[tuple[int, bytes]] = ()) -> list[TrackerRecord]:
        """Decode one transport read ``data`` (arrival ``host_ns``), the commands ``sent`` before it first."""
        for sent_ns, cmd in sent:
            self.command(sent_ns, cmd)
        if not data:
            return []
        if self._other:
            self.other_bytes += len(data)
            return []
        port = self._port
        if port is None or self._done:
            self.extra_bytes += len(data)
            return []
        got = self._decoders[port].feed(bytes(data), host_ns)
        if not got:
            return []
        self._done = True
        if len(got) > 1:  # more than one record after one POINT: only the first answers it
            self.extra_bytes += (len(got) - 1) * self.record_size
        r = got[0]
        flags = r.flags | SensorFlags.POLLED
        if port in self._lost:
            self._lost.discard(port)
            flags |= SensorFlags.RECORDS_LOST_BEFORE
        out = new_record(r.unit, port, self._round, host_ns, r.position_mm, r.quaternion_wxyz, r.angles_deg,
                         r.matrix, r.button, flags, self._request_ns)
        if r.quality is not None:
            object.__setattr__(out, "quality", r.quality)
        self._decoders[port].close()  # bytes after the record in the same read: not the answer (counted there)
        self.records += 1
        return [out]

    def _close_answer(self) -> None:
        port = self._port
        if port is not None and not self._done:
            self._decoders[port].close()  # a cut answer: its bytes are counted as discarded by the port's decoder
            self.unanswered += 1
            self._lost.add(port)
        self._done = True
