"""`bighand-capture coverage`: summary, manifest, and plots drawn from the manifest's numbers."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from matplotlib.colors import Normalize

from bighand_capture.cli.main import main
from bighand_capture.protocol.rebuild import add_recording
from bighand_capture.protocol.script import scripted_session

from .helpers import write_recording


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("cov")
    write_recording(d / "a.mcap", scripted_session(40, seed=31), "a", mode="schemed")
    write_recording(d / "b.mcap", scripted_session(20, seed=32, egocentric=True, t0_ns=10**12), "b", mode="egocentric")
    rc = main(["coverage", str(d / "a.mcap"), str(d / "b.mcap"), str(d / "a.mcap"), "--out", str(d / "out")])
    assert rc == 0
    return d, json.loads((d / "out" / "s01" / "manifest.json").read_text())


def _png(path: Path) -> np.ndarray:
    return matplotlib.image.imread(str(path))  # (H, W, 4) floats 0..1


def _cell_centres(manifest: dict, name: str, k: int, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (row, column) of each cell centre of axes k of plot ``name``, from the manifest's layout."""
    lay = manifest["layout"][name]
    w, h = (v * lay["dpi"] for v in lay["size_in"])
    left, bottom, aw, ah = lay["axes"][k]
    x = left * w + (np.arange(cols) + 0.5) * aw * w / cols
    y_top = (1 - bottom - ah) * h + (np.arange(rows) + 0.5) * ah * h / rows
    return np.floor(y_top).astype(int), np.floor(x).astype(int)


def test_manifest_counts_match_the_recordings(report) -> None:
    d, man = report
    cov, _ = add_recording(None, d / "a.mcap")
    cov, _ = add_recording(cov, d / "b.mcap")
    assert man["transition_matrix"] == cov.transition_matrix().tolist()  # a.mcap given twice: counted once
    assert man["summary"]["frames"] == sum(s.frames for s in cov.sessions.values())
    assert man["regions"] == cov.region_frames().tolist() and sum(man["egocentric_regions"]) > 0
    assert len(man["missing_pairs"]) == 496 - man["summary"]["pairs_done"]
    assert sum(len(r["transitions"]) for r in man["recordings"]) == man["summary"]["transitions"]
    held = [(lo, hi) for r in man["recordings"] for lo, hi in r["held_frame_ranges"]]
    assert sum(hi - lo + 1 for lo, hi in held) == man["summary"]["held_frames"] > 0  # near-duplicates marked
    assert all(lo <= hi for lo, hi in held)
    emb = man["plots"]["embedding"]
    for name in ("viewpoint_and_articulation", "articulation"):
        assert emb[name]["points"] == man["summary"]["frames"] and 0.3 < sum(emb[name]["explained_variance"]) <= 1.0


def test_plots_exist_with_their_size(report) -> None:
    d, man = report
    for name, info in man["plots"].items():
        img = _png(d / "out" / "s01" / info["file"])
        w, h = (int(v * man["layout"][name]["dpi"]) for v in man["layout"][name]["size_in"])
        assert img.shape[:2] == (h, w) == (info["height_px"], info["width_px"]), name


def test_heat_map_is_drawn_from_the_manifest(report) -> None:
    d, man = report
    m = np.asarray(man["transition_matrix"], dtype=float)
    assert m.sum() > 20 and (m == 0).sum() > 100  # both kinds of cells present
    img = _png(d / "out" / "s01" / "transitions.png")
    rows, cols = _cell_centres(man, "transitions", 0, 32, 32)
    cmap = matplotlib.colormaps[man["plots"]["transitions"]["cmap"]]
    expected = cmap(Normalize(0, man["plots"]["transitions"]["norm_max"])(m))[..., :3]
    got = img[rows[:, None], cols[None, :], :3]
    assert np.max(np.abs(got - expected)) < 3 / 255


def test_viewpoint_grids_are_drawn_from_the_manifest(report) -> None:
    d, man = report
    img = _png(d / "out" / "s01" / "viewpoints.png")
    cmap = matplotlib.colormaps[man["plots"]["viewpoints"]["cmap"]]
    norm = Normalize(0, man["plots"]["viewpoints"]["norm_max"])
    for k, key in enumerate(("regions", "egocentric_regions")):
        grid = np.asarray(man[key], dtype=float).reshape(4, 4).T[::-1]  # rows: pitch bin 3 at the top
        rows, cols = _cell_centres(man, "viewpoints", k, 4, 4)
        got = img[rows[:, None], cols[None, :], :3]
        assert np.max(np.abs(got - cmap(norm(grid))[..., :3])) < 3 / 255, key


def test_summary_printed_and_bad_files(tmp_path: Path, report, capsys) -> None:
    d, _ = report
    assert main(["coverage", str(d / "b.mcap"), "--out", str(tmp_path), "--subject", "s09"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("s09: 1 recording(s)") and (tmp_path / "s09" / "viewpoints.png").is_file()
    assert main(["coverage", str(tmp_path / "missing.mcap")]) == 2


def test_export_manifests_per_file_and_merged(tmp_path: Path, report) -> None:
    from bighand_capture.protocol.exporting import write_export_manifests

    d, man = report
    doc = write_export_manifests([d / "a.mcap", d / "b.mcap"], tmp_path)
    per_a = json.loads((tmp_path / "a" / "coverage.json").read_text())
    per_b = json.loads((tmp_path / "b" / "coverage.json").read_text())
    merged = json.loads((tmp_path / "coverage.json").read_text())["subjects"]["s01"]
    assert merged == doc["subjects"]["s01"]
    assert merged["transition_matrix"] == man["transition_matrix"]  # the same as the report over both files
    m = np.asarray(per_a["transition_matrix"]) + np.asarray(per_b["transition_matrix"])
    assert m.tolist() == merged["transition_matrix"] and merged["summary"]["sessions"] == ["a", "b"]


def test_export_manifest_keeps_two_recordings_of_one_session_name(tmp_path: Path, report) -> None:
    from bighand_capture.protocol.exporting import write_export_manifests

    d, _ = report
    other = tmp_path / "c.mcap"
    write_recording(other, scripted_session(5, seed=33, t0_ns=5 * 10**12), "a")  # the session name of a.mcap
    doc = write_export_manifests([d / "a.mcap", other], tmp_path / "out")
    assert doc["subjects"]["s01"]["summary"]["sessions"] == ["a", "a@c.mcap"]
