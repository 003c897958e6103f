"""Start-up checks: everything that would make a capture day fail, found before the service says READY.

Each check returns a ``CheckResult`` whose message says what is wrong and what to do. ``run_checks``
raises ``StartupError`` listing every failed check (not just the first), so an operator fixes them all
in one go.
"""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from bighand_capture.calibration.file import Calibration, load_calibration
from bighand_capture.hand.shape import HandShape, load_hand_shape
from bighand_capture.service.config import Config
from bighand_capture.control.peercred import PeerCredentials, peer_credentials


class StartupError(RuntimeError):
    """One or more start-up checks failed; ``results`` holds them all."""

    def __init__(self, results: list[CheckResult]) -> None:
        self.results = results
        failed = [r for r in results if not r.ok]
        super().__init__("start-up checks failed:\n" + "\n".join(f"  - {r.name}: {r.message}" for r in failed))


@dataclass(frozen=True)
class CheckResult:
    name: str
    ok: bool
    message: str


@dataclass
class Loaded:
    """What the checks loaded (so the service does not load the files twice)."""

    shape: HandShape | None = None
    calibration: Calibration | None = None


def _missing(name: str, path: Path, fix: str) -> CheckResult | None:
    """A failed check when ``path`` is not a file (the loaders would say "not found" less helpfully)."""
    return None if path.is_file() else CheckResult(name, False, f"{path} not found: {fix}")


def check_hand(config: Config, loaded: Loaded) -> CheckResult:
    missing = _missing("hand model", config.hand.shape,
                       "set hand.shape to the subject's hand-shape file (bighand-capture hand make)")
    if missing:
        return missing
    try:
        loaded.shape = load_hand_shape(config.hand.shape)
    except (ValueError, OSError) as exc:
        return CheckResult("hand model", False, f"{config.hand.shape} is not a valid hand-shape file: {exc}")
    return CheckResult("hand model", True, f"{config.hand.shape} ({loaded.shape.subject}, {loaded.shape.handedness})")


def check_calibration(config: Config, loaded: Loaded) -> CheckResult:
    missing = _missing("calibration", config.hand.calibration,
                       "run `bighand-capture calibrate` and set hand.calibration")
    if missing:
        return missing
    try:
        loaded.calibration = load_calibration(config.hand.calibration)
    except (ValueError, OSError) as exc:
        return CheckResult("calibration", False, f"{config.hand.calibration} is not a valid calibration: {exc}")
    cal = loaded.calibration
    intr = cal.intrinsics
    if (intr.width, intr.height) != (config.camera.width, config.camera.height):
        return CheckResult("calibration", False, f"intrinsics are for {intr.width}x{intr.height} but camera is "
                                                 f"{config.camera.width}x{config.camera.height}: recalibrate or fix camera.width/height")
    return CheckResult("calibration", True, f"{config.hand.calibration} (rms {cal.rms_px:.2f} px)")


def check_recording_dir(config: Config, disk_free_bytes: Any = None) -> list[CheckResult]:
    d = config.recording.directory
    out: list[CheckResult] = []
    if d.exists() and not d.is_dir():
        out.append(CheckResult("recording directory", False, f"{d} exists and is not a directory: "
                                                             f"choose a directory for recording.directory"))
        return out
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=d, prefix=".write-check-"):
            pass
        out.append(CheckResult("recording directory", True, f"{d} writable"))
    except OSError as exc:
        out.append(CheckResult("recording directory", False, f"{d} is not writable ({exc.strerror or exc}): "
                                                             f"create it and give the service user write access "
                                                             f"(systemd: ReadWritePaths=)"))
        return out
    free = (disk_free_bytes or (lambda p: shutil.disk_usage(p).free))(d)
    need = config.recording.min_free_disk_mb * 1e6
    if free < need:
        out.append(CheckResult("disk space", False, f"{free / 1e9:.2f} GB free on {d}, below recording."
                                                    f"min_free_disk_mb = {config.recording.min_free_disk_mb:.0f} MB: "
                                                    f"free space or move the recordings"))
    else:
        out.append(CheckResult("disk space", True, f"{free / 1e9:.1f} GB free"))
    return out


def check_devices(config: Config, *, usb_backend: Any = None, v4l2_os_layer: Any = None) -> list[CheckResult]:
    """Mock: the session file is there. Real: each configured device node/serial is visible.

    ``usb_backend`` (pyusb backend) and ``v4l2_os_layer`` (the V4L2 reader's system calls) replace the
    lowest layer for tests and dry runs; None means the real bus and kernel."""
    if config.devices.mode == "mock":
        s = config.devices.mock.session
        if s is None or not s.is_file():
            return [CheckResult("devices", False, f"mock session {s} not found: set devices.mock.session")]
        return [CheckResult("devices", True, f"mock devices playing {s}")]
    out: list[CheckResult] = []
    for i, u in enumerate(config.tracker.units):
        if u.transport == "serial":
            p = Path(u.port or "")
            ok = p.exists() and os.access(p, os.R_OK | os.W_OK)
            out.append(CheckResult(f"tracker unit {i}", ok, f"{p} " + ("present" if ok else
                                   "missing or not accessible: plug the unit in, check the udev rule and the "
                                   "service user's group (dialout)")))
        else:
            out.append(_check_usb_unit(i, u.serial, usb_backend))
    cam = config.camera
    if cam.backend == "v4l2":
        out.append(_check_v4l2_camera(cam.path or "", v4l2_os_layer))
    else:
        try:
            import pyrealsense2  # noqa: F401
            if cam.path and not Path(cam.path).is_file():
                out.append(CheckResult("camera", False, f"recording {cam.path} not found: fix camera.path"))
            else:
                out.append(CheckResult("camera", True, f"librealsense available; playing {cam.path}"
                                       if cam.path else "librealsense available"))
        except ImportError:
            out.append(CheckResult("camera", False, "camera.backend = \"realsense\" needs pyrealsense2: "
                                                    "pip install 'bighand-capture[realsense]'"))
    return out


def _check_v4l2_camera(path: str, os_layer: Any) -> CheckResult:
    advice = ("missing or not accessible: plug the camera in, check the udev rule "
              "(systemd/99-bighand-capture.rules) and the video group")
    if os_layer is None:
        p = Path(path)
        ok = p.exists() and os.access(p, os.R_OK | os.W_OK)
        return CheckResult("camera", ok, f"{p} " + ("present" if ok else advice))
    try:  # an injected system-call layer: opening the node is the presence test
        fd = os_layer.open(path, os.O_RDWR | os.O_NONBLOCK)
    except OSError as exc:
        return CheckResult("camera", False, f"{path} {advice} ({exc.strerror or exc})")
    os_layer.close(fd)
    return CheckResult("camera", True, f"{path} present")


def _check_usb_unit(index: int, serial: str | None, backend: Any = None) -> CheckResult:
    from drivers.trakstar.transport import TransportError
    from drivers.trakstar.usb_transport import list_usb_units

    try:
        found = list_usb_units(backend)
    except TransportError as exc:  # no libusb backend: say so instead of failing obscurely
        return CheckResult(f"tracker unit {index}", False, f"cannot enumerate USB ({exc})")
    except Exception as exc:  # noqa: BLE001 - permissions, a broken bus: name it
        return CheckResult(f"tracker unit {index}", False, f"cannot enumerate USB ({exc}): install libusb-1.0")
    if not found:
        return CheckResult(f"tracker unit {index}", False, "no trakSTAR on USB (ids 04b4:1005/1003, 21e2:1003/1005/1008): "
                                                          "plug it in and power it on")
    if serial is None:
        return CheckResult(f"tracker unit {index}", True, f"{len(found)} trakSTAR unit(s) on USB")
    if any(u.serial_number == serial for u in found):
        return CheckResult(f"tracker unit {index}", True, f"serial {serial} present")
    seen = ", ".join(u.serial_number or f"unreadable serial ({u.error})" for u in found)
    return CheckResult(f"tracker unit {index}", False, f"no trakSTAR with serial {serial} (found: {seen}): check "
                                                      f"tracker.units[{index}].serial against `bighand-capture devices`")


def check_serial_lines(config: Config) -> list[CheckResult]:
    """Each RS-232 unit's line carries the configured stream (rate, sensors, record format), before connecting.

    The same refusal the unit control makes (``drivers.trakstar.unit.check_line_capacity``), found here
    without opening a port: six sensors at 720 records/s need USB.
    """
    from drivers.trakstar.serial_transport import bytes_per_s
    from drivers.trakstar.types import RecordFormat
    from drivers.trakstar.unit import ConfigurationError, check_line_capacity

    fmt = RecordFormat[config.tracker.record_format]
    out = []
    for i, u in enumerate(config.tracker.units):
        if u.transport != "serial":
            continue
        ports = [m.port for m in config.tracker.sensors.values() if m.unit == i]
        name = f"tracker unit {i} line"
        try:  # group mode streams ports 0..max together
            need = check_line_capacity(rate_hz=config.tracker.measurement_rate_hz, n_sensors=max(ports, default=0) + 1,
                                       fmt=fmt, line_bytes_per_s=bytes_per_s(u.baudrate),
                                       description=f"{u.port} at {u.baudrate} baud")
        except ConfigurationError as exc:
            out.append(CheckResult(name, False, f"{exc} (tracker.measurement_rate_hz, tracker.units[{i}].baudrate)"))
        else:
            out.append(CheckResult(name, True, f"{need / 1000:.1f} of {bytes_per_s(u.baudrate) / 1000:.1f} kB/s"))
    return out


def check_tracker_connects(config: Config, *, usb_backend: Any = None, timeout_s: float = 10.0) -> list[CheckResult]:
    """Connect to every configured unit with the driver (identify, configure, stream) and stop again.

    Why, beyond the presence check: a serial adapter (or a USB unit still booting) is present without a
    unit answering behind it; the service would then retry for ever with backoff. ``Tracker.wait_connected``
    bounds the wait and the unit's last error says what went wrong.
    """
    from bighand_capture.devices.hardware import unit_specs
    from drivers.trakstar.tracker import Tracker, TrackerOptions
    from drivers.trakstar.types import RecordFormat

    fmt = RecordFormat[config.tracker.record_format]
    # the self-test runs when the service itself first connects (its result belongs to the service's status)
    specs = [replace(s, selftest=False) for s in unit_specs(config, fmt, usb_backend=usb_backend)]
    sensors = {n: (m.unit, m.port) for n, m in config.tracker.sensors.items()}
    try:
        tracker = Tracker(specs, sensors, options=TrackerOptions(max_reconnect_attempts=None))
    except Exception as exc:  # noqa: BLE001 - a sensor mapping the driver refuses: name it
        return [CheckResult("tracker", False, f"the tracker configuration is refused: {exc}")]
    tracker.start()
    try:
        tracker.wait_connected(timeout_s)
        # as they are at the deadline (stop() turns every state into "stopped")
        states = [(st.state, st.last_error, st.identity) for st in tracker.unit_stats()]
    finally:
        tracker.stop()
    out = []
    for i, (u, (state, last_error, identity)) in enumerate(zip(config.tracker.units, states, strict=True)):
        where = f"serial port {u.port}" if u.transport == "serial" else f"USB serial {u.serial or '(any)'}"
        if state in ("streaming", "polling"):
            model = identity.model if identity is not None else "the unit"
            out.append(CheckResult(f"tracker unit {i} connects", True, f"{where}: {model} answers and streams"))
            continue
        why = last_error or ("no reply yet, still connecting" if state in ("connecting", "reconnecting") else state)
        out.append(CheckResult(
            f"tracker unit {i} connects", False,
            f"{where} did not answer within {timeout_s:g} s ({why}): check that the unit is powered on and "
            f"its cable is in, that tracker.units[{i}] names the right port/serial"
            + (f" and baudrate (now {u.baudrate})" if u.transport == "serial" else "")
            + ", and that no other program has it open"))
    return out


UNIX_PATH_MAX_BYTES = 107  # sun_path is 108 bytes on Linux, one of them the terminating NUL


def check_socket_dir(config: Config) -> CheckResult:
    n = len(os.fsencode(config.control.socket))
    if n > UNIX_PATH_MAX_BYTES:
        return CheckResult("control socket", False, f"{config.control.socket} is {n} bytes long; a Unix socket "
                                                    f"path has at most {UNIX_PATH_MAX_BYTES}: choose a shorter "
                                                    f"control.socket (or --out directory)")
    d = config.control.socket.parent
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return CheckResult("control socket", False, f"cannot create {d} ({exc.strerror}): systemd's "
                                                    f"RuntimeDirectory=bighand-capture makes it")
    if not os.access(d, os.W_OK):
        return CheckResult("control socket", False, f"{d} is not writable by the service user")
    live = _service_answers(config.control.socket)
    if live is not None:
        who = f" ({live.describe()})" if isinstance(live, PeerCredentials) else ""
        stop = f"systemctl stop bighand-capture, or kill {live.pid}" if isinstance(live, PeerCredentials) \
            else "systemctl stop bighand-capture"
        return CheckResult("control socket", False, f"another service is already running on "
                                                    f"{config.control.socket}{who}: stop it first ({stop})")
    return CheckResult("control socket", True, str(config.control.socket))


def _service_answers(path: Path) -> PeerCredentials | bool | None:
    """Who accepts connections on the Unix socket ``path`` (a live service, not a stale file): its
    credentials from SO_PEERCRED, True when the kernel gives none, None when nothing answers."""
    if not path.is_socket():
        return None
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(2.0)
    try:
        probe.connect(str(path))
        return peer_credentials(probe) or True
    except OSError:  # refused (stale), gone, or not ours to open: the server's own start() decides then
        return None
    finally:
        probe.close()


def run_checks(config: Config, *, disk_free_bytes: Any = None, usb_backend: Any = None,
               v4l2_os_layer: Any = None, tracker_connect_timeout_s: float | None = 10.0
               ) -> tuple[list[CheckResult], Loaded]:
    """Run every check; raise StartupError if any failed, else return the results and loaded files.

    Real devices: when every other check passed (camera, files, disk, socket and serial line capacity
    included), the tracker units are also connected to once (``check_tracker_connects``, bounded by
    ``tracker_connect_timeout_s``; None skips it): no unit is set streaming by a start that fails anyway.
    ``usb_backend``/``v4l2_os_layer``: see ``check_devices``."""
    loaded = Loaded()
    # The socket first: a second service must not open (and so disturb) the devices a live one is using.
    sock = check_socket_dir(config)
    if not sock.ok and sock.message.startswith("another service"):
        raise StartupError([sock])
    results = [check_hand(config, loaded), check_calibration(config, loaded)]
    results += check_recording_dir(config, disk_free_bytes)
    results += check_devices(config, usb_backend=usb_backend, v4l2_os_layer=v4l2_os_layer)
    if config.devices.mode != "mock":
        results += check_serial_lines(config)
    results.append(sock)
    if (config.devices.mode != "mock" and tracker_connect_timeout_s is not None
            and all(r.ok for r in results)):
        results += check_tracker_connects(config, usb_backend=usb_backend, timeout_s=tracker_connect_timeout_s)
    if not all(r.ok for r in results):
        raise StartupError(results)
    return results, loaded
