"""`bighand-capture hand make|check`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bighand_capture.cli.main import main
from bighand_capture.hand.shape import HandShape

FIX = Path(__file__).resolve().parents[2] / "fixtures" / "hands"


def test_make_from_template_then_check(tmp_path: Path, capsys) -> None:
    meas = tmp_path / "m.toml"
    assert main(["hand", "make", "--template", "-o", str(meas)]) == 0
    out = tmp_path / "h.toml"
    assert main(["hand", "make", "--measurements", str(meas), "-o", str(out), "--subject", "S09"]) == 0
    assert HandShape.load(out).subject == "S09"
    capsys.readouterr()
    assert main(["hand", "check", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["ok"] and summary["self_test"]["max_joint_error_mm"] < 1e-6
    assert main(["hand", "make", "--measurements", str(meas), "-o", str(out)]) == 1  # exists
    assert "--force" in capsys.readouterr().err


def test_check_fixture_and_errors(tmp_path: Path, capsys) -> None:
    assert main(["hand", "check", str(FIX / "S01-hand.toml")]) == 0
    assert "valid" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text((FIX / "S01-hand.toml").read_text().replace("half_thickness_mm = 8.0", "half_thickness_mm = 80.0", 1))
    assert main(["hand", "check", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "fingers.index.half_thickness_mm" in err and "not plausible" in err
    assert main(["hand", "make"]) == 2
    meas = tmp_path / "m.toml"
    meas.write_text('subject = "x"\nhandedness = "right"\n')
    assert main(["hand", "make", "--measurements", str(meas), "-o", str(tmp_path / "o.toml")]) == 1
    assert "bone_lengths_mm" in capsys.readouterr().err


def _measurements(tmp_path: Path, replace: tuple[str, str]) -> Path:
    from bighand_capture.hand.shape import measurements_template

    text = measurements_template()
    assert replace[0] in text
    meas = tmp_path / "m.toml"
    meas.write_text(text.replace(*replace, 1))
    return meas


@pytest.mark.parametrize(("replace", "named"), [
    (("palm_width_mm = 58.0", "palm_widht_mm = 58.0"), "palm_widht_mm: unknown key"),  # a typo
    (("little = [35.0", "pinky = [35.0"), "bone_lengths_mm.pinky: unknown finger"),
])
def test_make_names_an_unknown_key_and_the_file(tmp_path: Path, capsys, replace: tuple[str, str],
                                                named: str) -> None:
    meas = _measurements(tmp_path, replace)
    assert main(["hand", "make", "--measurements", str(meas), "-o", str(tmp_path / "h.toml")]) == 1
    assert f"{meas}: {named}" in capsys.readouterr().err
    assert not (tmp_path / "h.toml").exists()


def test_make_errors_name_the_file(tmp_path: Path, capsys) -> None:
    """Errors found deep in the checks (a value's type, a shape's plausibility) name the file too."""
    meas = _measurements(tmp_path, ("palm_width_mm = 58.0", 'palm_width_mm = "58"'))
    assert main(["hand", "make", "--measurements", str(meas), "-o", str(tmp_path / "h.toml")]) == 1
    assert f"{meas}: palm_width_mm: expected a number, got '58'" in capsys.readouterr().err
    meas = _measurements(tmp_path, ("index = [43.0", "index = [430.0"))  # checked on the made shape
    assert main(["hand", "make", "--measurements", str(meas), "-o", str(tmp_path / "h.toml")]) == 1
    assert f"{meas}: fingers.index.bone_lengths_mm[0]: 430 mm is not plausible" in capsys.readouterr().err
