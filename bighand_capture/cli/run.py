"""``bighand-capture run``: the capture service in the foreground (what systemd runs)."""

from __future__ import annotations

import argparse
import logging
import os
import tomllib
from pathlib import Path

from bighand_capture.calibration.file import Calibration
from bighand_capture.cli.errors import CliError, UsageError
from bighand_capture.hand.shape import HandShape
from bighand_capture.checks.startup import StartupError, run_checks
from bighand_capture.service.config import (
    DEFAULT_CONFIG_PATH,
    Config,
    ConfigError,
    load_config,
)
from bighand_capture.service.factory import build_service

DESCRIPTION = """\
Run the capture service in the foreground until SIGTERM/SIGINT: a reader thread per device, sync + IK,
the MCAP writer, and the control socket that `status`, `record` and `mark` talk to.

Start-up checks run first (devices present, hand model and calibration valid, recording directory
writable, enough free disk, socket directory); if any fails the service exits 1 listing what to fix.
Under systemd (Type=notify) it reports READY/STATUS/WATCHDOG/STOPPING. SIGTERM finishes the open
recording (summary + index) within seconds; SIGHUP re-reads the config (log level now; hand model and
calibration at the next `record start`). Logs go to stderr (journald keeps the levels).

The config is --config PATH, else $BIGHAND_CAPTURE_CONFIG, else /etc/bighand-capture/bighand-capture.toml.
"""


class _JournalFormatter(logging.Formatter):
    """Prefix each line with the syslog priority <N> so journald keeps the level (sd-daemon(3))."""

    PRIO = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}

    def format(self, record: logging.LogRecord) -> str:
        prio = f"<{self.PRIO.get(record.levelno, 6)}>"
        text = f"{record.name}: {record.getMessage()}" + (
            "\n" + self.formatException(record.exc_info) if record.exc_info else "")
        # journald splits on newlines: every line of a traceback carries the priority, not only the first
        return "\n".join(prio + line for line in text.split("\n"))


def stderr_is_journal(environ: dict[str, str] | None = None, fd: int = 2) -> bool:
    """True when ``fd`` is the journal stream systemd connected ($JOURNAL_STREAM is "DEV:INODE" of it).

    Checking the device and inode (systemd.exec(5)) rather than only the variable: a shell started from a
    service inherits $JOURNAL_STREAM, and its redirected stderr must keep the plain format."""
    value = (os.environ if environ is None else environ).get("JOURNAL_STREAM", "")
    try:
        dev, ino = (int(x) for x in value.split(":"))
        st = os.fstat(fd)
    except (ValueError, OSError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


def setup_logging(level: str) -> None:
    """Under systemd (stderr is $JOURNAL_STREAM) log with syslog priority prefixes, else keep the CLI format."""
    root = logging.getLogger()
    root.setLevel(level)
    if stderr_is_journal():
        for h in root.handlers:
            h.setFormatter(_JournalFormatter())


def load_model_files(config: Config) -> tuple[HandShape, Calibration, dict[str, bytes]]:
    """Load ``config``'s hand shape and calibration for a SIGHUP reload, with the exact file bytes parsed.

    The bytes are what the recordings made with this model attach (replay re-annotates from them), so they
    are read once and parsed from memory: a file edited again meanwhile cannot make the two disagree.
    Raises ValueError naming the file, or the loaders' errors naming the field."""
    files: dict[str, bytes] = {}
    docs: dict[str, dict[str, object]] = {}
    for name, path in (("hand.toml", config.hand.shape), ("calibration.toml", config.hand.calibration)):
        try:
            files[name] = Path(path).read_bytes()
            docs[name] = tomllib.loads(files[name].decode("utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{path}: {exc}") from None
    shape = HandShape.from_dict(docs["hand.toml"], source=str(config.hand.shape))
    calibration = Calibration.from_dict(docs["calibration.toml"], source=str(config.hand.calibration))
    return shape, calibration, files


def cmd_run(args: argparse.Namespace) -> int:
    path = args.config or os.environ.get("BIGHAND_CAPTURE_CONFIG") or str(DEFAULT_CONFIG_PATH)
    try:
        config = load_config(path)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    setup_logging(args.log_level if args.log_level != "INFO" else config.service.log_level)
    try:
        results, loaded = run_checks(config)
    except StartupError as exc:
        raise CliError(str(exc)) from None
    log = logging.getLogger("bighand_capture.run")
    for r in results:
        log.info("check %s: %s", r.name, r.message)
    built = build_service(config, loaded.shape, loaded.calibration)
    service = built.service

    def reload(new_config: Config) -> None:
        shape, calibration, files = load_model_files(new_config)  # raises: the service keeps the running model
        service.pending_model = (shape, calibration)
        service.pending_files = files
        log.info("hand model %s and calibration %s loaded; used from the next record start",
                 new_config.hand.shape, new_config.hand.calibration)

    service.on_reload = reload
    service.install_signal_handlers()
    try:
        service.run()
    except OSError as exc:  # e.g. the control socket cannot be created
        raise CliError(f"cannot start: {exc}") from None
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("run", help="run the capture service in the foreground (systemd runs this)",
                              formatter_class=argparse.RawDescriptionHelpFormatter, description=DESCRIPTION,
                              epilog="examples:\n  bighand-capture run --config /etc/bighand-capture/bighand-capture.toml\n"
                                     "  bighand-capture run --config fixtures/demo/config.toml   # mock devices, no hardware")
    p.add_argument("--config", metavar="PATH", help="service config (TOML; see systemd/bighand-capture.toml)")
    p.set_defaults(func=cmd_run)

