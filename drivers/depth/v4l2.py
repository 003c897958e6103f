"""V4L2 depth reader: the SR300 path (uvcvideo), and any V4L2 depth node (Z16 / INZI).

What it does, per frame: ``select`` on the node, ``VIDIOC_DQBUF`` an mmap buffer, copy its bytes ONCE into a
numpy array (no per-pixel Python), ``VIDIOC_QBUF`` the buffer straight back, and build a
:class:`~drivers.depth.frame.DepthFrame` with the buffer timestamp (CLOCK_MONOTONIC; start of exposure when
the driver sets ``V4L2_BUF_FLAG_TSTAMP_SRC_SOE``, as uvcvideo does), the driver sequence number (gaps are
drops), ``V4L2_BUF_FLAG_ERROR`` -> ``FrameFlags.CORRUPT``. Optionally the UVC metadata node (format
'UVCH') is streamed alongside and its per-frame host ns + device PTS/SCR are attached (input for the
device-clock model).

Why not linuxpy's ``Device``/``VideoCapture`` directly: they call ``fcntl.ioctl``/``mmap.mmap`` at module
level, which (a) cannot be redirected per reader, and (b) do more work per frame than needed. We use
linuxpy's ctypes structs, ioctl numbers and enums (``linuxpy.video.raw``) and make the few system calls
through an :class:`OsLayer`, the lowest layer, which tests replace with a uvcvideo-like fake
(:mod:`drivers.depth.fake_v4l2`). Everything above that layer is the code that runs on a real camera.

SR300 notes:
- Depth units: read from a V4L2 control named like "Depth Units" when the driver exposes one (uvcvideo
  exposes the RealSense extension-unit controls only when mapped, e.g. by librealsense's udev/uvcdynctrl
  scripts); its value is taken as micrometres per unit. Otherwise the configured ``depth_scale_m``, else a
  model default: SR300 1/8 mm (0.000125 m), D400 1 mm, unknown devices 1 mm (reported as "default").
- Embedded timestamp: the SR300 firmware writes its rolling 32-bit hardware timestamp, in 10 ns units,
  into the first 4 bytes of each frame, i.e. the first two 16-bit pixels of the first plane (librealsense
  src/ivcam/sr300.h, ``sr300_timestamp_reader``: "Timestamps are encoded within the first 32 bits of the
  image and provided in 10nsec units"). Those pixels are not depth: frames carry ``untrusted_prefix_px``
  (default 2 for SR300, 0 otherwise) and the raw value as ``metadata["embedded_u32"]``; the pixels are kept
  as delivered (never "fixed"). With ``embedded_timestamp=True`` the unwrapped value x 10 ns becomes
  ``device_time_ns`` on the HARDWARE domain (the camera's own clock, for the clock model).

Unplug: ENODEV from any call -> the node is released, ``stats.unplugs`` counts it, and (with
``reconnect=True``) ``read()`` re-resolves the device (by serial/name, since the /dev/videoN number can
change on replug) and re-opens it with exponential backoff. The first frame after a reconnect carries
``FrameFlags.AFTER_RECONNECT``, the estimated number of frames lost during the gap in ``dropped_before``
(flag ``DROPPED_BEFORE``) and the gap in ``metadata["reconnect_gap_ns"]``. Sequence numbers stay
monotonic across a reconnect (the driver restarts at 0; ``metadata["driver_sequence"]`` keeps its value).
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import grp
import logging
import mmap
import os
import pathlib
import select
import struct
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from linuxpy.video import raw

from drivers.depth.errors import (
    DepthError,
    DeviceBusyError,
    DevicePermissionError,
    DeviceUnpluggedError,
    NoSuchDeviceError,
    ReaderStateError,
    UnsupportedFormatError,
)
from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain
from drivers.depth.reader import DepthReader, SequenceTracker, StallDetector

__all__ = [
    "OsLayer",
    "RealOs",
    "V4L2DepthReader",
    "V4L2Node",
    "fourcc_to_str",
    "str_to_fourcc",
    "list_v4l2_nodes",
    "resolve_device",
    "parse_uvc_meta",
]

log = logging.getLogger(__name__)

IOC = raw.IOC
BUF_CAPTURE = raw.BufType.VIDEO_CAPTURE
BUF_META = raw.BufType.META_CAPTURE
MEM_MMAP = raw.Memory.MMAP

FLAG_ERROR = int(raw.BufferFlag.ERROR)
FLAG_TS_MASK = int(raw.BufferFlag.TIMESTAMP_MASK)
FLAG_TS_MONOTONIC = int(raw.BufferFlag.TIMESTAMP_MONOTONIC)
FLAG_TSRC_MASK = int(raw.BufferFlag.TSTAMP_SRC_MASK)
FLAG_TSRC_SOE = int(raw.BufferFlag.TSTAMP_SRC_SOE)

CAP_VIDEO_CAPTURE = int(raw.Capability.VIDEO_CAPTURE)
CAP_META_CAPTURE = int(raw.Capability.META_CAPTURE)
CAP_STREAMING = int(raw.Capability.STREAMING)
CAP_DEVICE_CAPS = int(raw.Capability.DEVICE_CAPS)
CTRL_FLAG_NEXT = int(raw.ControlFlag.NEXT_CTRL)

# Pixel formats this reader decodes: fourcc -> (planes of uint16, plane names).
SUPPORTED_FORMATS: dict[str, tuple[str, ...]] = {
    "Z16 ": ("depth",),
    "INZI": ("ir", "depth"),  # SR300: Y10 IR plane (10 bits in 16) then Z16 depth plane
}
META_FORMAT_UVC = "UVCH"

# Default depth scale (m per unit) per camera model, matched on the card/product name.
MODEL_DEPTH_SCALE_M: tuple[tuple[str, float], ...] = (("SR300", 0.000125), ("SR305", 0.000125), ("D4", 0.001))
UNKNOWN_DEPTH_SCALE_M = 0.001
SR300_UNTRUSTED_PREFIX_PX = 2  # 32-bit embedded timestamp = two uint16 pixels
SR300_EMBEDDED_TICK_NS = 10  # the embedded timestamp counts 10 ns ticks (librealsense sr300.h)
DEPTH_UNITS_CONTROL_NAMES = ("depth units", "depth_units", "depth scale")


def str_to_fourcc(code: str) -> int:
    """'Z16 ' -> V4L2 fourcc integer (little endian). Short codes are space-padded."""
    code = code.ljust(4)
    if len(code) != 4:
        raise ValueError(f"pixel format {code!r} is not a four-character code")
    return int.from_bytes(code.encode("ascii"), "little")


def fourcc_to_str(value: int) -> str:
    """V4L2 fourcc integer -> 4-character string (big-endian flag bit stripped)."""
    return (value & 0x7FFFFFFF).to_bytes(4, "little").decode("ascii", errors="replace")


# --------------------------------------------------------------------------------------------------
# The lowest layer
# --------------------------------------------------------------------------------------------------
class OsLayer(Protocol):
    """The system calls the reader makes. Tests substitute a fake; nothing above this is mocked."""

    def open(self, path: str, flags: int) -> int: ...
    def close(self, fd: int) -> None: ...
    def ioctl(self, fd: int, request: int, arg: Any) -> None: ...  # mutates ``arg`` (a ctypes struct)
    def mmap(self, fd: int, length: int, offset: int) -> Any: ...  # buffer-protocol object with close()
    def select(self, rlist: list[int], timeout_s: float | None) -> list[int]: ...
    def stat_gid(self, path: str) -> int | None: ...
    def sleep(self, seconds: float) -> None: ...
    def monotonic_ns(self) -> int: ...


class RealOs:
    """The real system calls."""

    def open(self, path: str, flags: int) -> int:
        return os.open(path, flags)

    def close(self, fd: int) -> None:
        os.close(fd)

    def ioctl(self, fd: int, request: int, arg: Any) -> None:
        fcntl.ioctl(fd, request, arg, True)

    def mmap(self, fd: int, length: int, offset: int) -> Any:
        return mmap.mmap(fd, length, flags=mmap.MAP_SHARED, prot=mmap.PROT_READ | mmap.PROT_WRITE, offset=offset)

    def select(self, rlist: list[int], timeout_s: float | None) -> list[int]:
        r, _, x = select.select(rlist, [], rlist, timeout_s)
        return list(set(r) | set(x))

    def stat_gid(self, path: str) -> int | None:
        try:
            return os.stat(path).st_gid
        except OSError:
            return None

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()


# --------------------------------------------------------------------------------------------------
# Nodes, sysfs, resolution
# --------------------------------------------------------------------------------------------------
@dataclass(slots=True)
class V4L2Node:
    """One /dev/videoN node as seen in sysfs (no ioctl needed)."""

    path: str  # /dev/videoN
    name: str  # sysfs 'name' (the card name)
    usb_serial: str | None = None
    usb_product: str | None = None
    usb_vendor_id: str | None = None
    usb_product_id: str | None = None
    usb_path: str | None = None  # e.g. "2-1" (stable per port)
    interface: str | None = None  # e.g. "2-1:1.0"
    index: int = 0  # sysfs 'index' (0 = first node of the interface; uvcvideo's metadata node is 1)
    extra: dict[str, Any] = field(default_factory=dict)


def _read_text(path: pathlib.Path) -> str | None:
    try:
        return path.read_text().strip()
    except OSError:
        return None


def list_v4l2_nodes(sysfs_root: str = "/sys", dev_root: str = "/dev") -> list[V4L2Node]:
    """List V4L2 nodes from ``<sysfs_root>/class/video4linux`` with their USB parent's identity."""
    base = pathlib.Path(sysfs_root) / "class" / "video4linux"
    nodes: list[V4L2Node] = []
    if not base.is_dir():
        return nodes
    for entry in sorted(base.iterdir(), key=lambda p: (len(p.name), p.name)):
        if not entry.name.startswith("video"):
            continue
        node = V4L2Node(path=str(pathlib.Path(dev_root) / entry.name), name=_read_text(entry / "name") or "")
        idx = _read_text(entry / "index")
        node.index = int(idx) if idx and idx.isdigit() else 0
        real = entry.resolve()
        parent = real.parent
        # .../<usbdev>/<usbdev>:<cfg>.<intf>/video4linux/videoN : walk up to the dir with idVendor.
        for anc in [parent, *parent.parents]:
            if (anc / "idVendor").exists():
                node.usb_serial = _read_text(anc / "serial")
                node.usb_product = _read_text(anc / "product")
                node.usb_vendor_id = _read_text(anc / "idVendor")
                node.usb_product_id = _read_text(anc / "idProduct")
                node.usb_path = anc.name
                break
            if ":" in anc.name and node.interface is None:
                node.interface = anc.name
        nodes.append(node)
    return nodes


def resolve_device(spec: str, sysfs_root: str = "/sys", dev_root: str = "/dev") -> tuple[str, V4L2Node | None]:
    """Turn a device spec into a /dev path.

    ``spec`` is a path (``/dev/video0``), ``serial:<USB serial>``, ``name:<substring of the card or USB
    product name>`` or ``usb:<port path, e.g. 2-1>``. Among several nodes of one camera the capture node with
    the lowest sysfs index is chosen (uvcvideo's metadata node has index 1). Raises NoSuchDeviceError
    listing what exists.
    """
    kind, _, value = spec.partition(":")
    if kind not in ("serial", "name", "usb") or not value:
        nodes = {n.path: n for n in list_v4l2_nodes(sysfs_root, dev_root)}
        return spec, nodes.get(spec)
    nodes = list_v4l2_nodes(sysfs_root, dev_root)
    if kind == "serial":
        matches = [n for n in nodes if n.usb_serial == value]
    elif kind == "usb":
        matches = [n for n in nodes if n.usb_path == value]
    else:
        v = value.lower()
        matches = [n for n in nodes if v in n.name.lower() or (n.usb_product and v in n.usb_product.lower())]
    if not matches:
        seen = ", ".join(f"{n.path} ({n.name!r}, serial {n.usb_serial})" for n in nodes) or "none"
        raise NoSuchDeviceError(f"no V4L2 node matches {spec!r}; nodes present: {seen}")
    matches.sort(key=lambda n: (n.index, len(n.path), n.path))
    return matches[0].path, matches[0]


def _errno_of(exc: OSError) -> int:
    return exc.errno if exc.errno is not None else 0


def _group_hint(os_layer: OsLayer, path: str) -> str:
    gid = os_layer.stat_gid(path)
    if gid is None:
        return "the group owning the device node (usually 'video')"
    try:
        name = grp.getgrgid(gid).gr_name
    except KeyError:
        name = str(gid)
    return f"group '{name}'"


# --------------------------------------------------------------------------------------------------
# UVC metadata ('UVCH')
# --------------------------------------------------------------------------------------------------
_UVC_META_HEAD = struct.Struct("<QHBB")  # ns, sof, length, flags (bmHeaderInfo)
UVC_HEADER_PTS = 0x04
UVC_HEADER_SCR = 0x08


def parse_uvc_meta(data: bytes | memoryview) -> list[dict[str, int]]:
    """Parse a 'UVCH' metadata buffer: a run of ``struct uvc_meta_buf`` blocks (kernel uvcvideo).

    Each block: u64 host ns (CLOCK_MONOTONIC), u16 host USB SOF, u8 header length, u8 bmHeaderInfo, then
    the rest of the UVC payload header: PTS (u32) if bit 2, SCR (u32 STC + u16 SOF) if bit 3, then vendor
    bytes. Blocks are ``10 + length`` bytes long. A truncated block ends parsing (and is reported with
    ``truncated=1`` on the last entry).
    """
    out: list[dict[str, int]] = []
    off = 0
    n = len(data)
    while off + _UVC_META_HEAD.size <= n:
        ns, sof, length, flags = _UVC_META_HEAD.unpack_from(data, off)
        body = off + _UVC_META_HEAD.size
        end = off + 10 + length
        if length < 2 or end > n:
            if out:
                out[-1]["truncated"] = 1
            break
        entry: dict[str, int] = {"host_ns": ns, "host_sof": sof, "header_flags": flags}
        p = body
        if flags & UVC_HEADER_PTS and p + 4 <= end:
            entry["pts"] = int.from_bytes(data[p : p + 4], "little")
            p += 4
        if flags & UVC_HEADER_SCR and p + 6 <= end:
            entry["scr_stc"] = int.from_bytes(data[p : p + 4], "little")
            entry["scr_sof"] = int.from_bytes(data[p + 4 : p + 6], "little") & 0x7FF
            p += 6
        out.append(entry)
        off = end
    return out


# --------------------------------------------------------------------------------------------------
# The reader
# --------------------------------------------------------------------------------------------------
@dataclass(slots=True)
class _Stream:
    """One open node streaming mmap buffers."""

    path: str
    fd: int
    buf_type: int
    maps: list[Any] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    streaming: bool = False


class Unwrap32:
    """Unwraps a 32-bit rolling counter into a monotonic int (a step back of more than 2**31 is a wrap)."""

    def __init__(self) -> None:
        self._hi = 0
        self._last: int | None = None

    def __call__(self, value: int) -> int:
        if self._last is not None and value < self._last and self._last - value > (1 << 31):
            self._hi += 1 << 32
        self._last = value
        return self._hi + value


class _Unplugged(Exception):
    """Internal: a call returned ENODEV."""


class V4L2DepthReader(DepthReader):
    """Read depth frames from a V4L2 node (see the module docstring for the details of each field)."""

    def __init__(
        self,
        device: str,
        *,
        pixel_format: str = "Z16 ",
        width: int = 640,
        height: int = 480,
        fps: float = 60.0,
        buffer_count: int = 4,
        depth_scale_m: float | None = None,
        untrusted_prefix_px: int | None = None,
        metadata_device: str | None = None,
        device_clock_hz: float | None = None,
        embedded_timestamp: bool = False,
        reconnect: bool = True,
        reconnect_backoff_s: tuple[float, float] = (0.1, 2.0),
        os_layer: OsLayer | None = None,
        sysfs_root: str = "/sys",
        dev_root: str = "/dev",
    ) -> None:
        """Configure (nothing is opened until ``open()``/``start()``).

        device: path, ``serial:<s>``, ``name:<substring>`` or ``usb:<port>`` (see :func:`resolve_device`).
        pixel_format: 'Z16 ' (depth) or 'INZI' (IR + depth; IR goes to ``DepthFrame.ir``).
        depth_scale_m: overrides the device control / model default.
        untrusted_prefix_px: leading pixels not to trust as depth (default: 2 for SR300, else 0).
        metadata_device: 'auto' (the sibling node with index 1 of the same interface), a path, or None.
        device_clock_hz: UVC device clock frequency; with it and metadata PTS, ``device_time_ns`` is the
            unwrapped PTS in ns on the HARDWARE domain; otherwise the buffer timestamp (V4L2_MONOTONIC).
        embedded_timestamp: SR300: use the timestamp embedded in the first 32 bits of the frame (10 ns
            units, unwrapped) as ``device_time_ns`` on the HARDWARE domain. Needs untrusted_prefix_px >= 2.
        """
        super().__init__()
        if buffer_count < 2:
            raise ValueError(f"buffer_count must be >= 2 to stream without drops, got {buffer_count}")
        if fps <= 0 or width <= 0 or height <= 0:
            raise ValueError(f"width/height/fps must be positive, got {width}x{height}@{fps}")
        pf = pixel_format.ljust(4)
        if pf not in SUPPORTED_FORMATS:
            raise UnsupportedFormatError(
                f"pixel format {pixel_format!r} is not decoded by the V4L2 depth reader; "
                f"supported: {', '.join(repr(k) for k in SUPPORTED_FORMATS)}"
            )
        self.device_spec = device
        self.pixel_format = pf
        self.width = width
        self.height = height
        self.fps = float(fps)
        self.buffer_count = buffer_count
        self._cfg_depth_scale_m = depth_scale_m
        self._cfg_untrusted = untrusted_prefix_px
        self.metadata_device = metadata_device
        self.device_clock_hz = device_clock_hz
        self.embedded_timestamp = embedded_timestamp
        if embedded_timestamp and untrusted_prefix_px is not None and untrusted_prefix_px < 2:
            raise ValueError("embedded_timestamp needs untrusted_prefix_px >= 2 (the timestamp is those pixels)")
        self.reconnect = reconnect
        self.reconnect_backoff_s = reconnect_backoff_s
        self.os: OsLayer = os_layer if os_layer is not None else RealOs()
        self.sysfs_root = sysfs_root
        self.dev_root = dev_root

        self.path: str | None = None
        self.node: V4L2Node | None = None
        self.card = ""
        self.driver = ""
        self.bus_info = ""
        self.depth_scale_m = depth_scale_m if depth_scale_m is not None else UNKNOWN_DEPTH_SCALE_M
        self.depth_scale_source = "configured" if depth_scale_m is not None else "default"
        self.untrusted_prefix_px = untrusted_prefix_px or 0
        self.bytes_per_line = 0
        self.size_image = 0

        self._video: _Stream | None = None
        self._meta: _Stream | None = None
        self._meta_by_seq: dict[int, list[dict[str, int]]] = {}
        self._seq = SequenceTracker(32)
        self._stall = StallDetector()
        self._seq_offset = 0
        self._last_out_seq: int | None = None
        self._last_device_ns: int | None = None
        self._pts_unwrap = Unwrap32()
        self._embedded_unwrap = Unwrap32()
        self._disconnected = False
        self._disconnect_host_ns = 0
        self._pending_reconnect = False
        self._rebase_pending = False
        self._backoff_s = reconnect_backoff_s[0]
        self._next_attempt_ns = 0
        self._planes = len(SUPPORTED_FORMATS[pf])
        self._frame_len = 0  # bytes of one frame (sizeimage)
        self._dq = raw.v4l2_buffer()  # reused DQBUF struct (no per-frame allocation)

    # -- description -----------------------------------------------------------------------------
    @property
    def description(self) -> str:
        where = self.path or self.device_spec
        card = f" ({self.card})" if self.card else ""
        return f"V4L2 {where}{card} {self.pixel_format.strip()} {self.width}x{self.height}@{self.fps:g}"

    # -- syscalls with error translation ------------------------------------------------------------
    def _ioctl(self, fd: int, request: int, arg: Any, what: str) -> None:
        try:
            self.os.ioctl(fd, request, arg)
        except OSError as exc:
            code = _errno_of(exc)
            if code == errno.ENODEV:
                raise _Unplugged(what) from exc
            if code == errno.EBUSY:
                raise DeviceBusyError(
                    f"{self.path} is busy ({what}): another process is streaming from it; "
                    f"find it with `fuser -v {self.path}` and stop it"
                ) from exc
            if code == errno.ENOTTY and request == IOC.QUERYCAP:
                raise NoSuchDeviceError(f"{self.path} is not a V4L2 device (VIDIOC_QUERYCAP: ENOTTY)") from exc
            raise OSError(code, f"{what} on {self.path}: {os.strerror(code) if code else exc}") from exc

    def _open_node(self, path: str) -> int:
        try:
            return self.os.open(path, os.O_RDWR | os.O_NONBLOCK | os.O_CLOEXEC)
        except OSError as exc:
            code = _errno_of(exc)
            if code in (errno.ENOENT, errno.ENXIO, errno.ENODEV):
                present = ", ".join(n.path for n in list_v4l2_nodes(self.sysfs_root, self.dev_root)) or "none"
                raise NoSuchDeviceError(
                    f"no such V4L2 device {path!r} (V4L2 nodes present: {present}); is the camera plugged in "
                    f"and the uvcvideo module loaded (`lsmod | grep uvcvideo`)?"
                ) from exc
            if code in (errno.EACCES, errno.EPERM):
                raise DevicePermissionError(
                    f"permission denied opening {path}: add the user to {_group_hint(self.os, path)} "
                    f"(`sudo usermod -aG video $USER`, then log in again) or install the udev rule"
                ) from exc
            if code == errno.EBUSY:
                raise DeviceBusyError(f"{path} is busy: another process holds it; see `fuser -v {path}`") from exc
            raise

    # -- negotiation ------------------------------------------------------------------------------
    def _enumerate(self, fd: int, request: int, arg: Any, what: str, **fields: Any) -> Iterator[Any]:
        """Yield ``arg`` after each successful ``request`` with ``arg.index`` = 0, 1, ... (at most 64).

        V4L2's enumeration idiom (ENUM_FMT, ENUM_FRAMESIZES, ENUM_FRAMEINTERVALS): EINVAL means "no more
        entries" and ends the iteration; any other error raises as from ``_ioctl``. ``fields`` are set on
        ``arg`` again before every call (the driver writes the whole struct back).
        """
        for i in range(64):
            arg.index = i
            for name, value in fields.items():
                setattr(arg, name, value)
            try:
                self._ioctl(fd, request, arg, what)
            except OSError as exc:
                if _errno_of(exc) == errno.EINVAL:
                    return
                raise
            yield arg

    def _enum_formats(self, fd: int, buf_type: int) -> list[str]:
        descs = self._enumerate(fd, IOC.ENUM_FMT, raw.v4l2_fmtdesc(), "VIDIOC_ENUM_FMT", type=buf_type)
        return [fourcc_to_str(desc.pixelformat) for desc in descs]

    def _enum_sizes(self, fd: int, fourcc: str) -> list[tuple[int, int]]:
        sizes: list[tuple[int, int]] = []
        for fs in self._enumerate(fd, IOC.ENUM_FRAMESIZES, raw.v4l2_frmsizeenum(), "VIDIOC_ENUM_FRAMESIZES",
                                  pixel_format=str_to_fourcc(fourcc)):  # fmt: skip
            if fs.type == raw.Frmsizetypes.DISCRETE:
                sizes.append((fs.m1.discrete.width, fs.m1.discrete.height))
            else:  # stepwise/continuous: report the maximum; negotiation checks S_FMT's answer anyway
                sizes.append((fs.m1.stepwise.max_width, fs.m1.stepwise.max_height))
                break
        return sizes

    def _enum_fps(self, fd: int, fourcc: str, width: int, height: int) -> list[float]:
        rates: list[float] = []
        for fi in self._enumerate(fd, IOC.ENUM_FRAMEINTERVALS, raw.v4l2_frmivalenum(), "VIDIOC_ENUM_FRAMEINTERVALS",
                                  pixel_format=str_to_fourcc(fourcc), width=width, height=height):  # fmt: skip
            if fi.type == raw.Frmivaltypes.DISCRETE and fi.m1.discrete.numerator:
                rates.append(fi.m1.discrete.denominator / fi.m1.discrete.numerator)
            else:
                break
        return rates

    def describe_formats(self, fd: int) -> dict[str, dict[str, list[float]]]:
        """{fourcc: {"WxH": [fps, ...]}} for a node open on ``fd`` (also used by discovery)."""
        out: dict[str, dict[str, list[float]]] = {}
        for f in self._enum_formats(fd, BUF_CAPTURE):
            out[f] = {f"{w}x{h}": self._enum_fps(fd, f, w, h) for (w, h) in self._enum_sizes(fd, f)}
        return out

    def _unsupported(self, fd: int, what: str) -> UnsupportedFormatError:
        offers = self.describe_formats(fd)
        def rates_text(rates: list[float]) -> str:
            return "/".join(f"{r:g}" for r in rates) or "?"

        listing = "; ".join(
            f"{f.strip()!r}: " + ", ".join(f"{s}@{rates_text(rates)}" for s, rates in sizes.items())
            for f, sizes in offers.items()
        )
        return UnsupportedFormatError(f"{self.path}: {what} is not offered; the device offers {listing or 'nothing'}")

    def _read_depth_units(self, fd: int) -> float | None:
        """Depth units from a V4L2 control named like 'Depth Units' (value in micrometres), if any."""
        qc = raw.v4l2_queryctrl()
        qc.id = CTRL_FLAG_NEXT
        for _ in range(256):
            try:
                self._ioctl(fd, IOC.QUERYCTRL, qc, "VIDIOC_QUERYCTRL")
            except OSError as exc:
                if _errno_of(exc) in (errno.EINVAL, errno.ENOTTY):
                    return None
                raise
            name = qc.name.decode(errors="replace").strip().lower()
            if name in DEPTH_UNITS_CONTROL_NAMES:
                ctrl = raw.v4l2_control()
                ctrl.id = qc.id
                self._ioctl(fd, IOC.G_CTRL, ctrl, "VIDIOC_G_CTRL")
                if ctrl.value <= 0:
                    log.warning("%s: depth units control reads %d; ignored", self.path, ctrl.value)
                    return None
                return ctrl.value * 1e-6
            qc.id = qc.id | CTRL_FLAG_NEXT
        return None

    def _setup_video(self, fd: int) -> None:
        caps = raw.v4l2_capability()
        self._ioctl(fd, IOC.QUERYCAP, caps, "VIDIOC_QUERYCAP")
        self.card = caps.card.decode(errors="replace")
        self.driver = caps.driver.decode(errors="replace")
        self.bus_info = caps.bus_info.decode(errors="replace")
        dcaps = caps.device_caps if caps.capabilities & CAP_DEVICE_CAPS else caps.capabilities
        if not dcaps & CAP_VIDEO_CAPTURE:
            kind = "a metadata node" if dcaps & CAP_META_CAPTURE else "not a video capture node"
            raise UnsupportedFormatError(f"{self.path} ({self.card}) is {kind}; use its video capture sibling")
        if not dcaps & CAP_STREAMING:
            raise UnsupportedFormatError(f"{self.path} ({self.card}) does not support mmap streaming")
        formats = self._enum_formats(fd, BUF_CAPTURE)
        if self.pixel_format not in formats:
            raise self._unsupported(fd, f"pixel format {self.pixel_format!r}")
        sizes = self._enum_sizes(fd, self.pixel_format)
        if sizes and (self.width, self.height) not in sizes:
            raise self._unsupported(fd, f"size {self.width}x{self.height} in {self.pixel_format!r}")
        rates = self._enum_fps(fd, self.pixel_format, self.width, self.height)
        if rates and not any(abs(r - self.fps) < 1e-3 for r in rates):
            raise self._unsupported(fd, f"{self.fps:g} fps at {self.width}x{self.height} {self.pixel_format!r}")

        fmt = raw.v4l2_format()
        fmt.type = BUF_CAPTURE
        fmt.fmt.pix.width = self.width
        fmt.fmt.pix.height = self.height
        fmt.fmt.pix.pixelformat = str_to_fourcc(self.pixel_format)
        fmt.fmt.pix.field = raw.Field.NONE
        self._ioctl(fd, IOC.S_FMT, fmt, "VIDIOC_S_FMT")
        got = (fmt.fmt.pix.width, fmt.fmt.pix.height, fourcc_to_str(fmt.fmt.pix.pixelformat))
        if got != (self.width, self.height, self.pixel_format):
            raise self._unsupported(fd, f"{self.width}x{self.height} {self.pixel_format!r} (driver chose {got})")
        self.bytes_per_line = fmt.fmt.pix.bytesperline or self.width * 2
        self.size_image = fmt.fmt.pix.sizeimage or self.bytes_per_line * self.height * self._planes
        self._frame_len = self.bytes_per_line * self.height * self._planes
        if self.size_image < self._frame_len:
            raise UnsupportedFormatError(
                f"{self.path}: driver reports sizeimage {self.size_image} B < {self._frame_len} B needed for "
                f"{self._planes} plane(s) of {self.width}x{self.height} uint16"
            )

        parm = raw.v4l2_streamparm()
        parm.type = BUF_CAPTURE
        parm.parm.capture.timeperframe.numerator = 1000
        parm.parm.capture.timeperframe.denominator = int(round(self.fps * 1000))
        self._ioctl(fd, IOC.S_PARM, parm, "VIDIOC_S_PARM")
        tpf = parm.parm.capture.timeperframe
        if tpf.numerator and abs(tpf.denominator / tpf.numerator - self.fps) > 1e-3:
            raise self._unsupported(fd, f"{self.fps:g} fps (driver chose {tpf.denominator / tpf.numerator:g})")

        # depth units: device control > configuration > model default
        dev_scale = self._read_depth_units(fd)
        model_scale = next((s for key, s in MODEL_DEPTH_SCALE_M if key.lower() in self.card.lower()), None)
        if self._cfg_depth_scale_m is not None:
            self.depth_scale_m, self.depth_scale_source = self._cfg_depth_scale_m, "configured"
            if dev_scale is not None and abs(dev_scale - self._cfg_depth_scale_m) > 1e-9:
                log.warning("%s: configured depth scale %g m overrides device's %g m", self.path,
                            self._cfg_depth_scale_m, dev_scale)
        elif dev_scale is not None:
            self.depth_scale_m, self.depth_scale_source = dev_scale, "device"
        elif model_scale is not None:
            self.depth_scale_m, self.depth_scale_source = model_scale, "model default"
        else:
            self.depth_scale_m, self.depth_scale_source = UNKNOWN_DEPTH_SCALE_M, "default"
        is_sr300 = "sr30" in self.card.lower()
        self.untrusted_prefix_px = (
            self._cfg_untrusted if self._cfg_untrusted is not None else (SR300_UNTRUSTED_PREFIX_PX if is_sr300 else 0)
        )

    def _map_buffers(self, stream: _Stream, count: int) -> None:
        req = raw.v4l2_requestbuffers()
        req.count = count
        req.type = stream.buf_type
        req.memory = MEM_MMAP
        self._ioctl(stream.fd, IOC.REQBUFS, req, "VIDIOC_REQBUFS")
        if req.count < 2:
            raise DepthError(f"{stream.path}: driver granted {req.count} buffer(s); need at least 2")
        for i in range(req.count):
            qb = raw.v4l2_buffer()
            qb.index = i
            qb.type = stream.buf_type
            qb.memory = MEM_MMAP
            self._ioctl(stream.fd, IOC.QUERYBUF, qb, "VIDIOC_QUERYBUF")
            stream.maps.append(self.os.mmap(stream.fd, qb.length, qb.m.offset))
            stream.lengths.append(qb.length)

    def _setup_meta(self, fd: int, path: str) -> _Stream:
        caps = raw.v4l2_capability()
        self._ioctl(fd, IOC.QUERYCAP, caps, "VIDIOC_QUERYCAP")
        dcaps = caps.device_caps if caps.capabilities & CAP_DEVICE_CAPS else caps.capabilities
        if not dcaps & CAP_META_CAPTURE:
            raise UnsupportedFormatError(f"{path} is not a metadata capture node (metadata_device)")
        formats = self._enum_formats(fd, BUF_META)
        if META_FORMAT_UVC not in formats:
            raise UnsupportedFormatError(f"{path} offers metadata formats {formats}, not {META_FORMAT_UVC!r}")
        fmt = raw.v4l2_format()
        fmt.type = BUF_META
        fmt.fmt.meta.dataformat = str_to_fourcc(META_FORMAT_UVC)
        self._ioctl(fd, IOC.S_FMT, fmt, "VIDIOC_S_FMT(meta)")
        stream = _Stream(path=path, fd=fd, buf_type=BUF_META)
        self._map_buffers(stream, max(self.buffer_count, 4))
        return stream

    def _meta_path(self) -> str | None:
        if self.metadata_device is None:
            return None
        if self.metadata_device != "auto":
            return self.metadata_device
        node = self.node
        if node is None or node.interface is None:
            raise NoSuchDeviceError(f"metadata_device='auto' needs sysfs information for {self.path}; give a path")
        for n in list_v4l2_nodes(self.sysfs_root, self.dev_root):
            if n.interface == node.interface and n.usb_path == node.usb_path and n.path != node.path:
                return n.path
        raise NoSuchDeviceError(f"no UVC metadata node next to {self.path} (interface {node.interface})")

    # -- life cycle -------------------------------------------------------------------------------
    def open(self) -> None:
        """Resolve, open and configure the node (and the metadata node), map the buffers."""
        if self._opened:
            return
        self.path, self.node = resolve_device(self.device_spec, self.sysfs_root, self.dev_root)
        fd = self._open_node(self.path)
        video = _Stream(path=self.path, fd=fd, buf_type=BUF_CAPTURE)
        self._video = video
        try:
            self._setup_video(fd)
            self._map_buffers(video, self.buffer_count)
            meta_path = self._meta_path()
            if meta_path is not None:
                mfd = self._open_node(meta_path)
                try:
                    self._meta = self._setup_meta(mfd, meta_path)
                except BaseException:
                    self.os.close(mfd)
                    raise
        except _Unplugged as exc:
            self._release()
            raise NoSuchDeviceError(f"{self.path} went away while being configured ({exc})") from None
        except OSError as exc:
            self._release()
            raise DepthError(f"{self.description}: cannot configure the device: {exc}") from exc
        except BaseException:
            self._release()
            raise
        self._opened = True

    def start(self) -> None:
        """Queue all buffers and switch streaming on (opens first if needed)."""
        if self._started:
            return
        if not self._disconnected:
            self._stop_event.clear()
            if self._last_out_seq is not None:
                self._rebase_pending = True  # the driver restarts at 0 after STREAMON; we continue
        self.open()
        try:
            self._stream_on()
        except _Unplugged as exc:
            self._release()
            self._opened = False
            raise NoSuchDeviceError(f"{self.path} went away while starting ({exc})") from None
        except OSError as exc:
            self._release()
            self._opened = False
            raise DepthError(f"{self.description}: cannot start streaming: {exc}") from exc
        self._started = True

    def _stream_on(self) -> None:
        for stream in (self._video, self._meta):
            if stream is None:
                continue
            for i in range(len(stream.maps)):
                self._qbuf(stream, i)
            self._ioctl(stream.fd, IOC.STREAMON, ctypes.c_int(stream.buf_type), "VIDIOC_STREAMON")
            stream.streaming = True

    def _qbuf(self, stream: _Stream, index: int) -> None:
        qb = raw.v4l2_buffer()
        qb.index = index
        qb.type = stream.buf_type
        qb.memory = MEM_MMAP
        self._ioctl(stream.fd, IOC.QBUF, qb, "VIDIOC_QBUF")

    def stop(self) -> None:
        """Switch streaming off (buffers stay mapped until close())."""
        self.request_stop()
        if not self._started:
            return
        for stream in (self._video, self._meta):
            if stream is not None and stream.streaming:
                try:
                    self.os.ioctl(stream.fd, IOC.STREAMOFF, ctypes.c_int(stream.buf_type))
                except OSError as exc:
                    log.debug("%s: STREAMOFF failed: %s", stream.path, exc)
                stream.streaming = False
        self._started = False

    def close(self) -> None:
        """Stop and release everything (also abandons a pending reconnect)."""
        self.stop()
        self._release()
        self._opened = False
        self._disconnected = False
        self._pending_reconnect = False

    def _release(self) -> None:
        for stream in (self._meta, self._video):
            if stream is None:
                continue
            for m in stream.maps:
                closer = getattr(m, "close", None) or getattr(m, "release", None)
                try:
                    if closer is not None:
                        closer()
                except (OSError, ValueError, BufferError):
                    pass
            stream.maps.clear()
            try:
                self.os.close(stream.fd)
            except OSError:
                pass
        self._video = None
        self._meta = None
        self._meta_by_seq.clear()

    # -- reading ----------------------------------------------------------------------------------
    def read(self, timeout_s: float | None = 1.0) -> DepthFrame | None:
        """Next frame, None on timeout; reconnects transparently after an unplug (see module doc)."""
        if not self._started and not self._disconnected:
            raise ReaderStateError(f"{self.description}: read() before start()")
        deadline = None if timeout_s is None else self.os.monotonic_ns() + int(timeout_s * 1e9)
        while True:
            if self._disconnected:
                if not self._try_reconnect(deadline):
                    self.stats.timeouts += 1
                    return None
            video = self._video
            assert video is not None
            now = self.os.monotonic_ns()
            remaining = None if deadline is None else max(0.0, (deadline - now) / 1e9)
            try:
                ready = self.os.select([video.fd], remaining)
                if not ready:
                    if deadline is not None and self.os.monotonic_ns() >= deadline:
                        self.stats.timeouts += 1
                        return None
                    continue
                frame = self._dequeue(video)
            except _Unplugged:
                self._on_unplug()
                continue
            if frame is not None:
                return frame
            if deadline is not None and self.os.monotonic_ns() >= deadline:
                self.stats.timeouts += 1
                return None

    def _dequeue(self, video: _Stream) -> DepthFrame | None:
        dq = self._dq
        dq.flags = 0
        dq.type = BUF_CAPTURE
        dq.memory = MEM_MMAP
        try:
            self._ioctl(video.fd, IOC.DQBUF, dq, "VIDIOC_DQBUF")
        except OSError as exc:
            if _errno_of(exc) == errno.EAGAIN:
                self.stats.eagain += 1
                return None
            if _errno_of(exc) in (errno.EPIPE, errno.EIO):
                # The vb2 queue is in error state: uvcvideo cancels the queue (EIO) just before it
                # unregisters the node on disconnect (then ENODEV). Either way only a re-open recovers.
                raise _Unplugged(f"VIDIOC_DQBUF: {errno.errorcode[_errno_of(exc)]}") from exc
            raise
        host_ns = self.os.monotonic_ns()
        index = dq.index
        bytesused = dq.bytesused
        flags_v4l2 = dq.flags
        seq_driver = dq.sequence
        ts_ns = dq.timestamp.secs * 1_000_000_000 + dq.timestamp.usecs * 1000
        # The one copy: mmap buffer -> numpy (strided when lines are padded), then the buffer goes back.
        data = self._copy_planes(video.maps[index])
        self._qbuf(video, index)

        flags = FrameFlags.NONE
        if flags_v4l2 & FLAG_ERROR or bytesused < self._frame_len:
            flags |= FrameFlags.CORRUPT
            self.stats.corrupt += 1
        ts_kind = flags_v4l2 & FLAG_TS_MASK
        device_ns: int | None = ts_ns
        if ts_kind != FLAG_TS_MONOTONIC or ts_ns == 0:
            flags |= FrameFlags.TIMESTAMP_UNTRUSTED
            if ts_ns == 0:
                device_ns = None
        if self._rebase_pending:  # restarted by the user (stop/start): continue the count, no drop
            self._rebase_pending = False
            self._seq.reset()
            self._stall.reset()  # the user's pause is not the camera's stall
            assert self._last_out_seq is not None
            self._seq_offset = self._last_out_seq + 1 - seq_driver
        dropped = self._seq.update(seq_driver)
        md: dict[str, int | float | str] = {
            "driver_sequence": seq_driver,
            "bytesused": bytesused,
            "v4l2_flags": flags_v4l2,
            "timestamp_source": "soe" if (flags_v4l2 & FLAG_TSRC_MASK) == FLAG_TSRC_SOE else "eof",
            "buffer_ns": ts_ns,
        }
        if self._pending_reconnect:
            self._pending_reconnect = False
            flags |= FrameFlags.AFTER_RECONNECT
            gap_ns = (ts_ns - self._last_device_ns) if (self._last_device_ns and ts_ns) else (
                host_ns - self._disconnect_host_ns)
            est = max(0, int(round(gap_ns * self.fps / 1e9)) - 1)
            dropped += est
            md["reconnect_gap_ns"] = int(gap_ns)
            self._seq_offset = (self._last_out_seq + 1 + est - seq_driver) if self._last_out_seq is not None else 0
        if dropped:
            flags |= FrameFlags.DROPPED_BEFORE
            self.stats.drops += dropped
        sequence = seq_driver + self._seq_offset
        domain = TimestampDomain.V4L2_MONOTONIC
        if self._meta is not None:
            entries = self._drain_meta(seq_driver)
            if entries:
                first = entries[0]
                md["uvc_host_ns"] = first["host_ns"]
                md["uvc_host_sof"] = first["host_sof"]
                md["uvc_meta_blocks"] = len(entries)
                with_pts = next((e for e in entries if "pts" in e), None)
                with_scr = next((e for e in reversed(entries) if "scr_stc" in e), None)
                if with_pts is not None:
                    md["uvc_pts"] = with_pts["pts"]
                    if self.device_clock_hz:
                        device_ns = int(self._pts_unwrap(with_pts["pts"]) * 1e9 / self.device_clock_hz)
                        domain = TimestampDomain.HARDWARE
                if with_scr is not None:
                    md["uvc_scr_stc"] = with_scr["scr_stc"]
                    md["uvc_scr_sof"] = with_scr["scr_sof"]
            else:
                self.stats.metadata_missing += 1
                md["uvc_meta_missing"] = 1
        if self._planes == 2:
            ir, depth = data[0], data[1]
        else:
            ir, depth = None, data[0]
        prefix = self.untrusted_prefix_px
        if prefix:
            first_plane = data[0].reshape(-1)
            if first_plane.size >= 2:
                embedded = int(first_plane[0]) | (int(first_plane[1]) << 16)
                md["embedded_u32"] = embedded
                if self.embedded_timestamp and prefix >= 2:
                    device_ns = self._embedded_unwrap(embedded) * SR300_EMBEDDED_TICK_NS
                    domain = TimestampDomain.HARDWARE
        self.stats.frames += 1
        self._last_out_seq = sequence
        if ts_ns:
            self._last_device_ns = ts_ns
        frame = DepthFrame(
            depth=depth,
            depth_scale_m=self.depth_scale_m,
            width=self.width,
            height=self.height,
            pixel_format=self.pixel_format,
            device_time_ns=device_ns,
            domain=domain,
            sequence=sequence,
            host_ns=host_ns,
            flags=flags,
            dropped_before=dropped,
            ir=ir,
            metadata=md,
            untrusted_prefix_px=prefix,
        )
        if self._stall.check(frame, self.fps):
            self.stats.stalls += 1
        return frame

    def _copy_planes(self, buf: Any) -> np.ndarray:
        """(planes, height, width) uint16 copied from the mapped buffer in one pass."""
        h, w, planes, bpl = self.height, self.width, self._planes, self.bytes_per_line
        if bpl == w * 2:
            return np.frombuffer(buf, dtype=np.uint16, count=planes * h * w).reshape(planes, h, w).copy()
        rows = np.frombuffer(buf, dtype=np.uint8, count=planes * h * bpl).reshape(planes, h, bpl)
        return np.ascontiguousarray(rows[:, :, : w * 2]).view(np.uint16)

    def _drain_meta(self, video_seq: int) -> list[dict[str, int]]:
        """Dequeue every ready metadata buffer; return the entries for ``video_seq`` (uvcvideo gives a
        metadata buffer the sequence number of the video frame it describes)."""
        meta = self._meta
        assert meta is not None
        mq = raw.v4l2_buffer()
        while True:
            mq.type = BUF_META
            mq.memory = MEM_MMAP
            try:
                self._ioctl(meta.fd, IOC.DQBUF, mq, "VIDIOC_DQBUF(meta)")
            except OSError as exc:
                if _errno_of(exc) == errno.EAGAIN:
                    break
                raise
            view = memoryview(meta.maps[mq.index])[: mq.bytesused]
            try:
                entries = parse_uvc_meta(bytes(view))
            finally:
                view.release()
            self._meta_by_seq[mq.sequence] = entries
            self._qbuf(meta, mq.index)
        found = self._meta_by_seq.pop(video_seq, [])
        for s in [s for s in self._meta_by_seq if (video_seq - s) % (1 << 32) < (1 << 31)]:
            del self._meta_by_seq[s]  # older than the current frame: its video frame was lost
        return found

    # -- unplug / replug --------------------------------------------------------------------------
    def _on_unplug(self) -> None:
        self.stats.unplugs += 1
        log.warning("%s: device unplugged (ENODEV)", self.path)
        self._release()
        self._opened = False
        self._started = False
        self._seq.reset()
        self._pts_unwrap = Unwrap32()  # the device clock restarts with the device
        self._embedded_unwrap = Unwrap32()
        if not self.reconnect:
            raise DeviceUnpluggedError(
                f"{self.description}: device unplugged mid-stream after {self.stats.frames} frames "
                f"(reconnect disabled)"
            )
        self._disconnected = True
        self._disconnect_host_ns = self.os.monotonic_ns()
        self._backoff_s = self.reconnect_backoff_s[0]
        self._next_attempt_ns = 0

    def _try_reconnect(self, deadline: int | None) -> bool:
        """Re-open with exponential backoff until ``deadline``; True when streaming again."""
        while True:
            now = self.os.monotonic_ns()
            if now >= self._next_attempt_ns:
                try:
                    self.open()
                    self.start()
                except (DepthError, _Unplugged, OSError) as exc:
                    # Any failure while the camera re-enumerates is retried: the node can exist before
                    # udev has applied its permissions, or refuse S_FMT while the firmware boots, and
                    # open() itself can fail with EIO/EPROTO (a plain OSError) while the USB device
                    # settles; an uncaught one would end the reader thread instead of retrying.
                    self._release()
                    self._opened = self._started = False
                    log.info("%s: reconnect failed: %s", self.device_spec, exc)
                    self._next_attempt_ns = now + int(self._backoff_s * 1e9)
                    self._backoff_s = min(self._backoff_s * 2, self.reconnect_backoff_s[1])
                else:
                    self._disconnected = False
                    self._pending_reconnect = True
                    self.stats.reconnects += 1
                    log.warning("%s: reconnected as %s", self.device_spec, self.path)
                    return True
            wait_ns = self._next_attempt_ns - self.os.monotonic_ns()
            if deadline is not None:
                wait_ns = min(wait_ns, deadline - self.os.monotonic_ns())
                if wait_ns <= 0 and self.os.monotonic_ns() >= deadline:
                    return False
            if self._stop_event.is_set():
                return False
            if wait_ns > 0:
                self.os.sleep(wait_ns / 1e9)


def probe_node(path: str, os_layer: OsLayer | None = None) -> dict[str, Any]:
    """QUERYCAP + formats of one node, for discovery. Never raises for an ordinary failure: the error is
    returned in ``"error"``."""
    os_l = os_layer if os_layer is not None else RealOs()
    r = V4L2DepthReader(path, os_layer=os_l)
    r.path = path
    info: dict[str, Any] = {"path": path}
    try:
        fd = r._open_node(path)
    except DepthError as exc:
        info["error"] = str(exc)
        return info
    except OSError as exc:  # e.g. EIO from a node whose device is half gone: report it, do not raise
        info["error"] = f"cannot open {path}: {exc}"
        return info
    try:
        caps = raw.v4l2_capability()
        r._ioctl(fd, IOC.QUERYCAP, caps, "VIDIOC_QUERYCAP")
        dcaps = caps.device_caps if caps.capabilities & CAP_DEVICE_CAPS else caps.capabilities
        info.update(
            driver=caps.driver.decode(errors="replace"),
            card=caps.card.decode(errors="replace"),
            bus_info=caps.bus_info.decode(errors="replace"),
            capture=bool(dcaps & CAP_VIDEO_CAPTURE),
            metadata_node=bool(dcaps & CAP_META_CAPTURE),
        )
        if dcaps & CAP_VIDEO_CAPTURE:
            info["formats"] = r.describe_formats(fd)
        if dcaps & CAP_META_CAPTURE:
            info["meta_formats"] = r._enum_formats(fd, BUF_META)
    except (OSError, DepthError, _Unplugged) as exc:
        info["error"] = f"{path}: {exc}"
    finally:
        os_l.close(fd)
    return info


def split_inzi(buffer: bytes | memoryview, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Split one INZI buffer into (ir, depth) uint16 planes (IR: Y10 in 16 bits, first; depth: Z16)."""
    n = width * height
    arr = np.frombuffer(buffer, dtype=np.uint16, count=2 * n)
    return arr[:n].reshape(height, width), arr[n:].reshape(height, width)


def supported_pixel_formats() -> Sequence[str]:
    """Pixel formats the V4L2 reader decodes."""
    return tuple(SUPPORTED_FORMATS)
