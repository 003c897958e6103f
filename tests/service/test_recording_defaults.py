"""One chunk-compression default everywhere: the parser's, the shipped systemd config's and the demo's,
the one the whole-service CPU figure was measured with (docs/FORMAT.md, lz4)."""

from __future__ import annotations

import tomllib
from pathlib import Path

from bighand_capture.service.config import load_config, parse_config

ROOT = Path(__file__).resolve().parents[2]


def test_the_default_is_the_shipped_and_the_measured_one(tmp_path: Path) -> None:
    doc = tomllib.loads((ROOT / "systemd" / "bighand-capture.toml").read_text())
    shipped = doc["recording"].pop("compression")
    default = parse_config(doc, base_dir=tmp_path).recording.compression
    assert default == shipped == "lz4"
    assert load_config(ROOT / "fixtures" / "demo" / "config.toml").recording.compression == default
    # the figure the README gives for the whole service was measured with this setting
    import json

    assert json.loads((ROOT / "bench" / "results" / "service.json").read_text())["compression"] == default
