"""Coverage state: counted live, persisted (JSON), survives a restart, rebuilt from recordings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bighand_capture.protocol.coverage import (
    ANGLE_BINS, SessionCoverage, SubjectCoverage, Targets, coverage_path, load_or_new,
)
from bighand_capture.protocol.live import ProtocolTracker
from bighand_capture.protocol.poses import PAIR_INDEX
from bighand_capture.protocol.rebuild import add_recording
from bighand_capture.protocol.script import scripted_session

from .helpers import detect, write_recording


@pytest.fixture(scope="module")
def sessions():
    return scripted_session(60, seed=21), scripted_session(60, seed=22, t0_ns=900_000_000_000)


def _count(cov: SubjectCoverage, name: str, s, mode: str = "schemed") -> ProtocolTracker:
    tr = ProtocolTracker(cov, name, mode, mirror=s.shape.mirror)
    for a in s.annotations:
        tr.observe(a)
    tr.flush()
    return tr


def test_live_counts_match_the_detector_and_script(sessions) -> None:
    s = sessions[0]
    cov = SubjectCoverage("s01")
    _count(cov, "a", s)
    detected, _ = detect(s)
    m = np.zeros((32, 32), int)
    for t in detected:
        m[t.a, t.b] += 1
    assert np.array_equal(cov.transition_matrix(), m) and m.sum() >= 40
    pairs = cov.pair_counts()
    for t in s.transitions:  # every scripted pair is counted
        assert pairs[PAIR_INDEX[t.a][t.b]] >= 1
    sess = cov.sessions["a"]
    assert sess.frames == len(s.annotations) and sess.regions.sum() == len(s.annotations)
    assert sess.angle_hist.sum() + sess.angle_outside.sum() == 25 * len(s.annotations)
    assert 0 < sess.held_frames < sess.pose_frames.sum()


def test_coverage_survives_a_restart(tmp_path: Path, sessions) -> None:
    s1, s2 = sessions
    once = SubjectCoverage("s01")
    _count(once, "a", s1)
    _count(once, "b", s2)
    cov = load_or_new(tmp_path, "s01")  # nothing saved yet: empty
    assert cov.summary()["transitions"] == 0
    _count(cov, "a", s1)
    cov.save(coverage_path(tmp_path, "s01"))
    restarted = load_or_new(tmp_path, "s01")  # the service restarts: the saved coverage is loaded
    assert restarted.summary() == cov.summary()
    _count(restarted, "b", s2)
    assert restarted.to_dict() == once.to_dict()
    assert restarted.summary()["transitions"] == cov.summary()["transitions"] + len(detect(s2)[0])


def test_saved_coverage_is_checked(tmp_path: Path) -> None:
    p = tmp_path / "c.json"
    p.write_text("{")
    with pytest.raises(ValueError, match="not JSON"):
        SubjectCoverage.load(p)
    p.write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match="not a bighand-coverage v1 file"):
        SubjectCoverage.load(p)
    doc = SubjectCoverage("s", sessions={"x": SessionCoverage("x")}).to_dict()
    doc["sessions"][0]["regions"] = [-1] * 16
    p.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="regions must be counts of shape"):
        SubjectCoverage.load(p)
    with pytest.raises(ValueError, match="mode 'dance'"):
        SessionCoverage("x", "dance")
    with pytest.raises(ValueError, match="subject id is empty"):
        coverage_path(tmp_path, "")
    assert coverage_path(tmp_path, "../evil").parent == tmp_path / "coverage"


def test_angle_histogram_bins_and_outside() -> None:
    s = SessionCoverage("x", "random")
    a = np.zeros((3, 25))
    a[0, 6] = -45.0  # index MCP flexion (finger dof 5 * 1 + 1) lower limit: first bin
    a[1, 6] = 100.0  # its upper limit: last bin
    a[2, 6] = 101.0  # beyond: outside
    a[2, 0] = np.nan  # a NaN row is skipped whole
    s.add_angles(a)
    assert s.angle_hist[6, 0] == 1 and s.angle_hist[6, ANGLE_BINS - 1] == 1
    assert s.angle_outside.sum() == 0 and s.angle_hist.sum() == 2 * 25
    s.add_angles(np.where(np.arange(25) == 6, 101.0, 0.0)[None])
    assert s.angle_outside[6] == 1 and s.angle_outside.sum() == 1


def test_rebuilt_from_a_recording_equals_live(tmp_path: Path, sessions) -> None:
    s = sessions[0]
    live = SubjectCoverage("s01")
    _count(live, "take1", s)
    path = tmp_path / "take1.mcap"
    write_recording(path, s, "take1")
    cov, rec = add_recording(None, path)
    assert cov.to_dict() == live.to_dict()
    assert len(rec.transitions) == live.summary()["transitions"] and not rec.problems
    again, _ = add_recording(cov, path)  # counting a recording twice replaces its session
    assert again.to_dict() == live.to_dict()
    with pytest.raises(ValueError, match="subject 's01', but the coverage is of 's02'"):
        add_recording(SubjectCoverage("s02"), path)


def test_targets_decide_done() -> None:
    cov = SubjectCoverage("s", targets=Targets(pair_transitions=2, region_frames=1, angle_bin_frames=1))
    s = cov.session("x", "schemed")
    s.transitions[3, 17] = 1
    s.transitions[17, 3] = 1  # both directions count for the unordered pair
    s.transitions[0, 1] = 1
    s.regions[5] = 1
    summ = cov.summary()
    assert summ["pairs_done"] == 1 and summ["transitions"] == 3 and summ["regions_filled"] == 1
    e = cov.session("y", "egocentric")
    e.regions[:] = 1
    assert cov.summary()["egocentric_regions_filled"] == 16 and cov.summary()["regions_filled"] == 1


def test_range_of_motion_recording_sets_the_subjects_ranges(tmp_path: Path, capsys) -> None:
    from bighand_capture.cli.main import main

    rom = scripted_session(8, seed=8, reach=0.6, pose_sequence=[0, 31] * 4 + [0], distractors=False)
    write_recording(tmp_path / "rom.mcap", rom, "rom")
    assert main(["protocol", "range", str(tmp_path / "rom.mcap"), "--recordings", str(tmp_path / "rec")]) == 0
    assert capsys.readouterr().out.startswith("s01: finger curl ranges")
    cov = load_or_new(tmp_path / "rec", "s01")
    assert cov.ranges.source.startswith("range of motion") and cov.ranges.bent[1] < 180  # a stiff index finger
    stiff = scripted_session(40, seed=23, reach=0.6)
    _count(cov, "x", stiff)  # the tracker classifies against the subject's ranges
    assert cov.summary()["transitions"] >= 0.95 * len(stiff.transitions)
    _count(default := SubjectCoverage("s01"), "x", stiff)
    assert default.summary()["transitions"] < 0.5 * len(stiff.transitions)


def test_a_damaged_coverage_file_is_set_aside_at_record_start(tmp_path: Path) -> None:
    from bighand_capture.protocol.service import ProtocolService
    from bighand_capture.service.sessions import SessionInfo as ServiceSession

    p = coverage_path(tmp_path, "s01")
    p.parent.mkdir(parents=True)
    p.write_text("{not json")
    svc = ProtocolService(tmp_path)
    svc.session_started(ServiceSession("s01", "t1", "schemed", tmp_path / "s01" / "t1", 0, 0.0))
    assert p.with_name("s01.json.bad").read_text() == "{not json"
    assert SubjectCoverage.load(p).sessions["t1"].frames == 0  # a fresh file, saved at the start
    assert svc.snapshot()["active"] and svc.snapshot()["session"] == "t1"
    svc.session_stopped()
    assert not svc.snapshot()["active"]
