"""The real pyusb transport against the emulated pyusb backend (the lowest layer)."""

from __future__ import annotations

import errno

import pytest

from drivers.trakstar.emulator.usb_backend import EmulatedUsbBackend, EmulatedUsbDevice, VirtualClock
from drivers.trakstar.errors import TrakstarDisconnectedError, TrakstarTimeoutError
from drivers.trakstar.transport import (
    TappedTransport,
    TransportDisconnected,
    TransportNotFound,
    TransportTimeout,
)
from drivers.trakstar.usb_transport import TRAKSTAR_USB_IDS, UsbTransport, list_usb_units

from .conftest import EchoUnit


def _bus(*devices: EmulatedUsbDevice) -> EmulatedUsbBackend:
    return EmulatedUsbBackend(list(devices))


def test_every_known_id_is_found_with_serial_and_location() -> None:
    devices = [
        EmulatedUsbDevice(EchoUnit(), f"SN{i}", vendor_id=v, product_id=p, address=10 + i, port_numbers=(2, i + 1))
        for i, (v, p, _family) in enumerate(TRAKSTAR_USB_IDS)
    ]
    units = list_usb_units(_bus(*devices))
    assert [(u.vendor_id, u.product_id) for u in units] == [(v, p) for v, p, _ in TRAKSTAR_USB_IDS]
    assert [u.serial_number for u in units] == ["SN0", "SN1", "SN2", "SN3", "SN4"]
    assert [u.location for u in units] == ["1-2.1", "1-2.2", "1-2.3", "1-2.4", "1-2.5"]
    # the ids and families public drivers use (docs/HARDWARE.md): 21e2:1003 too, 21e2:1005 is a trakSTAR
    assert [(u.vendor_id, u.product_id, u.family) for u in units] == [
        (0x04B4, 0x1005, "trakSTAR"), (0x04B4, 0x1003, "medSAFE"), (0x21E2, 0x1003, "medSAFE"),
        (0x21E2, 0x1005, "trakSTAR"), (0x21E2, 0x1008, "driveBAY2")]
    assert units[2].to_json()["vendor_id"] == "21e2"


def test_other_usb_devices_are_ignored() -> None:
    other = EmulatedUsbDevice(EchoUnit(), "X", vendor_id=0x046D, product_id=0xC52B)
    assert list_usb_units(_bus(other)) == []
    with pytest.raises(TransportNotFound, match="no trakSTAR unit on USB: none attached .*04b4:1005"):
        UsbTransport.open(backend=_bus(other))


def test_select_by_serial_and_by_location() -> None:
    clock = VirtualClock()
    a = EmulatedUsbDevice(EchoUnit(), "A1", address=3, port_numbers=(1,), clock=clock)
    b = EmulatedUsbDevice(EchoUnit(), "B2", address=4, port_numbers=(2,), clock=clock)
    bus = _bus(a, b)
    with UsbTransport.open(serial_number="B2", backend=bus, clock_ns=clock) as t:
        assert t.serial_number == "B2"
        t.write(b"\x42")
        assert b.unit.received == b"\x42" and a.unit.received == b""
    with UsbTransport.open(location="1-1", backend=bus, clock_ns=clock) as t:
        assert t.serial_number == "A1"
    with UsbTransport.open(location="1:4", backend=bus, clock_ns=clock) as t:
        assert t.serial_number == "B2"


def test_ambiguous_or_wrong_selection_names_what_was_found() -> None:
    bus = _bus(EmulatedUsbDevice(EchoUnit(), "A1", address=3), EmulatedUsbDevice(EchoUnit(), "B2", address=4))
    with pytest.raises(TransportNotFound, match="2 trakSTAR units match.*A1.*B2"):
        UsbTransport.open(backend=bus)
    with pytest.raises(TransportNotFound, match="no trakSTAR unit with serial ZZ; found: .*serial A1.*serial B2"):
        UsbTransport.open(serial_number="ZZ", backend=bus)


def test_configures_claims_and_flushes_stale_bytes_at_open() -> None:
    unit = EchoUnit()
    unit.pending += b"stale bytes from before"
    dev = EmulatedUsbDevice(unit, "S")
    t = UsbTransport.open(backend=_bus(dev), clock_ns=dev.clock)
    assert dev.configuration == 1 and dev.claimed == {0}
    assert t.flushed_at_open == len(b"stale bytes from before")
    t.close()
    assert dev.claimed == set()


@pytest.mark.parametrize("err", [errno.EBUSY, errno.EPERM])
def test_tolerates_an_already_configured_device(err: int) -> None:
    # The active configuration reads as 0 (unknown) but SET_CONFIGURATION fails: EBUSY/EPERM is tolerated.
    dev = EmulatedUsbDevice(EchoUnit(), "S", set_configuration_errno=err)
    dev.configuration = 0
    t = UsbTransport.open(backend=_bus(dev), clock_ns=dev.clock)
    t.close()
    dev2 = EmulatedUsbDevice(EchoUnit(), "S", preconfigured=True, set_configuration_errno=err)
    t = UsbTransport.open(backend=_bus(dev2), clock_ns=dev2.clock)  # skips SET_CONFIGURATION entirely
    t.write(b"ok")
    assert t.read(10, 0.01)[0] == b"ok"
    t.close()


def test_read_stamps_arrival_on_the_injected_clock() -> None:
    dev = EmulatedUsbDevice(EchoUnit(), "S")
    t = UsbTransport.open(backend=_bus(dev), clock_ns=dev.clock)
    t.write(b"abcdef")
    before = dev.clock()
    data, host_ns = t.read(4, 0.1)
    assert data == b"abcd"
    assert host_ns == before + dev.poll_ns  # one USB frame of virtual time
    assert t.read(100, 0.1)[0] == b"ef"
    t.close()


def test_silent_unit_raises_typed_timeout_after_the_timeout() -> None:
    dev = EmulatedUsbDevice(EchoUnit(), "S")
    t = UsbTransport.open(backend=_bus(dev), clock_ns=dev.clock)
    start = dev.clock()
    with pytest.raises(TransportTimeout, match="read timed out after 0.250 s") as info:
        t.read(64, 0.25)
    assert isinstance(info.value, TrakstarTimeoutError)
    assert dev.clock() - start == 250_000_000
    t.close()


def test_unplug_gives_enodev_as_disconnected_and_replug_reopens() -> None:
    dev = EmulatedUsbDevice(EchoUnit(), "S")
    bus = _bus(dev)
    t = UsbTransport.open(backend=bus, clock_ns=dev.clock)
    dev.unplug()
    with pytest.raises(TransportDisconnected, match="unit disconnected during read .*Errno 19") as info:
        t.read(64, 0.1)
    assert isinstance(info.value, TrakstarDisconnectedError)
    with pytest.raises(TransportDisconnected):
        t.write(b"x")
    t.close()  # never raises on a vanished device
    with pytest.raises(TransportNotFound):
        UsbTransport.open(backend=bus, clock_ns=dev.clock)
    dev.replug()
    t2 = UsbTransport.open(backend=bus, clock_ns=dev.clock)
    assert dev.address == 3  # re-enumerated at a new address
    t2.write(b"back")
    assert t2.read(64, 0.1)[0] == b"back"
    t2.close()


def test_scheduled_unplug_happens_at_its_virtual_time() -> None:
    dev = EmulatedUsbDevice(EchoUnit(), "S")
    t = UsbTransport.open(backend=_bus(dev), clock_ns=dev.clock)
    dev.schedule_unplug(dev.clock() + 5_000_000, replug_at_ns=dev.clock() + 50_000_000)
    with pytest.raises(TransportDisconnected):
        t.read(64, 1.0)
    assert not dev.plugged
    dev.clock.advance(50_000_000)
    assert dev.present and dev.generation == 1
    t.close()


def test_tap_sees_every_write_and_read_verbatim() -> None:
    dev = EmulatedUsbDevice(EchoUnit(), "S")
    seen: list[tuple[str, int, bytes]] = []
    t = TappedTransport(UsbTransport.open(backend=_bus(dev), clock_ns=dev.clock),
                        lambda d, ns, data: seen.append((d, ns, data)), clock_ns=dev.clock)
    t.write(b"\x4f\x0a")
    data, ns = t.read(64, 0.1)
    assert seen == [("out", seen[0][1], b"\x4f\x0a"), ("in", ns, data)]
    t.close()


@pytest.mark.parametrize("err, match", [
    (errno.EACCES, "no permission to open the device .*install the udev rules"),
    (errno.EBUSY, "interface 0 is claimed by another program"),
])
def test_claim_failures_say_what_to_do(err: int, match: str) -> None:
    from drivers.trakstar.transport import TransportIOError

    dev = EmulatedUsbDevice(EchoUnit(), "S", claim_errno=err)
    with pytest.raises(TransportIOError, match=match):
        UsbTransport.open(backend=_bus(dev), clock_ns=dev.clock)
