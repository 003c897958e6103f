"""Frames and annotations split by a rotation (the live pipeline annotates a few frames late), and
frames that are not exported: everything is paired or counted, never silently dropped."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from bighand_capture.recording.export import export_file, read_annotation_file
from bighand_capture.recording.reader import RecordingReader
from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig

sys.path.insert(0, str(Path(__file__).parent))
from helpers import OFFSET_NS, make_annotation, make_frame, make_records

LAG_FRAMES = (
    3  # sync + IK deliver a frame's annotation this many frames after the frame
)


def _lagged_session(
    path: Path, n_frames: int, unannotated_tail: int = 0, **config
) -> tuple:
    rng = np.random.default_rng(42)
    w = RecordingWriter(WriterConfig(path, **config), SessionInfo(OFFSET_NS, subject="s01", session="x"))
    w.start()
    frames, anns = [], []
    for k in range(n_frames):
        recs = make_records(k)
        w.put_tracker_records(recs, [r.host_ns for r in recs])
        frame = make_frame(rng, k)
        w.put_depth(frame)
        frames.append(frame)
        j = k - LAG_FRAMES
        if j >= 0 and j < n_frames - unannotated_tail:
            ann = make_annotation(rng, frames[j], j)
            w.put_annotation(ann)
            anns.append(ann)
    stats = w.close()
    return stats, frames, anns


def test_annotations_written_after_a_rotation_still_pair_with_their_frames(
    tmp_path: Path,
) -> None:
    path = tmp_path / "r.mcap"
    stats, _frames, anns = _lagged_session(path, 40, rotate_duration_s=0.1)
    assert len(stats.files) >= 4
    reader = RecordingReader(path)
    got = list(reader.iter_annotated_frames(include_rejected=True))
    # before the fix the join was per file: about half of these frames were lost without a word
    assert [f.annotation.depth_sequence for f in got] == [
        a.depth_sequence for a in anns
    ]
    assert reader.pairing["frames"] == len(anns)
    # the last LAG_FRAMES frames were never annotated (the session stopped): counted and said
    assert reader.pairing["frames_without_annotation"] == LAG_FRAMES
    assert reader.pairing["annotations_without_frame"] == 0
    assert any(
        "3 depth frames have no annotation" in p for p in reader.pairing_problems()
    )


def test_rejected_frames_are_counted_when_skipped(tmp_path: Path) -> None:
    path = tmp_path / "j.mcap"
    _stats, _frames, anns = _lagged_session(path, 20)
    reader = RecordingReader(path)
    got = list(reader.iter_annotated_frames())
    n_rejected = sum(a.sync_class == "rejected" for a in anns)
    assert n_rejected > 0
    assert len(got) == len(anns) - n_rejected
    assert reader.pairing["rejected_skipped"] == n_rejected


def test_export_of_a_rotated_set_exports_every_frame_once_and_counts_the_rest(
    tmp_path: Path,
) -> None:
    path = tmp_path / "x.mcap"
    stats, frames, anns = _lagged_session(path, 40, rotate_duration_s=0.1)
    results = [export_file(f, tmp_path / "out") for f in stats.files]
    wanted = [a for a in anns if a.annotated and a.joint_valid.all()]
    assert sum(r.frames for r in results) == len(wanted)
    by_seq = {f.sequence: f for f in frames}
    exported = []
    for r in results:
        ann = read_annotation_file(r.folder / "annotation.txt")
        assert len(ann) == r.frames
        exported.extend(ann.values())
    for joints, a in zip(exported, wanted):
        assert np.allclose(joints, a.joints_camera_mm, atol=1e-4)
    assert sum(r.rejected for r in results) == sum(
        a.sync_class == "rejected" for a in anns
    )
    assert sum(r.skipped_invalid for r in results) == sum(
        a.annotated and not a.joint_valid.all() for a in anns
    )
    # only the session's last frames (never annotated) are reported missing, in the last file
    assert [r.without_annotation for r in results] == [0] * (len(results) - 1) + [
        LAG_FRAMES
    ]
    assert any("no annotation" in p for p in results[-1].problems)
    total = sum(
        r.frames
        + r.rejected
        + r.skipped_invalid
        + r.without_joints
        + r.without_annotation
        for r in results
    )
    assert total == len(by_seq), "every depth frame is exported or counted by reason"


def test_every_log_time_is_capture_time_plus_the_session_offset(tmp_path: Path) -> None:
    """One clock: each message's log_time - offset is a capture time of this session, and each
    channel's log times never go back within a file (the writer also counts regressions)."""
    from helpers import FRAME_NS, T0, write_session
    from mcap.reader import make_reader

    path = tmp_path / "t.mcap"
    w, _ = write_session(path, n_frames=30, rotate_duration_s=0.2)
    assert not w.stats.log_time_regressions
    lo, hi = T0 - 1_000_000, T0 + 31 * FRAME_NS + 4_000_000
    for f in w.stats.files:
        last: dict[str, int] = {}
        with open(f, "rb") as fh:
            for _schema, channel, message in make_reader(fh).iter_messages(
                log_time_order=False
            ):
                capture = message.log_time - OFFSET_NS
                assert lo <= capture <= hi, (channel.topic, capture)
                assert message.publish_time == message.log_time
                assert message.log_time >= last.get(channel.topic, 0), channel.topic
                last[channel.topic] = message.log_time


def test_export_progress_counts_frames_from_the_summary_and_the_folder(
    tmp_path: Path,
) -> None:
    from helpers import write_session

    from bighand_capture.cli.export import _depth_frames, _pngs_in

    path = tmp_path / "p.mcap"
    write_session(path, n_frames=12)
    assert _depth_frames(path) == 12
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(
        path.read_bytes()[:-300]
    )  # no summary: an indeterminate bar, not an error
    assert _depth_frames(cut) is None
    res = export_file(path, tmp_path / "out")
    (res.folder / ".image_D00000099.png.tmp.png").write_bytes(
        b""
    )  # a torn temporary is not counted
    assert _pngs_in(res.folder) == res.frames
    assert _pngs_in(tmp_path / "missing") == 0


def test_rotated_set_with_a_truncated_last_file_reads_what_is_whole(
    tmp_path: Path,
) -> None:
    path = tmp_path / "s.mcap"
    stats, _frames, anns = _lagged_session(
        path, 50, rotate_duration_s=0.3, chunk_max_bytes=6_000
    )
    files = stats.files
    assert len(files) >= 3
    last = files[-1]
    data = last.read_bytes()
    last.write_bytes(
        data[: len(data) * 2 // 3]
    )  # the machine died while writing the last file
    reader = RecordingReader(path)
    got = list(reader.iter_annotated_frames(include_rejected=True))
    assert [i.ok for i in reader.integrity] == [True] * (len(files) - 1) + [False]
    (problem,) = reader.problems()
    assert str(last) in problem and "INCOMPLETE" in problem
    # every frame annotated in the whole files comes back, in order; the cut file gives a prefix
    seqs = [f.annotation.depth_sequence for f in got]
    assert seqs == [a.depth_sequence for a in anns][: len(seqs)]
    in_whole_files = sum(1 for f in got if f.source != last)
    assert in_whole_files > 0 and len(seqs) > in_whole_files


@pytest.mark.parametrize("limit", [3_000, 9_000, 21_000, 33_000, 47_000, 61_000])
def test_disk_full_anywhere_stops_with_a_clear_reason_and_every_file_recovers(
    tmp_path: Path, limit: int
) -> None:
    """ENOSPC at many byte offsets (file start, a chunk, a rotation's summary): the writer stops
    with a reason naming the file, not a thread crash, and opens no file after the failure."""
    from test_recording import FailingFile

    from bighand_capture.recording.recover import recover_file

    budget = {"left": limit}

    def open_file(p: Path) -> FailingFile:  # one disk shared by the rotated files
        f = FailingFile(p, budget["left"])
        real_write = f.write

        def write(b: bytes) -> int:
            try:
                return real_write(b)
            finally:
                budget["left"] = f.limit - f.written

        f.write = write  # type: ignore[method-assign]
        return f

    durable: list[int] = []
    size_only = {
        "chunk_max_duration_ms": 1e9,
        "chunk_max_bytes": 5_000,
    }  # deterministic bytes
    w = RecordingWriter(
        WriterConfig(tmp_path / "f.mcap", rotate_size_bytes=15_000, **size_only),
        SessionInfo(OFFSET_NS),
        open_file=open_file,
        on_chunk_flushed=lambda s: durable.append(s.durable_messages),
    )
    w.start()
    rng = np.random.default_rng(9)
    for k in range(80):
        w.put_depth(make_frame(rng, k))
    stats = w.close()
    assert "No space left" in stats.stop_reason
    assert "writer thread failed" not in stats.stop_reason
    assert stats.files[-1].name in stats.stop_reason  # names the file that failed
    recovered = 0
    for i, f in enumerate(stats.files):
        rep = recover_file(f, tmp_path / f"rec{i}.mcap")
        recovered += sum(rep.messages_recovered.values())
    assert recovered >= (durable[-1] if durable else 0)
