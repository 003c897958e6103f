"""inspect, recover, replay and export on a hostile file (issue 14 items 3 and 4), each in a child process.

The file is the demo recording with, after its header, a 33 KB zstd chunk that decompresses to 1 GiB,
a depth image declaring 30000x30000, an invalid DepthFrameMeta and a JSON-encoded annotation channel.
Each tool's peak resident memory (the child's own VmHWM, see sim.faults.run_tool) must stay far below the bomb, it
must not crash, and what it reads of the rest of the file must equal what it reads of the clean file.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bighand_capture.sim.faults import bad_messages, run_tool, splice_after_header, zstd_bomb_chunk

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "fixtures" / "demo" / "session.mcap"
CONFIG = ROOT / "fixtures" / "demo" / "config.toml"
BOMB_BYTES = 1 << 30
RSS_CAP_BYTES = 512 << 20  # FORMAT.md "Limits": one chunk (64 MiB) + one depth frame (32 MiB) + the tool


def _run(tmp: Path, *args: str) -> tuple[int, int, str, str]:
    return run_tool(tmp, *args, cwd=ROOT)


@pytest.fixture(scope="module")
def hostile(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("hostile") / "hostile.mcap"
    bomb = zstd_bomb_chunk(BOMB_BYTES)
    assert len(bomb.data) < 64 << 10
    splice_after_header(DEMO, path, [bomb, *bad_messages()])
    return path


def test_inspect_reports_the_damage_and_stays_small(tmp_path: Path, hostile: Path) -> None:
    code, rss, out, err = _run(tmp_path, "inspect", str(hostile), "--json")
    assert rss < RSS_CAP_BYTES, f"inspect peaked at {rss >> 20} MiB"
    assert code == 1 and "Traceback" not in err, err
    (integ,) = json.loads(out)["integrity"]
    assert integ["chunks_bad"] == 1 and integ["messages_undecodable"] >= 2


def test_recover_keeps_every_message_but_the_bomb(tmp_path: Path, hostile: Path) -> None:
    code, rss, out, err = _run(tmp_path, "recover", str(hostile), "-o", str(tmp_path / "r.mcap"), "--json")
    assert rss < RSS_CAP_BYTES, f"recover peaked at {rss >> 20} MiB"
    assert code == 0, err
    got = json.loads(out)
    code, _rss, clean_out, err = _run(tmp_path, "recover", str(DEMO), "-o", str(tmp_path / "c.mcap"), "--json")
    assert code == 0, err
    want = json.loads(clean_out)["messages_recovered"]
    assert got["messages_recovered"] == want + 3  # the spliced bad messages are copied as bytes, flagged later


def test_replay_skips_bad_messages_and_replays_the_rest(tmp_path: Path, hostile: Path) -> None:
    code, rss, out, err = _run(tmp_path, "replay", str(hostile), "--out", str(tmp_path / "h.mcap"),
                               "--config", str(CONFIG), "--json")
    assert rss < RSS_CAP_BYTES, f"replay peaked at {rss >> 20} MiB"
    assert code == 0 and "Traceback" not in err, err
    assert "undecodable messages skipped" in err  # said, not silent
    code, _rss, clean_out, err = _run(tmp_path, "replay", str(DEMO), "--out", str(tmp_path / "c.mcap"),
                                      "--config", str(CONFIG), "--json")
    assert code == 0, err
    assert json.loads(out)["frames"] == json.loads(clean_out)["frames"] > 0


def test_export_skips_the_depth_bomb(tmp_path: Path, hostile: Path) -> None:
    code, rss, _out, err = _run(tmp_path, "export", str(hostile), "-o", str(tmp_path / "h"))
    assert rss < RSS_CAP_BYTES, f"export peaked at {rss >> 20} MiB"
    assert code == 0 and "Traceback" not in err, err
    code, _rss, _out, err = _run(tmp_path, "export", str(DEMO), "-o", str(tmp_path / "c"))
    assert code == 0, err
    def files(root: Path) -> list[tuple[str, ...]]:  # below SUBJECT/SESSION/<file stem>/ (named by the file)
        return sorted(p.relative_to(root).parts[3:] for p in root.rglob("*") if p.is_file())

    assert files(tmp_path / "h") == files(tmp_path / "c") != []


def test_replay_of_a_file_with_no_data_is_a_failure(tmp_path: Path) -> None:
    """Only the demo's header record: the output would hold nothing, so replay must not exit 0."""
    demo = DEMO.read_bytes()
    head_len = int.from_bytes(demo[9:17], "little")
    empty = tmp_path / "head.mcap"
    empty.write_bytes(demo[: 8 + 9 + head_len])
    code, _rss, _out, err = _run(tmp_path, "replay", str(empty), "--out", str(tmp_path / "o.mcap"),
                                 "--config", str(CONFIG))
    assert code == 1 and "nothing to replay" in err, err
