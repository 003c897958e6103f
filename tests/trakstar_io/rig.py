"""Builders for tests: emulated trakSTAR units on the emulated USB bus, with one virtual clock each."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from drivers.trakstar.emulator import DeviceBehaviour, EmulatedSystem, FaultPlan
from drivers.trakstar.emulator.usb_backend import EmulatedUsbBackend, EmulatedUsbDevice, VirtualClock
from drivers.trakstar.motion import MotionSource
from drivers.trakstar.tracker import Tracker, TrackerError, TrackerOptions, UnitSpec
from drivers.trakstar.types import TrackerRecord
from drivers.trakstar.unit import UnitConfig
from drivers.trakstar.usb_transport import UsbTransport

START_NS = 1_000_000_000
SIX_SENSORS = {"S1": (0, 0), "S2": (0, 1), "S3": (0, 2), "S4": (1, 0), "S5": (1, 1), "S6": (1, 2)}


@dataclass
class UsbRig:
    system: EmulatedSystem
    clocks: list[VirtualClock]
    devices: list[EmulatedUsbDevice]
    backend: EmulatedUsbBackend

    def spec(self, i: int, config: UnitConfig) -> UnitSpec:
        serial = self.devices[i].serial_number
        clock = self.clocks[i]
        backend = self.backend
        return UnitSpec(lambda: UsbTransport.open(serial_number=serial, backend=backend, clock_ns=clock),
                        config=config, clock_ns=clock, wait_s=clock.sleep_s)


def usb_rig(n_units: int = 2, ports: int | Sequence[int] = 3,
            faults: Sequence[FaultPlan | None] | None = None, *, behaviour: DeviceBehaviour | None = None,
            motion: MotionSource | None = None, in_halted_at_open: bool = False) -> UsbRig:
    """``n_units`` emulated units on one sync cable, each its own USB device with its own virtual clock."""
    system = EmulatedSystem(n_units, ports, origin_ns=START_NS, faults=faults, behaviour=behaviour, motion=motion)
    clocks = [VirtualClock(START_NS) for _ in range(n_units)]
    devices = [EmulatedUsbDevice(u, f"TS{1001 + i}", clock=clocks[i], address=2 + i, port_numbers=(i + 1,),
                                 in_halted_at_open=in_halted_at_open)
               for i, u in enumerate(system.units)]
    return UsbRig(system, clocks, devices, EmulatedUsbBackend(devices))


def collect(tracker: Tracker, per_unit: dict[int, int]) -> dict[int, list[TrackerRecord]]:
    """Consume records until each unit in ``per_unit`` delivered that many; a failure propagates.

    Stops nothing: the caller stops the tracker.
    """
    got: dict[int, list[TrackerRecord]] = {u: [] for u in range(len(tracker.unit_stats()))}
    while any(len(got[u]) < n for u, n in per_unit.items()):
        for r in tracker.get_batch(timeout_s=1.0):
            got[r.unit].append(r)
    return got


def collect_until_failure(tracker: Tracker) -> tuple[dict[int, list[TrackerRecord]], TrackerError]:
    """Consume records until ``get_batch`` raises a unit failure; returns the records and the failure."""
    got: dict[int, list[TrackerRecord]] = {u: [] for u in range(len(tracker.unit_stats()))}
    while True:
        try:
            batch = tracker.get_batch(timeout_s=1.0)
        except TrackerError as exc:
            return got, exc
        for r in batch:
            got[r.unit].append(r)


def options(**kw: object) -> TrackerOptions:
    base = {"queue_capacity_records": 1_000_000, "max_reconnect_attempts": 5}
    base.update(kw)
    return TrackerOptions(**base)  # type: ignore[arg-type]
