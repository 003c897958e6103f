"""The coverage panel of ``status --watch``: pairs done, viewpoint regions, current pose, the next prompt.

Rendered from the status snapshot's ``protocol`` section (protocol.service.ProtocolService.snapshot), so
the same numbers are on the control socket, in the recording (/protocol/coverage) and on screen.
"""

from __future__ import annotations

from typing import Any

from rich.panel import Panel
from rich.text import Text


def _bar(done: int, total: int, width: int = 24) -> str:
    n = 0 if total <= 0 else round(width * done / total)
    return "#" * n + "." * (width - n)


def protocol_panel(section: dict[str, Any] | None) -> Panel | None:
    """The panel for one snapshot's ``protocol`` section; None when the service has none to show."""
    if not section or section.get("subject") is None:
        return None
    t = Text()
    state = "counting" if section.get("active") else "not recording (last subject shown)"
    t.append(f"subject {section['subject']}  mode {section.get('mode')}  session {section.get('session', '-')}  "
             f"[{state}]\n", style="bold")
    pd, pt = section.get("pairs_done", 0), section.get("pairs_total", 496)
    rf, rt = section.get("regions_filled", 0), section.get("regions_total", 16)
    ef = section.get("egocentric_regions_filled", 0)
    ab, at = section.get("angle_bins_filled", 0), section.get("angle_bins_total", 0)
    t.append(f"pairs    {_bar(pd, pt)} {pd}/{pt}  ({section.get('transitions', 0)} transitions, "
             f"{section.get('too_slow', 0)} too slow)\n")
    t.append(f"regions  {_bar(rf, rt)} {rf}/{rt} third person, {ef}/{rt} egocentric\n")
    t.append(f"angles   {_bar(ab, at)} {ab}/{at} dof bins (random mode)\n")
    cur = section.get("current") or {}
    pose = cur.get("pose_name") or "between poses"
    view = "-" if cur.get("yaw_deg") is None else f"yaw {cur['yaw_deg']:+.0f} pitch {cur.get('pitch_deg'):+.0f} deg"
    t.append(f"now      {pose} (held: {cur.get('held', '-')}), region {cur.get('region', '-')}, {view}\n")
    lt = section.get("last_transition")
    if lt:
        t.append(f"last     {lt['a']} -> {lt['b']} (frames {lt['start_frame']}..{lt['end_frame']})\n")
    nxt = section.get("next") or {}
    t.append("NEXT     ", style="bold")
    t.append(str(nxt.get("prompt", "-")), style="bold cyan")
    if section.get("save_error"):
        t.append(f"\ncoverage not saved: {section['save_error']}", style="bold red")
    return Panel(t, title="capture protocol")
