"""The operator's dashboard: one status snapshot rendered as rich tables, coloured by the alert thresholds.

``render(status, height)`` returns a rich renderable; ``status --watch`` refreshes it in a ``rich.live.Live``.
The full view needs ~``FULL_VIEW_ROWS`` rows; on a smaller terminal (80x24 included) a compact view shows the
header, the alerts and one line per section, anything red or amber first. Counters are labelled with what
they count since: devices since the service started, timing/sync/IK since the last record start or stop
(the processor restarts with each recording, so a take's figures are its own).
Colours come from ``status.assess`` (the same thresholds the service logs alerts with), so what turns
red on screen is what the journal reports.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from rich.console import Group
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from bighand_capture.protocol.panel import protocol_panel
from bighand_capture.service.status import AMBER, OK, RED, level_of

STYLE = {OK: "green", AMBER: "yellow", RED: "bold red"}
FULL_VIEW_ROWS = 73  # what the full view takes with two units, six sensors, a few alerts and the protocol panel


def _fmt(v: Any, spec: str = "", none: str = "-") -> str:
    if v is None:
        return none
    if isinstance(v, bool):
        return "yes" if v else "no"
    try:
        return format(v, spec)
    except (TypeError, ValueError):
        return str(v)


def _cell(text: str, level: str) -> Text:
    return Text(text, style=STYLE[level])


def _bytes_mb(n: Any) -> str:
    return "-" if n is None else f"{n / 1e6:.1f}"


def readiness(timing: dict[str, Any]) -> Text:
    """The header's timing word, where nobody can miss it: "ready" (every clock timing-locked: a recording
    started now meets the timing figure from its first frame) or "warming up N s" (record start waits)."""
    if "ready" not in timing:
        return Text("timing ?", style="dim")
    if timing["ready"]:
        return Text(" READY ", style="bold black on green")
    if timing.get("polled_units") and not timing.get("warmup_remaining_s"):
        # a polled unit never meets the timing figure: no warm-up would end this (record start --force)
        return Text(" POLLED: NOT TIMING-LOCKED ", style="bold black on yellow")
    left = math.ceil(timing.get("warmup_remaining_s") or 1.0)
    return Text(f" WARMING UP {left} s ", style="bold black on yellow")


def live_latency_line(timing: dict[str, Any], alerts: list[dict[str, Any]]) -> Text:
    """The live residual-latency estimate (calibration/live_latency.py) in one line: amber when its interval
    excludes 0 by more than the threshold (the calibration's camera latency disagrees with the data)."""
    live = timing.get("live_latency")
    if not live:
        return Text("live latency: not computed", style="dim")
    state = live.get("state")
    if live.get("residual_latency_us") is None:
        why = {"warming_up": f"collecting ({live.get('blocks')} blocks)",
               "insufficient_motion": f"too little fingertip motion ({_fmt(live.get('motion_mm_s'), '.0f')} mm/s)"}
        return Text(f"live latency: {why.get(state, state)}", style="dim")
    lo, hi = live.get("ci95_us") or (None, None)
    word = "DISAGREES with the calibration" if live.get("disagrees") else "agrees with the calibration"
    return Text(f"live latency: residual {live['residual_latency_us']:+.0f} us (95% {lo:+.0f}..{hi:+.0f}) over "
                f"{_fmt(live.get('window_s'), '.0f')} s, {word} (threshold {_fmt(live.get('threshold_us'), '.0f')} us)",
                style=STYLE[level_of(alerts, "timing.live_latency")])


def _model_line(status: dict[str, Any]) -> Text:
    """The hand model and calibration in use, the last mark, frame->annotation latency."""
    model = status.get("model") or {}
    mark = status.get("last_mark")
    lat = status.get("latency_ms") or {}
    line = Text()
    line.append(f"hand {model.get('hand_subject') or '?'}  calibration rms {_fmt(model.get('calibration_rms_px'), '.2f')} px  ")
    line.append(f"frame->annotation p50 {_fmt(lat.get('p50'), '.0f')} p99 {_fmt(lat.get('p99'), '.0f')} ms  ")
    if mark:  # a line of its own: it must not wrap mid-phrase on an 80-column terminal
        line.append(f"\nlast mark {mark['into_recording_s']:.1f} s into {mark['session']}: {mark['text']}")
    return line


def _header(status: dict[str, Any]) -> Text:
    svc = status.get("service", {})
    rec = status.get("recording", {})
    head = Text()
    head.append("bighand-capture ", style="bold")
    head.append(f"{svc.get('state', '?')}  ", style=STYLE[OK if svc.get("state") == "running" else AMBER])
    head.append_text(readiness(status.get("timing", {})))
    head.append(f"  {svc.get('devices_mode', '?')} devices  uptime {_fmt(svc.get('uptime_s'), '.0f')} s  ")
    if rec.get("active"):
        head.append(f"REC {rec.get('subject')}/{rec.get('session')} ({rec.get('mode')}) "
                    f"{_fmt(rec.get('duration_s'), '.0f')} s", style="bold red")
    else:
        head.append("not recording", style="dim")
    head.append("\n")
    head.append_text(_model_line(status))
    return head


def _alerts(alerts: list[dict[str, Any]], limit: int) -> Text:
    al = Text()
    ordered = sorted(alerts, key=lambda a: a["level"] != RED)  # red first
    for a in ordered[:limit]:
        al.append(("RED   " if a["level"] == RED else "AMBER ") + a["message"] + "\n", style=STYLE[a["level"]])
    if len(ordered) > limit:
        al.append(f"... and {len(ordered) - limit} more\n", style="yellow")
    if not alerts:
        al.append("no alerts", style="green")
    return al


def _stopped_on_error(rec: dict[str, Any]) -> str:
    """``; stopped on an error: REASON`` when the last recording ended on one (said until the next start)."""
    err = (rec.get("last_session") or {}).get("error")
    return f"; stopped on an error: {err}" if err and not rec.get("active") else ""


def render_compact(status: dict[str, Any]) -> Group:
    """The dashboard for a small terminal (80x24): header, alerts, one line per section."""
    alerts = status.get("alerts", [])
    lines = [Panel(_header(status)), Panel(_alerts(alerts, 6), title="alerts")]
    devs = status.get("devices", [])
    bad = [d for d in devs if level_of(alerts, f"devices.{d.get('name')}") != OK or d.get("state") != "streaming"]
    dev = Text("devices: ")
    for d in bad + [d for d in devs if d not in bad]:
        name = d.get("name", "?")
        lv = level_of(alerts, f"devices.{name}")
        dev.append(f"{name} {d.get('state')} {_fmt(d.get('rate_hz'), '.0f')}/{_fmt(d.get('expected_hz'), '.0f')} Hz  ",
                   style=STYLE[lv])
    sensors = status.get("sensors", [])
    sen_bad = [s.get("name", "?") for s in sensors if level_of(alerts, f"sensors.{s.get('name')}") != OK]
    sen = Text(f"sensors: {len(sensors) - len(sen_bad)} of {len(sensors)} ok" +
               (f"; check {', '.join(sen_bad)}" if sen_bad else ""), style=STYLE[RED if sen_bad else OK])
    sync, ik, rec = status.get("sync", {}), status.get("ik", {}), status.get("recording", {})
    gap = sync.get("gap_us") or {}
    syn = Text(f"sync (this take): {_fmt(sync.get('paired'))}/{_fmt(sync.get('frames'))} paired, gap p99 "
               f"{_fmt(gap.get('p99'), '.0f')} us;  IK valid {_fmt(ik.get('valid_pct'), '.1f')} %",
               style=STYLE[max((level_of(alerts, k) for k in ("sync", "ik")), key=[OK, AMBER, RED].index)])
    tl = rec.get("time_left_s")
    rc = Text(f"recording: {Path(rec.get('file') or '-').name}  disk left {_fmt(None if tl is None else tl / 60, '.0f')} min"
              if rec.get("active") else "recording: off" + ("; the last one stopped on an error (alerts)" if _stopped_on_error(rec) else ""),
              style=STYLE[level_of(alerts, "recording")])
    return Group(*lines, dev, sen, syn, live_latency_line(status.get("timing", {}), alerts), rc)


def render(status: dict[str, Any], height: int | None = None) -> Group:
    """All sections of the dashboard for one snapshot; the compact view when ``height`` (terminal rows)
    is below what the full view needs."""
    if height is not None and height < FULL_VIEW_ROWS:
        return render_compact(status)
    alerts = status.get("alerts", [])
    rec = status.get("recording", {})
    head = _header(status)

    dev = Table(title="devices (counters since the service started)", expand=True, title_justify="left")
    for col in ("device", "state", "rate Hz", "expected", "drops", "reconnects", "overflow"):
        dev.add_column(col, justify="right" if col not in ("device", "state") else "left")
    for d in status.get("devices", []):
        name = d.get("name", "?")
        lv_state = level_of(alerts, f"devices.{name}.state")
        dev.add_row(name, _cell(str(d.get("state")), lv_state),
                    _cell(_fmt(d.get("rate_hz"), ".1f"), level_of(alerts, f"devices.{name}.rate")),
                    _fmt(d.get("expected_hz"), ".0f"),
                    _cell(_fmt(d.get("drops")), level_of(alerts, f"devices.{name}.drops")),
                    _cell(_fmt(d.get("reconnects")), level_of(alerts, f"devices.{name}.reconnects")),
                    _cell(_fmt(d.get("overflow")), RED if d.get("overflow") else OK))

    sen = Table(title="sensors", expand=True, title_justify="left")
    for col in ("sensor", "unit:port", "attached", "saturated", "out of range", "quality", "unhealthy"):
        sen.add_column(col, justify="left" if col == "sensor" else "right")
    for s in status.get("sensors", []):
        n = s.get("name", "?")
        sen.add_row(n, f"{s.get('unit')}:{s.get('port')}",
                    _cell(_fmt(s.get("attached")), level_of(alerts, f"sensors.{n}.attached")),
                    _cell(_fmt(s.get("saturated")), level_of(alerts, f"sensors.{n}.saturated")),
                    _cell(_fmt(s.get("out_of_range")), level_of(alerts, f"sensors.{n}.out_of_range")),
                    _cell(_fmt(s.get("quality")), level_of(alerts, f"sensors.{n}.quality")),
                    _fmt(s.get("unhealthy_records")))

    timing = status.get("timing", {})
    tim = Table(title="timing (since the last record start/stop)", expand=True, title_justify="left")
    for col in ("stream", "locked", "drift ppm", "uncertainty us", "records lost", "resets"):
        tim.add_column(col, justify="left" if col == "stream" else "right")
    for st in timing.get("streams", []):
        n = st.get("name", "?")
        locked = f"polled {_fmt(st.get('records_per_s'), '.0f')}/s" if st.get("polled") else _fmt(st.get("locked"))
        tim.add_row(n, _cell(locked, level_of(alerts, f"timing.{n}.locked")),
                    _cell(_fmt(st.get("drift_ppm"), ".1f"), level_of(alerts, f"timing.{n}.drift")),
                    _fmt(st.get("uncertainty_us"), ".1f"), _fmt(st.get("lost")), _fmt(st.get("resets")))
    tim.caption = (f"offset between units: {_fmt(timing.get('unit_offset_us'), '.1f')} us; records lost: missing "
                   f"report counters; devices' drops: gap events (tracker) or frames (camera) since start")

    sync = status.get("sync", {})
    gap = sync.get("gap_us") or {}
    syn = Table(title="sync (since the last record start/stop)", expand=True, title_justify="left")
    for col in ("frames", "paired", "gap p50 us", "gap p99 us", "gap max us", "rejected"):
        syn.add_column(col, justify="right")
    rej = ", ".join(f"{k} {v}" for k, v in (sync.get("rejected") or {}).items() if v) or "none"
    syn.add_row(_fmt(sync.get("frames")), _cell(_fmt(sync.get("paired")), level_of(alerts, "sync.paired")),
                _fmt(gap.get("p50"), ".0f"), _cell(_fmt(gap.get("p99"), ".0f"), level_of(alerts, "sync.gap")),
                _fmt(gap.get("max"), ".0f"), rej)

    ik = status.get("ik", {})
    res = ik.get("residual_mm") or {}
    ikt = Table(title="IK (since the last record start/stop)", expand=True, title_justify="left")
    for col in ("frames", "valid %", "residual p50 mm", "residual p99 mm", "invalid"):
        ikt.add_column(col, justify="right")
    inv = ", ".join(f"{k} {v}" for k, v in (ik.get("invalid") or {}).items() if v) or "none"
    ikt.add_row(_fmt(ik.get("frames")), _cell(_fmt(ik.get("valid_pct"), ".1f"), level_of(alerts, "ik.valid")),
                _fmt(res.get("p50"), ".2f"), _cell(_fmt(res.get("p99"), ".2f"), level_of(alerts, "ik.residual")),
                inv)

    rc = Table(title="recording", expand=True, title_justify="left")
    for col in ("file", "duration s", "MB", "MB/s", "free disk GB", "time left min", "writer overflow"):
        rc.add_column(col, justify="left" if col == "file" else "right")
    if rec.get("active"):
        tl = rec.get("time_left_s")
        rc.add_row(str(rec.get("file") or "-"), _fmt(rec.get("duration_s"), ".0f"), _bytes_mb(rec.get("bytes")),
                   _fmt(rec.get("mb_per_s"), ".2f"),
                   _fmt(None if rec.get("free_disk_mb") is None else rec["free_disk_mb"] / 1024, ".1f"),
                   _cell(_fmt(None if tl is None else tl / 60, ".0f"), level_of(alerts, "recording.time_left")),
                   _cell(_fmt(rec.get("overflow", 0)), level_of(alerts, "queues.writer")))
    else:
        last = rec.get("last_session") or {}
        rc.add_row(_cell(f"(not recording; last: {last.get('file') or '-'}){_stopped_on_error(rec)}",
                         level_of(alerts, "recording.stopped_on_error")), "-", "-", "-", "-", "-", "-")

    q = status.get("queues", {})
    qline = Text("queues: " + "  ".join(
        f"{n} {v.get('depth')}/{v.get('capacity')} overflow {v.get('overflow')}" for n, v in q.items()),
        style=STYLE[level_of(alerts, "queues")])
    proto = protocol_panel(status.get("protocol"))  # the capture protocol's coverage (docs/PROTOCOL.md)
    # the alerts right under the header: what needs doing is read first
    return Group(Panel(head), Panel(_alerts(alerts, 8), title="alerts"), dev, sen, tim,
                 live_latency_line(timing, alerts), syn, ikt, rc,
                 *([proto] if proto else []), qline)
