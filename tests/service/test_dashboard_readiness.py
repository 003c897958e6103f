"""The dashboard's header says whether a recording started now meets the timing figure."""

from __future__ import annotations

import io

from rich.console import Console

from bighand_capture.dashboard.view import render


def _header(timing: dict) -> str:
    buf = io.StringIO()
    Console(file=buf, width=100, color_system=None).print(render({"service": {"state": "running"}, "timing": timing}))
    return "\n".join(buf.getvalue().splitlines()[:3])  # the header panel: the first thing on screen


def test_header_shows_ready_or_how_long_the_warm_up_still_takes() -> None:
    assert "READY" in _header({"ready": True, "warmup_remaining_s": 0.0, "streams": []})
    head = _header({"ready": False, "warmup_remaining_s": 12.2, "streams": []})
    assert "WARMING UP 13 s" in head and "READY" not in head
    # a polled unit: no warm-up would end it, so the header says why it is not ready instead of a countdown
    head = _header({"ready": False, "warmup_remaining_s": 0.0, "polled_units": [0], "streams": []})
    assert "POLLED: NOT TIMING-LOCKED" in head and "WARMING UP" not in head
    assert "WARMING UP 5 s" in _header({"ready": False, "warmup_remaining_s": 4.5, "polled_units": [0], "streams": []})
    assert "timing ?" in _header({})  # an old service without the field: unknown, not "ready"
