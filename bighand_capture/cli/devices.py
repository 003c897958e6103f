"""`bighand-capture devices`: list and probe trakSTAR units (USB, RS-232) and depth cameras."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import textwrap
from collections.abc import Callable
from dataclasses import asdict, is_dataclass
from typing import Any

from bighand_capture.cli.errors import UsageError

DESCRIPTION = """\
List the hardware this machine can capture from, and probe each trakSTAR unit: its USB ids, bus/port
location (what a config's `usb_location` takes), USB serial string, model, unit/transmitter/sensor
serial numbers, which sensor ports have a sensor, and any error the unit reports.

Probing talks to the unit (stop stream, EXAMINE VALUE); do not run it while a capture is recording from
the same unit. Use --no-probe to only list what the USB bus shows.

--selftest also runs the first-contact self-test on each unit (the service runs it too, at start and at
every replug): with every attached sensor held STILL and turned ~30 deg away from the transmitter's
axes, it reads each sensor in POSITION/ANGLES (the documented reference), POSITION/MATRIX and
POSITION/QUATERNION and decides how this unit sends matrices and quaternions; then it streams for a few
seconds and measures records/s per port, and falls back to POINT polling where group-mode streaming does
not deliver. The report is what to paste into a bug report (docs/HARDWARE.md says what each line means).
"""

EPILOG = """\
examples:
  bighand-capture devices                      # USB units + depth cameras, probed
  bighand-capture devices --json               # the same as one JSON object
  bighand-capture devices --serial /dev/ttyUSB0 --baud 115200   # also probe a unit on RS-232

  bighand-capture devices --selftest --json    # the self-test of every USB unit, as JSON
  bighand-capture devices --serial /dev/pts/3 --selftest   # against `trakstar emulate --pty --still`

exit codes: 0 listed (even when nothing is attached), 1 a --serial probe failed or a self-test found an
inconsistency, 2 bad usage.
If a unit is listed without a serial number, the device node is not readable: install the udev rules
from systemd/ (or run as a user in the plugdev group).
"""

_usb_backend_factory: Callable[[], Any] | None = None
"""Which pyusb backend to list with (None: pyusb's default, libusb-1.0). Tests set the emulator's."""

_depth_discovery_kw: dict[str, Any] = {}
"""Extra arguments of ``list_depth_devices`` (None: the real /sys and kernel). Tests give a fake sysfs root
and the fake uvcvideo system-call layer."""

DEPTH_FORMATS = ("Z16 ", "INZI")  # what the V4L2 depth reader takes (drivers.depth.v4l2)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `devices` subcommand."""
    p = subparsers.add_parser(
        "devices", help="list and probe trakSTAR units and depth cameras",
        description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--no-probe", action="store_true", help="list USB units without talking to them")
    p.add_argument("--serial", metavar="PORT", action="append", default=[],
                   help="also probe a trakSTAR on this serial port (repeatable)")
    p.add_argument("--baud", type=int, default=115200, help="baud rate for --serial (default 115200)")
    p.add_argument("--timeout", type=float, default=1.0, metavar="S",
                   help="seconds to wait for each answer while probing (default 1.0)")
    p.add_argument("--selftest", action="store_true",
                   help="run the first-contact self-test on each unit (sensors held still; see above)")
    p.add_argument("--rate", type=float, default=240.0, metavar="HZ",
                   help="measurement rate the self-test streams at (default 240)")
    p.add_argument("--stream-s", type=float, default=2.0, metavar="S",
                   help="seconds the self-test streams for (default 2)")
    p.set_defaults(func=run)


SelfTestOptions = tuple[float, float] | None
"""(rate_hz, stream_s) of the self-test, or None for no self-test."""


def _probe(transport: Any, timeout_s: float, selftest: SelfTestOptions = None) -> dict[str, object]:
    from drivers.trakstar.selftest import run_selftest
    from drivers.trakstar.unit import TrakstarUnit

    unit = TrakstarUnit(transport, response_timeout_s=timeout_s)
    try:
        identity = unit.open()
        health = unit.health()
        out: dict[str, object] = {"ok": True, "identity": identity.to_json(), "health": health.to_json()}
        if selftest is not None:
            report = run_selftest(unit, rate_hz=selftest[0], stream_s=selftest[1])
            out["selftest"] = report.to_json()
            out["selftest_text"] = report.to_text()
        return out
    finally:
        unit.close()


def probe_usb(backend: Any, *, probe: bool, timeout_s: float, selftest: SelfTestOptions = None) -> dict[str, object]:
    """List (and probe) USB units; never raises: problems are reported in the result."""
    from drivers.trakstar.errors import TrakstarError
    from drivers.trakstar.usb_transport import UsbTransport, list_usb_units

    try:
        units = list_usb_units(backend)
    except TrakstarError as exc:
        return {"units": [], "error": str(exc)}
    out = []
    for info in units:
        entry: dict[str, object] = info.to_json()
        if probe:
            try:
                sel = {"serial_number": info.serial_number} if info.serial_number else {"location": info.location}
                entry["probe"] = _probe(UsbTransport.open(backend=backend, **sel), timeout_s, selftest)
            except (TrakstarError, ValueError) as exc:
                entry["probe"] = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        out.append(entry)
    return {"units": out, "error": None}


def probe_serial(port: str, baud: int, timeout_s: float, selftest: SelfTestOptions = None) -> dict[str, object]:
    """Probe one unit on RS-232; never raises."""
    from drivers.trakstar.errors import TrakstarError
    from drivers.trakstar.serial_transport import SerialTransport

    entry: dict[str, object] = {"port": port, "baud": baud}
    try:
        entry["probe"] = _probe(SerialTransport(port, baud), timeout_s, selftest)
    except (TrakstarError, ValueError) as exc:
        entry["probe"] = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    return entry


def _jsonable(obj: Any) -> Any:
    if hasattr(obj, "to_json"):
        return obj.to_json()
    if is_dataclass(obj) and not isinstance(obj, type):
        return {k: _jsonable(v) for k, v in asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return str(obj)


def list_depth() -> dict[str, object]:
    """Depth cameras from ``drivers.depth.discovery`` when that module exists; never raises."""
    try:
        discovery = importlib.import_module("drivers.depth.discovery")
    except ImportError as exc:
        return {"devices": [], "error": f"depth discovery is not available in this build ({exc})"}
    try:
        devices = discovery.list_depth_devices(**_depth_discovery_kw)
    except Exception as exc:  # a discovery failure must not hide the tracker listing
        return {"devices": [], "error": f"depth discovery failed: {type(exc).__name__}: {exc}"}
    return {"devices": [_jsonable(d) for d in devices], "error": None}


def _text(result: dict[str, Any]) -> str:
    lines = ["trakSTAR units on USB:"]
    usb = result["trakstar_usb"]
    if usb["error"]:
        lines.append(f"  error: {usb['error']}")
    if not usb["units"] and not usb["error"]:
        lines.append("  none found (ids 04b4:1005, 04b4:1003, 21e2:1003, 21e2:1005, 21e2:1008)")
    for u in usb["units"]:
        lines.append(f"  {u['vendor_id']}:{u['product_id']} {u['family']} at {u['location']} "
                     f"serial {u['serial_number'] or '?'}" + (f"  ({u['error']})" if u["error"] else ""))
        lines.extend(_probe_lines(u.get("probe")))
    for s in result["trakstar_serial"]:
        lines.append(f"trakSTAR on {s['port']} at {s['baud']} baud:")
        lines.extend(_probe_lines(s.get("probe")))
    lines.append("depth cameras:")
    depth = result["depth"]
    if depth["error"]:
        lines.append(f"  {depth['error']}")
        return "\n".join(lines)
    backends = {d.get("backend") for d in depth["devices"]}
    if "v4l2" not in backends:
        lines += ["  V4L2: no video nodes (/dev/video*): no camera on the uvcvideo driver;",
                  "        plug it in (USB 3), check `lsmod | grep uvcvideo` and `dmesg | tail`"]
    for d in depth["devices"]:
        lines.extend(_v4l2_lines(d) if d.get("backend") == "v4l2" else _realsense_lines(d))
    if "librealsense" not in backends:
        lines.append("  librealsense: no devices")
    return "\n".join(lines)


def _wrapped(text: str, indent: str = "    ") -> list[str]:
    """A long message (an error with its advice) as lines of at most 80 columns, broken between words."""
    return textwrap.wrap(text, 80, initial_indent=indent, subsequent_indent=indent + "  ",
                         break_long_words=False, break_on_hyphens=False)


def _rates(sizes: dict[str, list[float]]) -> str:
    """{"640x480": [60.0, 30.0]} -> "640x480@60/30"."""
    return ", ".join(f"{size}@{'/'.join(f'{r:g}' for r in rates) or '?'}" for size, rates in sizes.items())


def _v4l2_lines(d: dict[str, Any]) -> list[str]:
    """One V4L2 node as text: what it is, whether the depth reader can use it, the config that selects it."""
    usb = ", ".join(x for x in (f"USB {d['usb_id']}" if d.get("usb_id") else "",
                                f"serial {d['usb_serial']}" if d.get("usb_serial") else "",
                                f"at USB port {d['usb_port']}" if d.get("usb_port") else "") if x)
    head = [f"  {d['path']}  {d.get('card') or d.get('name') or '?'}", *([f"    {usb}"] if usb else [])]
    if d.get("error"):
        return [*head, *_wrapped(f"cannot use it: {d['error']}")]
    formats = d.get("formats") or {}
    if d.get("metadata_node") and not formats:
        meta = ", ".join(f.strip() for f in d.get("meta_formats") or []) or "?"
        return [*head, f"    UVC metadata node ({meta}): timestamps for the depth node, not depth"]
    depth = [f"{f.strip()} {_rates(formats[f])}" for f in DEPTH_FORMATS if f in formats]
    if not depth:
        others = ", ".join(f.strip() for f in formats) or "none"
        return [*head, f"    no depth format (offers {others}): not a depth camera node"]
    return [*head, *(f"    depth {text}" for text in depth),
            f'    use: [camera] backend = "v4l2", path = "{d["path"]}"']


def _realsense_lines(d: dict[str, Any]) -> list[str]:
    """One librealsense device (or why librealsense cannot list any) as text."""
    if d.get("error"):
        return _wrapped(f"librealsense: not available ({d['error']})", "  ")
    usb = f", USB {d['usb_type_descriptor']}" if d.get("usb_type_descriptor") else ""
    profiles = d.get("depth_profiles") or []
    return [f"  librealsense  {d.get('name', '?')}",
            f"    serial {d.get('serial_number', '?')}, firmware {d.get('firmware_version', '?')}{usb}",
            *_wrapped(f"depth {', '.join(profiles) or 'none'}"),
            f'    use: [camera] backend = "realsense", serial = "{d.get("serial_number", "")}"']


def _probe_lines(probe: dict[str, Any] | None) -> list[str]:
    if probe is None:
        return []
    if not probe["ok"]:
        return [f"    probe failed: {probe['error']}"]
    ident, health = probe["identity"], probe["health"]
    sensors = ", ".join(f"port {p}: {sn}" for p, sn in ident["sensor_serials"].items()) or "none"
    out = [f"    model {ident['model']}, unit serial {ident['unit_serial']}, transmitter serial "
           f"{ident['transmitter_serial']}", f"    sensors: {sensors}",
           f"    status word {health['status_word']}, error code {health['error_code']}"]
    out += [f"    problem: {p}" for p in health["problems"]]
    if "selftest_text" in probe:
        out += ["    " + line for line in str(probe["selftest_text"]).splitlines()]
    return out


def run(args: argparse.Namespace) -> int:
    """Entry of `bighand-capture devices`."""
    if args.baud <= 0:
        raise UsageError(f"--baud must be positive, got {args.baud}")
    if args.selftest and args.no_probe:
        raise UsageError("--selftest talks to the units: it cannot go with --no-probe")
    if not 20.0 <= args.rate <= 255.0:
        raise UsageError(f"--rate must be 20..255 Hz, got {args.rate:g}")
    if not 0.2 <= args.stream_s <= 60.0:
        raise UsageError(f"--stream-s must be 0.2..60 s, got {args.stream_s:g}")
    selftest = (args.rate, args.stream_s) if args.selftest else None
    backend = _usb_backend_factory() if _usb_backend_factory is not None else None
    result: dict[str, Any] = {
        "trakstar_usb": probe_usb(backend, probe=not args.no_probe, timeout_s=args.timeout, selftest=selftest),
        "trakstar_serial": [probe_serial(p, args.baud, args.timeout, selftest) for p in args.serial],
        "depth": list_depth(),
    }
    if args.json:
        json.dump(result, sys.stdout, indent=2, sort_keys=True)
        sys.stdout.write("\n")
    else:
        print(_text(result))
    failed = [s["port"] for s in result["trakstar_serial"] if not s["probe"]["ok"]]
    probes = [u.get("probe") for u in result["trakstar_usb"]["units"]] + [s["probe"] for s in result["trakstar_serial"]]
    inconsistent = [p for p in probes if p and p.get("selftest") is not None and not p["selftest"]["ok"]]
    return 1 if failed or inconsistent else 0
