"""The real device layer: the trakSTAR units through ``drivers.trakstar.tracker.Tracker`` and the depth
camera through ``drivers.depth`` (V4L2 for the SR300, librealsense for D400), behind the pipeline's
``TrackerSource``/``DepthSource`` interfaces.

The tracker driver runs its own reader thread per unit (reconnects with backoff, health probes, gap
flags); ``HardwareTrackerSource`` is the hand-off from it: one source for all units, whose chunks are the
driver's transport reads, one per chunk. The raw bytes a recording needs come from the driver's
``on_raw`` tap (every transport read and every command, with its host ns): they travel in the chunks
(``data``, ``sent``), with the health flags the driver's probes set (``TrackerChunk.port_flags``),
and reach the open recording as every chunk does (the pipeline's tracker delivery, gated by epoch).

Tested end to end against emulated units on pty serial lines (tests/e2e/test_hardware_path.py) and on the
emulated USB bus with the V4L2 reader on the fake uvcvideo layer (tests/e2e/test_hardware_usb_v4l2.py);
not against real hardware (none on this machine). The camera side is the drivers' readers as they are.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
from typing import Any

from bighand_capture.service.config import Config
from bighand_capture.devices.sources import (
    DepthSource,
    DeviceDisconnected,
    DeviceError,
    DeviceNotFound,
    EndOfSession,
    TrackerChunk,
    TrackerSource,
)
from drivers.depth.frame import DepthFrame
from drivers.trakstar.commands import leaves_measurement_running
from drivers.trakstar.decoder import RecordDecoder
from drivers.trakstar.polled import PolledDecoder
from drivers.trakstar.types import MatrixConvention, QuaternionConvention, RecordFormat, SensorFlags

log = logging.getLogger(__name__)

STREAM_COMMAND = b"@"  # drivers.trakstar.commands.stream(): what the driver sends to start every stream


class HardwareTrackerSource(TrackerSource):
    """All configured trakSTAR units, read by the tracker driver's own threads.

    Replayable by construction: the chunks it returns are the driver's transport reads as tapped (bytes,
    arrival ns, the commands written before them), and their records are decoded *here* from exactly
    those bytes by a ``RecordDecoder`` set up as ``replay`` sets up its own (group mode, the unit's ports).
    ``rebase()`` (called by the pipeline's reader thread when a recording starts or stops) restarts that
    decoder -- report counter 0 -- and carries the bytes it held back (the head of a record cut by the
    boundary) into the first chunk of the new epoch, so no record is lost at a recording's start and a
    fresh decoder fed the recording's raw channel reproduces the live records, counters included.

    The driver's own records are not used for the stream (their counter is continued across reconnects,
    which the raw bytes alone cannot reproduce). The driver still does the unit control (configure,
    reconnect with backoff, health probes, fatal errors), and the health flags its probes found
    (``Tracker.port_flags``) are put on the records decoded here: a sensor the unit reports unhealthy
    leaves flagged. Replay cannot see those probes, so every change of a decoder's flags travels with the
    read it was made before (``TrackerChunk.port_flags``: the full set of the unit's ports) and is
    recorded on /tracker/unitN/port_flags; replay sets it on its decoder before feeding that read, so a
    session in which the driver flagged a sensor replays bit for bit too. ``rebase()`` clears the
    decoders' flags as well (a fresh replay decoder has none): the flags in force are recorded again
    with each unit's first read of the new epoch.
    """

    def __init__(self, config: Config, fmt: RecordFormat, *, usb_backend: Any = None,
                 connect_timeout_s: float = 10.0) -> None:
        """``usb_backend``: the pyusb backend for USB units (None: libusb-1.0, i.e. real hardware; tests
        pass ``drivers.trakstar.emulator.usb_backend.EmulatedUsbBackend``)."""
        self.config = config
        self.fmt = fmt
        self.name = "tracker"
        self.unit = 0
        self.sensor_count = len(config.tracker.sensors)
        self.configured_hz = config.tracker.records_per_s
        self.usb_backend = usb_backend
        self.connect_timeout_s = connect_timeout_s
        self._tracker: Any = None
        self._lock = threading.Lock()  # guards _taps: filled by the driver's reader threads
        # per unit: tapped transport reads (host_ns, data, commands written before it), oldest first
        self._taps: dict[int, collections.deque[tuple[int, bytes, list[tuple[int, bytes]]]]] = {}
        self._sent: dict[int, list[tuple[int, bytes]]] = {}
        self._decoders: dict[int, RecordDecoder | PolledDecoder] = {}
        self._tails: dict[int, bytes] = {}  # the last 2 record sizes of bytes fed per unit (for the carry)
        self._carry: dict[int, bytes] = {}  # bytes to put in front of the next chunk of the unit
        self._before: tuple[int, bytes] | None = None  # (unit, bytes held back before the last chunk)
        self._next_unit = 0
        # per unit: the driver flags applied to the decoder (every port; none kept: all NONE, as a fresh decoder)
        self._health: dict[int, dict[int, SensorFlags]] = {}
        self._settled: set[int] = set()  # units whose decoder reads the conventions the driver found
        self._output_only: dict[int, bool] = {}  # per unit: only output/read commands since its last record
        self.max_pending_reads = 100_000  # per unit, ~70 s of USB reads at 1440/s; beyond: dropped, counted
        self.reads_dropped = 0
        self._make_decoders()

    @property
    def expected_hz(self) -> float:
        """Records/s per sensor to expect: the configured rate while every unit streams; with a unit the
        self-test moved to POINT polling, the polling rate that self-test measured (the host's round trips
        set it, not the unit's cycle: a polled unit is not at ``tracker.records_per_s``)."""
        rates = [self.configured_hz]
        unit_stats = getattr(self._tracker, "unit_stats", None)
        for st in unit_stats() if unit_stats is not None else []:
            measured = polled_rate_hz(st)
            if measured is not None:
                rates.append(measured)
        return min(rates)

    def _make_decoders(self) -> None:
        from bighand_capture.service.factory import unit_ports
        from bighand_capture.devices.conventions import pinned_conventions
        from drivers.trakstar.types import DEFAULT_MATRIX_CONVENTION, DEFAULT_QUATERNION_CONVENTION

        q, m = pinned_conventions(self.config)  # "auto": the driver's self-test settles it at the first read
        for u in range(len(self.config.tracker.units)):
            self._decoders[u] = make_unit_decoder(self.fmt, u, unit_ports(self.config, u),
                                                  q or DEFAULT_QUATERNION_CONVENTION, m or DEFAULT_MATRIX_CONVENTION)
            self._taps[u] = collections.deque()
            self._sent[u] = []
            self._tails[u] = b""
            self._carry[u] = b""

    def _tap(self, unit: int, direction: str, host_ns: int, data: bytes) -> None:
        """The driver's raw tap (its reader threads): keep every read and command for ``read``."""
        with self._lock:
            if direction == "out":
                self._sent[unit].append((host_ns, bytes(data)))
            else:
                sent, self._sent[unit] = self._sent[unit], []
                taps = self._taps[unit]
                if len(taps) >= self.max_pending_reads:  # the reader thread stalled for a minute: count it
                    taps.popleft()
                    self.reads_dropped += 1
                taps.append((host_ns, bytes(data), sent))

    def open(self) -> None:
        from drivers.trakstar.tracker import Tracker
        from drivers.trakstar.transport import TransportError

        cfg = self.config
        specs = unit_specs(cfg, self.fmt, usb_backend=self.usb_backend)
        sensors = {n: (m.unit, m.port) for n, m in cfg.tracker.sensors.items()}
        # re-opened after a failure: the decoders and the reads not yet returned carry on (the recording's raw
        # stream goes on too, and replay decodes it as one stream)
        try:
            self._tracker = Tracker(specs, sensors, on_raw=self._tap, options=self.tracker_options())
            self._tracker.start()
        except TransportError as exc:
            raise DeviceNotFound(f"tracker: {exc}") from exc
        except Exception as exc:  # configuration refused by the unit, etc.: say which device
            raise DeviceError(f"tracker: {exc}") from exc

    def _conventions_of(self, unit: int) -> tuple[Any, Any, str] | None:
        """The conventions and mode ("stream" | "poll") the driver configured ``unit`` with (after its
        self-test), once connected; None before."""
        unit_stats = getattr(self._tracker, "unit_stats", None)  # test doubles of the driver may have none
        stats = unit_stats() if unit_stats is not None else []
        cfg = stats[unit].config if unit < len(stats) else None
        if cfg is None:
            return None
        return cfg.quaternion_convention, cfg.matrix_convention, cfg.mode

    def tracker_options(self) -> Any:
        """The driver's options: the periodic health check (saturation and lost sensors reach the records
        only through it) every ``tracker.health_check_interval_s``."""
        from drivers.trakstar.tracker import TrackerOptions

        return TrackerOptions(health_check_interval_s=self.config.tracker.health_check_interval_s or None)

    def _decode(self, unit: int, host_ns: int, data: bytes,
                sent: list[tuple[int, bytes]]) -> TrackerChunk:
        dec = self._decoders[unit]
        if unit not in self._settled:  # the first read of the stream: read the words as the unit was set up
            found = self._conventions_of(unit)
            if found is not None:
                self._settled.add(unit)
                polled = found[2] == "poll"
                if (found[:2] != (dec.quaternion_convention, dec.matrix_convention) or polled) and not dec.records:
                    dec = self._decoders[unit] = make_unit_decoder(self.fmt, unit, dec.ports, found[0], found[1],
                                                                   polled=polled)
        changed = self._apply_health(unit, dec)
        if isinstance(dec, PolledDecoder):
            # POINT answers, one port each: attributed by the commands written before them (no carry: a cut
            # answer stays behind with its POINT, live and in replay)
            self._before = (unit, b"")
            return TrackerChunk(unit, host_ns, data, dec.feed(data, host_ns, sent), sent, port_flags=changed)
        restarted = bool(sent) and dec.records > 0 and any(cmd == STREAM_COMMAND for _, cmd in sent)
        output_only = self._output_only.get(unit, True) and all(leaves_measurement_running(c) for _, c in sent)
        resumed = restarted and output_only
        if restarted:
            # the driver started a new stream (a reconnect, a health probe's restart): the unit's report
            # counter restarted, so the decoder does too (the clock starts a new segment, not 0.5 s of
            # capture times seconds before their arrival) and the first report is flagged AFTER_RECONNECT
            dec.restart_stream()
            self._tails[unit] = b""
            if changed is None:
                changed = dict(self._health.get(unit, dict.fromkeys(dec.ports, SensorFlags.NONE)))
        before = self._tails[unit]
        held = dec.pending_bytes  # held back before this chunk: a suffix of what it was fed
        self._before = (unit, before[-held:] if held else b"")
        carry = self._carry[unit]
        if carry:
            data = carry + data
            self._carry[unit] = b""
        records = dec.feed(data, host_ns)
        # whether every command since the unit's last record left it measuring: records start the span anew
        self._output_only[unit] = True if records else output_only
        self._tails[unit] = (before + data)[-2 * dec.record_size:]
        return TrackerChunk(unit, host_ns, data, records, sent, port_flags=changed, stream_restarted=restarted,
                            stream_resumed=resumed)

    def _apply_health(self, unit: int, dec: RecordDecoder | PolledDecoder) -> dict[int, SensorFlags] | None:
        """Put the driver's current health flags of ``unit``'s ports on the records decoded from now on.

        Returns the flags of every port of the unit when they changed (the recording needs the change to
        replay the same records), else None."""
        port_flags = getattr(self._tracker, "port_flags", None)
        if port_flags is None:
            return None
        driver = port_flags(unit)
        flags = {p: SensorFlags(driver.get(p, SensorFlags.NONE)) for p in dec.ports}
        if flags == self._health.get(unit, dict.fromkeys(dec.ports, SensorFlags.NONE)):
            return None
        for port, f in flags.items():
            dec.set_port_flags(port, f)
        self._health[unit] = flags
        return dict(flags)

    def _next_tapped(self) -> TrackerChunk | None:
        """The oldest tapped read not yet returned (units taken in turn), decoded; None when none."""
        with self._lock:
            n = len(self._taps)
            for k in range(n):
                u = (self._next_unit + k) % n
                if self._taps[u]:
                    host_ns, data, sent = self._taps[u].popleft()
                    self._next_unit = (u + 1) % n
                    break
            else:
                return None
        return self._decode(u, host_ns, data, sent)

    def read(self, timeout_s: float) -> TrackerChunk | None:
        if self._tracker is None:
            raise DeviceDisconnected("tracker: not open")
        chunk = self._next_tapped()
        if chunk is not None:
            return chunk
        try:
            # the driver's records only wake this thread (and keep its hand-off drained): the stream is
            # decoded from the tapped bytes above
            self._tracker.get_batch(timeout_s)
        except Exception as exc:  # a unit failed for good (fatal error code): the reader thread reports it
            raise DeviceDisconnected(f"tracker: {exc}") from exc
        return self._next_tapped()

    def rebase(self) -> None:
        """A recording starts or stops: restart the decoders (counter 0, no health flags) without losing a
        byte.

        The bytes a decoder held back (the start of a record whose end has not arrived) go in front of the
        unit's next chunk, so that chunk -- the first of the new epoch, recorded verbatim -- decodes to the
        same records in a fresh decoder live and in replay. The driver's health flags are set again before
        that chunk is decoded, and the chunk carries them (``port_flags``) when any port is flagged, so the
        new recording holds the flags it starts with.
        """
        for u, dec in self._decoders.items():
            held = dec.pending_bytes
            self._carry[u] = (self._tails[u][-held:] if held else b"") + self._carry[u]
            dec.reset()
            for port in dec.ports:
                dec.set_port_flags(port, SensorFlags.NONE)
            self._health.pop(u, None)
            self._tails[u] = b""

    def redecode(self, chunk: TrackerChunk) -> TrackerChunk:
        """``chunk`` was decoded just before an epoch change: decode it afresh as the epoch's first read,
        with the bytes the decoder held back before it in front (as ``rebase`` does); every other unit is
        rebased as well."""
        prefix = self._before[1] if self._before is not None and self._before[0] == chunk.unit else b""
        self.rebase()
        self._carry[chunk.unit] = b""  # rebase's carry of this unit came after the chunk: not wanted
        return self._decode(chunk.unit, chunk.host_ns, prefix + chunk.data, chunk.sent)

    def close(self) -> None:
        if self._tracker is not None:
            tracker, self._tracker = self._tracker, None
            tracker.stop()

    def wait_connected(self, timeout_s: float) -> bool:
        """Every unit connected (see ``Tracker.wait_connected``); False when not open."""
        return self._tracker is not None and bool(self._tracker.wait_connected(timeout_s))

    def device_state(self) -> str | None:
        """'streaming' only when every unit streams; else the first unit state that is not."""
        if self._tracker is None:
            return None
        for st in self._tracker.unit_stats():
            if st.state not in ("streaming", "polling"):
                return st.state
        return None

    def counters(self) -> dict[str, Any]:
        if self._tracker is None:
            return {}
        out: dict[str, Any] = {}
        for i, st in enumerate(self._tracker.unit_stats()):
            out[f"unit{i}_state"] = st.state
            out[f"unit{i}_last_error"] = st.last_error
            out[f"unit{i}_records_lost"] = self._decoders[i].records_lost if i in self._decoders else st.records_lost
            out[f"unit{i}_phase_errors"] = self._decoders[i].phase_errors if i in self._decoders else st.phase_errors
            out[f"unit{i}_reconnects"] = st.reconnects
            out[f"unit{i}_gaps"] = st.gaps
            if st.config is not None:
                out[f"unit{i}_mode"] = st.config.mode
            polled = polled_rate_hz(st)
            if polled is not None:  # what the self-test measured; the device's rate_hz is the live rate
                out[f"unit{i}_selftest_poll_hz"] = round(polled, 1)
            out[f"unit{i}_selftest"] = ("pending" if st.selftest is None else "ok" if st.selftest.ok else "problems")
            if st.config is not None:
                out[f"unit{i}_quaternion_convention"] = st.config.quaternion_convention.value
                out[f"unit{i}_matrix_convention"] = st.config.matrix_convention.value
            out[f"unit{i}_conventions_unknown"] = st.conventions_unknown
        out["overflow_records"] = self._tracker.overflow_records
        out["raw_reads_dropped"] = self.reads_dropped
        return out

    def info(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name}
        for u, dec in self._decoders.items():  # how the stream is read (replay reads it the same way)
            d[f"unit{u}.quaternion_convention"] = dec.quaternion_convention.value
            d[f"unit{u}.matrix_convention"] = dec.matrix_convention.value
        if self._tracker is not None:
            for i, st in enumerate(self._tracker.unit_stats()):
                if st.identity is not None:
                    d[f"unit{i}"] = st.identity.to_json()
                if st.config is not None:
                    d[f"unit{i}.mode"] = st.config.mode
                if st.selftest is not None:
                    d[f"unit{i}.selftest"] = json.dumps(st.selftest.to_json(), sort_keys=True)
        return d


def polled_rate_hz(stats: Any) -> float | None:
    """The POINT polling rate (records/s of its slowest sensor) a unit's self-test measured, when the unit
    is polled (``UnitStats``: config mode "poll"); else None."""
    cfg, report = getattr(stats, "config", None), getattr(stats, "selftest", None)
    if cfg is None or cfg.mode != "poll" or report is None:
        return None
    rates = [min(c.records_per_s.values()) for c in report.streams if c.mode == "poll" and c.ok and c.records_per_s]
    return rates[-1] if rates else None


def make_unit_decoder(fmt: RecordFormat, unit: int, ports: tuple[int, ...], quaternion_convention: QuaternionConvention,
                      matrix_convention: MatrixConvention, *, polled: bool = False) -> RecordDecoder | PolledDecoder:
    """The decoder of one unit's raw reads, as the live source and replay both set it up: group mode over
    ``ports`` for a streaming unit, per-port POINT answers for a polled one (``drivers.trakstar.polled``)."""
    if polled:
        return PolledDecoder(fmt, unit=unit, ports=ports, quaternion_convention=quaternion_convention,
                             matrix_convention=matrix_convention)
    return RecordDecoder(fmt, unit=unit, group_mode=True, ports=ports, quaternion_convention=quaternion_convention,
                         matrix_convention=matrix_convention)


def unit_specs(config: Config, fmt: RecordFormat, *, usb_backend: Any = None) -> list[Any]:
    """The driver's ``UnitSpec`` of every configured unit (``usb_backend``: see HardwareTrackerSource)."""
    from bighand_capture.devices.conventions import pinned_conventions
    from drivers.trakstar.serial_transport import SerialTransport, bytes_per_s
    from drivers.trakstar.tracker import UnitSpec
    from drivers.trakstar.types import DEFAULT_MATRIX_CONVENTION, DEFAULT_QUATERNION_CONVENTION
    from drivers.trakstar.unit import UnitConfig
    from drivers.trakstar.usb_transport import UsbTransport

    cfg = config
    pinned_q, pinned_m = pinned_conventions(cfg)
    specs = []
    for i, u in enumerate(cfg.tracker.units):
        ports = tuple(sorted(m.port for m in cfg.tracker.sensors.values() if m.unit == i))
        line_bytes_per_s = None  # USB: no limit the unit could exceed
        if u.transport == "usb":
            def opener(serial: str | None = u.serial) -> Any:
                return UsbTransport.open(serial_number=serial, backend=usb_backend)
        else:
            def opener(port: str | None = u.port, baud: int = u.baudrate) -> Any:
                return SerialTransport(port or "", baud)
            # as drivers.trakstar.tracker.serial_unit_spec: the unit control refuses a stream the line cannot carry
            line_bytes_per_s = bytes_per_s(u.baudrate)
        unit_config = UnitConfig(rate_hz=cfg.tracker.measurement_rate_hz, fmt=fmt, ports=ports,
                                 quaternion_convention=pinned_q or DEFAULT_QUATERNION_CONVENTION,
                                 matrix_convention=pinned_m or DEFAULT_MATRIX_CONVENTION)
        specs.append(UnitSpec(open_transport=opener, name=f"unit{i}", line_bytes_per_s=line_bytes_per_s,
                              config=unit_config, selftest=cfg.tracker.selftest,
                              selftest_stream_s=cfg.tracker.selftest_stream_s,
                              auto_quaternion=pinned_q is None, auto_matrix=pinned_m is None))
    return specs


class HardwareDepthSource(DepthSource):
    """The depth camera through the V4L2 or librealsense reader of ``drivers.depth``."""

    def __init__(self, config: Config, *, v4l2_os_layer: Any = None) -> None:
        """``v4l2_os_layer``: the system-call layer of the V4L2 reader (None: the kernel, i.e. real
        hardware; tests pass ``drivers.depth.fake_v4l2.FakeV4L2``)."""
        self.config = config
        self.name = "camera"
        self.expected_hz = float(config.camera.fps)
        self.v4l2_os_layer = v4l2_os_layer
        self._reader: Any = None

    def open(self) -> None:
        from drivers.depth import errors as E

        cam = self.config.camera
        try:
            if cam.backend == "v4l2":
                from drivers.depth.v4l2 import V4L2DepthReader

                self._reader = V4L2DepthReader(cam.path or "", width=cam.width, height=cam.height, fps=cam.fps,
                                               os_layer=self.v4l2_os_layer)
            else:
                from drivers.depth.realsense import RealSenseReader

                # path: a .bag/.db3 recording played at its own pace, as a camera would deliver it
                self._reader = RealSenseReader(cam.path or cam.serial, width=cam.width, height=cam.height,
                                               fps=cam.fps, real_time=cam.path is not None)
            self._reader.open()
            self._reader.start()
        except (E.NoSuchDeviceError, E.DevicePermissionError, E.RealSenseUnavailableError) as exc:
            raise DeviceNotFound(f"camera: {exc}") from exc
        except E.DepthError as exc:
            raise DeviceError(f"camera: {exc}") from exc

    def read(self, timeout_s: float) -> DepthFrame | None:
        from drivers.depth import errors as E

        try:
            return self._reader.read(timeout_s)
        except E.DeviceUnpluggedError as exc:
            raise DeviceDisconnected(f"camera: {exc}") from exc
        except E.EndOfStream:  # a played recording is over: the camera ends (state "ended"), not failed
            n = self._reader.stats.frames
            log.warning("camera: %s played to its end (%d frames); restart the service to play it again",
                        self.config.camera.path, n)
            raise EndOfSession(f"camera: {self.config.camera.path} played to its end ({n} frames)") from None

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.stop()
            finally:
                self._reader.close()
                self._reader = None

    def counters(self) -> dict[str, int]:
        return self._reader.stats.as_dict() if self._reader is not None else {}


def build_hardware_devices(config: Config, fmt: RecordFormat, *, usb_backend: Any = None,
                           v4l2_os_layer: Any = None) -> tuple[list[TrackerSource], DepthSource]:
    """The real devices of ``config`` (opened later, by their reader threads).

    ``usb_backend`` (pyusb backend) and ``v4l2_os_layer`` (V4L2 system calls) replace the lowest layer
    for tests and dry runs; None (the default) means real hardware."""
    return ([HardwareTrackerSource(config, fmt, usb_backend=usb_backend)],
            HardwareDepthSource(config, v4l2_os_layer=v4l2_os_layer))
