"""Motion sources for the trakSTAR emulator: real recordings (CSV) and synthetic motion.

A motion source answers "where is sensor s at time t": ``pose(sensor, t_ns) -> Pose`` with position in
mm and azimuth/elevation/roll in degrees (the trakSTAR's own Euler output, see decoder.py for the
convention). ``t_ns`` is time since the start of the motion (the emulator passes the report time minus
its start time), so every unit sharing a source and a cycle clock sees the same hand.

Recordings: ../shared/data/trakstar/six-sensors-two-units-N.csv (see the README there): no header,
49 columns, per sensor ``x_mm, y_mm, z_mm, azimuth_deg, elevation_deg, roll_deg, quality, time_s`` for
six sensors, then a counter. The file holds 240 records/s per sensor; the source indexes rows at that
nominal rate (sample and hold: at an emulated 720 records/s each row is repeated three times) and loops
at the end. The per-sensor time column has real gaps; the nominal-rate indexing ignores them on
purpose (the emulated device is a clean clock; gaps are injected as faults).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

__all__ = ["CsvMotion", "HeldMotion", "MotionSource", "Pose", "StaticMotion", "SyntheticMotion", "load_motion"]

CSV_SENSORS = 6
CSV_COLUMNS_PER_SENSOR = 8
CSV_RECORDS_PER_S = 240.0


@dataclass(frozen=True, slots=True)
class Pose:
    """One sensor pose: position (mm) and azimuth, elevation, roll (deg); quality as recorded (or 0)."""

    position_mm: tuple[float, float, float]
    angles_deg: tuple[float, float, float]
    quality: int = 0


class MotionSource(Protocol):
    """Anything that gives a pose per sensor and time."""

    @property
    def n_sensors(self) -> int: ...

    def pose(self, sensor: int, t_ns: int) -> Pose: ...

    def row_index(self, t_ns: int) -> int | None:
        """The recording row used at ``t_ns`` (lets the emulator cache encoded records), or None."""
        ...


class CsvMotion:
    """A real six-sensor recording, indexed at its nominal 240 records/s, looped."""

    def __init__(self, path: str | Path, *, records_per_s: float = CSV_RECORDS_PER_S, max_rows: int | None = None):
        path = Path(path)
        rows: list[list[Pose]] = []
        with path.open(newline="") as f:
            for line_no, row in enumerate(csv.reader(f), start=1):
                if not row or row[0].lstrip().startswith("#"):
                    continue
                if len(row) < CSV_SENSORS * CSV_COLUMNS_PER_SENSOR:
                    raise ValueError(
                        f"{path}:{line_no}: expected {CSV_SENSORS * CSV_COLUMNS_PER_SENSOR + 1} columns "
                        f"(8 per sensor x 6 + counter), got {len(row)}"
                    )
                try:
                    values = [float(v) for v in row[: CSV_SENSORS * CSV_COLUMNS_PER_SENSOR]]
                except ValueError as exc:
                    raise ValueError(f"{path}:{line_no}: not a number: {exc}") from None
                poses = []
                for s in range(CSV_SENSORS):
                    c = values[s * CSV_COLUMNS_PER_SENSOR : (s + 1) * CSV_COLUMNS_PER_SENSOR]
                    poses.append(Pose((c[0], c[1], c[2]), (c[3], c[4], c[5]), int(c[6])))
                rows.append(poses)
                if max_rows is not None and len(rows) >= max_rows:
                    break
        if not rows:
            raise ValueError(f"{path}: no data rows")
        self.path = path
        self._rows = rows
        self._period_ns = 1e9 / records_per_s

    @property
    def n_sensors(self) -> int:
        return CSV_SENSORS

    @property
    def n_rows(self) -> int:
        return len(self._rows)

    def row_index(self, t_ns: int) -> int:
        # +1 us: report times are whole ns rounded down, so report 3 at 720/s (4166666 ns) is row 1
        return int((max(t_ns, 0) + 1000) // self._period_ns) % len(self._rows)

    def pose(self, sensor: int, t_ns: int) -> Pose:
        if not 0 <= sensor < CSV_SENSORS:
            raise ValueError(f"recording has sensors 0..{CSV_SENSORS - 1}, asked for {sensor}")
        return self._rows[self.row_index(t_ns)][sensor]


class SyntheticMotion:
    """Smooth, deterministic hand-like motion: each sensor circles around its own base point."""

    def __init__(self, n_sensors: int = 6, *, amplitude_mm: float = 30.0, frequency_hz: float = 0.5) -> None:
        if n_sensors < 1:
            raise ValueError(f"n_sensors must be >= 1, got {n_sensors}")
        self._n = n_sensors
        self.amplitude_mm = amplitude_mm
        self.frequency_hz = frequency_hz

    @property
    def n_sensors(self) -> int:
        return self._n

    def row_index(self, t_ns: int) -> None:
        return None

    def pose(self, sensor: int, t_ns: int) -> Pose:
        t = t_ns * 1e-9
        ph = 2.0 * math.pi * (self.frequency_hz * t + sensor / self._n)
        a = self.amplitude_mm
        pos = (150.0 + 20.0 * sensor + a * math.cos(ph), -40.0 + a * math.sin(ph), -100.0 + 0.5 * a * math.sin(2 * ph))
        az = ((60.0 * sensor + 90.0 * math.sin(ph) + 180.0) % 360.0) - 180.0
        angles = (az, 45.0 * math.sin(0.7 * ph), 120.0 * math.sin(0.3 * ph + sensor))
        return Pose(pos, angles, 0)


class StaticMotion:
    """Fixed poses (tests): sensor s always at ``poses[s]``."""

    def __init__(self, poses: Sequence[Pose]) -> None:
        if not poses:
            raise ValueError("StaticMotion needs at least one pose")
        self._poses = tuple(poses)

    @property
    def n_sensors(self) -> int:
        return len(self._poses)

    def row_index(self, t_ns: int) -> int:
        return 0

    def pose(self, sensor: int, t_ns: int) -> Pose:
        return self._poses[sensor]


class HeldMotion:
    """Another source's motion, with every sensor held still for the first ``hold_ns`` (as an operator
    holds the sensors while the first-contact self-test runs), then moving from where it was held."""

    def __init__(self, inner: MotionSource, hold_ns: int, held_at_ns: int = 1_500_000_000) -> None:
        if hold_ns < 0:
            raise ValueError(f"hold_ns must be >= 0, got {hold_ns}")
        self.inner = inner
        self.hold_ns = int(hold_ns)
        self.held_at_ns = int(held_at_ns)  # the inner motion's time shown while held (away from its start)

    @property
    def n_sensors(self) -> int:
        return self.inner.n_sensors

    def row_index(self, t_ns: int) -> int | None:
        return self.inner.row_index(self._inner_t(t_ns))

    def _inner_t(self, t_ns: int) -> int:
        return self.held_at_ns + max(0, t_ns - self.hold_ns)

    def pose(self, sensor: int, t_ns: int) -> Pose:
        return self.inner.pose(sensor, self._inner_t(t_ns))


def load_motion(spec: str | Path | None, n_sensors: int = 6) -> MotionSource:
    """A CSV recording when ``spec`` is a path, synthetic motion when it is None or 'synthetic'."""
    if spec is None or str(spec) == "synthetic":
        return SyntheticMotion(n_sensors)
    return CsvMotion(spec)
