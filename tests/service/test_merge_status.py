"""Arrival merge order, alert thresholds, dashboard rendering."""

from __future__ import annotations

import io

from rich.console import Console

from bighand_capture.dashboard.view import render
from bighand_capture.service.merge import ArrivalMerger
from bighand_capture.service.status import RED, Thresholds, assess, level_of


def test_merge_releases_in_arrival_order_whatever_the_delivery_order() -> None:
    m = ArrivalMerger(3)
    out = []
    # device 2 delivers late (its items come after later items of devices 0 and 1)
    for dev, t in [(0, 10), (1, 11), (0, 20), (1, 21), (2, 5), (2, 15), (0, 30), (1, 31), (2, 25), (2, 35)]:
        out += m.push(dev, t, (dev, t))
    out += m.flush()
    assert [t for _, t in out] == sorted(t for _, t in out)
    assert m.late == 0


def test_merge_does_not_wait_for_a_stalled_device() -> None:
    m = ArrivalMerger(2, stall_ns=100)
    m.push(1, 0, "b0")
    released = []
    for t in range(10, 400, 10):
        released += m.push(0, t, t)
    assert released[0] == "b0" and 250 in released  # device 1 silent for > 100 ns: no longer waited for


def _status(**over: object) -> dict:
    st = {
        "devices": [{"name": "tracker0", "state": "streaming", "rate_hz": 719.0, "expected_hz": 720.0, "drops": 0,
                     "reconnects": 0, "overflow": 0},
                    {"name": "camera", "state": "streaming", "rate_hz": 50.0, "expected_hz": 60.0, "drops": 2,
                     "reconnects": 1, "overflow": 0}],
        "sensors": [{"name": "S1", "unit": 0, "port": 0, "attached": False, "saturated": False, "out_of_range": True,
                     "quality": 500, "unhealthy_records": 3}],
        "timing": {"streams": [{"name": "tracker0", "locked": True, "drift_ppm": 12.0, "uncertainty_us": 3.0}],
                   "unit_offset_us": 400.0},
        "sync": {"frames": 1000, "paired": 950, "rejected": {"tracker_gap": 5}, "gap_us": {"p50": 200, "p99": 698, "max": 700}},
        "ik": {"frames": 950, "valid": 900, "valid_pct": 94.7, "invalid": {}, "residual_mm": {"p50": 0, "p99": 6, "max": 7}},
        "queues": {"sync": {"capacity": 10, "depth": 0, "overflow": 0}, "writer": {"capacity": 10, "depth": 3, "overflow": 7}},
        "recording": {"active": True, "subject": "s01", "session": "a", "mode": "random", "file": "/x.mcap",
                      "duration_s": 10, "bytes": 5e6, "mb_per_s": 1.0, "free_disk_mb": 100.0, "time_left_s": 100.0,
                      "overflow": 7},
        "service": {"state": "running", "devices_mode": "mock", "uptime_s": 3},
    }
    st.update(over)
    return st


def test_assess_flags_what_a_lab_would() -> None:
    alerts = assess(_status(), Thresholds())
    keys = {a["key"]: a["level"] for a in alerts}
    assert keys["devices.camera.rate"] == RED  # 50 of 60 Hz
    assert keys["sensors.S1.attached"] == RED and keys["sensors.S1.quality"] == RED
    assert keys["sensors.S1.out_of_range"] == "amber"
    assert keys["timing.unit_offset"] == RED
    assert keys["sync.gap"] == "amber" and keys["sync.paired"] == "amber"
    assert keys["ik.valid"] == "amber" and keys["ik.residual"] == RED
    assert keys["queues.writer.overflow"] == RED and keys["recording.time_left"] == RED
    assert "devices.tracker0.rate" not in keys
    assert keys["devices.camera.drops"] == "amber"
    # percentages are not judged on the first frames of a stream
    early = assess(_status(sync={"frames": 10, "paired": 5, "rejected": {}, "gap_us": {}}))
    # nearest-record gaps at 720 Hz are uniform on [0, 694] us: a healthy p99 of ~687 us is not an alert
    healthy = assess(_status(sync={"frames": 1000, "paired": 1000, "rejected": {},
                                   "gap_us": {"p50": 347, "p99": 687, "max": 694}}))
    assert "sync.gap" not in {a["key"] for a in healthy}
    assert "sync.paired" not in {a["key"] for a in early}
    assert alerts[0]["level"] == RED
    assert level_of(alerts, "sensors.S1") == RED and level_of(alerts, "devices.tracker0") == "ok"


def test_dashboard_renders_every_section() -> None:
    st = _status()
    st["alerts"] = assess(st)
    buf = io.StringIO()
    Console(file=buf, width=160, color_system=None).print(render(st))
    text = buf.getvalue()
    for word in ("devices", "sensors", "timing", "sync", "IK", "recording", "alerts", "REC s01/a", "tracker_gap 5",
                 "offset between units: 400.0 us"):
        assert word in text, word
    # and a status with nothing yet (service just started) renders too
    Console(file=io.StringIO(), width=100).print(render({"service": {"state": "starting"}}))


def test_a_unit_whose_self_test_could_not_settle_its_conventions_is_red() -> None:
    hw = {"name": "tracker", "state": "streaming", "rate_hz": 720.0, "expected_hz": 720.0, "drops": 0,
          "reconnects": 0, "unit0_selftest": "ok", "unit0_conventions_unknown": False,
          "unit1_selftest": "problems", "unit1_conventions_unknown": True}
    keys = {a["key"]: a["level"] for a in assess(_status(devices=[hw]))}
    assert keys["devices.tracker.unit1.conventions"] == RED and keys["devices.tracker.unit1.selftest"] == "amber"
    assert "devices.tracker.unit0.conventions" not in keys and "devices.tracker.unit0.selftest" not in keys
