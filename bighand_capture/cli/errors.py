"""Errors a command raises to end with a message and the contract's exit code."""

from __future__ import annotations

from pathlib import Path


class CliError(Exception):
    """The command failed (exit code 1); the message says what went wrong and what to do."""

    exit_code = 1


class UsageError(CliError):
    """The command was called wrongly (exit code 2)."""

    exit_code = 2


def refuse_overwrite(path: Path, force: bool) -> None:
    """The one rule of every command that writes a named output file: an existing one needs --force.

    ``hand make``, ``calibrate``, ``replay`` and ``recover`` all refuse with this message and exit 1
    (the command line is well formed; it would destroy an earlier result). A directory where a file
    is wanted is bad usage (exit 2).
    """
    if path.is_dir():
        raise UsageError(f"{path} is a directory: name the output file")
    if path.exists() and not force:
        raise CliError(f"{path} exists (pass --force to overwrite it)")


def require_file(path: Path, what: str = "") -> Path:
    """An input file named on the command line: bad usage (exit 2) when it names nothing or a directory.

    One rule for every command (``inspect``, ``export``, ``replay``, ``recover``, ``calibrate``,
    ``hand``, ``trakstar decode``): the argument is wrong, not the file's content.
    """
    label = f"{what} {path}" if what else str(path)
    if path.is_dir():
        raise UsageError(f"{label} is a directory, not a file")
    if not path.exists():
        raise UsageError(f"{label} does not exist")
    return path
