"""The dataset build on a local process pool: byte-identical whatever the workers or their order, a
failing file reported while the others complete, and a killed build resumed to the same bytes."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from bighand_capture.cli.main import main as cli_main
from bighand_capture.recording.export import export_file, file_sha256

from .builds import kill_after_completions, make_recordings, staging_left, tree


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return make_recordings(tmp_path_factory.mktemp("rec"))


@pytest.fixture(scope="module")
def reference(recordings: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One worker, files in the order given: what every other way of running must reproduce."""
    out = tmp_path_factory.mktemp("ref") / "ds"
    assert cli_main(["export", *map(str, recordings), "-o", str(out), "--jobs", "1"]) == 0
    return out


def test_two_workers_in_shuffled_order_give_the_same_bytes(recordings: list[Path], reference: Path,
                                                           tmp_path: Path) -> None:
    shuffled = list(recordings)
    random.Random(7).shuffle(shuffled)
    assert shuffled != recordings
    out = tmp_path / "ds"
    assert cli_main(["export", *map(str, shuffled), "-o", str(out), "--jobs", "2"]) == 0
    assert tree(out) == tree(reference)
    assert not staging_left(out)


def test_each_marker_lists_every_file_with_its_hash_and_the_manifest_merges_them(
        recordings: list[Path], reference: Path) -> None:
    doc = json.loads((reference / "dataset.json").read_text())
    assert len(doc["folders"]) == len(recordings) and doc["incomplete"] == {}
    frames = 0
    for rel, entry in doc["folders"].items():
        folder = reference / rel
        rec = json.loads((folder / ".complete").read_text())
        on_disk = {p.name for p in folder.iterdir() if p.name != ".complete"}
        assert set(rec["files"]) == on_disk  # nothing extra, nothing missing: no duplicate frame
        for name, f in rec["files"].items():
            assert f == {"sha256": file_sha256(folder / name), "bytes": (folder / name).stat().st_size}
        pngs = [n for n in on_disk if n.startswith("image_D")]
        assert len(pngs) == rec["frames"] == entry["frames"]
        assert entry["sha256"] == file_sha256(Path(entry["source"]))
        frames += rec["frames"]
    assert doc["totals"]["frames"] == frames > 0
    assert doc["coverage"]["format"] == "bighand-coverage-dataset"  # the protocol's coverage, merged in
    # the same folder as a plain single-file export would make (the unit wraps export_file, adds the list)
    one = export_file(recordings[0], reference.parent / "single")
    ref_folder = next(reference / r for r, e in doc["folders"].items()
                      if e["source"] == str(recordings[0].resolve()))
    for name in json.loads((ref_folder / ".complete").read_text())["files"]:
        assert (one.folder / name).read_bytes() == (ref_folder / name).read_bytes()


def test_a_failing_file_is_reported_the_others_complete_and_the_job_fails(
        recordings: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds"
    victim = recordings[1]
    # the folder of recordings[1] already completed from another file: that file's unit is refused
    other = tmp_path / "other" / victim.name
    other.parent.mkdir()
    other.write_bytes(recordings[3].read_bytes())  # same subject s02, session "try": other content
    os.utime(other)
    from bighand_capture.dataset.runner import folder_name

    export_file(other, out, folder=out / folder_name(str(victim)))
    capsys.readouterr()
    assert cli_main(["export", *map(str, recordings), "-o", str(out), "--jobs", "2"]) == 1
    captured = capsys.readouterr()
    assert f"{victim}: failed" in captured.out and str(victim) in captured.err
    doc = json.loads((out / "dataset.json").read_text())
    assert list(doc["incomplete"]) == [folder_name(str(victim))]
    assert len(doc["folders"]) == len(recordings) - 1  # every other file completed


def test_a_killed_build_redoes_only_unfinished_files_to_the_same_bytes(tmp_path: Path) -> None:
    recs = make_recordings(tmp_path / "rec", n=6, n_frames=40)
    ref = tmp_path / "ref"
    assert cli_main(["export", *map(str, recs), "-o", str(ref), "--jobs", "2"]) == 0
    out = tmp_path / "ds"
    argv = [sys.executable, "-m", "bighand_capture.cli.main", "export", *map(str, recs), "-o", str(out),
            "--jobs", "1"]
    assert kill_after_completions(argv, 2) == 2
    finals = [p.parent for p in out.rglob(".complete")]
    assert 2 <= len(finals) < len(recs)  # killed midway: some files done, some not
    for d in out.glob("*/*/*"):  # every folder in place is whole: unfinished work is only in staging
        assert d.name.startswith(".") or (d / ".complete").is_file(), d
    done_before = {str(d.relative_to(out)) for d in finals}
    res = subprocess.run(argv[:-2] + ["--jobs", "2"], capture_output=True, text=True, check=True)
    skipped = {line.split(" -> ")[1].strip() for line, nxt in zip(res.stdout.splitlines(),
                                                                    res.stdout.splitlines()[1:])
               if " -> " in line and "already complete" in nxt}
    assert {str(Path(s).relative_to(out)) for s in skipped} == done_before
    assert tree(out) == tree(ref)  # images, text files, markers, coverage and dataset.json alike
    assert not staging_left(out)
