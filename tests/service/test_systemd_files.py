"""The shipped systemd unit verifies with systemd-analyze, and logs reach journald with their priorities."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bighand_capture.cli.run import _JournalFormatter, stderr_is_journal

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_unit_file_verifies(tmp_path: Path) -> None:
    """Every directive name and value is one systemd knows (only ExecStart's path is made to exist)."""
    text = (ROOT / "systemd" / "bighand-capture.service").read_text()
    assert "ExecStart=/opt/bighand-capture/venv/bin/bighand-capture run" in text
    text = text.replace("/opt/bighand-capture/venv/bin/bighand-capture", sys.executable)
    unit = tmp_path / "bighand-capture.service"
    unit.write_text(text)
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], check=False, capture_output=True, text=True, timeout=60,
                       cwd=tmp_path)
    assert r.returncode == 0 and "bighand-capture.service" not in r.stderr, r.stderr


def test_unit_has_the_watchdog_and_device_settings() -> None:
    lines = {ln.strip() for ln in (ROOT / "systemd" / "bighand-capture.service").read_text().splitlines()}
    for want in ("Type=notify", "NotifyAccess=main", "DevicePolicy=closed", "DeviceAllow=char-usb_device rw",
                 "DeviceAllow=char-ttyUSB rw", "DeviceAllow=char-ttyACM rw", "DeviceAllow=char-video4linux rw",
                 "RuntimeDirectory=bighand-capture",
                 "RestrictAddressFamilies=AF_UNIX AF_NETLINK AF_INET AF_INET6"):
        assert want in lines, want
    assert any(ln.startswith("WatchdogSec=") for ln in lines)


def test_journal_format_prefixes_every_line_with_the_priority() -> None:
    try:
        raise ValueError("boom")
    except ValueError:
        rec = logging.LogRecord("x", logging.ERROR, __file__, 1, "failed\nsecond line", None, sys.exc_info())
    out = _JournalFormatter().format(rec).split("\n")
    assert out[0] == "<3>x: failed" and out[1] == "<3>second line"
    assert all(line.startswith("<3>") for line in out)
    warn = logging.LogRecord("y", logging.WARNING, __file__, 1, "w", None, None)
    assert _JournalFormatter().format(warn) == "<4>y: w"


def test_journal_stream_must_be_this_stderr(tmp_path: Path) -> None:
    with open(tmp_path / "log", "w") as f:
        st = os.fstat(f.fileno())
        assert stderr_is_journal({"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}, fd=f.fileno())
        assert not stderr_is_journal({"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino + 1}"}, fd=f.fileno())
        assert not stderr_is_journal({"JOURNAL_STREAM": "garbage"}, fd=f.fileno())
        assert not stderr_is_journal({}, fd=f.fileno())
