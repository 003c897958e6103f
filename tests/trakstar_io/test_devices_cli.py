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
    assert "warning 32 (FBB address 1): sensor saturated" in p1["health"]["problems"]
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
