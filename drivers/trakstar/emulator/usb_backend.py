"""A pyusb backend that presents emulated trakSTAR units as USB devices.

Why a backend object and not a mock of ``UsbTransport``: pyusb lets ``usb.core.find(backend=...)`` run
on any ``usb.backend.IBackend``, so the production transport code (find, descriptor walk, configuration,
claim, bulk transfers, error mapping) runs unchanged against this file, and only the lowest layer -- what
libusb would do -- is emulated.

Each ``EmulatedUsbDevice`` wraps one unit object with the emulator's two-call interface:

- ``receive(data: bytes, now_ns) -> None``: bytes the host sent on bulk OUT 0x02, at device time now_ns;
- ``read(max_bytes: int, now_ns) -> bytes``: bytes the unit has produced by ``now_ns`` (bulk IN 0x86);
- optionally ``unplug()``/``replug(now_ns)``/``connected`` (``EmulatedUnit`` has them), and
  ``OSError(ENODEV)`` from either call while unplugged.

Time comes from a clock object per device. ``VirtualClock`` makes tests deterministic: every bulk IN
poll advances that device's virtual time by one USB frame (1 ms) before asking the unit, so a read at
virtual time t returns exactly what the unit produced by t, whatever the host's scheduling. ``RealClock``
paces at real time (benchmarks, dry runs). A device can be unplugged (every call on an old handle then
fails with ``usb.core.USBError`` errno 19, ENODEV, like libusb's LIBUSB_ERROR_NO_DEVICE) and replugged
(it re-enumerates at a new address, unconfigured), either at once or at scheduled clock times.
"""

from __future__ import annotations

import array
import errno
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import usb.backend
import usb.core
import usb.util

from drivers.trakstar.usb_transport import EP_IN, EP_OUT

USB_FRAME_NS = 1_000_000
"""A full-speed USB frame: the host polls a bulk IN endpoint at most once per frame per transfer."""

LIBUSB_ERROR_TIMEOUT = -7
LIBUSB_ERROR_NO_DEVICE = -4
LIBUSB_ERROR_BUSY = -6
LIBUSB_ERROR_PIPE = -9

_FAMILY_PRODUCT = {
    (0x04B4, 0x1005): "trakSTAR",
    (0x04B4, 0x1003): "medSAFE",
    (0x21E2, 0x1003): "medSAFE",
    (0x21E2, 0x1005): "trakSTAR",
    (0x21E2, 0x1008): "driveBAY2",
}


class UnitLike(Protocol):
    """What the backend needs from an emulated unit (``drivers.trakstar.emulator`` provides it)."""

    def receive(self, data: bytes, now_ns: int | None = None) -> None: ...

    def read(self, max_bytes: int, now_ns: int | None = None) -> bytes: ...


class VirtualClock:
    """A deterministic ns clock that only moves when told to (thread-safe).

    Call it to read the time; ``advance(dt_ns)`` moves it forward. One clock per emulated device keeps
    two units' reader threads independent of each other's scheduling.
    """

    virtual = True

    def __init__(self, start_ns: int = 1_000_000_000) -> None:
        self._now_ns = start_ns
        self._lock = threading.Lock()

    def __call__(self) -> int:
        with self._lock:
            return self._now_ns

    def advance(self, dt_ns: int) -> int:
        """Move forward by ``dt_ns`` (>= 0); returns the new time."""
        if dt_ns < 0:
            raise ValueError(f"a clock cannot go back: advance({dt_ns})")
        with self._lock:
            self._now_ns += dt_ns
            return self._now_ns

    def wait(self, dt_ns: int) -> None:
        """Let ``dt_ns`` of device time pass (virtual: instantly)."""
        self.advance(dt_ns)

    def sleep_s(self, seconds: float) -> None:
        """``time.sleep`` stand-in for code under test (backoff waits): advances, never blocks."""
        self.advance(max(0, int(seconds * 1e9)))


class RealClock:
    """CLOCK_MONOTONIC, with waiting done by sleeping (real-pace emulation)."""

    virtual = False

    def __call__(self) -> int:
        return time.monotonic_ns()

    def wait(self, dt_ns: int) -> None:
        """Sleep ``dt_ns``: this paces the emulated device, it is not test synchronisation."""
        time.sleep(dt_ns / 1e9)


Clock = VirtualClock | RealClock


@dataclass(slots=True)
class _Desc:
    """A descriptor: pyusb reads its fields as attributes."""

    fields: dict[str, Any]

    def __getattr__(self, name: str) -> Any:
        try:
            return object.__getattribute__(self, "fields")[name]
        except KeyError:
            raise AttributeError(name) from None


@dataclass
class EmulatedUsbDevice:
    """One emulated unit on the emulated bus: ids, location, serial string, plug state, clock.

    ``preconfigured`` starts it in configuration 1 (as after another program used it);
    ``set_configuration_errno`` makes SET_CONFIGURATION on a configured device fail with that errno
    (EBUSY as Linux does when the interface is bound, or EPERM), to exercise the transport's tolerance.
    """

    unit: UnitLike
    serial_number: str
    vendor_id: int = 0x04B4
    product_id: int = 0x1005
    bus: int = 1
    address: int = 2
    port_numbers: tuple[int, ...] = (1,)
    clock: Clock = field(default_factory=VirtualClock)
    poll_ns: int = USB_FRAME_NS
    preconfigured: bool = False
    set_configuration_errno: int | None = None
    claim_errno: int | None = None  # make claiming interface 0 fail (EACCES: no permission, EBUSY: in use)
    # bulk IN 0x86 halted at enumeration (every public driver clears it at open: trakstar_ros and
    # atc3dg-linux call usb_clear_halt(handle, 0x86)); a halted endpoint answers EPIPE until cleared
    in_halted_at_open: bool = False
    in_halted: bool = False
    clear_halt_calls: int = 0
    altsetting_calls: int = 0
    manufacturer: str = "Ascension Technology Corporation"
    # state
    plugged: bool = True
    configuration: int = 0
    claimed: set[int] = field(default_factory=set)
    generation: int = 0  # bumped at each replug: handles from before are dead
    unplug_at_ns: int | None = None
    replug_at_ns: int | None = None
    bytes_in: int = 0  # device -> host, for benchmarks
    bytes_out: int = 0
    lock: threading.RLock = field(default_factory=threading.RLock)

    def __post_init__(self) -> None:
        if self.preconfigured:
            self.configuration = 1
        self.in_halted = self.in_halted_at_open

    @property
    def product(self) -> str:
        return _FAMILY_PRODUCT.get((self.vendor_id, self.product_id), "trakSTAR")

    def unplug(self) -> None:
        """Pull the cable now: every open handle fails with ENODEV from here on.

        The emulated unit is unplugged too (its own ``unplug``), so its state is the single truth.
        """
        with self.lock:
            self.plugged = False
            self.claimed.clear()
            self.configuration = 0
            unplug = getattr(self.unit, "unplug", None)
            if callable(unplug):
                unplug()

    def replug(self) -> None:
        """Plug it back: it re-enumerates at the next address, unconfigured; old handles stay dead.

        The emulated unit comes back freshly powered on (``EmulatedUnit.replug``).
        """
        with self.lock:
            if self.plugged and getattr(self.unit, "connected", True):
                return
            self.plugged = True
            self.generation += 1
            self.address = self.address % 127 + 1
            self.configuration = 1 if self.preconfigured else 0
            self.in_halted = self.in_halted_at_open
            replug = getattr(self.unit, "replug", None)
            if callable(replug) and not getattr(self.unit, "connected", True):
                replug(self.clock())

    def schedule_unplug(self, at_ns: int, replug_at_ns: int | None = None) -> None:
        """Unplug when the device clock reaches ``at_ns``; replug at ``replug_at_ns`` (None: never)."""
        if replug_at_ns is not None and replug_at_ns <= at_ns:
            raise ValueError(f"replug_at_ns {replug_at_ns} must come after unplug at {at_ns}")
        with self.lock:
            self.unplug_at_ns = at_ns
            self.replug_at_ns = replug_at_ns

    def apply_schedule(self) -> None:
        """Carry out a scheduled unplug/replug whose time has come (called on every backend entry)."""
        with self.lock:
            now = self.clock()
            if self.unplug_at_ns is not None and now >= self.unplug_at_ns:
                self.unplug_at_ns = None
                self.unplug()
            if not self.plugged and self.replug_at_ns is not None and now >= self.replug_at_ns:
                self.replug_at_ns = None
                self.replug()

    @property
    def present(self) -> bool:
        """Plugged in (neither the backend nor the unit itself was unplugged)."""
        self.apply_schedule()
        return self.plugged and bool(getattr(self.unit, "connected", True))


@dataclass(frozen=True, slots=True)
class _Handle:
    device: EmulatedUsbDevice
    generation: int


def _no_device(what: str) -> usb.core.USBError:
    return usb.core.USBError(f"No such device (it may have been disconnected) [{what}]",
                             LIBUSB_ERROR_NO_DEVICE, errno.ENODEV)


class EmulatedUsbBackend(usb.backend.IBackend):
    """A pyusb backend serving ``EmulatedUsbDevice`` objects. Pass it as ``backend=`` to pyusb/UsbTransport."""

    def __init__(self, devices: list[EmulatedUsbDevice] | None = None) -> None:
        super().__init__()
        self.devices: list[EmulatedUsbDevice] = list(devices or [])

    def add(self, device: EmulatedUsbDevice) -> EmulatedUsbDevice:
        """Attach one more device to the emulated bus."""
        self.devices.append(device)
        return device

    def device(self, serial_number: str) -> EmulatedUsbDevice:
        """The device with this serial string (KeyError naming the known ones otherwise)."""
        for dev in self.devices:
            if dev.serial_number == serial_number:
                return dev
        raise KeyError(f"no emulated USB device with serial {serial_number!r}; "
                       f"have {[d.serial_number for d in self.devices]}")

    # -- enumeration and descriptors -------------------------------------------------------------

    def enumerate_devices(self) -> list[EmulatedUsbDevice]:
        return [d for d in self.devices if d.present]

    def get_parent(self, dev: EmulatedUsbDevice) -> None:
        return None

    def get_device_descriptor(self, dev: EmulatedUsbDevice) -> _Desc:
        return _Desc({
            "bLength": 18, "bDescriptorType": usb.util.DESC_TYPE_DEVICE, "bcdUSB": 0x0200,
            "bDeviceClass": 0, "bDeviceSubClass": 0, "bDeviceProtocol": 0, "bMaxPacketSize0": 64,
            "idVendor": dev.vendor_id, "idProduct": dev.product_id, "bcdDevice": 0x0100,
            "iManufacturer": 1, "iProduct": 2, "iSerialNumber": 3, "bNumConfigurations": 1,
            "address": dev.address, "bus": dev.bus, "port_number": dev.port_numbers[-1],
            "port_numbers": dev.port_numbers, "speed": 2,  # LIBUSB_SPEED_FULL
        })

    def get_configuration_descriptor(self, dev: EmulatedUsbDevice, config: int) -> _Desc:
        if config != 0:
            raise IndexError(f"configuration index {config} out of range (the unit has one)")
        return _Desc({
            "bLength": 9, "bDescriptorType": usb.util.DESC_TYPE_CONFIG, "wTotalLength": 32,
            "bNumInterfaces": 1, "bConfigurationValue": 1, "iConfiguration": 0, "bmAttributes": 0xC0,
            "bMaxPower": 50, "extra_descriptors": [],
        })

    def get_interface_descriptor(self, dev: EmulatedUsbDevice, intf: int, alt: int, config: int) -> _Desc:
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError(f"interface ({intf}, {alt}) of configuration {config} does not exist")
        return _Desc({
            "bLength": 9, "bDescriptorType": usb.util.DESC_TYPE_INTERFACE, "bInterfaceNumber": 0,
            "bAlternateSetting": 0, "bNumEndpoints": 2, "bInterfaceClass": 0xFF,
            "bInterfaceSubClass": 0, "bInterfaceProtocol": 0, "iInterface": 0, "extra_descriptors": [],
        })

    def get_endpoint_descriptor(self, dev: EmulatedUsbDevice, ep: int, intf: int, alt: int, config: int) -> _Desc:
        if (intf, alt, config) != (0, 0, 0) or ep not in (0, 1):
            raise IndexError(f"endpoint {ep} of interface ({intf}, {alt}) does not exist")
        address = EP_OUT if ep == 0 else EP_IN
        return _Desc({
            "bLength": 7, "bDescriptorType": usb.util.DESC_TYPE_ENDPOINT, "bEndpointAddress": address,
            "bmAttributes": usb.util.ENDPOINT_TYPE_BULK, "wMaxPacketSize": 64, "bInterval": 0,
            "bRefresh": 0, "bSynchAddress": 0, "extra_descriptors": [],
        })

    # -- handles and configuration ---------------------------------------------------------------

    def _live(self, handle: _Handle, what: str) -> EmulatedUsbDevice:
        dev = handle.device
        if not dev.present or dev.generation != handle.generation:
            raise _no_device(what)
        return dev

    def open_device(self, dev: EmulatedUsbDevice) -> _Handle:
        if not dev.present:
            raise _no_device("open")
        return _Handle(dev, dev.generation)

    def close_device(self, dev_handle: _Handle) -> None:
        return None

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        dev = self._live(dev_handle, "set_configuration")
        with dev.lock:
            if dev.configuration and dev.set_configuration_errno is not None:
                raise usb.core.USBError("Resource busy", LIBUSB_ERROR_BUSY, dev.set_configuration_errno)
            if config_value not in (0, 1):
                raise usb.core.USBError("Invalid parameter", -2, errno.EINVAL)
            dev.configuration = config_value

    def get_configuration(self, dev_handle: _Handle) -> int:
        return self._live(dev_handle, "get_configuration").configuration

    def set_interface_altsetting(self, dev_handle: _Handle, intf: int, altsetting: int) -> None:
        dev = self._live(dev_handle, "set_interface_altsetting")
        if (intf, altsetting) != (0, 0):
            raise usb.core.USBError("Entity not found", -5, errno.ENOENT)
        dev.altsetting_calls += 1

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        dev = self._live(dev_handle, "claim_interface")
        if intf != 0:
            raise usb.core.USBError("Entity not found", -5, errno.ENOENT)
        if dev.claim_errno is not None:
            raise usb.core.USBError("Access denied (insufficient permissions)" if dev.claim_errno == errno.EACCES
                                    else "Resource busy", -3 if dev.claim_errno == errno.EACCES else -6,
                                    dev.claim_errno)
        dev.claimed.add(intf)

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        dev = self._live(dev_handle, "release_interface")
        dev.claimed.discard(intf)

    def clear_halt(self, dev_handle: _Handle, ep: int) -> None:
        dev = self._live(dev_handle, "clear_halt")
        dev.clear_halt_calls += 1
        if ep == EP_IN:
            dev.in_halted = False

    def reset_device(self, dev_handle: _Handle) -> None:
        self._live(dev_handle, "reset_device")

    def is_kernel_driver_active(self, dev_handle: _Handle, intf: int) -> bool:
        self._live(dev_handle, "is_kernel_driver_active")
        return False

    def detach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        self._live(dev_handle, "detach_kernel_driver")

    def attach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        self._live(dev_handle, "attach_kernel_driver")

    # -- transfers -------------------------------------------------------------------------------

    def ctrl_transfer(self, dev_handle: _Handle, bmRequestType: int, bRequest: int, wValue: int,
                      wIndex: int, data: array.array, timeout: int) -> int:
        """Standard GET_DESCRIPTOR(STRING) only: what pyusb needs for langids and the serial string."""
        dev = self._live(dev_handle, "ctrl_transfer")
        if bmRequestType == 0x80 and bRequest == 0x06 and (wValue >> 8) == usb.util.DESC_TYPE_STRING:
            index = wValue & 0xFF
            if index == 0:
                payload = (0x0409).to_bytes(2, "little")
            else:
                text = {1: dev.manufacturer, 2: dev.product, 3: dev.serial_number}.get(index)
                if text is None:
                    raise usb.core.USBError("Pipe error", LIBUSB_ERROR_PIPE, errno.EPIPE)
                payload = text.encode("utf-16-le")
            desc = bytes([2 + len(payload), usb.util.DESC_TYPE_STRING]) + payload
            n = min(len(desc), len(data))
            data[:n] = array.array("B", desc[:n])
            return n
        raise usb.core.USBError("Pipe error (control request not supported by the emulator)",
                                LIBUSB_ERROR_PIPE, errno.EPIPE)

    def bulk_write(self, dev_handle: _Handle, ep: int, intf: int, data: array.array, timeout: int) -> int:
        dev = self._live(dev_handle, "bulk_write")
        if ep != EP_OUT:
            raise usb.core.USBError(f"Pipe error (no OUT endpoint 0x{ep:02x})", LIBUSB_ERROR_PIPE, errno.EPIPE)
        payload = bytes(data)
        with dev.lock:
            try:
                dev.unit.receive(payload, dev.clock())
            except OSError as exc:  # EmulatedUnitGone: the unit itself was unplugged (errno ENODEV)
                raise _no_device("bulk_write") from exc
            dev.bytes_out += len(payload)
        return len(payload)

    def bulk_read(self, dev_handle: _Handle, ep: int, intf: int, buff: array.array, timeout: int) -> int:
        """Poll the unit once per USB frame of device time until it has bytes or ``timeout`` ms pass."""
        if ep != EP_IN:
            raise usb.core.USBError(f"Pipe error (no IN endpoint 0x{ep:02x})", LIBUSB_ERROR_PIPE, errno.EPIPE)
        dev = handle_dev = self._live(dev_handle, "bulk_read")
        if dev.in_halted:
            raise usb.core.USBError("Pipe error (endpoint 0x86 halted)", LIBUSB_ERROR_PIPE, errno.EPIPE)
        clock = handle_dev.clock
        deadline_ns = clock() + max(1, timeout) * 1_000_000
        while True:
            clock.wait(dev.poll_ns)
            dev = self._live(dev_handle, "bulk_read")
            with dev.lock:
                try:
                    chunk = dev.unit.read(len(buff), clock())
                except OSError as exc:  # EmulatedUnitGone
                    raise _no_device("bulk_read") from exc
            if chunk:
                n = len(chunk)
                buff[:n] = array.array("B", chunk)
                dev.bytes_in += n
                return n
            if clock() >= deadline_ns:
                raise usb.core.USBTimeoutError("Operation timed out", LIBUSB_ERROR_TIMEOUT, errno.ETIMEDOUT)
