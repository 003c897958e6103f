"""Start-up checks on the real tracker path: what an operator reads when a configured unit is absent or
does not answer (``Tracker.wait_connected`` bounds the wait; the unit's last error says why)."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bighand_capture.checks.startup import StartupError, run_checks
from bighand_capture.service.config import load_config
from drivers.trakstar.emulator.system import EmulatedSystem
from drivers.trakstar.emulator.usb_backend import (
    EmulatedUsbBackend,
    EmulatedUsbDevice,
    RealClock,
)
from drivers.trakstar.tracker import Tracker, usb_unit_spec
from drivers.trakstar.unit import UnitConfig


def _real_config(make_config, tmp_path: Path, units: str) -> Path:
    text = make_config().read_text()
    text = text.replace('mode = "mock"', 'mode = "real"').replace("measurement_rate_hz = 240.0",
                                                                  "measurement_rate_hz = 80")
    start = text.index("[[tracker.units]]")
    end = text.index("[tracker.sensors]")
    text = text[:start] + units + text[end:]
    p = tmp_path / "real.toml"
    p.write_text(text)
    return p


def _serial_config(path: Path, rate_hz: int = 20) -> Path:
    """``path`` at a measurement rate 115200 baud carries (4 sensors at 20 Hz) and a camera node that
    exists, so only what a test is about can fail."""
    text = path.read_text().replace("measurement_rate_hz = 80", f"measurement_rate_hz = {rate_hz}")
    path.write_text(text.replace('path = "/dev/null-demo-camera"', 'path = "/dev/null"'))
    return path


@contextlib.contextmanager
def _silent_serial_units(n: int) -> Iterator[tuple[list[str], str]]:
    """``n`` serial nodes nobody answers on (ptys whose master side is never read) and their
    ``[[tracker.units]]`` config text; closed on exit."""
    ptys = [os.openpty() for _ in range(n)]
    try:
        ports = [os.ttyname(slave) for _, slave in ptys]
        yield ports, "".join(f'[[tracker.units]]\ntransport = "serial"\nport = "{p}"\n' for p in ports)
    finally:
        for master, slave in ptys:
            os.close(master)
            os.close(slave)


def _usb_backend(*serials: str) -> EmulatedUsbBackend:
    system = EmulatedSystem(len(serials), [4, 2][: len(serials)], origin_ns=time.monotonic_ns())
    return EmulatedUsbBackend([EmulatedUsbDevice(system.units[i], s, clock=RealClock(), address=2 + i,
                                                 port_numbers=(i + 1,)) for i, s in enumerate(serials)])


def test_wait_connected_true_when_streaming_false_when_absent() -> None:
    backend = _usb_backend("RT1")
    cfg = UnitConfig(rate_hz=80, ports=(0, 1, 2, 3))  # group mode streams every attached sensor
    here = Tracker([usb_unit_spec(serial_number="RT1", config=cfg, backend=backend)], {"S1": (0, 0)})
    with pytest.raises(RuntimeError, match="before start"):
        here.wait_connected(0.1)
    here.start()
    try:
        assert here.wait_connected(30.0)
        assert here.unit_stats()[0].state == "streaming"
    finally:
        here.stop()
    absent = Tracker([usb_unit_spec(serial_number="NOPE", config=cfg, backend=backend)], {"S1": (0, 0)})
    absent.start()
    try:
        assert not absent.wait_connected(0.5)  # never connects, whatever the timeout
        st = absent.unit_stats()[0]
        assert st.state in ("connecting", "reconnecting") and "NOPE" in (st.last_error or "")
    finally:
        absent.stop()


def test_usb_unit_with_another_serial_is_named_in_the_message(make_config, tmp_path: Path) -> None:
    units = ('[[tracker.units]]\ntransport = "usb"\nserial = "DEMO-UNIT-0"\n'
             '[[tracker.units]]\ntransport = "usb"\nserial = "DEMO-UNIT-1"\n')
    config = load_config(_real_config(make_config, tmp_path, units))
    with pytest.raises(StartupError) as info:
        run_checks(config, usb_backend=_usb_backend("DEMO-UNIT-0", "TS-OTHER"), tracker_connect_timeout_s=5.0)
    msg = str(info.value)
    assert ("tracker unit 1: no trakSTAR with serial DEMO-UNIT-1 (found: DEMO-UNIT-0, TS-OTHER): check "
            "tracker.units[1].serial against `bighand-capture devices`") in msg
    assert "tracker unit 0: " not in msg  # the present unit is not reported as a failure


def test_serial_unit_that_does_not_answer_fails_with_what_to_check(make_config, tmp_path: Path) -> None:
    """A serial adapter is present but no unit answers behind it: the presence check passes, the
    connection check does not, and says so."""
    with _silent_serial_units(2) as (ports, units):
        config = load_config(_serial_config(_real_config(make_config, tmp_path, units)))
        with pytest.raises(StartupError) as info:
            run_checks(config, tracker_connect_timeout_s=1.0)
    results = {r.name: r for r in info.value.results}
    for i, port in enumerate(ports):
        assert results[f"tracker unit {i}"].ok  # the node is there
        bad = results[f"tracker unit {i} connects"]
        assert not bad.ok
        assert bad.message.startswith(f"serial port {port} did not answer within 1 s (")
        assert "check that the unit is powered on and its cable is in" in bad.message
        assert f"tracker.units[{i}] names the right port/serial and baudrate (now 115200)" in bad.message
    print(f"\n{info.value}")  # what the operator reads (pytest -s shows it)


def test_a_second_service_is_refused_before_any_device_is_opened(make_config, tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """A live service on the socket: the checks stop at once, naming it, without opening (and so disturbing)
    the tracker units and camera that service is using."""
    from bighand_capture.checks import startup as checks
    from bighand_capture.control.socket_protocol import ControlServer

    config = load_config(make_config())
    opened: list[str] = []
    monkeypatch.setattr(checks, "check_devices", lambda *a, **k: opened.append("devices") or [])
    monkeypatch.setattr(checks, "check_tracker_connects", lambda *a, **k: opened.append("connect") or [])
    live = ControlServer(config.control.socket, lambda r: {})
    live.start()
    try:
        with pytest.raises(StartupError, match="another service is already running") as info:
            run_checks(config)
    finally:
        live.stop()
    assert opened == []
    # which process holds the socket, from the kernel (SO_PEERCRED): here, this test's own
    import pwd

    me = pwd.getpwuid(os.getuid()).pw_name
    assert f"({config.control.socket}" not in str(info.value)
    assert f"running on {config.control.socket} (pid {os.getpid()}, user {me} (uid {os.getuid()})): stop it " \
           f"first (systemctl stop bighand-capture, or kill {os.getpid()})" in str(info.value)
    results, _ = run_checks(config)  # and with the socket gone (a stale file is fine) the checks pass
    assert opened == ["devices"]
    assert any(r.name == "control socket" and r.ok for r in results)


def test_recording_directory_that_is_a_file_is_named(make_config, tmp_path: Path) -> None:
    from dataclasses import replace

    config = load_config(make_config())
    f = tmp_path / "not-a-dir"
    f.write_text("x")
    config = replace(config, recording=replace(config.recording, directory=f))
    with pytest.raises(StartupError, match="exists and is not a directory"):
        run_checks(config)


def test_socket_path_too_long_for_sun_path_is_named(make_config, tmp_path: Path) -> None:
    from dataclasses import replace

    config = load_config(make_config())
    long_sock = tmp_path / ("s" * 120) / "control.sock"
    config = replace(config, control=replace(config.control, socket=long_sock))
    with pytest.raises(StartupError, match=r"bytes long; a Unix socket path has at most 107"):
        run_checks(config)


def test_no_unit_streams_when_another_check_fails(make_config, tmp_path: Path) -> None:
    """The camera is missing: the checks fail on it without configuring or streaming any tracker unit
    (the connection check comes only after every other check passed)."""
    units = ('[[tracker.units]]\ntransport = "usb"\nserial = "DEMO-UNIT-0"\n'
             '[[tracker.units]]\ntransport = "usb"\nserial = "DEMO-UNIT-1"\n')
    config = load_config(_real_config(make_config, tmp_path, units))  # camera /dev/null-demo-camera: absent
    backend = _usb_backend("DEMO-UNIT-0", "DEMO-UNIT-1")
    with pytest.raises(StartupError) as info:
        run_checks(config, usb_backend=backend, tracker_connect_timeout_s=30.0)
    failed = [r.name for r in info.value.results if not r.ok]
    assert failed == ["camera"]
    assert not any(r.name.endswith("connects") for r in info.value.results)
    for serial in ("DEMO-UNIT-0", "DEMO-UNIT-1"):
        unit = backend.device(serial).unit
        assert unit.reports_sent == 0 and not unit.group_mode  # never configured, never streamed


def test_serial_line_too_slow_for_the_stream_is_refused_before_connecting(make_config, tmp_path: Path) -> None:
    """Four sensors at 240 Hz (720 records/s each) do not fit 115200 baud: the checks say so, with the
    rate that fits, and do not open the port (nobody answers behind these ptys)."""
    with _silent_serial_units(2) as (ports, units):
        config = load_config(_serial_config(_real_config(make_config, tmp_path, units), rate_hz=240))
        with pytest.raises(StartupError) as info:
            run_checks(config, tracker_connect_timeout_s=30.0)
    results = {r.name: r for r in info.value.results}
    line0 = results["tracker unit 0 line"]
    assert not line0.ok
    assert f"{ports[0]} at 115200 baud carries 11.5 kB/s but 4 sensor(s) at 240 Hz" in line0.message
    assert "Use USB for 720 records/s per sensor" in line0.message
    assert not results["tracker unit 1 line"].ok  # 2 sensors at 240 Hz do not fit either
    assert not any(name.endswith("connects") for name in results)
