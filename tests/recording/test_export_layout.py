"""Export folders by subject and session, with the source recorded: no subject is lost to a name clash."""

from __future__ import annotations

import datetime
import json
import os
import sys
from pathlib import Path

import pytest

from bighand_capture.cli.main import main as cli_main
from bighand_capture.recording.export import (
    ExportError,
    export_file,
    file_sha256,
    read_annotation_file,
)

sys.path.insert(0, str(Path(__file__).parent))
from helpers import OFFSET_NS, write_session


def _two_subjects_same_session(tmp_path: Path) -> tuple[Path, Path]:
    """s07/try-2/try-2.mcap and s08/try-2/try-2.mcap, as the service lays recordings out."""
    paths = []
    for subject, seed in (("s07", 1), ("s08", 2)):
        p = tmp_path / "rec" / subject / "try-2" / "try-2.mcap"
        p.parent.mkdir(parents=True)
        write_session(p, n_frames=10, seed=seed, subject=subject, session_name="try-2")
        paths.append(p)
    return paths[0], paths[1]


def test_same_session_name_of_two_subjects_exports_both(tmp_path: Path) -> None:
    a, b = _two_subjects_same_session(tmp_path)
    out = tmp_path / "ds"
    ra = export_file(a, out)
    rb = export_file(b, out)
    assert not ra.skipped_existing and not rb.skipped_existing
    assert ra.folder == out / "s07" / "try-2" / "try-2"
    assert rb.folder == out / "s08" / "try-2" / "try-2"
    assert rb.frames > 0
    # the two folders hold each its own subject's joints (different seeds: different data)
    ja = read_annotation_file(ra.folder / "annotation.txt")
    jb = read_annotation_file(rb.folder / "annotation.txt")
    assert ja.keys() == jb.keys() and any((ja[k] != jb[k]).any() for k in ja)
    for r, src in ((ra, a), (rb, b)):
        done = json.loads((r.folder / ".complete").read_text())
        st = src.stat()
        assert done["source"] == {"path": str(src.resolve()), "sha256": file_sha256(src),
                                  "size_bytes": st.st_size, "mtime_ns": st.st_mtime_ns}
        assert done["frames"] == r.frames
        assert done["next_file"] is None


def test_folder_completed_from_another_file_is_refused_not_skipped(tmp_path: Path) -> None:
    first = tmp_path / "a" / "take.mcap"
    other = tmp_path / "b" / "take.mcap"  # same subject, session and file name; other content
    first.parent.mkdir()
    other.parent.mkdir()
    write_session(first, n_frames=8, seed=1)
    write_session(other, n_frames=8, seed=2)
    out = tmp_path / "ds"
    r = export_file(first, out)
    with pytest.raises(ExportError) as exc:
        export_file(other, out)
    msg = str(exc.value)
    assert str(first.resolve()) in msg and str(other) in msg and str(r.folder) in msg
    # the same content (even moved) is recognised: skipped, resumable
    moved = tmp_path / "moved.mcap"
    moved.write_bytes(first.read_bytes())
    assert export_file(moved, out, folder=r.folder).skipped_existing
    # a file rewritten in place with other content (same path, other mtime) is hashed and refused
    data = bytearray(first.read_bytes())
    data[len(data) // 2] ^= 0xFF
    first.write_bytes(bytes(data))
    os.utime(first, ns=(1, 1))
    with pytest.raises(ExportError, match="was completed from"):
        export_file(first, out)


def test_complete_marker_without_source_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "t.mcap"
    write_session(src, n_frames=4)
    folder = tmp_path / "ds" / "s01" / "t" / "t"
    folder.mkdir(parents=True)
    (folder / ".complete").write_text("8 frames\n")  # an older export's marker: no source
    with pytest.raises(ExportError, match="does not record which file"):
        export_file(src, tmp_path / "ds")


def test_cli_collision_in_one_call_names_the_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = tmp_path / "x" / "t.mcap"
    b = tmp_path / "y" / "t.mcap"
    a.parent.mkdir()
    b.parent.mkdir()
    write_session(a, n_frames=4, seed=1)
    write_session(b, n_frames=4, seed=2)
    out = tmp_path / "ds"
    assert cli_main(["export", str(a), str(b), "-o", str(out), "--jobs", "1"]) == 2
    err = capsys.readouterr().err
    assert str(a) in err and str(b) in err and str(out / "s01" / "t" / "t") in err
    assert not out.exists()  # refused before anything was written


def test_cli_refuses_folder_from_another_source_with_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, b = tmp_path / "x" / "t.mcap", tmp_path / "y" / "t.mcap"
    a.parent.mkdir()
    b.parent.mkdir()
    write_session(a, n_frames=4, seed=1)
    write_session(b, n_frames=4, seed=2)
    out = tmp_path / "ds"
    assert cli_main(["export", str(a), "-o", str(out), "--jobs", "1"]) == 0
    capsys.readouterr()
    assert cli_main(["export", str(b), "-o", str(out), "--jobs", "1"]) == 1
    captured = capsys.readouterr()
    assert "already complete" not in captured.out
    assert "was completed from" in captured.out + captured.err


def test_frames_file_maps_each_image_to_its_recorded_frame(tmp_path: Path) -> None:
    src = tmp_path / "t.mcap"
    _, put = write_session(src, n_frames=15)
    r = export_file(src, tmp_path / "ds")
    rows = (r.folder / "frames.tsv").read_text().splitlines()
    assert rows[0] == "image\tdepth_sequence\tcapture_ns\tcapture_utc"
    wanted = [a for a in put["annotations"] if a.annotated and a.joint_valid.all()]
    frames = {f.sequence: f for f in put["frames"]}
    assert len(rows) - 1 == r.frames == len(wanted)
    for k, (row, ann) in enumerate(zip(rows[1:], wanted, strict=True), start=1):
        image, seq, capture_ns, utc = row.split("\t")
        assert image == f"image_D{k:08d}.png"
        assert int(seq) == ann.depth_sequence
        assert int(capture_ns) == frames[ann.depth_sequence].host_ns
        wall = datetime.datetime.fromisoformat(utc.replace("Z", "+00:00"))
        sec, ns = divmod(OFFSET_NS + int(capture_ns), 10**9)
        assert wall == datetime.datetime.fromtimestamp(sec, datetime.timezone.utc).replace(microsecond=ns // 1000)


def test_a_file_that_cannot_be_read_leaves_no_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = tmp_path / "good.mcap"
    write_session(good, n_frames=4)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a recording at all, but long enough to look")
    out = tmp_path / "ds"
    with pytest.raises(ExportError, match="junk.mcap"):
        export_file(junk, out)
    assert not out.exists()
    assert cli_main(["export", str(good), str(junk), "-o", str(out), "--jobs", "1"]) == 1
    assert str(junk) in capsys.readouterr().err
    assert not out.exists()  # refused before anything was made, not even DIR


def test_cli_prints_each_file_as_it_ends_in_short_lines_and_one_bar(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "t.mcap"
    write_session(src, n_frames=12)
    assert cli_main(["export", str(src), "-o", str(tmp_path / "ds"), "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert out.count("100%") == 1 and "12/12 frames" in out  # one bar for the job, in depth frames
    for line in out[out.index("frames exported"):].splitlines():
        assert len(line) <= 80, line  # each phrase whole: no terminal wraps it mid-phrase
    assert "left out: 3 with invalid joints, 2 rejected by sync," in out


def test_rerun_skips_an_untouched_file_without_hashing_it(tmp_path: Path) -> None:
    """Same path, size and mtime as recorded: skipped on those alone (a re-run over a dataset does not
    read every finished file again). Shown by a same-size edit with the mtime put back, which only the
    hash would see."""
    src = tmp_path / "t.mcap"
    write_session(src, n_frames=4)
    r = export_file(src, tmp_path / "ds")
    st = src.stat()
    data = bytearray(src.read_bytes())
    data[len(data) // 2] ^= 0xFF
    src.write_bytes(bytes(data))
    os.utime(src, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert export_file(src, tmp_path / "ds").skipped_existing
    assert json.loads((r.folder / ".complete").read_text())["source"]["mtime_ns"] == st.st_mtime_ns

