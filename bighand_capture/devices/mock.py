"""Mock devices: the raw channels of a recorded session played back as if the hardware delivered them.

A ``MockWorld`` reads a session file (the raw channels every recording has: each transport read of each
tracker unit with its arrival time, each depth frame with its device timestamp) and hands each event to
the mock device it belongs to, in arrival order:

- ``MockTrackerSource``: the unit's reads go through the driver's real decoder
  (``drivers.trakstar.decoder.RecordDecoder``), exactly as a transport read would;
- ``MockDepthSource``: the depth frames as a reader delivers them.

Pacing: ``realtime`` sleeps until each event's (shifted) arrival time, so the service runs like live
capture; ``fast`` does not sleep and the devices advance in lock step through small per-device buffers
(the pipeline's clock then follows the session's own time, see ``now_ns``). ``loop`` plays the session
again and again, each device's times shifted by its own whole number of periods so the clock models see a
continuous stream; each device goes through its passes on its own reader and the devices' events are merged
by their shifted arrival times, so no device falls behind the others however many loops are played (their
loop periods differ: a file-order playback made the demo camera 0.6 ms later per loop).

Faults for tests (the lowest layer, so the pipeline's own handling is what is exercised):
``unplug(device, at_ns, duration_ns)`` makes the device raise ``DeviceDisconnected`` and lose its events
for that span; ``stall(at_s, duration_s)`` stops the camera's frames without a sequence gap;
``sensor_flags(unit, port, flags, at_ns, duration_ns)`` marks that sensor's records
(e.g. NOT_ATTACHED) the way unit control does through ``RecordDecoder.set_port_flags``.

Recorded health flags: a recording made on the hardware path carries the driver's flag changes
(/tracker/unitN/port_flags, ``TrackerPortFlagsChange`` from ``iter_raw``, sorted before the read they apply
from). The world keeps the flag set in force per unit and every read it hands out carries it, so the mock
source puts them on its decoder before decoding that read -- as ``HardwareTrackerSource`` and replay do --
also after an unplug (the reads lost then do not lose a change) and after ``rebase()``/``redecode()``. A
``sensor_flags`` fault is OR-ed onto the recorded flags of its port while active. Each pass of a looped
session starts with no recorded flags, as the recording did.
"""

from __future__ import annotations

import heapq
import logging
import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bighand_capture.recording import schemas as S
from bighand_capture.recording.reader import (
    DepthEvent,
    RecordingReader,
    TrackerPortFlagsChange,
    TrackerRead,
)
from bighand_capture.devices.sources import (
    DepthSource,
    DeviceDisconnected,
    DeviceError,
    EndOfSession,
    TrackerChunk,
    TrackerSource,
)
from bighand_capture.timing.preroll import ClockPreroll
from drivers.depth.frame import DepthFrame, FrameFlags
from drivers.depth.reader import StallDetector
from drivers.trakstar.decoder import RecordDecoder
from drivers.trakstar.types import (
    DEFAULT_MATRIX_CONVENTION,
    DEFAULT_QUATERNION_CONVENTION,
    MatrixConvention,
    QuaternionConvention,
    RecordFormat,
    SensorFlags,
)

log = logging.getLogger(__name__)

_END = object()
# How far each device's reader reorders the file's messages by arrival (the writer leaves them out of
# order by at most its batch and chunk times, tens of ms): iter_raw decodes this much of a pass before its
# first event, in the playback thread, at every loop seam (its 2 s default stalled the played devices for
# ~0.5 s per pass and starved the service's threads in one burst: issue 14 item 9)
REORDER_WINDOW_NS = 250_000_000


@dataclass
class _Fault:
    kind: str  # "unplug" | "flags"
    device: str
    start_ns: int  # session time (ns since the first event), before shifting
    end_ns: int
    unit: int = 0
    port: int = 0
    flags: SensorFlags = SensorFlags.NONE


@dataclass
class _Device:
    name: str
    q: queue.Queue = field(default_factory=lambda: queue.Queue(maxsize=8))


class MockWorld:
    """Plays a session's raw events to its mock devices (one dispatcher thread: the simulated hardware)."""

    def __init__(self, session: str | Path, *, pace: str = "realtime", loop: bool = False,
                 start_offset_ns: int | None = None) -> None:
        if pace not in ("realtime", "fast"):
            raise ValueError(f"pace {pace!r}: expected 'realtime' or 'fast'")
        self.path = Path(session)
        if not self.path.is_file():
            raise FileNotFoundError(f"mock session {self.path} does not exist (devices.mock.session)")
        self.pace = pace
        self.loop = loop
        self._devices: dict[str, _Device] = {}
        self._faults: list[_Fault] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._virtual_now = 0
        self._start_offset_ns = start_offset_ns
        self._base_lock = threading.Lock()
        self.loops_done = 0  # passes of the session every device has begun (beyond the first)
        self._passes: dict[str, int] = {}
        self.events = 0
        self.cpu_s = 0.0  # CPU time of the playback thread (the simulated hardware, not the service)
        self._go = threading.Event()  # playback starts when set (hold() / release())
        self._go.set()
        self._scan()

    def _scan(self) -> None:
        """One pass over the session: units present, first/last times, loop shifts per device."""
        first: int | None = None
        last: dict[str, int] = {}
        count: dict[str, int] = {}
        # tracker raw batches and depth metadata only: no depth image is decoded for the scan
        reader = RecordingReader(self.path)
        self.recorded_preroll = ClockPreroll.empty()
        for topic, _, msg, _ in reader.iter_messages(["/tracker/*", S.TOPIC_DEPTH_META, S.TOPIC_CLOCK_PREROLL]):
            if topic == S.TOPIC_CLOCK_PREROLL:
                self.recorded_preroll = S.preroll_from_proto(msg)
                continue
            if topic.endswith("/raw"):
                if not msg.arrival_ns:
                    continue
                name, t = f"tracker{msg.unit}", int(msg.arrival_ns[-1])
                first = int(msg.arrival_ns[0]) if first is None else min(first, int(msg.arrival_ns[0]))
                count[name] = count.get(name, 0) + len(msg.arrival_ns) - 1
            elif topic == S.TOPIC_DEPTH_META:
                name, t = "camera", int(msg.host_ns)
            else:
                continue
            first = t if first is None else min(first, t)
            last[name] = t
            count[name] = count.get(name, 0) + 1
        if first is None:
            raise ValueError(f"mock session {self.path} has no raw tracker or depth channels")
        self.first_ns = first
        self.device_names = sorted(count)
        span = max(last.values()) - first
        # Loop shifts per device. A session made by the demo generator says how to loop seamlessly (a whole
        # number of each device's own periods, metadata "config.mock.loop.*"); for any other recording
        # every device shifts by the span plus a margin and the clock models see one jump per loop.
        meta = reader.metadata.get("session", {})
        self.session_metadata: dict[str, str] = dict(meta)  # what the session says it was made with
        default = float(span + 50_000_000)
        self.shift_ns = {name: float(meta.get(f"config.mock.loop.{name}.shift_ns", default)) for name in count}
        self.camera_device_shift_ns = float(meta.get("config.mock.loop.camera.device_shift_ns", self.shift_ns.get("camera", default)))
        self.camera_sequence_shift = int(float(meta.get("config.mock.loop.camera.sequence_shift", 0)))
        # One shift for every device, or what the camera shows and what the tracker says drift apart by the
        # difference each loop (0.6 ms per loop in the demo session: 0.5 s after an hour, which the live
        # latency estimate reported). The trackers' shift (a whole number of their report periods, which
        # their counter-based clocks need) is the one; the camera, timed by its own device clock, sees one
        # frame interval per loop longer or shorter by the difference, its device time shifted alike.
        tracker_shifts = {v for k, v in self.shift_ns.items() if k.startswith("tracker")}
        if "camera" in self.shift_ns and len(tracker_shifts) == 1:
            common = tracker_shifts.pop()
            self.camera_device_shift_ns *= common / self.shift_ns["camera"]
            self.shift_ns["camera"] = common
        self.loop_shift_ns = max(self.shift_ns.values())  # session time of one loop (fault schedule)
        self.span_ns = span
        self.counts = count

    # -- devices ------------------------------------------------------------------------------------------

    def tracker(self, unit: int, fmt: RecordFormat, ports: tuple[int, ...], expected_hz: float,
                conventions: tuple[QuaternionConvention, MatrixConvention] | None = None) -> MockTrackerSource:
        """The mock source of tracker unit ``unit`` (decoding with ``fmt`` in group mode over ``ports``).

        ``conventions``: how to read its orientation words (None: the driver's defaults)."""
        name = f"tracker{unit}"
        if name not in self.device_names:
            raise ValueError(f"mock session {self.path} has no raw channel for unit {unit}")
        dev = self._devices.setdefault(name, _Device(name))
        return MockTrackerSource(self, dev, unit, fmt, ports, expected_hz, conventions)

    def camera(self, expected_hz: float = 60.0) -> MockDepthSource:
        if "camera" not in self.device_names:
            raise ValueError(f"mock session {self.path} has no depth channel")
        dev = self._devices.setdefault("camera", _Device("camera"))
        return MockDepthSource(self, dev, expected_hz)

    # -- faults -------------------------------------------------------------------------------------------

    def unplug(self, device: str, at_s: float, duration_s: float) -> None:
        """Unplug ``device`` (tracker0, tracker1, camera) ``at_s`` into the session for ``duration_s``."""
        self._faults.append(_Fault("unplug", device, int(at_s * 1e9), int((at_s + duration_s) * 1e9)))

    def stall(self, at_s: float, duration_s: float) -> None:
        """The camera sends nothing from ``at_s`` for ``duration_s``, then goes on: its frames of that span are
        never made, so its sequence count does not advance (no sequence gap), while device time does."""
        self._faults.append(_Fault("stall", "camera", int(at_s * 1e9), int((at_s + duration_s) * 1e9)))

    def sensor_flags(self, unit: int, port: int, flags: SensorFlags, at_s: float, duration_s: float) -> None:
        """Mark unit/port records with ``flags`` from ``at_s`` for ``duration_s`` (health reported by the unit)."""
        self._faults.append(_Fault("flags", f"tracker{unit}", int(at_s * 1e9), int((at_s + duration_s) * 1e9),
                                   unit=unit, port=port, flags=flags))

    def _active(self, device: str, kind: str, t_rel: int) -> list[_Fault]:
        return [f for f in self._faults if f.device == device and f.kind == kind and f.start_ns <= t_rel < f.end_ns]

    # -- playback -----------------------------------------------------------------------------------------

    @property
    def behind_ns(self) -> int:
        """Real-time pace: how long ago the latest played event was due (its spacing when on time; seconds
        while playback catches up after a hold or a start-up that took the CPU)."""
        return time.monotonic_ns() - self._virtual_now if self.pace == "realtime" and self.events else 0

    def hold(self) -> None:
        """Do not start playing until ``release()`` (the demo starts its recording first)."""
        self._go.clear()

    def release(self) -> None:
        self._go.set()

    def _base_ns(self) -> int:
        """The shift from session time to the pipeline's clock, fixed by its first use (real-time pace: the
        session's clock starts 20 ms after that; fast pace: the session's own time)."""
        with self._base_lock:
            if self._start_offset_ns is None:
                self._start_offset_ns = 0 if self.pace == "fast" else time.monotonic_ns() + 20_000_000 - self.first_ns
            return self._start_offset_ns

    def clock_preroll(self) -> ClockPreroll:
        """The session's recorded clock pre-roll (its clocks' history before its first item; empty when it has
        none), on the pipeline's clock: fed to the clock models before the first item, as replay does, so a
        session recorded after the warm-up plays locked from its first frame."""
        pre = self.recorded_preroll
        if not len(pre):
            return pre
        return ClockPreroll(pre.stream, pre.value, pre.host_ns + self._base_ns(), pre.camera_domain)

    def now_ns(self) -> int:
        """The pipeline's clock: real CLOCK_MONOTONIC when paced, else the session time being played."""
        return time.monotonic_ns() if self.pace == "realtime" else self._virtual_now

    def start(self) -> None:
        if self._thread is None:
            if self.pace == "fast":
                self._base_ns()
            self._virtual_now = self.first_ns + (self._start_offset_ns or 0)
            self._thread = threading.Thread(target=self._run, name="mock-world", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        for dev in self._devices.values():
            try:
                dev.q.put_nowait(_END)
            except queue.Full:
                pass
        if self._thread is not None:
            self._thread.join(5)

    def _put(self, dev: _Device, item: Any) -> bool:
        while not self._stop.is_set():
            try:
                dev.q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _device_passes(self, name: str, base: int) -> Iterator[tuple[int, int, Any]]:
        """``(host ns, pass, item)`` of device ``name``'s events over every pass of the session, in its own
        arrival order: each pass shifted by the device's own loop period (``shift_ns``), so its arrival
        times, device times and sequence numbers run on seamlessly from one pass to the next.

        One reader per device, so that each device goes through its passes at its own pace: the devices'
        loop periods differ (a whole number of each one's own periods), and one reader for all would hand a
        device's events out by the file's order, later and later against the others' (0.6 ms per pass for
        the demo session's camera: 180 ms behind after 20 minutes)."""
        k = 0
        camera = name == "camera"
        while True:
            # the recorded health flags in force (port -> SensorFlags): none at the start of a pass,
            # replaced by each recorded change, carried by every read of the unit from then on
            recorded: dict[int, SensorFlags] = {}
            shift = round(k * self.shift_ns[name])
            for ev in RecordingReader(self.path).iter_raw(reorder_window_ns=REORDER_WINDOW_NS, decode_images=camera):
                if isinstance(ev, TrackerPortFlagsChange):
                    if f"tracker{ev.unit}" == name:
                        recorded = {p: SensorFlags(f) for p, f in ev.flags.items()}
                    continue
                if isinstance(ev, TrackerRead) and f"tracker{ev.unit}" == name:
                    yield ev.arrival_ns + base + shift, k, (ev, recorded)
                elif isinstance(ev, DepthEvent) and camera:
                    fr = ev.frame
                    fr.host_ns += base + shift
                    if fr.device_time_ns is not None:
                        fr.device_time_ns += round(k * self.camera_device_shift_ns)
                    fr.sequence += k * self.camera_sequence_shift
                    yield fr.host_ns, k, (ev, recorded)
            if not self.loop:
                return
            k += 1

    def _tagged(self, i: int, name: str, base: int) -> Iterator[tuple[int, int, str, int, Any]]:
        """``_device_passes`` with the device's index and name: merge keys (host ns, then device index)."""
        for host, k, item in self._device_passes(name, base):
            yield host, i, name, k, item

    def schedule(self, base: int | None = None) -> Iterator[tuple[str, Any]]:
        """Every device's events, merged in order of their (shifted) arrival times: ``(device name, item)``
        with item ``("read", host, data, flags)``, ``("frame", frame)`` or ``("unplugged", host)``. What the
        playback thread hands out, and in this order; ``loops_done`` counts the passes every device began."""
        base = self._base_ns() if base is None else base
        names = [n for n in self.device_names if n in self._devices]
        streams = [self._tagged(i, name, base) for i, name in enumerate(names)]
        stalled = 0  # camera frames never made (stall faults): later frames' sequence numbers are that much lower
        for host, _i, name, k, (ev, recorded) in heapq.merge(*streams):
            self._virtual_now = host
            t_rel = (host - base - round(k * self.shift_ns[name])) - self.first_ns + k * self.loop_shift_ns
            self._passes[name] = k
            self.loops_done = min(self._passes.values())
            if self._active(name, "unplug", t_rel):
                yield name, ("unplugged", host)
            elif isinstance(ev, TrackerRead):
                flags = dict(recorded)
                for f in self._active(name, "flags", t_rel):
                    flags[f.port] = flags.get(f.port, SensorFlags.NONE) | f.flags
                yield name, ("read", host, ev.data, flags)
            elif self._active(name, "stall", t_rel):
                stalled += 1
            else:
                ev.frame.sequence -= stalled
                yield name, ("frame", ev.frame)

    def _run(self) -> None:
        while not self._go.wait(0.1):
            if self._stop.is_set():
                return
        # real-time pace: the session's clock starts when playback does, unless the pre-roll fixed it already
        # (then the first events are late by the hold, and played at once until caught up)
        base = self._base_ns()
        try:
            for name, item in self.schedule(base):
                if self._stop.is_set():
                    return
                if self.pace == "realtime":
                    host = item[1].host_ns if item[0] == "frame" else item[1]
                    delay = (host - time.monotonic_ns()) / 1e9
                    if delay > 0 and self._stop.wait(delay):
                        return
                self._put(self._devices[name], item)
                self.events += 1
                if not self.events % 256:
                    self.cpu_s = time.thread_time()
        except Exception:  # the mock hardware failing must end the devices, not hang them
            log.exception("mock session playback failed")
        finally:
            self.cpu_s = time.thread_time()
            for dev in self._devices.values():
                self._put(dev, _END)


class MockTrackerSource(TrackerSource):
    """One tracker unit of a MockWorld: recorded reads through the driver's decoder."""

    def __init__(self, world: MockWorld, dev: _Device, unit: int, fmt: RecordFormat, ports: tuple[int, ...],
                 expected_hz: float, conventions: tuple[QuaternionConvention, MatrixConvention] | None = None) -> None:
        self.world = world
        self.dev = dev
        self.unit = unit
        self.name = dev.name
        self.fmt = fmt
        self.ports = tuple(sorted(ports))
        self.sensor_count = len(self.ports)
        self.expected_hz = expected_hz
        # group mode: how a multi-sensor unit streams (one address byte per record)
        q, m = conventions or (DEFAULT_QUATERNION_CONVENTION, DEFAULT_MATRIX_CONVENTION)
        self.conventions = (q, m)
        self.decoder = RecordDecoder(fmt, unit=unit, group_mode=True, ports=self.ports, quaternion_convention=q,
                                     matrix_convention=m)
        self._flags: dict[int, SensorFlags] = {}
        self._announce = False  # after a rebase: the next chunk carries the flags in force (see read)
        self._unplugged = False
        self._reconnected = False

    def open(self) -> None:
        self.world.start()
        if self._unplugged:
            self._reconnected = True

    def read(self, timeout_s: float) -> TrackerChunk | None:
        try:
            item = self.dev.q.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if item is _END:
            raise EndOfSession(f"{self.name}: end of the mock session")
        if item[0] == "unplugged":
            if not self._unplugged:
                self._unplugged = True
                raise DeviceDisconnected(f"{self.name}: USB device gone (mock unplug)")
            return None
        if self._unplugged:
            # replugged: the unit restarts streaming; partial bytes of the old stream are gone
            self._unplugged = False
            self.decoder.close()
            self.decoder.reset()
        _, host, data, flags = item
        unknown = sorted(set(flags) - set(self.ports))
        if unknown:
            raise DeviceError(f"{self.name}: the session flags port(s) {unknown} of unit {self.unit}, which this "
                              f"configuration does not stream (ports {list(self.ports)}): the config does not "
                              "match the recording played as mock devices")
        changed = self._announce and any(self._flags.values())
        self._announce = False
        for port in self.ports:
            want = flags.get(port, SensorFlags.NONE)
            if self._flags.get(port, SensorFlags.NONE) != want:
                self.decoder.set_port_flags(port, want)
                self._flags[port] = want
                changed = True
        records = self.decoder.feed(data, host)
        if self._reconnected and records:
            self._reconnected = False
            records = [_with_flag(r, SensorFlags.AFTER_RECONNECT) for r in records[: len(self.ports)]] + records[len(self.ports):]
        # a change travels with the read it was applied before (recorded, so replay decodes the same records)
        return TrackerChunk(self.unit, host, data, records, port_flags=self._flags_in_force() if changed else None)

    def _flags_in_force(self) -> dict[int, SensorFlags]:
        return {p: self._flags.get(p, SensorFlags.NONE) for p in self.ports}

    def close(self) -> None:
        pass  # nothing to release: the world keeps playing (an unplugged device loses its events)

    def rebase(self) -> None:
        """Restart decoding from a clean state (report counter 0, no pending bytes): a recording starts.

        The health flags in force (recorded changes and active faults, as applied to the last read) stay in
        force: they are set again on the restarted decoder, as ``HardwareTrackerSource`` sets the driver's
        flags again on its first read after a rebase; that read carries them (``port_flags``) when a port is
        flagged, so a recording that starts with a flagged sensor holds them (replay's decoder starts clean)."""
        self._restart_decoder()
        self._announce = True

    def redecode(self, chunk: TrackerChunk) -> TrackerChunk:
        """Decode ``chunk``'s bytes again from a clean state (it was read across a recording's start), with
        the health flags it was decoded with (carried as ``port_flags`` when a port is flagged: it is the
        first read of its recording)."""
        self._restart_decoder()
        self._announce = False
        flags = self._flags_in_force() if any(self._flags.values()) else None
        return TrackerChunk(chunk.unit, chunk.host_ns, chunk.data, self.decoder.feed(chunk.data, chunk.host_ns),
                            chunk.sent, port_flags=flags)

    def _restart_decoder(self) -> None:
        """``decoder.reset()`` and the flags in force set on it again (whatever reset does to them)."""
        self.decoder.reset()
        for port in self.ports:
            self.decoder.set_port_flags(port, self._flags.get(port, SensorFlags.NONE))

    def counters(self) -> dict[str, int]:
        st = self.decoder.stats()
        return {"records_lost": st["records_lost"], "phase_errors": st["phase_errors"]}

    def info(self) -> dict[str, Any]:
        return {"name": self.name, "model": "mock trakSTAR (recorded session)", "session": str(self.world.path),
                "quaternion_convention": self.conventions[0].value, "matrix_convention": self.conventions[1].value}


def _with_flag(r: Any, flag: SensorFlags) -> Any:
    from dataclasses import replace

    return replace(r, flags=r.flags | flag)


class MockDepthSource(DepthSource):
    """The depth camera of a MockWorld."""

    def __init__(self, world: MockWorld, dev: _Device, expected_hz: float) -> None:
        self.world = world
        self.dev = dev
        self.name = "camera"
        self.expected_hz = expected_hz
        self._unplugged = False
        self._last_seq: int | None = None
        self._stall = StallDetector()

    def open(self) -> None:
        self.world.start()

    def read(self, timeout_s: float) -> DepthFrame | None:
        try:
            item = self.dev.q.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if item is _END:
            raise EndOfSession("camera: end of the mock session")
        if item[0] == "unplugged":
            if not self._unplugged:
                self._unplugged = True
                raise DeviceDisconnected("camera: device gone (mock unplug)")
            return None
        frame: DepthFrame = item[1]
        if self._unplugged:
            self._unplugged = False
            frame.flags |= FrameFlags.AFTER_RECONNECT
        if self._last_seq is not None and frame.sequence > self._last_seq + 1 and not frame.dropped_before:
            frame.dropped_before = frame.sequence - self._last_seq - 1
            frame.flags |= FrameFlags.DROPPED_BEFORE
        self._last_seq = frame.sequence
        self._stall.check(frame, self.expected_hz)
        return frame

    def close(self) -> None:
        pass

    def info(self) -> dict[str, Any]:
        return {"name": "camera", "model": "mock depth camera (recorded session)", "session": str(self.world.path)}
