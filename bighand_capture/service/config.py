"""The service configuration: one TOML file, validated on load, every error naming its key.

Why a hand-written validator: the file is small, the set of keys is fixed, and the error messages must
name the dotted key and say what is allowed ("tracker.units[1].port: expected a path like /dev/ttyUSB0");
a schema library would add a dependency for less clear messages.

Relative paths in the file are resolved against the file's own directory, so a config and the hand
model/calibration/session next to it can be moved together (the demo config relies on this).

Layout (see systemd/bighand-capture.toml for a commented example)::

    [service]     log_level, watchdog
    [devices]     mode = "real" | "mock"; mock.session (an MCAP with raw channels), mock.pace, mock.loop
    [tracker]     measurement_rate_hz, record_format, latency_us, [[tracker.units]] (serial or port),
                  [tracker.sensors] S1..S6 = {unit, port}
    [camera]      backend = "v4l2" | "realsense", path or serial, width, height, fps, latency_us,
                  clock_warmup_s, live_latency, live_latency_threshold_us
    [sync]        mode = "nearest" | "interpolate", bound_us
    [hand]        shape, calibration (files)
    [recording]   directory, compression, rotate_duration_s, rotate_size_mb, min_free_disk_mb, fsync_interval_s,
                  chunk_max_duration_ms
    [control]     socket, socket_mode, socket_group
    [queues]      sync_items, writer_messages (bounded queue capacities)
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from bighand_capture.live.settings import LiveConfig, parse_live

DEFAULT_SOCKET_PATH = Path("/run/bighand-capture/control.sock")
DEFAULT_CONFIG_PATH = Path("/etc/bighand-capture/bighand-capture.toml")
SENSOR_NAMES = ("S1", "S2", "S3", "S4", "S5", "S6")  # thumb, index, middle, ring, little nail; S6 palm
SYNC_MODES = ("nearest", "interpolate")
COMPRESSIONS = ("zstd", "lz4", "none")
DEPTH_CODECS = ("rvl", "delta-zstd", "raw")  # recording.codecs.CODECS (not imported: numba at config load)
DEVICE_MODES = ("real", "mock")
CAMERA_BACKENDS = ("v4l2", "realsense")
TRANSPORTS = ("usb", "serial")
MOCK_PACES = ("realtime", "fast")
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
RECORD_FORMATS = (
    "POSITION",
    "ANGLES",
    "MATRIX",
    "POSITION_ANGLES",
    "POSITION_MATRIX",
    "QUATERNION",
    "POSITION_QUATERNION",
)


QUATERNION_CONVENTIONS = ("auto", "hamilton", "conjugate")
MATRIX_CONVENTIONS = ("auto", "manual", "transposed")


class ConfigError(ValueError):
    """The configuration is invalid; ``key`` is the dotted path of the offending entry."""

    def __init__(self, key: str, message: str, source: Path | None = None) -> None:
        self.key = key
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{key}: {message}")


@dataclass(frozen=True)
class TrackerUnitConfig:
    """One trakSTAR unit, selected by USB serial number or by serial port (exactly one of the two)."""

    transport: str = "usb"  # "usb" | "serial"
    serial: str | None = None  # USB serial number / bird serial (usb)
    port: str | None = None  # serial device path (serial), e.g. /dev/ttyUSB0
    baudrate: int = 115200


@dataclass(frozen=True)
class SensorMapping:
    """Where a logical sensor S1..S6 is plugged: unit index (0-based) and sensor port (0-based)."""

    unit: int
    port: int


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker units, rate and the logical sensor mapping."""

    units: tuple[TrackerUnitConfig, ...]
    sensors: dict[str, SensorMapping]
    measurement_rate_hz: float = 240.0  # x3 records per cycle = 720 records/s per sensor
    record_format: str = "POSITION_ANGLES"
    latency_us: float = 0.0  # constant one-way latency, not observable from arrival times
    # how the units' QUATERNION / MATRIX words relate to the sensor rotation (drivers.trakstar.types):
    # "auto" = what the first-contact self-test measures (mock devices: what their session was made with)
    quaternion_convention: str = "auto"
    matrix_convention: str = "auto"
    selftest: bool = True  # run the first-contact self-test on each real unit at start and replug
    selftest_stream_s: float = 2.0
    # how often a streaming unit's error code is read (saturation, lost sensor: the records carry no health
    # bits); each check stops the stream for a ~31 ms gap (bench/health_probe.py), which the unit's clock
    # bridges when the unit kept measuring (docs/HARDWARE.md "Health while streaming"). 0 = never
    health_check_interval_s: float = 60.0

    @property
    def records_per_s(self) -> float:
        """Records per second per sensor: three per measurement cycle (DESIGN.md 3)."""
        return 3.0 * self.measurement_rate_hz


@dataclass(frozen=True)
class CameraConfig:
    """The depth camera, by V4L2 path or by serial number."""

    backend: str = "v4l2"
    path: str | None = None
    serial: str | None = None
    width: int = 640
    height: int = 480
    fps: int = 60
    # constant latency of the frame times (us): an explicit override of the calibration file's [timing]
    # latency (calibrate latency); None (unset): the calibration's, 0 for a calibration without [timing]
    latency_us: float | None = None
    # a camera clock fitted from device timestamps (not V4L2 monotonic buffer times) reports locked, and
    # annotations say timing_locked, only after this much device time (bighand_capture.timing.camera_clock).
    # At most 60 s: the clock pre-roll spans the warm-up + 5 s and is fed at every record start and stop
    # (~20 ms of CPU per second of pre-roll, bench/clock_preroll.py), within the watchdog's 5 s stall limit
    clock_warmup_s: float = 25.0
    # the live estimate of the residual camera latency (calibration/live_latency.py): computed from the
    # fingertips' depth residuals; amber when its 95 % interval excludes 0 by more than the threshold
    live_latency: bool = True
    live_latency_threshold_us: float = 500.0


@dataclass(frozen=True)
class SyncConfig:
    """Synchroniser mode and the pairing bound (|gap| <= bound_us)."""

    mode: str = "nearest"
    bound_us: float = 700.0


@dataclass(frozen=True)
class HandConfig:
    """Per-subject hand shape file and tracker->camera calibration file (absolute paths)."""

    shape: Path
    calibration: Path


@dataclass(frozen=True)
class RecordingConfig:
    """Where and how sessions are written."""

    directory: Path
    compression: str = "lz4"  # chunk compression: the whole service at live load fits 0.25 core with it (FORMAT.md)
    rotate_duration_s: float = 600.0
    rotate_size_mb: float = 4096.0
    min_free_disk_mb: float = 1024.0
    fsync_interval_s: float = 0.0  # 0 = never fsync explicitly
    chunk_max_duration_ms: float = 40.0  # device data is in the kernel this long after capture: the kill -9 loss bound
    depth_codec: str = "rvl"  # rvl | delta-zstd | raw (full-rate foxglove.RawImage on /camera/depth; docs/FORMAT.md)


@dataclass(frozen=True)
class ControlConfig:
    """The Unix control socket: path, permission bits, owning group (None = the service's group)."""

    socket: Path = DEFAULT_SOCKET_PATH
    socket_mode: int = 0o660
    socket_group: str | None = None


@dataclass(frozen=True)
class MockConfig:
    """Mock devices: replay the raw channels of a session file instead of opening hardware."""

    session: Path | None = None
    pace: str = "realtime"  # "realtime" paces like live capture; "fast" goes as fast as the pipeline
    loop: bool = True


@dataclass(frozen=True)
class DevicesConfig:
    """Real hardware or mock devices; everything downstream of the device layer is the same code."""

    mode: str = "real"
    mock: MockConfig = field(default_factory=MockConfig)


@dataclass(frozen=True)
class QueueConfig:
    """Capacities of the bounded queues between threads (items)."""

    sync_items: int = 8192  # tracker chunks + depth frames waiting for the sync+IK thread
    writer_messages: int = 4096  # messages waiting for the MCAP writer thread


@dataclass(frozen=True)
class ServiceSection:
    """Process-level settings."""

    log_level: str = "INFO"
    status_interval_s: float = 1.0


@dataclass(frozen=True)
class Config:
    """The whole validated configuration."""

    source: Path | None
    service: ServiceSection
    devices: DevicesConfig
    tracker: TrackerConfig
    camera: CameraConfig
    sync: SyncConfig
    hand: HandConfig
    recording: RecordingConfig
    control: ControlConfig
    queues: QueueConfig
    live: LiveConfig = field(default_factory=LiveConfig)  # [live]: the Foxglove live view (bighand_capture.live)
    raw: dict[str, Any] = field(default_factory=dict, repr=False)  # the parsed TOML, for the session metadata

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly view (paths as strings), for status and session metadata."""

        def conv(value: Any) -> Any:
            if isinstance(value, Path):
                return str(value)
            if isinstance(value, dict):
                return {k: conv(v) for k, v in value.items()}
            if isinstance(value, (list, tuple)):
                return [conv(v) for v in value]
            return value

        d = asdict(self)
        d.pop("raw", None)
        return conv(d)


# ---------------------------------------------------------------------------------------------- parsing


class _Section:
    """A TOML table being validated: typed getters that name the full key on error and track unknown keys."""

    def __init__(self, data: Any, key: str, source: Path | None) -> None:
        if not isinstance(data, dict):
            raise ConfigError(key, f"expected a table, got {type(data).__name__}", source)
        self.data = data
        self.key = key
        self.source = source
        self.used: set[str] = set()

    def _k(self, name: str) -> str:
        return f"{self.key}.{name}" if self.key else name

    def error(self, name: str, message: str) -> ConfigError:
        return ConfigError(self._k(name), message, self.source)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = None) -> Any:
        self.used.add(name)
        return self.data.get(name, default)

    def table(self, name: str, required: bool = False) -> _Section:
        self.used.add(name)
        if name not in self.data:
            if required:
                raise self.error(name, "missing table")
            return _Section({}, self._k(name), self.source)
        return _Section(self.data[name], self._k(name), self.source)

    def string(self, name: str, default: str | None = None, *, choices: tuple[str, ...] | None = None,
               required: bool = False) -> str | None:
        self.used.add(name)
        if name not in self.data:
            if required:
                raise self.error(name, "missing" + (f" (one of {', '.join(choices)})" if choices else ""))
            return default
        value = self.data[name]
        if not isinstance(value, str):
            raise self.error(name, f"expected a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.error(name, f"{value!r} is not one of {', '.join(choices)}")
        return value

    def number(self, name: str, default: float, *, minimum: float | None = None,
               maximum: float | None = None, integer: bool = False) -> float:
        self.used.add(name)
        if name not in self.data:
            return default
        value = self.data[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
            raise self.error(name, f"expected {'an integer' if integer else 'a number'}, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(name, f"{value} is below the minimum {minimum}")
        if maximum is not None and value > maximum:
            raise self.error(name, f"{value} is above the maximum {maximum}")
        return value

    def boolean(self, name: str, default: bool) -> bool:
        self.used.add(name)
        if name not in self.data:
            return default
        value = self.data[name]
        if not isinstance(value, bool):
            raise self.error(name, f"expected true or false, got {value!r}")
        return value

    def path(self, name: str, base: Path, default: str | None = None, required: bool = False) -> Path | None:
        value = self.string(name, default, required=required)
        if value is None:
            return None
        if not value:
            raise self.error(name, "empty path")
        p = Path(value).expanduser()
        return p if p.is_absolute() else (base / p)

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.error(unknown[0], "unknown key (check the spelling; see systemd/bighand-capture.toml)")


def parse_config(data: dict[str, Any], source: Path | None = None, base_dir: Path | None = None) -> Config:
    """Validate a parsed TOML document; relative paths resolve against ``base_dir`` (default: cwd)."""
    base = (base_dir if base_dir is not None else Path.cwd()).resolve()
    root = _Section(data, "", source)

    sv = root.table("service")
    service = ServiceSection(
        log_level=sv.string("log_level", "INFO", choices=LOG_LEVELS),
        status_interval_s=sv.number("status_interval_s", 1.0, minimum=0.05, maximum=60),
    )
    sv.finish()

    dv = root.table("devices")
    mode = dv.string("mode", "real", choices=DEVICE_MODES)
    mk = dv.table("mock")
    mock = MockConfig(
        session=mk.path("session", base),
        pace=mk.string("pace", "realtime", choices=MOCK_PACES),
        loop=mk.boolean("loop", True),
    )
    mk.finish()
    if mode == "mock" and mock.session is None:
        raise ConfigError("devices.mock.session", "required when devices.mode = \"mock\"", source)
    dv.finish()
    devices = DevicesConfig(mode=mode, mock=mock)

    tr = root.table("tracker", required=True)
    units_raw = tr.raw("units")
    if not isinstance(units_raw, list) or not units_raw:
        raise ConfigError("tracker.units", "expected at least one [[tracker.units]] table", source)
    units: list[TrackerUnitConfig] = []
    for i, u in enumerate(units_raw):
        us = _Section(u, f"tracker.units[{i}]", source)
        transport = us.string("transport", "usb", choices=TRANSPORTS)
        serial = us.string("serial")
        port = us.string("port")
        baud = int(us.number("baudrate", 115200, minimum=1200, maximum=4_000_000, integer=True))
        if transport == "serial" and not port:
            raise us.error("port", "required for transport = \"serial\" (e.g. /dev/ttyUSB0)")
        if transport == "usb" and port:
            raise us.error("port", "only for transport = \"serial\"; select a USB unit by serial")
        us.finish()
        units.append(TrackerUnitConfig(transport=transport, serial=serial, port=port, baudrate=baud))
    if len(units) > 1 and mode == "real":
        for i, u in enumerate(units):
            if u.transport == "usb" and not u.serial:
                raise ConfigError(f"tracker.units[{i}].serial",
                                  "required when several units are configured (which unit is which?)", source)
    seen_sel: dict[tuple[str | None, str | None], int] = {}
    for i, u in enumerate(units):
        sel = (u.serial, u.port)
        if sel != (None, None) and sel in seen_sel:
            raise ConfigError(f"tracker.units[{i}]", f"selects the same device as tracker.units[{seen_sel[sel]}]",
                              source)
        seen_sel[sel] = i

    sensors_sec = tr.table("sensors", required=True)
    sensors: dict[str, SensorMapping] = {}
    for name in SENSOR_NAMES:
        if not sensors_sec.has(name):
            raise sensors_sec.error(name, "missing: all six sensors S1..S6 need {unit = N, port = N}")
        ms = sensors_sec.table(name)
        unit = int(ms.number("unit", -1, minimum=0, integer=True))
        port = int(ms.number("port", -1, minimum=0, maximum=3, integer=True))
        if unit < 0 or port < 0:
            raise ms.error("unit" if unit < 0 else "port", "missing")
        if unit >= len(units):
            raise ms.error("unit", f"{unit} but only {len(units)} unit(s) are configured (0-based)")
        ms.finish()
        sensors[name] = SensorMapping(unit=unit, port=port)
    sensors_sec.finish()
    used: dict[tuple[int, int], str] = {}
    for name, m in sensors.items():
        if (m.unit, m.port) in used:
            raise ConfigError(f"tracker.sensors.{name}",
                              f"unit {m.unit} port {m.port} is already {used[(m.unit, m.port)]}", source)
        used[(m.unit, m.port)] = name
    tracker = TrackerConfig(
        units=tuple(units),
        sensors=sensors,
        measurement_rate_hz=tr.number("measurement_rate_hz", 240.0, minimum=20, maximum=255),
        record_format=tr.string("record_format", "POSITION_ANGLES", choices=RECORD_FORMATS),
        latency_us=tr.number("latency_us", 0.0, minimum=-1e6, maximum=1e6),
        quaternion_convention=tr.string("quaternion_convention", "auto", choices=QUATERNION_CONVENTIONS),
        matrix_convention=tr.string("matrix_convention", "auto", choices=MATRIX_CONVENTIONS),
        selftest=tr.boolean("selftest", True),
        selftest_stream_s=tr.number("selftest_stream_s", 2.0, minimum=0.2, maximum=30.0),
        health_check_interval_s=tr.number("health_check_interval_s", 60.0, minimum=0.0, maximum=3600.0),
    )
    tr.finish()

    cm = root.table("camera", required=True)
    camera = CameraConfig(
        backend=cm.string("backend", "v4l2", choices=CAMERA_BACKENDS),
        path=cm.string("path"),
        serial=cm.string("serial"),
        width=int(cm.number("width", 640, minimum=16, maximum=8192, integer=True)),
        height=int(cm.number("height", 480, minimum=16, maximum=8192, integer=True)),
        fps=int(cm.number("fps", 60, minimum=1, maximum=1000, integer=True)),
        latency_us=cm.number("latency_us", None, minimum=-1e6, maximum=1e6),  # type: ignore[arg-type]
        clock_warmup_s=cm.number("clock_warmup_s", 25.0, minimum=0.0, maximum=60.0),
        live_latency=cm.boolean("live_latency", True),
        live_latency_threshold_us=cm.number("live_latency_threshold_us", 500.0, minimum=0.0, maximum=1e6),
    )
    if mode == "real":
        if camera.backend == "v4l2" and not camera.path:
            raise cm.error("path", "required for backend = \"v4l2\" (e.g. /dev/video0)")
        if camera.backend == "realsense" and camera.serial and camera.path:
            raise cm.error("path", "give path (a librealsense recording to play) or serial (a camera), not both")
        # neither: the first RealSense camera found is used
    if camera.backend == "realsense" and camera.path:  # a recording: relative to this file, as every path
        camera = replace(camera, path=str(cm.path("path", base)))
    cm.finish()

    sy = root.table("sync")
    sync = SyncConfig(
        mode=sy.string("mode", "nearest", choices=SYNC_MODES),
        bound_us=sy.number("bound_us", 700.0, minimum=1.0, maximum=100_000.0),
    )
    sy.finish()

    hd = root.table("hand", required=True)
    hand = HandConfig(shape=hd.path("shape", base, required=True), calibration=hd.path("calibration", base, required=True))
    hd.finish()

    rc = root.table("recording", required=True)
    recording = RecordingConfig(
        directory=rc.path("directory", base, required=True),
        compression=rc.string("compression", "lz4", choices=COMPRESSIONS),
        rotate_duration_s=rc.number("rotate_duration_s", 600.0, minimum=1.0),
        rotate_size_mb=rc.number("rotate_size_mb", 4096.0, minimum=1.0),
        min_free_disk_mb=rc.number("min_free_disk_mb", 1024.0, minimum=0.0),
        fsync_interval_s=rc.number("fsync_interval_s", 0.0, minimum=0.0),
        chunk_max_duration_ms=rc.number("chunk_max_duration_ms", 40.0, minimum=10.0, maximum=10000.0),
        depth_codec=rc.string("depth_codec", "rvl", choices=DEPTH_CODECS),
    )
    rc.finish()

    ct = root.table("control")
    mode_raw = ct.raw("socket_mode", "0660")
    if isinstance(mode_raw, str):
        try:
            socket_mode = int(mode_raw, 8)
        except ValueError:
            raise ct.error("socket_mode", f"{mode_raw!r} is not an octal mode like \"0660\"") from None
    elif isinstance(mode_raw, int) and not isinstance(mode_raw, bool):
        socket_mode = mode_raw
    else:
        raise ct.error("socket_mode", f"expected an octal string like \"0660\", got {mode_raw!r}")
    if socket_mode & ~0o777:
        raise ct.error("socket_mode", f"{oct(socket_mode)} has bits outside 0777")
    if socket_mode & 0o007:
        raise ct.error("socket_mode", f"{oct(socket_mode)} gives access to every user; use 0660 and a group")
    control = ControlConfig(
        socket=ct.path("socket", base, default=str(DEFAULT_SOCKET_PATH)),
        socket_mode=socket_mode,
        socket_group=ct.string("socket_group"),
    )
    ct.finish()

    qs = root.table("queues")
    queues = QueueConfig(
        sync_items=int(qs.number("sync_items", 8192, minimum=16, maximum=10_000_000, integer=True)),
        writer_messages=int(qs.number("writer_messages", 4096, minimum=16, maximum=10_000_000, integer=True)),
    )
    qs.finish()
    lv = root.table("live")
    live = parse_live(lv)
    lv.finish()
    root.finish()

    return Config(source=source, service=service, devices=devices, tracker=tracker, camera=camera, sync=sync,
                  hand=hand, recording=recording, control=control, queues=queues, live=live, raw=data)


def load_config(path: str | os.PathLike[str]) -> Config:
    """Read and validate a TOML config file; raises ConfigError (naming the key) or FileNotFoundError."""
    p = Path(path).expanduser().resolve()
    try:
        text = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError("(file)", "not found; pass --config PATH or install systemd/bighand-capture.toml", p) from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError("(syntax)", str(exc), p) from None
    return parse_config(data, source=p, base_dir=p.parent)


def socket_path_from_config(path: str | os.PathLike[str]) -> Path:
    """The control socket named in a config file (for the client commands' ``--config``)."""
    return load_config(path).control.socket


def socket_path_for(socket: str | None, config: str | None) -> Path:
    """Where the client commands find the service: --socket, else --config's control.socket, else
    $BIGHAND_CAPTURE_SOCKET, else the default (here, not in daemon.py: the clients must stay light)."""
    if socket:
        return Path(socket)
    if config:
        return load_config(config).control.socket
    env = os.environ.get("BIGHAND_CAPTURE_SOCKET")
    return Path(env) if env else DEFAULT_SOCKET_PATH
