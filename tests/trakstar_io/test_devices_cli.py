"""`bighand-capture devices` against the emulated USB bus and an emulated serial unit."""

from __future__ import annotations

import json

import pytest

from bighand_capture.cli import devices
from bighand_capture.cli.main import main
from drivers.trakstar.emulator import EmulatedUnit
from drivers.trakstar.emulator.pty_link import PtyLink

from .rig import usb_rig


@pytest.fixture
def two_units(monkeypatch: pytest.MonkeyPatch):
    rig = usb_rig(2, 3)
    monkeypatch.setattr(devices, "_usb_backend_factory", lambda: rig.backend)
    return rig


def test_json_lists_and_probes_both_units(two_units, capsys: pytest.CaptureFixture[str]) -> None:
    two_units.system.units[1].set_saturated(0)
    assert main(["devices", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    units = out["trakstar_usb"]["units"]
    assert [u["serial_number"] for u in units] == ["TS1001", "TS1002"]
    assert [u["location"] for u in units] == ["1-1", "1-2"]
    assert units[0]["vendor_id"] == "04b4" and units[0]["product_id"] == "1005"
    p0 = units[0]["probe"]
    assert p0["ok"] and p0["identity"]["model"] == "TRAKSTAR"
    assert p0["identity"]["sensor_serials"].keys() == {"0", "1", "2"}
    assert p0["health"]["attached_ports"] == [0, 1, 2] and p0["health"]["error_code"] == 0
    p1 = units[1]["probe"]
    assert p1["health"]["error_code"] == 32
    assert "warning 32: sensor saturated" in p1["health"]["problems"]
    assert "depth" in out and isinstance(out["depth"]["devices"], list)


def test_text_output_and_no_probe(two_units, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["devices", "--no-probe"]) == 0
    text = capsys.readouterr().out
    assert "04b4:1005 trakSTAR at 1-1 serial TS1001" in text
    assert "model" not in text  # not probed
    assert main(["devices"]) == 0
    text = capsys.readouterr().out
    assert "model TRAKSTAR, unit serial 1001, transmitter serial 5001" in text
    assert "depth cameras:" in text


def test_a_unit_that_does_not_answer_is_reported_not_raised(two_units, capsys: pytest.CaptureFixture[str]) -> None:
    two_units.system.units[0].go_silent()
    assert main(["devices", "--json", "--timeout", "0.2"]) == 0
    probe = json.loads(capsys.readouterr().out)["trakstar_usb"]["units"][0]["probe"]
    assert not probe["ok"] and "TrakstarTimeoutError" in probe["error"] and "no complete answer" in probe["error"]


def test_serial_probe(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(devices, "_usb_backend_factory", lambda: usb_rig(1, 1).backend)
    with PtyLink(EmulatedUnit.realtime(2), baud=115200) as link:
        assert main(["devices", "--json", "--serial", link.slave_path]) == 0
    entry = json.loads(capsys.readouterr().out)["trakstar_serial"][0]
    assert entry["port"] == link.slave_path and entry["probe"]["ok"]
    assert entry["probe"]["health"]["attached_ports"] == [0, 1]


def test_serial_probe_failure_exits_1(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(devices, "_usb_backend_factory", lambda: usb_rig(1, 1).backend)
    assert main(["devices", "--serial", "/dev/no-such-tty"]) == 1
    out = capsys.readouterr().out
    assert "probe failed: TransportNotFound: serial /dev/no-such-tty at 115200 baud: cannot open" in out


def test_missing_depth_discovery_is_one_clear_line(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    real = importlib.import_module

    def fake(name: str, *a: object):
        if name == "drivers.depth.discovery":
            raise ImportError("No module named 'drivers.depth.discovery'")
        return real(name, *a)

    monkeypatch.setattr(devices.importlib, "import_module", fake)
    result = devices.list_depth()
    assert result["devices"] == [] and "depth discovery is not available in this build" in result["error"]


def test_selftest_over_usb_reports_the_conventions_and_json(monkeypatch: pytest.MonkeyPatch,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    import time

    from drivers.trakstar.emulator import EmulatedSystem
    from drivers.trakstar.emulator.usb_backend import EmulatedUsbBackend, EmulatedUsbDevice, RealClock
    from drivers.trakstar.motion import Pose, StaticMotion

    # the CLI waits in real time (FBB auto-config's 600 ms): the emulated units run on the real clock
    still = StaticMotion([Pose((150.0 + 9 * s, 20.0, 60.0), (30.0 + 20 * s, 25.0, -40.0)) for s in range(6)])
    system = EmulatedSystem(2, 3, motion=still, origin_ns=time.monotonic_ns())
    backend = EmulatedUsbBackend([EmulatedUsbDevice(u, f"TS{1001 + i}", clock=RealClock(), address=2 + i,
                                                    port_numbers=(i + 1,)) for i, u in enumerate(system.units)])
    monkeypatch.setattr(devices, "_usb_backend_factory", lambda: backend)
    assert main(["devices", "--json", "--selftest", "--stream-s", "0.3"]) == 0
    units = json.loads(capsys.readouterr().out)["trakstar_usb"]["units"]
    for u in units:
        st = u["probe"]["selftest"]
        assert st["ok"] and st["quaternion_convention"] == "conjugate" and st["matrix_convention"] == "manual"
        assert st["records_per_cycle"] == 3 and st["recommended_mode"] == "stream"
        assert [s["port"] for s in st["sensors"]] == [0, 1, 2]


def test_selftest_against_trakstar_emulate_on_a_pty(monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """The dry run the docs describe: `trakstar emulate --pty --still` in one process, `devices --selftest`."""
    import signal
    import subprocess
    import sys

    from drivers.trakstar.emulator.usb_backend import EmulatedUsbBackend

    monkeypatch.setattr(devices, "_usb_backend_factory", lambda: EmulatedUsbBackend([]))
    proc = subprocess.Popen([sys.executable, "-m", "bighand_capture.cli.main", "trakstar", "emulate", "--pty",
                             "--still", "--sensors", "2", "--rate", "240", "--quaternion-convention", "hamilton",
                             "--matrix-convention", "transposed"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), proc.stderr.read() if proc.poll() is not None else path
        assert main(["devices", "--serial", path, "--selftest", "--stream-s", "0.5"]) == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=30)
    text = capsys.readouterr().out
    assert "trakSTAR self-test: unit 0 (serial" in text and ": OK" in text
    assert "MATRIX words: transposed; QUATERNION words: hamilton" in text
    assert "group-stream at 240 Hz" in text and "records per measurement cycle: 3; recommended mode: stream" in text
def test_depth_cameras_in_text_are_readable_lines(two_units, tmp_path, monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """Text mode names each node, what it is and the config that selects it (JSON only with --json)."""
    from drivers.depth.fake_v4l2 import FakeCamera, FakeV4L2

    fake = FakeV4L2()
    fake.add(FakeCamera())  # an SR300: depth node /dev/video0 + metadata node /dev/video1
    denied = fake.add(FakeCamera(path="/dev/video2", meta_path=None, serial="XYZ", usb_path="1-4"))
    denied.permission_denied = True
    fake.write_sysfs(tmp_path)
    monkeypatch.setattr(devices, "_depth_discovery_kw",
                        {"sysfs_root": str(tmp_path), "os_layer": fake, "include_realsense": False})
    assert main(["devices", "--no-probe"]) == 0
    text = capsys.readouterr().out
    depth = text[text.index("depth cameras:"):]
    assert "{" not in depth  # no JSON in text mode
    assert "  /dev/video0  Intel(R) RealSense(TM) SR300\n    USB 8086:0aa5, serial 0123456789AB, at USB port 2-1" in depth
    assert "    depth Z16 640x480@60/30/10" in depth
    assert '    use: [camera] backend = "v4l2", path = "/dev/video0"' in depth
    assert "  /dev/video1" in depth and "UVC metadata node (UVCH)" in depth
    assert "  /dev/video2" in depth and "cannot use it:" in depth and "permission denied" in depth
    assert "no video nodes" not in depth
    assert all(len(line) <= 80 for line in depth.splitlines())


def test_no_v4l2_node_is_said_with_what_to_check(two_units, tmp_path, monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(devices, "_depth_discovery_kw",
                        {"sysfs_root": str(tmp_path / "no-sysfs"), "include_realsense": False})
    assert main(["devices", "--no-probe"]) == 0
    text = capsys.readouterr().out
    assert "V4L2: no video nodes (/dev/video*): no camera on the uvcvideo driver;" in text
    assert "lsmod | grep uvcvideo" in text
    assert "librealsense: no devices" in text
