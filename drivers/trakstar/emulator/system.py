"""Several emulated units on one sync cable: a shared cycle clock and one motion source."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from drivers.trakstar.emulator.device import CycleClock, DeviceBehaviour, EmulatedUnit, FaultPlan
from drivers.trakstar.motion import MotionSource, SyntheticMotion

__all__ = ["EmulatedSystem"]


class EmulatedSystem:
    """``n_units`` units with ``ports_per_unit`` sensors each, locked to one CycleClock.

    Motion sensors are assigned in order: unit 0 ports 0..n-1 get motion sensors 0..n-1, unit 1 the
    next n, ... (with the six-sensor recordings and 2 x 3 ports: S1-S3 on unit 0, S4-S6 on unit 1).
    Units at the same rate report at identical instants, like hardware on a sync cable.
    """

    def __init__(
        self,
        n_units: int = 2,
        ports_per_unit: int | Sequence[int] = 3,
        *,
        rate_hz: float = 80.0,
        motion: MotionSource | None = None,
        clock: Callable[[], int] | None = None,
        origin_ns: int | None = None,
        faults: Sequence[FaultPlan | None] | None = None,
        behaviour: DeviceBehaviour | None = None,
    ) -> None:
        if n_units < 1:
            raise ValueError(f"n_units must be >= 1, got {n_units}")
        ports = [ports_per_unit] * n_units if isinstance(ports_per_unit, int) else list(ports_per_unit)
        if len(ports) != n_units:
            raise ValueError(f"ports_per_unit needs {n_units} entries, got {ports}")
        total = sum(ports)
        self.motion = motion if motion is not None else SyntheticMotion(total)
        if self.motion.n_sensors < total:
            raise ValueError(f"motion source has {self.motion.n_sensors} sensors, the system needs {total}")
        if origin_ns is None:
            origin_ns = clock() if clock is not None else 0
        self.cycle_clock = CycleClock(origin_ns)
        self.units: list[EmulatedUnit] = []
        first = 0
        for u, n in enumerate(ports):
            self.units.append(
                EmulatedUnit(
                    n,
                    rate_hz=rate_hz,
                    motion=self.motion,
                    motion_sensors=range(first, first + n),
                    cycle_clock=self.cycle_clock,
                    clock=clock,
                    faults=faults[u] if faults is not None else None,
                    behaviour=behaviour,
                    name=f"unit{u}",
                    serial_number=1001 + u,
                    transmitter_serial=5001 + u,  # each trakSTAR drives its own transmitter
                )
            )
            first += n

    @classmethod
    def realtime(cls, n_units: int = 2, ports_per_unit: int | Sequence[int] = 3, **kwargs) -> EmulatedSystem:
        """A system on the real monotonic clock (dry runs and benchmarks)."""
        return cls(n_units, ports_per_unit, clock=time.monotonic_ns, **kwargs)

    def __getitem__(self, i: int) -> EmulatedUnit:
        return self.units[i]

    def __len__(self) -> int:
        return len(self.units)
