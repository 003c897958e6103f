"""inspect: the NO_GAP placeholder of a sensor without a usable record is counted, not taken as a gap."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bighand_capture.recording.annotation import FrameAnnotation
from bighand_capture.recording.inspection import format_report, inspect_recording
from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig
from bighand_capture.sync.synchroniser import NO_GAP
from tests.recording.helpers import OFFSET_NS, make_frame


def test_no_gap_placeholder_is_excluded_from_gap_statistics(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    path = tmp_path / "gaps.mcap"
    w = RecordingWriter(WriterConfig(path), SessionInfo(OFFSET_NS, subject="s01", session="t", mode="random",
                                                        software_version="0.1.0"))
    w.start()
    gaps = [
        [100_000, -200_000, 300_000, 0, 50_000, -800_000],  # paired, one gap over 0.7 ms
        [NO_GAP, NO_GAP, 400_000, NO_GAP, NO_GAP, NO_GAP],  # rejected: five sensors had no usable record
        [NO_GAP] * 6,  # rejected: no sensor had one
    ]
    for k, g in enumerate(gaps):
        frame = make_frame(rng, k)
        w.put_depth(frame, frame.host_ns)
        cls, reason = ("paired", "") if k == 0 else ("rejected", "tracker_gap")
        w.put_annotation(FrameAnnotation(frame.sequence, frame.host_ns, cls, reason,
                                         sensor_gap_ns=np.asarray(g, np.int64)))
    w.close()
    report = inspect_recording([path])
    g = report["gap_ns"]
    assert g["count"] == 7  # 6 + 1 real gaps; the 11 placeholders are not gaps
    assert g["max_abs"] == 800_000.0
    assert g["median_abs"] == 200_000.0
    assert g["over_0_7_ms"] == 1
    assert g["frames_without_gap"] == 2 and g["sensor_gaps_missing"] == 11
    text = format_report(report)
    assert "max 800.0 us" in text
    assert "2 frames with a sensor without a usable record (11 sensor entries" in text


def test_fps_is_over_the_frames_own_span(tmp_path: Path) -> None:
    """The camera's rate, not frames over the whole file (whose markers and status extend it)."""
    from tests.recording.helpers import FRAME_NS, write_session

    path = tmp_path / "f.mcap"
    write_session(path, n_frames=20)
    report = inspect_recording([path])
    assert report["depth"]["fps"] == pytest.approx(1e9 / FRAME_NS, rel=1e-9)  # 60 fps
    assert report["duration_s"] > 19 * FRAME_NS / 1e9  # the file spans more than its frames


def test_unrelated_files_get_one_report_each_and_a_set_one_for_all(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from bighand_capture.cli.main import main
    from tests.recording.helpers import write_session

    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_session(a, n_frames=10)
    write_session(b, n_frames=8, seed=3, subject="s02")
    assert main(["inspect", str(a), str(b), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["files"] for r in out["reports"]] == [[str(a)], [str(b)]] and out["ok"]
    assert [r["depth"]["sequence_gaps_frames"] for r in out["reports"]] == [0, 0]  # not merged
    # a session directory holding a rotated set: one report over all its files, in file order
    session = tmp_path / "s01" / "rot"
    session.mkdir(parents=True)
    w, _ = write_session(session / "rot.mcap", n_frames=30, rotate_duration_s=0.2)
    assert len(w.stats.files) > 1
    assert main(["inspect", str(session), "--json"]) == 0
    one = json.loads(capsys.readouterr().out)
    assert one["files"] == [str(f) for f in w.stats.files] and one["depth"]["frames"] == 30


def test_text_report_says_counts_in_words_and_lists_the_markers(tmp_path: Path) -> None:
    from tests.recording.helpers import write_session

    path = tmp_path / "m.mcap"
    write_session(path, n_frames=10)
    text = format_report(inspect_recording([path]))
    assert "{" not in text and "}" not in text  # no Python reprs
    assert "codec rvl 10" in text
    assert "frames: paired 8, rejected 2; rejected by reason: tracker_gap 2; 0 without annotation" in text
    assert "markers: 2 (time from the file's start)" in text
    lines = text.splitlines()
    start = lines.index("markers: 2 (time from the file's start)")
    assert lines[start + 1].split()[2:] == ["start", "go"] and lines[start + 2].split()[2:] == ["stop"]
