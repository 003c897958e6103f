"""trakSTAR over USB: pyusb bulk transfers on configuration 1, interface 0, OUT 0x02, IN 0x86.

The trakSTAR (and its medSAFE and driveBAY2 siblings) speaks the Flock of Birds byte protocol over two
bulk endpoints (DESIGN.md 3). This module finds units, selects one by serial number or by bus/port path,
claims it, flushes what the device had queued, and maps every pyusb/libusb failure onto the typed
transport errors: ENODEV (unplugged) -> ``TransportDisconnected``, a libusb timeout -> ``TransportTimeout``.

pyusb is used as is; the only hand-written part is the error mapping and the selection logic, which no
library provides for this device. Tests run this exact code against ``emulator.usb_backend``, a pyusb
backend object, by passing ``backend=``.
"""

from __future__ import annotations

import array
import errno
import logging
import time
from dataclasses import dataclass
from typing import Any

import usb.core
import usb.util

from drivers.trakstar.transport import (
    ClockNs,
    Transport,
    TransportDisconnected,
    TransportError,
    TransportIOError,
    TransportNotFound,
    TransportTimeout,
)

_log = logging.getLogger(__name__)

TRAKSTAR_USB_IDS: tuple[tuple[int, int, str], ...] = (
    (0x04B4, 0x1005, "trakSTAR"),  # seanyun/trakstar_ros: BIRD_VENDOR 1204, BIRD_PRODUCT 4101 // trakSTAR
    (0x04B4, 0x1003, "medSAFE"),  # trakstar_ros: //#define BIRD_PRODUCT 4099 // medSAFE
    (0x21E2, 0x1003, "medSAFE"),  # henrykrumb/atc3dg-linux udev rules (NDI's vendor id; family by product)
    (0x21E2, 0x1005, "trakSTAR"),  # aforren1/toon class Trakstar: bird_vendor 0x21e2, bird_product 0x1005
    (0x21E2, 0x1008, "driveBAY2"),  # tatsuya-s/TrakSTARROS: //#define BIRD_PRODUCT 0x1008 // driveBAY2
)
"""(vendor, product, family) of every USB id public trakSTAR-family drivers use."""

CONFIGURATION = 1
INTERFACE = 0
EP_OUT = 0x02
EP_IN = 0x86

DEFAULT_READ_SIZE: int | None = None
"""Bytes asked per bulk IN transfer; None: the IN endpoint's wMaxPacketSize (64 at full speed).

Why one packet: a bulk transfer completes when its buffer is full or a short packet arrives. If the unit
sends full packets back to back, a 4 kB request would wait for 64 of them (~0.1 s at 32 kB/s) and every
record in it would get that late arrival stamp; asking for one packet bounds the stamp error to one
packet's time."""

_DISCONNECT_ERRNOS = frozenset({errno.ENODEV, errno.ENOENT, errno.ESHUTDOWN})
_ALREADY_CONFIGURED_ERRNOS = frozenset({errno.EBUSY, errno.EPERM, errno.EACCES})
_FLUSH_TIMEOUT_MS = 10


def family_of(vendor: int, product: int) -> str | None:
    """The product family for a USB id, or None when the id is not a trakSTAR-family unit."""
    for vid, pid, family in TRAKSTAR_USB_IDS:
        if (vid, pid) == (vendor, product):
            return family
    return None


def _is_trakstar(dev: Any) -> bool:
    return family_of(int(dev.idVendor), int(dev.idProduct)) is not None


def _port_path(dev: Any) -> str | None:
    ports = getattr(dev, "port_numbers", None)
    if not ports:
        return None
    return ".".join(str(p) for p in ports)


def _location(dev: Any) -> str:
    """The sysfs-style location ``BUS-PORT.PORT`` (as in /sys/bus/usb/devices), or bus/address."""
    path = _port_path(dev)
    if path is not None:
        return f"{dev.bus}-{path}"
    return f"bus {dev.bus} address {dev.address}"


@dataclass(frozen=True, slots=True)
class UsbUnitInfo:
    """One trakSTAR-family unit as seen on the bus (for ``devices`` and for choosing a unit)."""

    vendor_id: int
    product_id: int
    family: str
    bus: int | None
    address: int | None
    port_path: str | None  # e.g. "1.4": hub ports from the root, as in sysfs
    serial_number: str | None  # None when it could not be read (permissions); see ``error``
    product: str | None
    error: str | None = None  # why a string descriptor could not be read

    @property
    def location(self) -> str:
        """``BUS-PORTPATH`` as in /sys/bus/usb/devices (what ``--usb-port`` takes)."""
        if self.port_path is not None:
            return f"{self.bus}-{self.port_path}"
        return f"bus {self.bus} address {self.address}"

    def to_json(self) -> dict[str, object]:
        """A JSON-ready dict (ids as 4-digit hex strings)."""
        return {
            "vendor_id": f"{self.vendor_id:04x}",
            "product_id": f"{self.product_id:04x}",
            "family": self.family,
            "bus": self.bus,
            "address": self.address,
            "port_path": self.port_path,
            "location": self.location,
            "serial_number": self.serial_number,
            "product": self.product,
            "error": self.error,
        }


def _read_strings(dev: Any) -> tuple[str | None, str | None, str | None]:
    """(serial, product, error) string descriptors; an unreadable string is reported, not raised."""
    try:
        serial = dev.serial_number
        product = dev.product
        return serial, product, None
    except (usb.core.USBError, ValueError, NotImplementedError) as exc:
        return None, None, f"cannot read string descriptors ({exc}); check udev permissions"


def _find_all(backend: Any) -> list[Any]:
    try:
        return list(usb.core.find(find_all=True, backend=backend, custom_match=_is_trakstar))
    except usb.core.NoBackendError as exc:
        raise TransportNotFound(
            f"no pyusb backend available ({exc}); install libusb-1.0 (Debian: libusb-1.0-0)",
            description="usb",
        ) from exc


def list_usb_units(backend: Any = None) -> list[UsbUnitInfo]:
    """Every trakSTAR-family unit on the USB bus, with ids, location and serial number.

    ``backend`` is a pyusb backend (None: pyusb's default, libusb-1.0). Reading the serial number needs
    access to the device node; when that fails the unit is still listed, with ``error`` saying why.
    """
    units = []
    for dev in _find_all(backend):
        serial, product, error = _read_strings(dev)
        units.append(
            UsbUnitInfo(
                vendor_id=int(dev.idVendor),
                product_id=int(dev.idProduct),
                family=family_of(int(dev.idVendor), int(dev.idProduct)) or "?",
                bus=dev.bus,
                address=dev.address,
                port_path=_port_path(dev),
                serial_number=serial,
                product=product,
                error=error,
            )
        )
    return units


def _map_usb_error(exc: BaseException, what: str, description: str, timeout_s: float = 0.0) -> TransportError:
    """Translate a pyusb exception into the transport's typed error (why: callers never see pyusb types)."""
    if isinstance(exc, usb.core.USBTimeoutError):
        return TransportTimeout(
            f"{description}: {what} timed out after {timeout_s:.3f} s (no data from the unit)",
            description=description,
            timeout_s=timeout_s,
        )
    err = getattr(exc, "errno", None)
    if err in _DISCONNECT_ERRNOS:
        return TransportDisconnected(
            f"{description}: unit disconnected during {what} ({exc})", description=description
        )
    if err == errno.ETIMEDOUT:
        return TransportTimeout(
            f"{description}: {what} timed out after {timeout_s:.3f} s ({exc})",
            description=description,
            timeout_s=timeout_s,
        )
    return TransportIOError(f"{description}: {what} failed ({exc})", description=description)


class UsbTransport(Transport):
    """An open trakSTAR-family unit on USB.

    Open with ``UsbTransport.open(...)``; the constructor takes an already-found pyusb device. The
    transport is not thread-safe for concurrent reads; one reader thread owns it.
    """

    def __init__(
        self,
        dev: Any,
        *,
        clock_ns: ClockNs = time.monotonic_ns,
        read_size: int | None = DEFAULT_READ_SIZE,
        flush: bool = True,
    ) -> None:
        self._dev = dev
        self._clock_ns = clock_ns
        self._read_size = 64
        self._closed = False
        self._bulk_read: Any = None  # the backend's bulk_read, bound once the interface is claimed
        self._handle: Any = None
        self._buf = array.array("B")
        self._timeout_s_cached = -1.0
        self._timeout_ms_cached = 1
        family = family_of(int(dev.idVendor), int(dev.idProduct)) or "?"
        self.vendor_id = int(dev.idVendor)
        self.product_id = int(dev.idProduct)
        self.bus: int | None = dev.bus
        self.port_path: str | None = _port_path(dev)
        self.serial_number, self.product, _err = _read_strings(dev)
        self.description = (
            f"usb {family} {self.vendor_id:04x}:{self.product_id:04x} at {_location(dev)}"
            + (f" serial {self.serial_number}" if self.serial_number else "")
        )
        self._claim()
        self._read_size = read_size if read_size is not None else self._max_packet_size()
        self._bind_fast_read()
        self.flushed_at_open = self.flush_input() if flush else 0
        if self.flushed_at_open:
            _log.info("%s: discarded %d stale bytes at open", self.description, self.flushed_at_open)

    @classmethod
    def open(
        cls,
        *,
        serial_number: str | None = None,
        location: str | None = None,
        backend: Any = None,
        clock_ns: ClockNs = time.monotonic_ns,
        read_size: int | None = DEFAULT_READ_SIZE,
    ) -> UsbTransport:
        """Find and open one unit.

        ``serial_number`` selects by the USB serial string; ``location`` by ``BUS-PORTPATH`` (e.g.
        ``"1-4.2"``, as in /sys/bus/usb/devices) or ``"BUS:ADDRESS"``. With neither, exactly one unit must
        be attached. Raises ``TransportNotFound`` naming what was found instead.
        """
        want = " and ".join(
            p for p in (f"serial {serial_number}" if serial_number else "",
                        f"location {location}" if location else "") if p
        )
        devices = _find_all(backend)
        if not devices:
            ids = ", ".join(f"{v:04x}:{p:04x}" for v, p, _ in TRAKSTAR_USB_IDS)
            raise TransportNotFound(
                f"no trakSTAR unit{' with ' + want if want else ''} on USB: none attached (looked for "
                f"{ids}); is it powered and plugged in?",
                description="usb",
            )
        chosen = [d for d in devices if _matches(d, serial_number, location)]
        if not chosen:
            seen = "; ".join(_describe_for_error(d) for d in devices)
            raise TransportNotFound(f"no trakSTAR unit with {want}; found: {seen}", description="usb")
        if len(chosen) > 1:
            seen = "; ".join(_describe_for_error(d) for d in chosen)
            raise TransportNotFound(
                f"{len(chosen)} trakSTAR units match; choose one by serial number or location: {seen}",
                description="usb",
            )
        return cls(chosen[0], clock_ns=clock_ns, read_size=read_size)

    def _claim(self) -> None:
        dev = self._dev
        try:
            try:
                if dev.is_kernel_driver_active(INTERFACE):
                    dev.detach_kernel_driver(INTERFACE)
            except (NotImplementedError, usb.core.USBError):
                pass  # not supported by the backend/OS, or no driver bound: nothing to detach
            self._set_configuration()
            usb.util.claim_interface(dev, INTERFACE)
            # as every public driver does at open (trakstar_ros, atc3dg-linux): usb_set_altinterface(handle,
            # 0), usb_clear_halt(handle, BIRD_EP_IN); a halted IN endpoint would fail every read with EPIPE
            dev.set_interface_altsetting(interface=INTERFACE, alternate_setting=0)
            dev.clear_halt(EP_IN)
        except usb.core.USBError as exc:
            if exc.errno in (errno.EACCES, errno.EPERM):
                raise TransportIOError(
                    f"{self.description}: no permission to open the device ({exc}); install the udev rules "
                    "from systemd/ (or run as a member of the group they name) and replug the unit",
                    description=self.description) from exc
            if exc.errno == errno.EBUSY:
                raise TransportIOError(
                    f"{self.description}: interface 0 is claimed by another program ({exc}); is another "
                    "capture (or the vendor driver) using this unit?", description=self.description) from exc
            raise _map_usb_error(exc, "open (configure/claim)", self.description) from exc

    def _max_packet_size(self) -> int:
        """wMaxPacketSize of bulk IN 0x86 (64 when the descriptor cannot be read)."""
        try:
            intf = self._dev.get_active_configuration()[(INTERFACE, 0)]
            ep = usb.util.find_descriptor(intf, bEndpointAddress=EP_IN)
        except (usb.core.USBError, NotImplementedError, IndexError, KeyError):
            return 64
        return int(ep.wMaxPacketSize) if ep is not None else 64

    def _set_configuration(self) -> None:
        """Select configuration 1, tolerating a device that is already configured.

        Why: on Linux, SET_CONFIGURATION on a configured device whose interface is bound returns EBUSY
        (or EPERM without write access to the hub); when the active configuration is already 1 this is
        harmless and the right thing is to proceed.
        """
        dev = self._dev
        active = None
        try:
            active = dev.get_active_configuration().bConfigurationValue
        except (usb.core.USBError, NotImplementedError):
            active = None
        if active == CONFIGURATION:
            return
        try:
            dev.set_configuration(CONFIGURATION)
        except usb.core.USBError as exc:
            if exc.errno in _ALREADY_CONFIGURED_ERRNOS:
                _log.info("%s: set_configuration(%d) refused (%s); using the active configuration",
                          self.description, CONFIGURATION, exc)
                return
            raise

    def write(self, data: bytes, timeout_s: float = 1.0) -> None:
        """Send ``data`` on bulk OUT 0x02."""
        self._check_open()
        try:
            written = self._dev.write(EP_OUT, data, _timeout_ms(timeout_s))
        except usb.core.USBError as exc:
            raise _map_usb_error(exc, "write", self.description, timeout_s) from exc
        if written != len(data):
            raise TransportIOError(
                f"{self.description}: short write, {written} of {len(data)} bytes", description=self.description
            )

    def _bind_fast_read(self) -> None:
        """Resolve once what every bulk IN transfer needs: the backend's ``bulk_read``, the open handle, a
        reusable buffer.

        Why: ``usb.core.Device.read`` re-does per call what never changes for a claimed interface --
        two lock round trips (``setup_request``, ``managed_claim_interface``), the endpoint lookup, a
        dict of transfer functions, a new ``array`` -- about half of the driver's cost per 45-byte
        read at 720 reads/s. pyusb itself ends every bulk read in ``backend.bulk_read(handle, ep,
        intf, buffer, timeout)``; calling that directly with the handle pyusb opened (after
        ``claim_interface`` through pyusb, so its own bookkeeping is unchanged) does the same transfer.
        The handle lives in pyusb's resource manager (``dev._ctx``), which is not public API: when it is
        not there (another pyusb version, a device object that is not a ``usb.core.Device``) reads go
        through ``dev.read`` with the preallocated buffer instead.
        """
        size = self._read_size
        # no memoryview is kept on it: an exported buffer would make the array unresizable for a backend
        self._buf = array.array("B", bytes(size))
        ctx = getattr(self._dev, "_ctx", None)
        backend = getattr(ctx, "backend", None)
        bulk_read = getattr(backend, "bulk_read", None)
        self._bulk_read = None
        self._handle = None
        if ctx is not None and callable(bulk_read) and callable(getattr(ctx, "managed_open", None)):
            try:
                handle = ctx.managed_open()
            except (usb.core.USBError, NotImplementedError, AttributeError):
                return
            if handle is not None:
                self._bulk_read = bulk_read
                self._handle = handle

    def read(self, max_bytes: int, timeout_s: float) -> tuple[bytes, int]:
        """One bulk IN transfer on 0x86 (up to ``max_bytes``), stamped with host ns at its return."""
        if self._closed:
            self._check_open()
        size = self._read_size
        if 0 < max_bytes < size:
            size = max_bytes
        if timeout_s != self._timeout_s_cached:  # the reader asks with the same timeout every time
            self._timeout_ms_cached = _timeout_ms(timeout_s)
            self._timeout_s_cached = timeout_s
        timeout_ms = self._timeout_ms_cached
        buf = self._buf
        try:
            if size == len(buf):
                bulk_read = self._bulk_read
                if bulk_read is not None:
                    n = bulk_read(self._handle, EP_IN, INTERFACE, buf, timeout_ms)
                else:
                    n = self._dev.read(EP_IN, buf, timeout_ms)
                host_ns = self._clock_ns()
                data = buf.tobytes()[:n]  # (the fastest copy out of an array; no slice when n == size)
            else:  # a smaller read than the buffer (callers asking for fewer bytes than a packet)
                got = self._dev.read(EP_IN, size, timeout_ms)
                host_ns = self._clock_ns()
                data = bytes(got)
        except usb.core.USBError as exc:
            raise _map_usb_error(exc, "read", self.description, timeout_s) from exc
        if not data:  # a zero-length packet: no data arrived, treat like a timeout of this read
            raise TransportTimeout(
                f"{self.description}: read returned a zero-length packet", description=self.description,
                timeout_s=timeout_s,
            )
        return data, host_ns

    def flush_input(self, max_s: float = 0.25) -> int:
        """Read and discard what the IN endpoint holds, until a 10 ms read times out or ``max_s`` passes.

        Bounded in time because a unit left streaming by an earlier run is never quiet: unit control
        sends the stop command and drains after this (``TrakstarUnit.open``).
        """
        self._check_open()
        discarded = 0
        deadline = self._clock_ns() + int(max_s * 1e9)
        while self._clock_ns() < deadline:
            try:
                buf = self._dev.read(EP_IN, self._read_size, _FLUSH_TIMEOUT_MS)
            except usb.core.USBTimeoutError:
                break
            except usb.core.USBError as exc:
                if exc.errno == errno.ETIMEDOUT:
                    break
                raise _map_usb_error(exc, "flush", self.description) from exc
            if len(buf) == 0:
                break
            discarded += len(buf)
        return discarded

    def close(self) -> None:
        """Release interface 0 and the device handle; errors from a vanished device are ignored."""
        if self._closed:
            return
        self._closed = True
        try:
            usb.util.release_interface(self._dev, INTERFACE)
        except (usb.core.USBError, NotImplementedError) as exc:
            _log.debug("%s: release_interface failed at close (%s)", self.description, exc)
        try:
            usb.util.dispose_resources(self._dev)
        except (usb.core.USBError, NotImplementedError) as exc:
            _log.debug("%s: dispose_resources failed at close (%s)", self.description, exc)

    def _check_open(self) -> None:
        if self._closed:
            raise TransportIOError(f"{self.description}: transport is closed", description=self.description)


def _timeout_ms(timeout_s: float) -> int:
    # pyusb/libusb treat 0 as "wait forever": never pass it, so no read can hang the reader thread.
    return max(1, int(round(timeout_s * 1000)))


def _matches(dev: Any, serial_number: str | None, location: str | None) -> bool:
    if location is not None:
        if ":" in location and "-" not in location:
            bus_s, _, addr_s = location.partition(":")
            if not (bus_s.isdigit() and addr_s.isdigit()):
                raise ValueError(f"USB location {location!r}: expected BUS-PORT.PORT or BUS:ADDRESS")
            if (dev.bus, dev.address) != (int(bus_s), int(addr_s)):
                return False
        elif _location(dev) != location:
            return False
    if serial_number is not None:
        serial, _, _ = _read_strings(dev)
        if serial != serial_number:
            return False
    return True


def _describe_for_error(dev: Any) -> str:
    serial, _, error = _read_strings(dev)
    return (
        f"{int(dev.idVendor):04x}:{int(dev.idProduct):04x} at {_location(dev)} "
        f"serial {serial if serial is not None else '?'}" + (f" ({error})" if error else "")
    )
