"""First-contact self-test of one trakSTAR unit: prove on the wire what no public source settles.

The public record (docs/HARDWARE.md) leaves open how a trakSTAR's QUATERNION and MATRIX words relate to
the documented Euler angles, whether it streams in group mode over '@', and how many records it sends
per measurement cycle on the raw wire. This test measures each on the unit in front of it, with every
attached sensor held still:

- POINT records in POSITION/ANGLES (the reference: fully documented, Flock guide p.62-63, 77-78), then
  POSITION/MATRIX and POSITION/QUATERNION, then POSITION/ANGLES again. Each orientation hypothesis is
  compared with the angles' rotation; a sensor that moved between the two ANGLES reads, or whose pose
  cannot tell the hypotheses apart (near the identity), makes that sensor inconclusive.
- a few seconds of streaming at the configured rate in group mode: records/s per port and so the
  records per measurement cycle; when group-mode streaming does not deliver, POINT polling is measured
  as the fallback and recommended.

The result is a report a lab engineer can paste into a bug report (``to_text``) and a JSON object
(``to_json``); ``ok`` is False on any inconsistency (the hypotheses contradict each other or the
angles, or the stream does not deliver what the configuration expects).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

from drivers.trakstar import commands
from drivers.trakstar.decoder import matrix_from_angles_deg, quaternion_from_angles_deg
from drivers.trakstar.errors import TrakstarError
from drivers.trakstar.transport import TransportTimeout
from drivers.trakstar.types import MatrixConvention, QuaternionConvention, RecordFormat, TrackerRecord
from drivers.trakstar.unit import ConfigurationError, TrakstarUnit, UnitConfig

__all__ = ["SelfTestReport", "SensorCheck", "StreamCheck", "run_selftest"]

MATCH_TOL_DEG = 1.0
"""A hypothesis matches the angles' rotation within this (quantisation is ~0.02 deg, a still sensor's
noise ~0.1 deg)."""

STILL_TOL_DEG = 0.5
"""The sensor counts as still when its two ANGLES reads differ by less than this."""

MIN_SEPARATION_DEG = 5.0
"""Two hypotheses are told apart only when they differ by more than this at the sensor's pose (a pose
near the identity makes R and R^T, q and conj(q), nearly equal)."""

INCONCLUSIVE = "inconclusive"
INCONSISTENT = "inconsistent"


def _angle_between_matrices_deg(a: Sequence[float], b: Sequence[float]) -> float:
    """Rotation angle of a^T b (row-major 3x3), in degrees."""
    trace = sum(a[3 * i + k] * b[3 * i + k] for i in range(3) for k in range(3))
    return math.degrees(math.acos(max(-1.0, min(1.0, (trace - 1.0) / 2.0))))


def _angle_between_quaternions_deg(p: Sequence[float], q: Sequence[float]) -> float:
    dot = abs(sum(x * y for x, y in zip(p, q)))
    return math.degrees(2.0 * math.acos(min(1.0, dot)))


def _transpose(m: Sequence[float]) -> tuple[float, ...]:
    return tuple(m[3 * (i % 3) + i // 3] for i in range(9))


def _decide(errors: dict[str, float], moved: bool) -> str:
    """The hypothesis the numbers support, INCONCLUSIVE, or INCONSISTENT (none fits a still sensor)."""
    a, b = errors.values()
    if moved:
        return INCONCLUSIVE
    if abs(a - b) < MIN_SEPARATION_DEG and min(a, b) <= MATCH_TOL_DEG:
        return INCONCLUSIVE  # the pose cannot tell them apart
    fits = [name for name, err in errors.items() if err <= MATCH_TOL_DEG]
    return fits[0] if len(fits) == 1 else INCONSISTENT


@dataclass
class SensorCheck:
    """One sensor's reads and what they say about the conventions."""

    port: int
    serial: int
    angles_deg: tuple[float, float, float]
    moved_deg: float  # rotation between the first and the last ANGLES read
    matrix_error_deg: dict[str, float]  # hypothesis -> angle to the ANGLES rotation
    quaternion_error_deg: dict[str, float]
    matrix: str
    quaternion: str
    zero_pose: bool

    def to_json(self) -> dict[str, object]:
        return {
            "port": self.port, "serial": self.serial, "angles_deg": [round(v, 3) for v in self.angles_deg],
            "moved_deg": round(self.moved_deg, 3),
            "matrix_error_deg": {k: round(v, 3) for k, v in self.matrix_error_deg.items()},
            "quaternion_error_deg": {k: round(v, 3) for k, v in self.quaternion_error_deg.items()},
            "matrix": self.matrix, "quaternion": self.quaternion, "zero_pose": self.zero_pose,
        }


@dataclass
class StreamCheck:
    """What one way of reading the unit delivered."""

    mode: str  # "group-stream" | "poll"
    duration_s: float
    records_per_s: dict[int, float]  # port -> records/s
    phase_errors: int
    bytes_discarded: int
    ok: bool
    note: str = ""

    def to_json(self) -> dict[str, object]:
        return {"mode": self.mode, "duration_s": round(self.duration_s, 3),
                "records_per_s": {str(p): round(v, 1) for p, v in sorted(self.records_per_s.items())},
                "phase_errors": self.phase_errors, "bytes_discarded": self.bytes_discarded, "ok": self.ok,
                "note": self.note}


@dataclass
class SelfTestReport:
    """Everything the self-test found about one unit."""

    unit: str
    identity: dict[str, object]
    status_word: str
    status_word_follows_flock: bool | None
    rate_hz: float
    sensors: list[SensorCheck] = field(default_factory=list)
    matrix_convention: str = INCONCLUSIVE
    quaternion_convention: str = INCONCLUSIVE
    streams: list[StreamCheck] = field(default_factory=list)
    records_per_cycle: int | None = None
    recommended_mode: str | None = None
    notes: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def quaternion(self) -> QuaternionConvention | None:
        """The quaternion convention found, or None while inconclusive/inconsistent."""
        try:
            return QuaternionConvention(self.quaternion_convention)
        except ValueError:
            return None

    @property
    def matrix(self) -> MatrixConvention | None:
        try:
            return MatrixConvention(self.matrix_convention)
        except ValueError:
            return None

    def to_json(self) -> dict[str, object]:
        return {
            "unit": self.unit, "ok": self.ok, "identity": self.identity, "status_word": self.status_word,
            "status_word_follows_flock": self.status_word_follows_flock, "rate_hz": self.rate_hz,
            "matrix_convention": self.matrix_convention, "quaternion_convention": self.quaternion_convention,
            "records_per_cycle": self.records_per_cycle, "recommended_mode": self.recommended_mode,
            "sensors": [s.to_json() for s in self.sensors], "streams": [s.to_json() for s in self.streams],
            "notes": list(self.notes), "problems": list(self.problems),
        }

    def to_text(self) -> str:
        """The report as lines a lab engineer pastes into a bug report."""
        ident = self.identity
        lines = [
            f"trakSTAR self-test: {self.unit}: {'OK' if self.ok else 'PROBLEMS FOUND'}",
            f"  model {ident.get('model')!r}, revision {ident.get('revision')}, unit serial {ident.get('unit_serial')}, "
            f"transmitter serial {ident.get('transmitter_serial')}",
            f"  status word {self.status_word} (Flock layout: "
            f"{'yes' if self.status_word_follows_flock else 'no' if self.status_word_follows_flock is False else '?'})",
            f"  MATRIX words: {self.matrix_convention}; QUATERNION words: {self.quaternion_convention}",
        ]
        for s in self.sensors:
            lines.append(
                f"  port {s.port} (sensor serial {s.serial}): angles {tuple(round(v, 2) for v in s.angles_deg)} deg, "
                f"moved {s.moved_deg:.2f} deg; matrix {s.matrix} "
                f"({', '.join(f'{k} {v:.2f}' for k, v in s.matrix_error_deg.items())} deg off); quaternion "
                f"{s.quaternion} ({', '.join(f'{k} {v:.2f}' for k, v in s.quaternion_error_deg.items())} deg off)"
                + ("; ZERO POSE" if s.zero_pose else ""))
        for st in self.streams:
            rates = ", ".join(f"port {p} {v:.1f}/s" for p, v in sorted(st.records_per_s.items()))
            lines.append(f"  {st.mode} at {self.rate_hz:g} Hz for {st.duration_s:.1f} s: {rates or 'no records'}; "
                         f"phase errors {st.phase_errors}; {'works' if st.ok else 'does not work'}"
                         + (f" ({st.note})" if st.note else ""))
        lines.append(f"  records per measurement cycle: {self.records_per_cycle or '?'}; "
                     f"recommended mode: {self.recommended_mode or '?'}")
        lines += [f"  note: {n}" for n in self.notes]
        lines += [f"  PROBLEM: {p}" for p in self.problems]
        return "\n".join(lines)


def _point_all(unit: TrakstarUnit, config: UnitConfig, *, first: bool = False) -> dict[int, TrackerRecord]:
    unit.configure(config, fbb_auto_config=first)
    return {r.port: r for r in unit.poll()}


def _measure_stream(unit: TrakstarUnit, config: UnitConfig, duration_s: float) -> StreamCheck:
    unit.configure(config, fbb_auto_config=False)
    counts = dict.fromkeys(unit.active_ports, 0)
    start = unit.now_ns()
    phase0, disc0 = unit.stats.phase_errors, unit.stats.bytes_discarded
    unit.start_streaming()
    try:
        while unit.now_ns() - start < duration_s * 1e9:
            try:
                for r in unit.read_stream(0.1):
                    counts[r.port] = counts.get(r.port, 0) + 1
            except TransportTimeout:
                continue
        # what the unit sent between STREAM and STOP is counted to its last byte, however late this host
        # reads it: a loaded host must not make the unit look slower than it is
        unit.send(commands.stop_stream())
        elapsed_s = max((unit.now_ns() - start) / 1e9, 1e-9)
        while True:
            try:
                for r in unit.read_stream(0.1):
                    counts[r.port] = counts.get(r.port, 0) + 1
            except TransportTimeout:
                break
    finally:
        unit.stop_streaming()
    rps = {p: n / elapsed_s for p, n in counts.items()}
    need = 0.8 * config.rate_hz  # at least one record per cycle, whatever the per-cycle factor
    ok = bool(rps) and all(v >= need for v in rps.values())
    return StreamCheck("group-stream", elapsed_s, rps, unit.stats.phase_errors - phase0,
                       unit.stats.bytes_discarded - disc0, ok)


def _measure_poll(unit: TrakstarUnit, config: UnitConfig, duration_s: float) -> StreamCheck:
    unit.configure(config, fbb_auto_config=False)
    counts = dict.fromkeys(unit.active_ports, 0)
    start = unit.now_ns()
    while unit.now_ns() - start < duration_s * 1e9:
        for r in unit.poll():
            counts[r.port] += 1
    elapsed_s = max((unit.now_ns() - start) / 1e9, 1e-9)
    rps = {p: n / elapsed_s for p, n in counts.items()}
    return StreamCheck("poll", elapsed_s, rps, 0, 0, bool(rps) and min(rps.values()) > 0,
                       note="one POINT round trip per sensor; the rate is the host's, not the unit's")


def run_selftest(unit: TrakstarUnit, *, rate_hz: float = 240.0, stream_s: float = 2.0,
                 expected_records_per_cycle: int = 3) -> SelfTestReport:
    """Run the self-test on an open-able unit (it must not be streaming for anyone else).

    Leaves the unit not streaming and not configured (configure it again before use).
    """
    identity = unit.open()
    health = unit.health()
    ports = health.attached_ports
    report = SelfTestReport(unit=unit.description, identity=identity.to_json(),
                            status_word=f"0x{health.status.raw:04x}", status_word_follows_flock=None,
                            rate_hz=rate_hz)
    if not ports:
        report.problems.append("no sensor attached (every sensor serial number reads 0)")
        return report
    report.notes += health.fbb_disagrees
    base = UnitConfig(rate_hz=rate_hz, ports=ports, mode="poll")
    try:
        first = _point_all(unit, replace(base, fmt=RecordFormat.POSITION_ANGLES), first=True)
        report.status_word_follows_flock = unit.status_word_shows_format
        report.notes += unit.notes
        mats = _point_all(unit, replace(base, fmt=RecordFormat.POSITION_MATRIX))
        quats = _point_all(unit, replace(base, fmt=RecordFormat.POSITION_QUATERNION))
        last = _point_all(unit, replace(base, fmt=RecordFormat.POSITION_ANGLES))
    except TrakstarError as exc:
        report.problems.append(f"POINT reads failed: {exc}")
        return report
    for port in ports:
        a0, a1 = first[port].angles_deg, last[port].angles_deg
        assert a0 is not None and a1 is not None
        rot = matrix_from_angles_deg(*a0)
        moved = _angle_between_matrices_deg(rot, matrix_from_angles_deg(*a1))
        m = mats[port].matrix  # decoded as MANUAL: the words read as Rot row-major
        q = quats[port].quaternion_wxyz  # decoded as CONJUGATE
        assert m is not None and q is not None
        q_ref = quaternion_from_angles_deg(*a0)
        m_err = {MatrixConvention.MANUAL.value: _angle_between_matrices_deg(rot, m),
                 MatrixConvention.TRANSPOSED.value: _angle_between_matrices_deg(rot, _transpose(m))}
        q_err = {QuaternionConvention.CONJUGATE.value: _angle_between_quaternions_deg(q_ref, q),
                 QuaternionConvention.HAMILTON.value: _angle_between_quaternions_deg(
                     q_ref, (q[0], -q[1], -q[2], -q[3]))}
        still = moved < STILL_TOL_DEG
        zero = first[port].position_mm == (0.0, 0.0, 0.0)
        report.sensors.append(SensorCheck(port, int(identity.sensor_serials.get(port, 0)), a0, moved, m_err, q_err,
                                          _decide(m_err, not still), _decide(q_err, not still), zero))
        if zero:
            report.notes.append(f"port {port} reads the zero pose (0, 0, 0): is the sensor plugged in and away "
                                "from the transmitter's centre?")
    report.matrix_convention = _verdict([s.matrix for s in report.sensors], "MATRIX", report)
    report.quaternion_convention = _verdict([s.quaternion for s in report.sensors], "QUATERNION", report)
    try:
        stream = _measure_stream(unit, UnitConfig(rate_hz=rate_hz, ports=ports, mode="stream",
                                                  fmt=RecordFormat.POSITION_ANGLES), stream_s)
    except ConfigurationError as exc:  # refused before a byte was sent (the line cannot carry it): not a fallback
        report.problems.append(f"the stream cannot be set up: {exc}")
        return report
    except TrakstarError as exc:
        stream = StreamCheck("group-stream", 0.0, {}, 0, 0, False, note=str(exc))
    report.streams.append(stream)
    if stream.ok:
        per_cycle = min(stream.records_per_s.values()) / rate_hz
        report.records_per_cycle = min((1, 3), key=lambda k: abs(k - per_cycle))
        report.recommended_mode = "stream"
        if report.records_per_cycle != expected_records_per_cycle:
            report.problems.append(
                f"the unit streams {min(stream.records_per_s.values()):.0f} records/s per sensor at {rate_hz:g} Hz "
                f"({report.records_per_cycle} per cycle), not the {expected_records_per_cycle} per cycle the "
                "configuration expects: set the rate for the records/s you need")
    else:
        stream.note = stream.note or "group-mode streaming over '@' does not deliver every port; falling back to POINT polling"
        try:
            poll = _measure_poll(unit, base, min(stream_s, 1.0))
        except TrakstarError as exc:
            poll = StreamCheck("poll", 0.0, {}, 0, 0, False, note=str(exc))
        report.streams.append(poll)
        if poll.ok:
            report.recommended_mode = "poll"
            report.notes.append("group-mode streaming does not work on this unit: use tracker mode \"poll\"")
        else:
            report.problems.append("neither group-mode streaming nor POINT polling delivers records")
    unit.config = None
    return report


def _verdict(per_sensor: list[str], what: str, report: SelfTestReport) -> str:
    """One verdict from every sensor's: agreement of the conclusive ones, else INCONCLUSIVE/INCONSISTENT."""
    found = {v for v in per_sensor if v not in (INCONCLUSIVE, INCONSISTENT)}
    if INCONSISTENT in per_sensor or len(found) > 1:
        report.problems.append(f"the {what} words fit neither convention consistently "
                               f"(per sensor: {per_sensor}); send this report to the developers")
        return INCONSISTENT
    if not found:
        report.notes.append(f"the {what} convention is inconclusive: hold the sensors still, turned ~30 deg "
                            "about two axes from the transmitter's, and run the self-test again")
        return INCONCLUSIVE
    return found.pop()
