"""Every command teaches with --help and refuses bad usage with exit code 2 (DESIGN.md 8)."""

from __future__ import annotations

import pytest

from bighand_capture.cli.main import build_parser, main

COMMANDS = [
    ["run"], ["demo"], ["status"], ["record", "start"], ["record", "stop"], ["mark"], ["devices"],
    ["replay"], ["inspect"], ["recover"], ["export"], ["calibrate"], ["hand", "make"], ["hand", "check"],
    ["trakstar", "decode"], ["trakstar", "emulate"], ["protocol", "next"], ["protocol", "range"], ["coverage"],
]


def test_every_contract_command_is_registered() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    registered = set(sub.choices)
    assert {c[0] for c in COMMANDS} <= registered


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c))
def test_help_exits_zero_and_describes_the_command(command: list[str], capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: bighand-capture " + " ".join(command))
    # more than the bare usage line and -h: a description or options that say what the command does
    assert len(out.splitlines()) > 4


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c))
def test_an_unknown_option_is_bad_usage(command: list[str], capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*command, "--no-such-option"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    # argparse names what is wrong: the unknown option, or first a required argument that is missing
    assert "--no-such-option" in err or "required" in err


def test_no_command_prints_help_and_is_bad_usage(capsys: pytest.CaptureFixture) -> None:
    assert main([]) == 2
    assert "bighand-capture demo" in capsys.readouterr().err
