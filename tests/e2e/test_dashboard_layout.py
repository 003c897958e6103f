"""The dashboard fits the terminal it is shown in: the compact view fits 80x24 with the alerts and
anything red or amber at the top; the full view has the alerts under the header; counters say since when."""

from __future__ import annotations

import time
from typing import Any

import pytest
from rich.console import Console

from bighand_capture.checks.startup import run_checks
from bighand_capture.service.config import load_config
from bighand_capture.control.socket_protocol import ControlClient
from bighand_capture.dashboard.view import FULL_VIEW_ROWS, render
from bighand_capture.service.factory import build_service
from tests.e2e.conftest import wait_for


@pytest.fixture
def snapshot(make_config) -> dict[str, Any]:
    """A real status snapshot of the demo service while recording, with a mark and an alert."""
    config = load_config(make_config(pace="realtime", loop=True))
    _, loaded = run_checks(config)
    built = build_service(config, loaded.shape, loaded.calibration)
    built.service.start()
    try:
        with ControlClient(config.control.socket) as c:
            c.call("record.start", subject="s01", session="dash")
            wait_for(lambda: (built.pipeline.status()["recording"].get("depth_frames") or 0) > 5, what="frames")
            c.call("mark", text="fist -> open", at_ns=time.monotonic_ns())
            st = c.call("status")
            c.call("record.stop")
    finally:
        built.service.shutdown()
    st["alerts"] = [*st.get("alerts", []),
                    {"level": "red", "key": "sensors.S3.attached", "message": "S3 not attached"}]
    return st


def _lines(renderable: Any, width: int, height: int) -> list[str]:
    console = Console(width=width, height=height, record=True, file=open("/dev/null", "w"))  # noqa: SIM115
    console.print(renderable)
    return console.export_text().rstrip("\n").splitlines()


def test_compact_view_fits_80x24_with_the_alerts_first(snapshot: dict[str, Any]) -> None:
    lines = _lines(render(snapshot, height=24), 80, 24)
    assert len(lines) <= 24, "\n".join(lines)
    text = "\n".join(lines)
    assert text.index("S3 not attached") < text.index("devices:")  # alerts before the sections
    assert "sensors: 5 of 6 ok; check S3" in text
    assert "hand S01" in text and "last mark" in text and "fist -> open" in text


def test_full_view_when_there_is_room(snapshot: dict[str, Any]) -> None:
    full = _lines(render(snapshot, height=FULL_VIEW_ROWS), 150, FULL_VIEW_ROWS)
    text = "\n".join(full)
    assert len(full) <= FULL_VIEW_ROWS
    assert text.index("S3 not attached") < text.index("devices (counters since the service started)")
    assert "timing (since the last record start/stop)" in text and "records lost" in text
    assert "frame->annotation p50" in text
