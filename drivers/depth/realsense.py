"""librealsense depth reader (pyrealsense2, extra ``realsense``): live cameras and .bag/.db3 playback.

Frames are read *sensor by sensor* (``sensor.open(profile)`` + ``sensor.start(callback)``), not through
``rs.pipeline``: the pipeline's syncer can drop frames, and in playback we want every recorded frame. In
playback ``set_real_time(False)`` is set and the callback blocks when the reader's queue is full, so the file
is read exactly as fast as the consumer takes frames (back-pressure, nothing dropped). Live, the callback
never blocks librealsense: an overflow is counted (``stats.queue_overflows``) and the loss shows up as a
frame-number gap on the next frame (``dropped_before``).

Each frame's timing is kept: ``device_time_ns`` = ``frame.get_timestamp()`` (ms -> ns) on the domain
``frame.get_frame_timestamp_domain()`` (hardware_clock -> HARDWARE, global_time -> GLOBAL, system_time ->
SYSTEM), ``sequence`` = ``get_frame_number()``, and the per-frame metadata librealsense exposes:
``rs_frame_timestamp_us``, ``rs_sensor_timestamp_us``, ``rs_time_of_arrival_ms``,
``rs_backend_timestamp_ms``, ``rs_frame_counter`` (and exposure/fps when present).

Versions: the SR300 is supported up to librealsense 2.54.2 (``pip install pyrealsense2==2.54.2.5684``, the
last wheel with it; it records .bag). Later wheels (2.55+) drive D400-series cameras; 2.58+ records .db3
(rosbag2) and still plays .bag. This module uses only API present in both (context.load_device,
playback.set_real_time, sensor.open/start, software_device, recorder). On this project the SR300 is normally
read through the V4L2 reader instead (see docs/DEPTH.md).

pyrealsense2 is imported lazily, so the rest of the package works without it.
"""

from __future__ import annotations

import importlib
import logging
import os
import pathlib
import queue
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from drivers.depth.errors import (
    DepthError,
    DeviceUnpluggedError,
    EndOfStream,
    NoSuchDeviceError,
    ReaderStateError,
    RealSenseUnavailableError,
    UnsupportedFormatError,
)
from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain
from drivers.depth.reader import DepthReader, SequenceTracker, StallDetector

__all__ = [
    "import_pyrealsense2",
    "pyrealsense2_version",
    "RealSenseReader",
    "list_realsense_devices",
    "write_software_recording",
    "recording_extension",
]

log = logging.getLogger(__name__)

LIBUSB_HINT = (
    "pyrealsense2 needs the libusb-1.0 shared library: install it with `sudo apt-get install libusb-1.0-0` "
    "(Debian/Ubuntu), `sudo dnf install libusb1` (Fedora) or `sudo pacman -S libusb` (Arch)"
)
INSTALL_HINT = (
    "install the extra: `pip install 'bighand-capture[realsense]'` (D400 cameras: any recent pyrealsense2; "
    "SR300: `pip install pyrealsense2==2.54.2.5684`, the last wheel that supports it)"
)

_rs_module: Any = None


def import_pyrealsense2() -> Any:
    """Import pyrealsense2 or raise RealSenseUnavailableError saying how to fix it."""
    global _rs_module
    if _rs_module is not None:
        return _rs_module
    try:
        rs = importlib.import_module("pyrealsense2")
    except ImportError as exc:
        text = str(exc)
        if "libusb" in text:
            raise RealSenseUnavailableError(f"cannot import pyrealsense2 ({text}); {LIBUSB_HINT}") from exc
        raise RealSenseUnavailableError(f"cannot import pyrealsense2 ({text}); {INSTALL_HINT}") from exc
    if not hasattr(rs, "context"):  # namespace package without the compiled module
        raise RealSenseUnavailableError(f"pyrealsense2 is installed but its binary module is missing; {INSTALL_HINT}")
    _rs_module = rs
    return rs


def pyrealsense2_version() -> tuple[int, ...]:
    """(major, minor, patch) of the installed pyrealsense2."""
    rs = import_pyrealsense2()
    text = getattr(rs, "__version__", None)
    if not text:
        from importlib.metadata import version

        text = version("pyrealsense2")
    return tuple(int(p) for p in str(text).split(".")[:3] if p.isdigit())


def recording_extension() -> str:
    """File extension librealsense's recorder writes with this wheel: '.db3' from 2.58, '.bag' before."""
    return ".db3" if pyrealsense2_version() >= (2, 58) else ".bag"


_DOMAIN_BY_NAME = {
    "hardware_clock": TimestampDomain.HARDWARE,
    "global_time": TimestampDomain.GLOBAL,
    "system_time": TimestampDomain.SYSTEM,
}
_METADATA_KEYS = (
    ("frame_timestamp", "rs_frame_timestamp_us"),
    ("sensor_timestamp", "rs_sensor_timestamp_us"),
    ("time_of_arrival", "rs_time_of_arrival_ms"),
    ("backend_timestamp", "rs_backend_timestamp_ms"),
    ("frame_counter", "rs_frame_counter"),
    ("actual_exposure", "rs_actual_exposure_us"),
    ("actual_fps", "rs_actual_fps"),
)
_FORMAT_FOURCC = {"z16": "Z16 "}


def _domain_of(rs_domain: Any) -> TimestampDomain:
    name = getattr(rs_domain, "name", str(rs_domain).rsplit(".", 1)[-1])
    return _DOMAIN_BY_NAME.get(name, TimestampDomain.SYSTEM)


def _info(rs: Any, obj: Any, key: str) -> str | None:
    ci = getattr(rs.camera_info, key, None)
    if ci is None:
        return None
    try:
        return obj.get_info(ci) if obj.supports(ci) else None
    except RuntimeError:
        return None


def list_realsense_devices() -> list[dict[str, Any]]:
    """Connected librealsense devices: name, serial, firmware, product line, USB, depth profiles."""
    rs = import_pyrealsense2()
    out: list[dict[str, Any]] = []
    for dev in rs.context().query_devices():
        entry: dict[str, Any] = {"backend": "librealsense"}
        for key in ("name", "serial_number", "firmware_version", "product_line", "usb_type_descriptor",
                    "physical_port", "product_id"):
            value = _info(rs, dev, key)
            if value is not None:
                entry[key] = value
        profiles = []
        for sensor in dev.query_sensors():
            for p in sensor.get_stream_profiles():
                if p.stream_type() == rs.stream.depth and p.is_video_stream_profile():
                    v = p.as_video_stream_profile()
                    profiles.append(f"{v.width()}x{v.height()}@{v.fps()} {p.format().name}")
        entry["depth_profiles"] = sorted(set(profiles))
        out.append(entry)
    return out


class RealSenseReader(DepthReader):
    """Depth frames from a librealsense device (by serial, or the only one) or a .bag/.db3 recording."""

    def __init__(
        self,
        source: str | None = None,
        *,
        width: int | None = None,
        height: int | None = None,
        fps: int | None = None,
        queue_size: int = 16,
        real_time: bool = False,
    ) -> None:
        """source: a serial number, None (the only connected camera), or a path to a .bag/.db3 file.

        width/height/fps: the depth profile (None: the device's default profile). real_time: pace playback
        like the original capture (default False: as fast as read, every frame kept).
        """
        super().__init__()
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self.source = source
        self.width = width
        self.height = height
        self.fps = fps
        self.real_time = real_time
        self.is_file = source is not None and (
            os.path.splitext(source)[1].lower() in (".bag", ".db3") or os.sep in source
        )
        self.stats_lock = threading.Lock()
        self._queue: queue.Queue[DepthFrame] = queue.Queue(maxsize=queue_size)
        self._eof = threading.Event()
        self._removed = threading.Event()
        self._after_reconnect = False
        self._rs: Any = None
        self._ctx: Any = None
        self._device: Any = None
        self._playback: Any = None
        self._sensor: Any = None
        self._profile: Any = None
        self._seq = SequenceTracker(64)
        self._stall = StallDetector()
        self._stream_fps = 0.0
        self.depth_scale_m = 0.001
        self.device_name = ""
        self.serial = ""
        self.firmware = ""
        self.callback_errors = 0

    @property
    def description(self) -> str:
        what = self.source or "first librealsense device"
        name = f" ({self.device_name})" if self.device_name else ""
        return f"librealsense {what}{name}"

    # -- life cycle -------------------------------------------------------------------------------
    def open(self) -> None:
        if self._opened:
            return
        rs = self._rs = import_pyrealsense2()
        self._ctx = rs.context()
        if self.is_file:
            path = pathlib.Path(self.source or "")
            if not path.is_file():
                raise NoSuchDeviceError(f"{path}: recording not found")
            try:
                self._device = self._ctx.load_device(str(path))
            except RuntimeError as exc:
                raise DepthError(f"{path}: librealsense cannot play this file ({exc})") from None
            self._playback = self._device.as_playback()
            self._playback.set_real_time(self.real_time)
        else:
            devices = list(self._ctx.query_devices())
            if self.source is not None:
                devices = [d for d in devices if _info(rs, d, "serial_number") == self.source]
            if not devices:
                seen = ", ".join(f"{_info(rs, d, 'name')} #{_info(rs, d, 'serial_number')}"
                                 for d in self._ctx.query_devices()) or "none"
                want = f"serial {self.source}" if self.source else "any camera"
                raise NoSuchDeviceError(
                    f"no librealsense device with {want} (connected: {seen}); an SR300 needs "
                    f"pyrealsense2==2.54.2.5684 or the V4L2 reader"
                )
            if len(devices) > 1 and self.source is None:
                raise NoSuchDeviceError(
                    "several librealsense devices connected; choose one by serial: "
                    + ", ".join(str(_info(rs, d, "serial_number")) for d in devices)
                )
            self._device = devices[0]
        self.device_name = _info(rs, self._device, "name") or ""
        self.serial = _info(rs, self._device, "serial_number") or ""
        self.firmware = _info(rs, self._device, "firmware_version") or ""
        self._sensor, self._profile = self._choose_profile()
        self._stream_fps = float(self.fps or self._profile.fps())  # the stall check's frame interval
        try:
            scale = float(self._sensor.as_depth_sensor().get_depth_scale())
        except RuntimeError:
            scale = float(self._sensor.get_option(rs.option.depth_units)) if self._sensor.supports(
                rs.option.depth_units) else 0.001
        # librealsense keeps the scale as float32 (0.001 -> 0.0010000000474974513): take the shortest decimal
        # that round-trips through float32, i.e. the value the firmware/recording states.
        self.depth_scale_m = float(str(np.float32(scale)))
        self._opened = True

    def _choose_profile(self) -> tuple[Any, Any]:
        rs = self._rs
        offers: list[str] = []
        for sensor in self._device.query_sensors():
            profiles = [p for p in sensor.get_stream_profiles()
                        if p.stream_type() == rs.stream.depth and p.is_video_stream_profile()]
            for p in profiles:
                v = p.as_video_stream_profile()
                offers.append(f"{v.width()}x{v.height()}@{v.fps()} {p.format().name}")
            if not profiles:
                continue
            wanted = [
                p for p in profiles
                if p.format() == rs.format.z16
                and (self.width is None or p.as_video_stream_profile().width() == self.width)
                and (self.height is None or p.as_video_stream_profile().height() == self.height)
                and (self.fps is None or p.fps() == self.fps)
            ]
            if wanted:
                default = [p for p in wanted if p.is_default()]
                return sensor, (default or wanted)[0]
        want = f"{self.width or '*'}x{self.height or '*'}@{self.fps or '*'} z16"
        raise UnsupportedFormatError(
            f"{self.description}: no depth profile {want}; offered: {', '.join(sorted(set(offers))) or 'none'}"
        )

    def start(self) -> None:
        if self._started:
            return
        self.open()
        rs = self._rs
        self._eof.clear()
        self._stop_event.clear()
        self._seq.reset()
        self._stall.reset()
        if self._playback is not None:
            def on_status(status: Any) -> None:
                if status == rs.playback_status.stopped:
                    self._eof.set()
            self._playback.set_status_changed_callback(on_status)
        else:
            self._removed.clear()
            self._ctx.set_devices_changed_callback(self._on_devices_changed)
        self._sensor.open(self._profile)
        self._started = True  # before sensor.start: the first callback can come before start() returns
        try:
            self._sensor.start(self._on_frame)
        except RuntimeError as exc:
            self._started = False
            self._sensor.close()
            raise DepthError(f"{self.description}: cannot start streaming ({exc})") from None

    def _on_devices_changed(self, info: Any) -> None:
        """librealsense hot-plug callback: note that our camera went away."""
        try:
            if self._device is not None and info.was_removed(self._device):
                self._removed.set()
        except RuntimeError:
            pass

    def _handle_removal(self) -> None:
        """Release the vanished camera and raise; the caller (the service's device thread) re-opens
        with ``start()``; the first frame after that carries AFTER_RECONNECT."""
        self.stats.unplugs += 1
        self._removed.clear()
        self._started = False
        for call in (self._sensor.stop, self._sensor.close):
            try:
                call()
            except RuntimeError:
                pass
        self._drain_queue()
        self._sensor = self._profile = self._device = self._ctx = None
        self._opened = False
        self._after_reconnect = True
        raise DeviceUnpluggedError(f"{self.description}: camera unplugged mid-stream after {self.stats.frames} frames")

    def stop(self) -> None:
        self.request_stop()
        if not self._started:
            return
        self._started = False
        # Unblock a playback callback waiting on a full queue, then stop the sensor.
        self._drain_queue()
        try:
            self._sensor.stop()
        except RuntimeError as exc:
            log.debug("sensor.stop: %s", exc)
        try:
            self._sensor.close()
        except RuntimeError as exc:
            log.debug("sensor.close: %s", exc)
        self._drain_queue()

    def _drain_queue(self) -> None:
        while True:
            try:
                self._queue.get_nowait()
            except queue.Empty:
                return

    def close(self) -> None:
        self.stop()
        self._sensor = self._profile = self._playback = self._device = self._ctx = None
        self._opened = False

    # -- frames -----------------------------------------------------------------------------------
    def _on_frame(self, frame: Any) -> None:
        """librealsense callback thread: convert (one copy) and enqueue."""
        try:
            df = self._convert(frame)
        except Exception:  # a bad frame must not kill librealsense's thread; count it
            log.exception("librealsense frame conversion failed")
            with self.stats_lock:
                self.callback_errors += 1
            return
        if self._playback is not None:
            while self._started:  # back-pressure: playback waits for the consumer
                try:
                    self._queue.put(df, timeout=0.1)
                    return
                except queue.Full:
                    continue
            with self.stats_lock:  # stop() while this frame waited: count it, do not hide it
                self.stats.queue_overflows += 1
            return
        try:
            self._queue.put_nowait(df)
        except queue.Full:
            with self.stats_lock:
                self.stats.queue_overflows += 1

    def _convert(self, frame: Any) -> DepthFrame:
        rs = self._rs
        host_ns = time.monotonic_ns()
        depth = np.array(frame.get_data(), dtype=np.uint16, copy=True)
        md: dict[str, int | float | str] = {}
        for attr, key in _METADATA_KEYS:
            mv = getattr(rs.frame_metadata_value, attr, None)
            if mv is not None and frame.supports_frame_metadata(mv):
                md[key] = int(frame.get_frame_metadata(mv))
        domain = _domain_of(frame.get_frame_timestamp_domain())
        ts_ms = float(frame.get_timestamp())
        flags = FrameFlags.NONE
        device_ns: int | None = int(round(ts_ms * 1e6))
        if ts_ms <= 0:
            device_ns = None
            flags |= FrameFlags.TIMESTAMP_UNTRUSTED
        md["rs_domain"] = domain.value
        profile = frame.get_profile()
        fourcc = _FORMAT_FOURCC.get(profile.format().name, profile.format().name)
        return DepthFrame(
            depth=depth,
            depth_scale_m=self.depth_scale_m,
            width=int(depth.shape[1]),
            height=int(depth.shape[0]),
            pixel_format=fourcc,
            device_time_ns=device_ns,
            domain=domain,
            sequence=int(frame.get_frame_number()),
            host_ns=host_ns,
            flags=flags,
            metadata=md,
        )

    def read(self, timeout_s: float | None = 1.0) -> DepthFrame | None:
        """Next frame; None on timeout; EndOfStream when a recording has been played to its end."""
        if not self._started:
            if self._eof.is_set() and self._queue.empty():
                raise EndOfStream(self.description)
            raise ReaderStateError(f"{self.description}: read() before start()")
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            step = 0.05 if deadline is None else max(0.0, min(0.05, deadline - time.monotonic()))
            try:
                df = self._queue.get(timeout=step)
                break
            except queue.Empty:
                if self._removed.is_set():
                    self._handle_removal()
                if self._eof.is_set():
                    try:  # frames dispatched just before the status change
                        df = self._queue.get(timeout=0.05)
                        break
                    except queue.Empty:
                        raise EndOfStream(self.description) from None
                if deadline is not None and time.monotonic() >= deadline:
                    self.stats.timeouts += 1
                    return None
        if self._after_reconnect:  # librealsense restarts frame numbers: not a gap we can count exactly
            self._after_reconnect = False
            self._seq.reset()
            self.stats.reconnects += 1
            df.flags |= FrameFlags.AFTER_RECONNECT
        dropped = self._seq.update(df.sequence)
        if dropped:
            df.flags |= FrameFlags.DROPPED_BEFORE
            df.dropped_before = dropped
            self.stats.drops += dropped
        if self._stall.check(df, self._stream_fps):
            self.stats.stalls += 1
        self.stats.frames += 1
        return df


def write_software_recording(
    path: str | pathlib.Path,
    frames: Iterable[DepthFrame],
    *,
    fps: int = 60,
    metadata: Callable[[DepthFrame], dict[str, int]] | None = None,
) -> int:
    """Record DepthFrames through librealsense's own recorder via a ``software_device`` (tests, benchmarks).

    Each frame's ``device_time_ns`` (ms precision is what librealsense stores as a double), ``domain``
    (HARDWARE/GLOBAL/SYSTEM), ``sequence`` and ``depth_scale_m`` (as the depth-units option) are injected;
    ``metadata(frame)`` may give librealsense metadata values by name (e.g. ``{"frame_timestamp": ...}``).
    Returns the number of frames written. ``path`` should end in :func:`recording_extension`.
    """
    rs = import_pyrealsense2()
    frames = list(frames)
    if not frames:
        raise DepthError("write_software_recording: no frames")
    first = frames[0]
    dev = rs.software_device()
    sensor = dev.add_sensor("Stereo Module")
    vs = rs.video_stream()
    vs.type = rs.stream.depth
    vs.index = 0
    vs.uid = 0
    vs.width, vs.height, vs.fps, vs.bpp = first.width, first.height, fps, 2
    vs.fmt = rs.format.z16
    intr = rs.intrinsics()
    intr.width, intr.height = first.width, first.height
    intr.fx = intr.fy = 600.0
    intr.ppx, intr.ppy = first.width / 2, first.height / 2
    vs.intrinsics = intr
    profile = sensor.add_video_stream(vs)
    sensor.add_read_only_option(rs.option.depth_units, float(first.depth_scale_m))
    rs_domains = {
        TimestampDomain.HARDWARE: rs.timestamp_domain.hardware_clock,
        TimestampDomain.GLOBAL: rs.timestamp_domain.global_time,
        TimestampDomain.SYSTEM: rs.timestamp_domain.system_time,
    }
    path = pathlib.Path(path)
    if path.exists():
        path.unlink()
    recorder = rs.recorder(str(path), dev)
    delivered = threading.Semaphore(0)
    sensor.open(profile)
    sensor.start(lambda f: delivered.release())
    vprofile = profile.as_video_stream_profile()
    for fr in frames:
        if fr.domain not in rs_domains:
            raise DepthError(f"frame {fr.sequence}: domain {fr.domain.value} cannot be recorded by librealsense")
        if fr.device_time_ns is None:
            raise DepthError(f"frame {fr.sequence}: librealsense needs a device timestamp")
        for name, value in (metadata(fr) if metadata else {}).items():
            sensor.set_metadata(getattr(rs.frame_metadata_value, name), int(value))
        sf = rs.software_video_frame()
        sf.pixels = np.ascontiguousarray(fr.depth, dtype=np.uint16)
        sf.bpp = 2
        sf.stride = 2 * fr.width
        sf.timestamp = fr.device_time_ns / 1e6
        sf.domain = rs_domains[fr.domain]
        sf.frame_number = fr.sequence
        sf.profile = vprofile
        sensor.on_video_frame(sf)
    for _ in frames:  # every frame passed through the recorder before we close it
        if not delivered.acquire(timeout=10):
            raise DepthError(f"{path}: librealsense did not deliver all frames to the recorder")
    sensor.stop()
    sensor.close()
    del recorder
    return len(frames)
