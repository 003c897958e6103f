"""The shipped Foxglove layout against what the service really publishes live and writes in recordings.

Truths: the channels a running service (mock devices) advertises over the wire, and the channels and
schemas of a recording it wrote, read back from the MCAP summary; not the schema table both use. The
extension's converter registration is read from its source (foxglove/extension/src/index.ts).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader

from bighand_capture.live.layout import LAYOUT, PanelTopic, layout_topics, panel_topics
from bighand_capture.recording import schemas as S

ROOT = Path(__file__).resolve().parents[2]
EXTENSION = ROOT / "foxglove" / "extension" / "src" / "index.ts"

# what each panel role can show, by schema name (Foxglove's panels; the image panel also shows what an
# installed extension converts to foxglove.RawImage)
ROLE_SCHEMAS = {
    "image": {"foxglove.RawImage", "foxglove.CompressedImage"},
    "calibration": {"foxglove.CameraCalibration"},
    "scene": {"foxglove.SceneUpdate", "foxglove.RawImage", "foxglove.CompressedImage"},
    "transforms": {"foxglove.FrameTransforms"},
    "log": {"foxglove.Log"},
}


def layout_panels() -> list[PanelTopic]:
    return panel_topics(json.loads(LAYOUT.read_text()))


def converters() -> list[tuple[str, str]]:
    """(fromSchemaName, toSchemaName) of every registerMessageConverter call in the extension's source."""
    text = EXTENSION.read_text()
    calls = re.findall(r"registerMessageConverter\(\{(.*?)\}\)", text, re.S)
    out = []
    for call in calls:
        src = re.search(r'fromSchemaName:\s*"([^"]+)"', call)
        dst = re.search(r'toSchemaName:\s*"([^"]+)"', call)
        assert src and dst, f"a converter in {EXTENSION} without literal schema names: {call}"
        out.append((src.group(1), dst.group(1)))
    return out


def field_exists(descriptor: object, path: str) -> bool:
    """Whether message path ``a.b[3]`` names a field chain of ``descriptor`` (indexes only on repeated)."""
    d = descriptor
    for part in path.split("."):
        m = re.fullmatch(r"(\w+)(\[\d+\])?", part)
        if m is None or d is None:
            return False
        f = d.fields_by_name.get(m.group(1))  # type: ignore[attr-defined]
        if f is None or (m.group(2) and not f.is_repeated):
            return False
        d = f.message_type
    return True


def test_the_layout_parser_refuses_a_panel_it_has_no_rule_for() -> None:
    with pytest.raises(ValueError, match="Gauge!x"):
        panel_topics({"configById": {"Gauge!x": {"path": "/status.state"}}})
    with pytest.raises(ValueError, match="imageTopic"):
        panel_topics({"configById": {"Image!x": {"imageMode": {}}}})


def test_the_extensions_converter_matches_the_compressed_depth_schema() -> None:
    assert converters() == [(S.message_class_for(S.TOPIC_DEPTH_COMPRESSED).DESCRIPTOR.full_name, "foxglove.RawImage")]


@pytest.fixture(scope="module")
def published(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[dict[str, str], dict[str, str]]]:
    """(live channels, recorded channels) as {topic: schema name}, from one running service."""
    pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk) is not installed")
    pytest.importorskip("websockets", reason="websockets (dev extra) is not installed")
    from tests.e2e.conftest import wait_for
    from tests.live.fgclient import FoxgloveClient
    from tests.live.test_live_service import Running

    r = Running(tmp_path_factory.mktemp("layout"))
    try:
        with FoxgloveClient(r.url) as c:
            c.wait_channels({S.TOPIC_STATUS})
            live = {t: ch["schemaName"] for t, ch in c.channels.items()}
        r.built.service.record_start("s01", "layout", "schemed", force=True)
        w = r.built.pipeline.recorder.writer  # type: ignore[union-attr]
        wait_for(lambda: w.stats.messages[S.TOPIC_SKELETON] >= 5 and w.stats.messages[S.TOPIC_STATUS] >= 1,
                 what="annotated frames and a status in the recording")
        files = r.built.pipeline.stop_recording("test over")["writer"]["files"]
    finally:
        r.stop()
    recorded: dict[str, str] = {}
    for f in files:
        with open(f, "rb") as fh:
            summary = make_reader(fh).get_summary()
        assert summary is not None
        recorded |= {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    yield live, recorded


def test_every_layout_topic_is_published_live_and_recorded_with_its_panels_schema(
        published: tuple[dict[str, str], dict[str, str]]) -> None:
    live, recorded = published
    panels = layout_panels()
    assert {p.panel.split("!")[0] for p in panels} >= {"Image", "3D", "Plot", "RosOut", "RawMessages"}
    shown_as_raw = {src for src, dst in converters() if dst == "foxglove.RawImage"}
    for p in panels:
        where = f"{LAYOUT.name} {p.panel} ({p.role}) {p.topic}"
        assert p.topic in live, f"{where}: not a live channel"
        assert p.topic in recorded, f"{where}: not in a recording"
        assert live[p.topic] == recorded[p.topic], f"{where}: live {live[p.topic]} vs recorded {recorded[p.topic]}"
        schema = live[p.topic]
        if p.role in ROLE_SCHEMAS:
            ok = ROLE_SCHEMAS[p.role] | (shown_as_raw if p.role == "image" else set())
            assert schema in ok, f"{where}: schema {schema} is not one the panel shows ({sorted(ok)})"
        if p.field_path:
            assert field_exists(S.message_class_for(p.topic).DESCRIPTOR, p.field_path), \
                f"{where}: {schema} has no field {p.field_path}"
    # the full-resolution depth the extension converts is published live and recorded under its schema
    for src in shown_as_raw:
        assert S.TOPIC_DEPTH_COMPRESSED in live and live[S.TOPIC_DEPTH_COMPRESSED] == src
        assert recorded[S.TOPIC_DEPTH_COMPRESSED] == src
    assert set(layout_topics()) <= set(live)
