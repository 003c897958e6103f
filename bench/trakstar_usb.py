"""Two trakSTAR units x three sensors at 720 records/s per sensor through the real USB code path.

The production path -- pyusb ``usb.core.find`` on a backend, ``UsbTransport`` bulk reads, ``TrakstarUnit``
configuration, the ``Tracker``'s reader threads and hand-off, H1's decoder -- runs unchanged against
``emulator.usb_backend`` (the pyusb backend presenting two ``EmulatedUnit``s on one sync cable).

Runs (one process; each prints its numbers under its key):

- ``components``: one thread, no emulator in the measured path: after configuring through the emulator,
  the bulk IN transfers are served from pre-captured reports (one 45-byte report of 3 group-mode records
  per read, what a real unit sends) by a stub backend whose own thread CPU is measured and subtracted.
  Per read (us): ``UsbTransport.read`` alone, ``RecordDecoder.feed`` alone, ``UnitReader.read`` (the
  own-thread path: transport + raw tap + unit + reader logic + decoder), the ``Tracker`` reader's
  ``stream_once`` (transport + unit + decoder + reader logic + hand-off push) without and with a raw tap
  (``on_raw`` appending to a bounded deque: what the capture service's ``HardwareTrackerSource`` runs);
  and what each costs for 2 units x 720 reads/s as a fraction of one core. Hot loop: a lower bound of
  the cost, not what it is at real pace (see ``replay``); ``decoder_feed_after_sleeping_one_report_
  period`` shows the difference: the same feed, each after a 1.39 ms sleep (cold caches).
- ``replay``: the ``Tracker`` (two reader threads, raw tap on) at real pace, the emulator out of the
  measured path: once a unit streams, each bulk IN transfer sleeps until the next report is due (as
  libusb blocks in the kernel) and copies a pre-captured report; the consumer is this bench's loop.
- ``realtime``: the same, with the emulated units producing the records live (wall clock).
- ``virtual``: each unit on its own virtual clock (as in the tests), 30 s of device time read as fast as
  the code can: the speed-up over real time is the head-room of the path.

CPU accounting of the threaded runs (over the window from the first record to the last wanted one):
``process`` = process CPU; ``emulation`` = thread CPU spent inside the emulated backend's transfers (the
stand-in for libusb and the device; with ``replay`` only the sleep and one copy); ``reader_threads`` =
CPU of the two reader threads (per-thread clocks) minus the emulation inside them: the driver's read path
(pyusb's Python layer, transport, unit, decoder, tracker logic, hand-off push); ``consumer`` = the main
thread (the hand-off's pop and this bench's loop over the records); ``driver`` = process - emulation
(everything but the emulation, consumer included). All as fractions of one core.

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import array
import collections
import itertools
import json
import os
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import usb.core

from drivers.trakstar import commands
from drivers.trakstar.decoder import RecordDecoder
from drivers.trakstar.emulator import EmulatedSystem
from drivers.trakstar.emulator.usb_backend import (
    LIBUSB_ERROR_TIMEOUT,
    EmulatedUsbBackend,
    EmulatedUsbDevice,
    RealClock,
    VirtualClock,
)
from drivers.trakstar.tracker import Tracker, TrackerOptions, UnitReader, UnitSpec
from drivers.trakstar.types import RecordFormat
from drivers.trakstar.unit import UnitConfig
from drivers.trakstar.usb_transport import UsbTransport

SENSORS = {"S1": (0, 0), "S2": (0, 1), "S3": (0, 2), "S4": (1, 0), "S5": (1, 1), "S6": (1, 2)}
RATE_HZ = 240.0
REPORTS_PER_S = 3 * RATE_HZ
REPORT_PERIOD_NS = 1e9 / REPORTS_PER_S
FMT = RecordFormat.POSITION_QUATERNION


def _thread_cpu_s(ident: int | None) -> float:
    """CPU seconds of a live thread (Linux per-thread clock); 0 when it is gone."""
    if ident is None:
        return 0.0
    try:
        return time.clock_gettime(time.pthread_getcpuclockid(ident))
    except (OSError, AttributeError):
        return 0.0


class _MeteredBackend(EmulatedUsbBackend):
    """The emulated backend, adding up the thread CPU time spent in its transfers per calling thread: the
    emulation's own cost (the polling loop standing in for libusb's blocking wait, and the emulated units
    producing records), so the bench can report the driver's CPU apart from it."""

    def __init__(self, devices: list[EmulatedUsbDevice]) -> None:
        super().__init__(devices)
        self.cpu_by_thread: dict[int, float] = {}

    @property
    def cpu_s(self) -> float:
        return sum(self.cpu_by_thread.values())

    def _metered(self, fn, *args):
        t = time.thread_time()
        try:
            return fn(*args)
        finally:
            ident = threading.get_ident()  # each thread writes only its own key: no lock needed
            self.cpu_by_thread[ident] = self.cpu_by_thread.get(ident, 0.0) + (time.thread_time() - t)

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        return self._metered(super().bulk_read, dev_handle, ep, intf, buff, timeout)

    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        return self._metered(super().bulk_write, dev_handle, ep, intf, data, timeout)


def _captured_reports(unit_index: int, seconds: float = 2.0) -> list[bytes]:
    """One report (3 group-mode records, 45 bytes) per item, from an emulated unit on virtual time."""
    system = EmulatedSystem(2, 3, rate_hz=RATE_HZ, origin_ns=0)
    unit = system.units[unit_index]
    # FBB auto-config first (it resets the formats), then 600 ms of quiet before the unit takes commands
    unit.receive(commands.fbb_auto_config(), 0)
    t0 = int(commands.FBB_AUTO_CONFIG_WAIT_S * 1e9)
    unit.receive(commands.select_format(FMT) + commands.set_group_mode(True) + commands.stream(), t0)
    data = unit.read(1 << 24, t0 + int(seconds * 1e9))
    size = 45
    return [data[i : i + size] for i in range(0, len(data) - size + 1, size)]


class _PacedReplayBackend(_MeteredBackend):
    """The metered emulated backend, except that once a unit streams its bulk IN transfers are served
    from captured reports at real pace: each transfer sleeps until the next report is due (libusb blocks
    in the kernel the same way) and copies one report. The emulated unit is told to stop its own stream
    (it would otherwise compute every report) and answers again from the host's next command on."""

    def __init__(self, devices: list[EmulatedUsbDevice], reports: dict[str, list[bytes]]) -> None:
        super().__init__(devices)
        self._reports = reports
        self._replay: dict[str, list] = {}  # serial -> [report iterator, next due ns]

    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        self._replay.pop(dev_handle.device.serial_number, None)  # the host speaks: the replay ends
        return super().bulk_write(dev_handle, ep, intf, data, timeout)

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        dev = dev_handle.device
        state = self._replay.get(dev.serial_number)
        if state is None:
            if not getattr(dev.unit, "streaming", False):
                return super().bulk_read(dev_handle, ep, intf, buff, timeout)
            dev.unit.receive(commands.stop_stream())  # take over the stream
            state = self._replay[dev.serial_number] = [itertools.cycle(self._reports[dev.serial_number]),
                                                       time.monotonic_ns()]
        return self._metered(self._replay_read, state, buff, timeout)

    @staticmethod
    def _replay_read(state: list, buff: array.array, timeout_ms: int) -> int:
        wait_ns = state[1] - time.monotonic_ns()
        if wait_ns > timeout_ms * 1_000_000:
            time.sleep(timeout_ms / 1000)
            raise usb.core.USBTimeoutError("Operation timed out", LIBUSB_ERROR_TIMEOUT, 110)
        if wait_ns > 0:
            time.sleep(wait_ns / 1e9)
        state[1] += REPORT_PERIOD_NS
        chunk = next(state[0])
        n = len(chunk)
        buff[:n] = array.array("B", chunk)
        return n


def _run(clocks: list, system: EmulatedSystem, seconds: float, *, virtual: bool,
         replay: bool = False) -> dict[str, object]:
    devices = [EmulatedUsbDevice(u, f"TS{1001 + i}", clock=clocks[i], address=2 + i, port_numbers=(i + 1,))
               for i, u in enumerate(system.units)]
    backend = (_PacedReplayBackend(devices, {f"TS{1001 + i}": _captured_reports(i) for i in range(2)}) if replay
               else _MeteredBackend(devices))

    def spec(i: int) -> UnitSpec:
        # at real pace the driver stamps with time.monotonic_ns, as in production (RealClock, the
        # emulated devices' clock, reads the same CLOCK_MONOTONIC through a Python method)
        clock = clocks[i] if virtual else time.monotonic_ns
        return UnitSpec(
            lambda: UsbTransport.open(serial_number=f"TS{1001 + i}", backend=backend, clock_ns=clock),
            config=UnitConfig(rate_hz=RATE_HZ), clock_ns=clock,
            wait_s=clocks[i].sleep_s if virtual else None)

    raw: collections.deque = collections.deque(maxlen=10_000)  # the recorder's raw channel stand-in

    def on_raw(unit: int, direction: str, host_ns: int, data: bytes) -> None:
        raw.append((unit, direction, host_ns, data))

    tracker = Tracker([spec(0), spec(1)], SENSORS, on_raw=on_raw,
                      options=TrackerOptions(queue_capacity_records=2_000_000 if virtual else 100_000))
    want = int(seconds * REPORTS_PER_S)  # reports per unit
    counters: dict[int, dict[int, list[int]]] = {0: {}, 1: {}}
    first_ns: dict[int, int] = {}
    last_ns: dict[int, int] = {}
    n_flagged = 0
    main_ident = threading.get_ident()

    def snapshot() -> dict[str, float]:
        readers = [r.thread.ident if r.thread is not None else None for r in tracker._runners]
        emu = backend.cpu_by_thread
        return {"wall": time.perf_counter(), "process": time.process_time(), "emulation": backend.cpu_s,
                "readers": sum(_thread_cpu_s(t) for t in readers),
                "readers_emulation": sum(emu.get(t, 0.0) for t in readers if t is not None),
                "consumer": time.thread_time(), "consumer_emulation": emu.get(main_ident, 0.0)}

    start: dict[str, float] | None = None
    end: dict[str, float] | None = None
    tracker.start()
    try:
        done = False
        while not done:
            batch = tracker.get_batch(timeout_s=1.0)
            if batch and start is None:
                start = snapshot()  # the window opens at the first record: connect/configure excluded
            for r in batch:
                per_port = counters[r.unit].setdefault(r.port, [])
                if len(per_port) >= want:
                    continue
                per_port.append(r.counter)
                first_ns.setdefault(r.unit, r.host_ns)
                last_ns[r.unit] = r.host_ns
                n_flagged += bool(r.flags)
            done = all(len(counters[u].get(p, [])) >= want for u in (0, 1) for p in (0, 1, 2))
        end = snapshot()  # before stop: the reader threads' clocks end with them
    finally:
        tracker.stop()
    assert start is not None and end is not None
    d = {k: end[k] - start[k] for k in end}
    wall = d["wall"]
    lost = 0
    for u in (0, 1):
        for p in (0, 1, 2):
            c = counters[u][p]
            lost += (c[-1] - c[0] + 1) - len(c)  # counter gaps = reports lost
    stats = tracker.unit_stats()
    span_s = [(last_ns[u] - first_ns[u]) / 1e9 for u in (0, 1)]
    device_s = max(span_s)
    reads = sum(s.reads for s in stats)
    return {
        "device_seconds": round(device_s, 3),
        "wall_seconds": round(wall, 3),
        "records_per_s_per_sensor": round((want - 1) / device_s, 1) if device_s else None,
        "records_per_sensor": want,
        "reads_per_s_per_unit": round(reads / 2 / device_s, 1) if device_s else None,
        "lost_records": lost,
        "flagged_records": n_flagged,
        "overflow_records": tracker.overflow_records,
        "phase_errors": sum(s.phase_errors for s in stats),
        "gaps": sum(s.gaps for s in stats),
        "cpu_seconds": round(d["process"], 3),
        "cpu_fraction_of_one_core": round(d["process"] / wall, 4),
        "emulated_usb_cpu_seconds": round(d["emulation"], 3),
        "driver_cpu_fraction_of_one_core": round((d["process"] - d["emulation"]) / wall, 4),
        "reader_threads_cpu_fraction_of_one_core": round((d["readers"] - d["readers_emulation"]) / wall, 4),
        "consumer_cpu_fraction_of_one_core": round((d["consumer"] - d["consumer_emulation"]) / wall, 4),
        "speedup_vs_realtime": round(device_s / wall, 2),
    }


class _StubUnit:
    """Stands in for the emulated unit once streaming: hands out captured reports, one per read."""

    connected = True

    def __init__(self, reports: list[bytes]) -> None:
        self._next = itertools.cycle(reports).__next__

    def receive(self, data: bytes, now_ns: int | None = None) -> None:
        pass

    def read(self, max_bytes: int, now_ns: int | None = None) -> bytes:
        return self._next()


class _StubBackend(EmulatedUsbBackend):
    """bulk IN = one captured report, no polling loop; its own thread CPU is added up (to subtract)."""

    cpu_s = 0.0

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        t = time.thread_time()
        dev = dev_handle.device
        chunk = dev.unit.read(len(buff))
        n = len(chunk)
        if n:
            buff[:n] = array.array("B", chunk)
        dev.clock.advance(int(REPORT_PERIOD_NS))
        self.cpu_s += time.thread_time() - t
        return n


def _components(n_reads: int, repeats: int = 3) -> dict[str, object]:
    """Per-read thread CPU of each piece of the read path, one thread, emulator out of the measured path."""
    reports = _captured_reports(0)
    start = 1_000_000_000

    def open_reader(host: str):
        system = EmulatedSystem(1, 3, rate_hz=80, origin_ns=start)
        clock = VirtualClock(start)
        dev = EmulatedUsbDevice(system.units[0], "TS1001", clock=clock)
        backend = _StubBackend([dev])
        mono = time.monotonic_ns  # production's stamp clock; the stub advances the device's own clock
        spec = UnitSpec(lambda: UsbTransport.open(serial_number="TS1001", backend=backend, clock_ns=mono),
                        config=UnitConfig(rate_hz=RATE_HZ), clock_ns=mono, wait_s=clock.sleep_s)
        if host == "unit_reader":  # the service's own-thread path (raw reads kept per call)
            reader = UnitReader(spec)
            reader.open()
            dev.unit = _StubUnit(reports)  # type: ignore[assignment]
            return reader, backend, reader.read
        raw: collections.deque = collections.deque(maxlen=10_000)

        def on_raw(unit: int, direction: str, host_ns: int, data: bytes) -> None:
            raw.append((unit, direction, host_ns, data))
        tracker = Tracker([spec], {"S1": (0, 0), "S2": (0, 1), "S3": (0, 2)},
                          options=TrackerOptions(queue_capacity_records=10 * n_reads),
                          on_raw=on_raw if host == "tracker_tap" else None)
        runner = tracker._runners[0]
        runner.connect()
        dev.unit = _StubUnit(reports)  # type: ignore[assignment]
        opts = tracker.options

        handoff = tracker.handoff

        def step() -> None:
            runner.stream_once(opts)
        return runner, backend, step, handoff

    def measure(fn, backend=None, between=None) -> float:
        best = float("inf")
        for _ in range(repeats):
            if between is not None:
                between()
            if backend is not None:
                backend.cpu_s = 0.0
            t0 = time.thread_time()
            for _ in range(n_reads):
                fn()
            dt = time.thread_time() - t0 - (backend.cpu_s if backend is not None else 0.0)
            best = min(best, dt / n_reads * 1e6)
        return best

    out: dict[str, float] = {}
    # UsbTransport.read alone (pyusb layer + transport), on the configured unit's transport
    reader, backend, read = open_reader("unit_reader")
    transport = reader._runner.unit.transport.inner
    out["usb_transport_read"] = measure(lambda: transport.read(4096, 0.1), backend)
    out["unit_reader_read"] = measure(lambda: read(0.1), backend)
    reader.close()
    for host in ("tracker", "tracker_tap"):
        runner, backend, step, handoff = open_reader(host)
        # the consumer's pop is outside the measured loop: drained between repeats
        out[f"{host}_stream_once"] = measure(step, backend, between=lambda h=handoff: h.pop_all(0, lambda: True))
        runner.disconnect()
    # the decoder alone, one report per feed
    dec = RecordDecoder(FMT, unit=0, group_mode=True, ports=(0, 1, 2))
    it = itertools.cycle(reports).__next__
    host = [0]

    def feed() -> None:
        host[0] += 1
        dec.feed(it(), host[0])
    out["decoder_feed"] = measure(feed)

    def feed_paced(n: int = 3000) -> float:
        # the same feed, each after sleeping one report period as a reader does between reads: on a
        # shared machine the caches are cold again by then (this is what the threaded runs pay)
        total = 0.0
        for _ in range(n):
            time.sleep(REPORT_PERIOD_NS / 1e9)
            t0 = time.thread_time()
            feed()
            total += time.thread_time() - t0
        return total / n * 1e6
    out["decoder_feed_after_sleeping_one_report_period"] = feed_paced()
    reads_per_s = 2 * REPORTS_PER_S
    return {
        "us_per_read": {k: round(v, 2) for k, v in out.items()},
        "fraction_of_one_core_2_units_720_reads_per_s": {k: round(v * reads_per_s / 1e6, 4) for k, v in out.items()},
        "reads": n_reads,
        "setup": "one thread, time.thread_time best of 3, stub backend serving captured 45-byte reports "
                 "(3 records) after configuring through the emulator; the stub's own CPU is subtracted",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=30.0, help="capture length of each run (default 30)")
    parser.add_argument("--component-reads", type=int, default=20_000, help="reads per component measurement")
    args = parser.parse_args()

    components = _components(args.component_reads)
    real = RealClock()
    now = time.monotonic_ns()
    replay = _run([real, real], EmulatedSystem(2, 3, rate_hz=80, origin_ns=now), args.seconds, virtual=False,
                  replay=True)
    now = time.monotonic_ns()
    realtime = _run([real, real], EmulatedSystem(2, 3, rate_hz=80, origin_ns=now), args.seconds, virtual=False)
    start = 1_000_000_000
    vclocks = [VirtualClock(start), VirtualClock(start)]
    virtual = _run(vclocks, EmulatedSystem(2, 3, rate_hz=80, origin_ns=start), args.seconds, virtual=True)
    print(json.dumps({
        "units": 2, "sensors_per_unit": 3, "rate_hz": RATE_HZ,
        "target_records_per_s_per_sensor": REPORTS_PER_S,
        "components": components,
        "replay": replay, "realtime": realtime, "virtual": virtual,
    }, indent=2))


if __name__ == "__main__":
    main()
