"""What to capture next, by largest deficit against the targets, as sentences an operator reads out.

Per mode (the paper's three subsets): schemed -> the next extremal-pose pair and the next third-person
viewpoint region; random -> the finger dof bin furthest from its target and the next region; egocentric
-> the next pair and the next egocentric region. Ties between pairs of equal deficit go to a pair that
starts at the pose the hand holds now (one move instead of two), then to the pair whose poses differ in
the fewest fingers from it, then to the lowest pair index (deterministic).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bighand_capture.hand.names import FINGER_DOF, FINGERS
from bighand_capture.protocol.coverage import ANGLE_BINS, SubjectCoverage, angle_bin_edges
from bighand_capture.protocol.poses import PAIRS, pose_instruction, pose_name
from bighand_capture.protocol.viewpoint import region_name


def next_pair(coverage: SubjectCoverage, held: int | None = None) -> tuple[int, int] | None:
    """(from, to) of the pair with the largest deficit (from = the held pose when the pair contains it);
    None when every pair reached its target."""
    deficit = coverage.targets.pair_transitions - coverage.pair_counts()
    best = int(deficit.max())
    if best <= 0:
        return None
    cand = np.flatnonzero(deficit == best)

    def key(i: int) -> tuple[int, int, int]:
        a, b = PAIRS[i]
        if held is None:
            return (1, 0, i)
        if held in (a, b):
            return (0, 0, i)
        return (1, min(bin(held ^ a).count("1"), bin(held ^ b).count("1")), i)

    i = min(cand.tolist(), key=key)
    a, b = PAIRS[i]
    if held is not None and b == held:
        a, b = b, a
    elif held is not None and held != a and bin(held ^ b).count("1") < bin(held ^ a).count("1"):
        a, b = b, a  # start from the end nearer to the current pose
    return a, b


def next_region(coverage: SubjectCoverage, egocentric: bool = False) -> int | None:
    """The viewpoint region with the largest frame deficit; None when all reached the target."""
    deficit = coverage.targets.region_frames - coverage.region_frames(egocentric)
    return int(np.argmax(deficit)) if deficit.max() > 0 else None


def next_angle_bin(coverage: SubjectCoverage) -> tuple[int, int] | None:
    """(finger dof 0..24, bin) with the largest deficit; None when all reached the target."""
    deficit = coverage.targets.angle_bin_frames - coverage.angle_hist()
    if deficit.max() <= 0:
        return None
    k, b = np.unravel_index(int(np.argmax(deficit)), deficit.shape)
    return int(k), int(b)


def pair_prompt(a: int, b: int, held: int | None) -> str:
    """'Move naturally from ... to ...' for pair (a, b)."""
    start = "" if held == a else f"Make pose {a} ({pose_instruction(a)}). Then "
    verb = "move" if start else "Move"
    return f"{start}{verb} naturally to pose {b} ({pose_instruction(b)}), and back."


def next_steps(coverage: SubjectCoverage, mode: str, held: int | None = None) -> dict[str, Any]:
    """The next targets of ``mode`` and the prompt (one or two sentences) the panel shows."""
    ego = mode == "egocentric"
    out: dict[str, Any] = {"pair": None, "region": None, "angle": None}
    parts = []
    if mode in ("schemed", "egocentric"):
        p = next_pair(coverage, held)
        if p is not None:
            out["pair"] = {"from": p[0], "to": p[1], "from_name": pose_name(p[0]), "to_name": pose_name(p[1])}
            parts.append(pair_prompt(p[0], p[1], held))
    else:
        ab = next_angle_bin(coverage)
        if ab is not None:
            k, b = ab
            edges = angle_bin_edges(k)
            finger, dof = FINGERS[k // 5], FINGER_DOF[k % 5].replace("_", " ")
            out["angle"] = {"dof": f"{finger}_{FINGER_DOF[k % 5]}_deg", "bin": b, "bins": ANGLE_BINS,
                            "low_deg": float(edges[b]), "high_deg": float(edges[b + 1])}
            parts.append(f"Explore freely, with the {finger} {dof} between {edges[b]:.0f} and {edges[b + 1]:.0f} deg.")
    r = next_region(coverage, ego)
    if r is not None:
        out["region"] = {"index": r, "name": region_name(r, ego)}
        if ego:
            parts.append(f"Look at the hand so that it is seen at {region_name(r, True)}.")
        else:
            parts.append(f"Turn the hand: {region_name(r)}; small random changes of view within it.")
    out["prompt"] = " ".join(parts) if parts else "Every target of this mode is covered."
    return out
