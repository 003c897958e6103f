"""The ``[live]`` config section: off by default, loopback 127.0.0.1:8765, every bad value named."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest

from bighand_capture.service.config import ConfigError, parse_config

EXAMPLE = Path(__file__).resolve().parents[2] / "systemd" / "bighand-capture.toml"


def example() -> dict:
    return tomllib.loads(EXAMPLE.read_text())


def test_live_defaults_off_on_loopback_8765() -> None:
    d = example()
    d.pop("live", None)
    live = parse_config(d).live
    assert (live.enabled, live.host, live.port) == (False, "127.0.0.1", 8765)


def test_live_section_is_read() -> None:
    d = example()
    d["live"] = {"enabled": True, "host": "::1", "port": 9000, "preview_hz": 5.0}
    live = parse_config(d).live
    assert (live.enabled, live.host, live.port, live.preview_hz) == (True, "::1", 9000, 5.0)


@pytest.mark.parametrize(
    ("live", "key", "words"),
    [
        ({"host": "localhost"}, "live.host", "not an IP address"),
        ({"port": 70000}, "live.port", "above the maximum"),
        ({"enabled": "yes"}, "live.enabled", "true or false"),
        ({"preview_hz": 0}, "live.preview_hz", "below the minimum"),
        ({"prot": 1}, "live.prot", "unknown key"),
    ],
)
def test_bad_live_values_name_the_key(live: dict, key: str, words: str) -> None:
    d = copy.deepcopy(example())
    d["live"] = live
    with pytest.raises(ConfigError) as exc:
        parse_config(d)
    assert exc.value.key == key and words in str(exc.value)
