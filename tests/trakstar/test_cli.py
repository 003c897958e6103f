"""`bighand-capture trakstar decode|emulate`."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest
import serial

from bighand_capture.cli.main import main
from drivers.trakstar import commands as C
from drivers.trakstar.commands import Param
from tests.trakstar.conftest import FIXTURES, load_fixture


def test_decode_fixture_to_json_lines(capsys: pytest.CaptureFixture[str]) -> None:
    name = "group3_position_quaternion_faults"
    _, meta = load_fixture(name)
    rc = main(["trakstar", "decode", str(FIXTURES / f"{name}.bin"), "--format", "position-quaternion", "--group-mode"])
    out, err = capsys.readouterr()
    assert rc == 0
    lines = [json.loads(line) for line in out.splitlines()]
    assert len(lines) == len(meta["records"])
    for got, exp in zip(lines, meta["records"]):
        assert got["port"] == exp["port"] and got["counter"] == exp["counter"] and got["flags"] == exp["flags"]
        assert got["position_mm"] == pytest.approx(exp["position_mm"], abs=1e-9)
        assert got["quaternion"] == pytest.approx(exp["quaternion"], abs=1e-12)
        assert "angles_deg" not in got
    assert "phase errors 2" in err and "group mode ports 0,1,2" in err


def test_decode_angles_without_group_mode(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["trakstar", "decode", str(FIXTURES / "single_position_angles_72in.bin"),
               "--format", "position-angles", "--range-in", "72"])
    out, err = capsys.readouterr()
    assert rc == 0
    first = json.loads(out.splitlines()[0])
    assert set(first) == {"counter", "position_mm", "quaternion", "angles_deg", "flags"}
    assert "phase errors 0" in err


def test_decode_wrong_format_fails_clearly(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(0x80)) * 4)
    assert main(["trakstar", "decode", str(junk), "--format", "position-angles"]) == 1
    assert "no record decoded" in capsys.readouterr().err
    assert main(["trakstar", "decode", str(tmp_path / "nope.bin"), "--format", "position-angles"]) == 2  # a missing input: bad usage
    assert "does not exist" in capsys.readouterr().err


def test_decode_bad_usage(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["trakstar", "decode", "x.bin", "--format", "euler"])
    assert exc.value.code == 2
    assert main(["trakstar", "decode", "x.bin", "--format", "position-angles", "--ports", "0,1"]) == 2


def test_emulate_prints_the_pty_first_and_stops_on_sigterm() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "bighand_capture.cli.main", "trakstar", "emulate", "--pty", "--sensors", "2",
         "--rate", "240", "--motion", str(FIXTURES / "six-sensors-head.csv")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/")
        with serial.Serial(path, 115200, timeout=2.0) as port:
            port.write(C.examine(Param.MODEL_ID))
            assert port.read(10) == b"TRAKSTAR  "
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    assert "stopped" in err


def test_emulate_bad_usage(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["trakstar", "emulate", "--pty", "--sensors", "5"]) == 2
    assert main(["trakstar", "emulate", "--pty", "--rate", "300"]) == 2
    assert "20..255" in capsys.readouterr().err
