"""trakSTAR tools as an operator uses them: a recording's raw channel into a file `trakstar decode`
reads, and a group-mode capture decoded without --group-mode named as such instead of "90 phase errors"
with exit 0."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from bighand_capture.cli.main import main

REPO = Path(__file__).resolve().parents[2]
FIX = REPO / "fixtures" / "trakstar"
sys.path.insert(0, str(REPO / "tests" / "recording"))
from helpers import write_session  # noqa: E402


def test_extract_writes_one_units_reads_in_order(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = tmp_path / "r.mcap"
    _, put = write_session(rec, n_frames=12)
    out = tmp_path / "unit1.bin"
    assert main(["trakstar", "extract", str(rec), "--unit", "1", "-o", str(out)]) == 0
    want = b"".join(data for unit, data, _t in sorted(put["raw"], key=lambda r: r[2]) if unit == 1)
    assert out.read_bytes() == want and len(want) > 0
    err = capsys.readouterr().err
    assert f"wrote {out}: {len(want)} bytes from 12 reads of unit 1" in err
    assert f"bighand-capture trakstar decode {out} --format FORMAT --group-mode --unit 1" in err
    assert main(["trakstar", "extract", str(rec), "--unit", "1", "-o", str(out)]) == 1  # exists: --force
    assert main(["trakstar", "extract", str(rec), "--unit", "5", "-o", str(tmp_path / "u5.bin")]) == 1
    assert "no raw reads of tracker unit 5" in capsys.readouterr().err
    assert not (tmp_path / "u5.bin").exists()


def test_a_group_mode_capture_without_group_mode_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    cap = str(FIX / "group3_position_quaternion.bin")
    assert main(["trakstar", "decode", cap, "--format", "position-quaternion"]) == 1
    err = capsys.readouterr().err
    assert "90 phase errors in 90 records: this is a group-mode capture" in err
    assert "ports 0,1,2): pass --group-mode" in err
    assert main(["trakstar", "decode", cap, "--format", "position-quaternion", "--group-mode"]) == 0
    # a real single-sensor capture is not taken for one
    assert main(["trakstar", "decode", str(FIX / "single_position_angles_72in.bin"), "--format", "position-angles",
                 "--range-in", "72"]) == 0
    assert "group-mode capture" not in capsys.readouterr().err
