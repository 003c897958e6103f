"""What a streaming unit's health check costs: the gap in its records, on the USB path.

Prints one JSON object: for the quick periodic check (error code only, while healthy) and the full
health read (status, error, serial numbers, FBB status: what a condition such as saturation brings),
the gap between the last record before and the first after, in device time, and the records that gap
costs per sensor; and, for a check every 5 s, the share of records lost to checks.

Device time comes from the emulated USB bus's virtual clock: one bulk IN poll per 1 ms USB frame, as a
full-speed host polls, so the gaps are what the protocol exchange costs on the wire (not this machine's
speed). The unit runs at 240 Hz (720 records/s per sensor), 3 sensors, POSITION/ANGLES.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from drivers.trakstar.emulator import EmulatedSystem, FaultEvent, FaultKind, FaultPlan  # noqa: E402
from drivers.trakstar.emulator.usb_backend import EmulatedUsbBackend, EmulatedUsbDevice, VirtualClock  # noqa: E402
from drivers.trakstar.tracker import Tracker, TrackerOptions, UnitSpec  # noqa: E402
from drivers.trakstar.unit import UnitConfig  # noqa: E402
from drivers.trakstar.usb_transport import UsbTransport  # noqa: E402

START_NS = 1_000_000_000
RATE_HZ = 240.0
INTERVAL_S = 0.5  # probes in the measurement (the service's default interval is below)
SERVICE_INTERVAL_S = 5.0  # an example interval (the service default is off: docs/HARDWARE.md)


def gaps(faults: FaultPlan | None, seconds: float = 6.0) -> list[float]:
    """Gap (ms) of every health-check restart in ``seconds`` of device time."""
    system = EmulatedSystem(1, 3, rate_hz=RATE_HZ, origin_ns=START_NS, faults=[faults])
    clock = VirtualClock(START_NS)
    backend = EmulatedUsbBackend([EmulatedUsbDevice(system.units[0], "TS1", clock=clock)])
    spec = UnitSpec(lambda: UsbTransport.open(serial_number="TS1", backend=backend, clock_ns=clock),
                    config=UnitConfig(rate_hz=RATE_HZ), clock_ns=clock, wait_s=clock.sleep_s)
    events = []
    tracker = Tracker([spec], {"S1": (0, 0)}, on_event=events.append,
                      options=TrackerOptions(health_check_interval_s=INTERVAL_S, queue_capacity_records=10**7))
    with tracker:
        n = 0
        while clock() < START_NS + seconds * 1e9 + 2e9:  # + connect time
            n += len(tracker.get_batch(timeout_s=1.0))
    return [e.gap_ns / 1e6 for e in events if e.kind == "gap" and "health probe" in e.message and e.gap_ns]


def main() -> int:
    quick = gaps(None)
    # a sensor that stays saturated: every check finds warning 32 and reads the full health
    full = gaps(FaultPlan(events=[FaultEvent(10, FaultKind.SATURATE, port=1)]))
    per_s = 3 * RATE_HZ
    out = {
        "quick_gap_ms": {"median": round(statistics.median(quick), 2), "max": round(max(quick), 2), "n": len(quick)},
        "full_gap_ms": {"median": round(statistics.median(full), 2), "max": round(max(full), 2), "n": len(full)},
        "records_lost_per_check_per_sensor": {"quick": round(statistics.median(quick) * per_s / 1000, 1),
                                              "full": round(statistics.median(full) * per_s / 1000, 1)},
        "example_interval_s": SERVICE_INTERVAL_S,
        "records_lost_fraction_at_example_interval": round(statistics.median(quick) / 1000 / SERVICE_INTERVAL_S, 5),
        "setup": "1 unit x 3 sensors, 240 Hz, POSITION_ANGLES, emulated USB, virtual clock (1 ms per bulk poll)",
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
