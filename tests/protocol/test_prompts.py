"""The prompt follows the deficit."""

from __future__ import annotations

from bighand_capture.protocol.coverage import SubjectCoverage, Targets
from bighand_capture.protocol.poses import PAIRS
from bighand_capture.protocol.prompts import next_angle_bin, next_pair, next_region, next_steps


def _all_pairs_but(cov: SubjectCoverage, missing: list[tuple[int, int]]) -> None:
    s = cov.session("x", "schemed")
    for a, b in PAIRS:
        if (a, b) not in missing:
            s.transitions[a, b] = 1


def test_next_pair_is_the_missing_one_from_the_held_pose() -> None:
    cov = SubjectCoverage("s")
    _all_pairs_but(cov, [(3, 17), (20, 21)])
    assert next_pair(cov, None) == (3, 17)
    assert next_pair(cov, 17) == (17, 3)  # starts where the hand is
    assert next_pair(cov, 21) == (21, 20)
    assert next_pair(cov, 19) == (3, 17) or next_pair(cov, 19) == (17, 3)
    assert next_pair(cov, 0b10101) == (21, 20)  # 21 is one finger away from 0b10101 (= 21 itself)
    cov.sessions["x"].transitions[20, 21] = 1
    cov.sessions["x"].transitions[3, 17] = 1
    assert next_pair(cov, 5) is None
    assert next_steps(cov, "schemed", 5)["pair"] is None


def test_next_pair_follows_the_largest_deficit() -> None:
    cov = SubjectCoverage("s", targets=Targets(pair_transitions=3))
    _all_pairs_but(cov, [])
    cov.sessions["x"].transitions[7, 9] = 3  # (7, 9) done; all others have 1 of 3
    cov.sessions["x"].transitions[0, 1] = 0  # (0, 1) has 0 of 3: the largest deficit
    assert next_pair(cov, 9) == (1, 0)  # from the end nearer to the held pose 0b01001 (1 finger from 1)
    cov.sessions["x"].transitions[1, 0] = 2
    assert next_pair(cov, 9) == (9, 0)  # ties (deficit 2): a pair of the held pose, lowest index first


def test_next_region_and_angle() -> None:
    cov = SubjectCoverage("s", targets=Targets(region_frames=10, angle_bin_frames=5))
    s = cov.session("x", "random")
    s.regions[:] = 10
    s.regions[6] = 3
    assert next_region(cov) == 6
    s.angle_hist[:] = 5
    s.angle_hist[13, 4] = 0
    assert next_angle_bin(cov) == (13, 4)
    steps = next_steps(cov, "random")
    assert steps["angle"]["dof"] == "middle_pip_flexion_deg" and steps["region"]["index"] == 6
    assert "middle pip flexion" in steps["prompt"] and "palm side" not in steps["prompt"]
    s.regions[6] = 10
    s.angle_hist[13, 4] = 5
    assert next_steps(cov, "random")["prompt"] == "Every target of this mode is covered."


def test_prompt_text_names_the_poses() -> None:
    cov = SubjectCoverage("s")
    _all_pairs_but(cov, [(0, 31)])
    text = next_steps(cov, "schemed", 0)["prompt"]
    assert text.startswith("Move naturally to pose 31 (a fist)")
    text = next_steps(cov, "schemed", 5)["prompt"]
    assert text.startswith("Make pose 0 (all fingers straight). Then move naturally to pose 31")
