"""What the shipped Foxglove layout (foxglove/bighand-layout.json) subscribes to, panel by panel.

Read by the test that checks the layout against the channels the service publishes live and writes in
recordings (tests/live/test_layout.py), and by bench/live.py (the "layout" client subscribes to exactly
these topics). Panel kinds are read by rule; a kind without a rule is an error, so a panel added to the
layout is checked too, not skipped. Only what a panel *reads* counts (the 3-D panel's ``publish`` topics
are for clicking in the scene, and the layout does not use them).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bighand_capture.recording.schemas import TOPIC_TF

LAYOUT = Path(__file__).resolve().parents[2] / "foxglove" / "bighand-layout.json"


@dataclass(frozen=True)
class PanelTopic:
    """One topic a panel reads: ``role`` says what for (image, calibration, scene, plot, log, message);
    ``field_path`` is the message path after the topic (``sensor_gap_ns[0]``), empty for whole messages;
    ``shown`` False for a topic the panel names but hides (Foxglove does not subscribe to it)."""

    panel: str
    role: str
    topic: str
    field_path: str = ""
    shown: bool = True


def _split_path(value: str) -> tuple[str, str]:
    """"/hand/annotation.sensor_gap_ns[0]" -> ("/hand/annotation", "sensor_gap_ns[0]") (topics have no dot)."""
    topic, _, field = value.partition(".")
    return topic, field


def panel_topics(layout: dict[str, Any]) -> list[PanelTopic]:
    """Every topic each panel of ``layout`` (a parsed Foxglove layout) reads; ValueError for an unknown
    panel kind or a panel without the topic its kind needs."""
    out: list[PanelTopic] = []
    for panel, cfg in layout["configById"].items():
        kind = panel.split("!", 1)[0]
        if kind in ("Image", "3D"):
            if kind == "Image":
                mode = cfg.get("imageMode", {})
                if not mode.get("imageTopic"):
                    raise ValueError(f"layout panel {panel}: no imageMode.imageTopic")
                out.append(PanelTopic(panel, "image", mode["imageTopic"]))
                if mode.get("calibrationTopic"):
                    out.append(PanelTopic(panel, "calibration", mode["calibrationTopic"]))
            out += [PanelTopic(panel, "scene", t, shown=v.get("visible", True)) for t, v in cfg.get("topics", {}).items()]
            out.append(PanelTopic(panel, "transforms", TOPIC_TF))  # both read every foxglove.FrameTransforms topic
        elif kind == "Plot":
            for p in cfg.get("paths", []):
                topic, field = _split_path(p["value"])
                out.append(PanelTopic(panel, "plot", topic, field))
        elif kind == "RosOut":
            out.append(PanelTopic(panel, "log", cfg["topicToRender"]))
        elif kind == "RawMessages":
            topic, field = _split_path(cfg["topicPath"])
            out.append(PanelTopic(panel, "message", topic, field))
        else:
            raise ValueError(f"layout panel {panel}: kind {kind!r} has no rule in bighand_capture/live/layout.py")
    return out


def layout_topics(path: Path = LAYOUT) -> list[str]:
    """The topics the layout at ``path`` subscribes to, sorted (what a Foxglove client with it asks for)."""
    return sorted({p.topic for p in panel_topics(json.loads(path.read_text())) if p.shown})
