"""PIP ambiguity benchmark: how often each rule picks the right one of the two PIP solutions.

The nail sensor and the palm sensor fix MCP, DIP and TIP; the PIP and its mirror image about line MCP-DIP
fit them equally. On hands posed by forward kinematics (the truth; every finger at the same PIP/DIP
flexion, the other dof seeded-random), for each rule: the fraction of PIPs on the right solution
(``right``: within 1e-3 mm of the truth noise-free; under noise: nearer the truth than the truth's mirror),
within 1 mm, of the wrong ones the fraction flagged, and noise-free of those more than 1 mm off the
fraction flagged (AMBIGUOUS or another flag: the done criterion, 1.0 for every rule).

Rules: ``paper_side_rule`` (T-D-M plane, pip_choice="side_rule": the paper's rule (4), the flexed side
where T, D, M are collinear), ``sensor_plane_rule`` (nail sensor's plane, side_rule: always the flexed
side), ``anatomical_prior`` (pip_choice="prior", frame by frame), ``prior_plus_continuity`` (the live path
with a PipContinuity on a moving sequence: at 60 fps each finger's PIP goes from +30 deg to the swept
value and back, 4 s per sweep value; only the frames at the swept range are counted).
Sweeps: the hyperextension the lead asked for (PIP -20..0, DIP -10..+30 deg), its flexed mirror
(PIP 0..+20) to show what a rule gives up for it, each noise-free, with a real resting sensor's jitter
(0.31 mm, 0.15 deg, as bench/ik.py) and with the trakSTAR accuracy spec as noise (1.4 mm, 0.5 deg).
Run: python bench/ik_ambiguity.py > bench/results/ik_ambiguity.json
"""

from __future__ import annotations

import json
import platform
from pathlib import Path
from typing import Any

import numpy as np

from bighand_capture.hand.ik import HandIK, IKFlags, IKOptions, PipContinuity
from bighand_capture.hand.kinematics import forward_kinematics
from bighand_capture.hand.names import DIP_IDX, MCP_IDX, PIP_IDX, dof_index
from bighand_capture.hand.shape import HandShape
from bighand_capture.hand.synthetic import add_tracker_noise, synthetic_dof

ROOT = Path(__file__).resolve().parents[1]
PIPS = list(PIP_IDX)
RULES = {
    "paper_side_rule": IKOptions(pip_plane="tdm", pip_choice="side_rule"),
    "sensor_plane_rule": IKOptions(pip_plane="sensor", pip_choice="side_rule"),
    "anatomical_prior": IKOptions(pip_plane="tdm", pip_choice="prior"),
}


def _mirror_pip(joints: np.ndarray) -> np.ndarray:
    """(N, 5, 3) each true PIP reflected about its true line MCP-DIP (the other solution)."""
    m, d, p = joints[:, list(MCP_IDX)], joints[:, list(DIP_IDX)], joints[:, PIPS]
    u = (d - m) / np.linalg.norm(d - m, axis=-1, keepdims=True)
    foot = m + np.sum((p - m) * u, axis=-1, keepdims=True) * u
    return 2.0 * foot - p


def _score(pip: np.ndarray, flags: np.ndarray, truth: np.ndarray, noisy: bool) -> dict[str, float | None]:
    """Fractions over all (frame, finger) PIPs: right solution, within 1 mm, flagged when wrong / > 1 mm off."""
    err = np.linalg.norm(pip - truth[:, PIPS], axis=-1)
    right = err < np.linalg.norm(pip - _mirror_pip(truth), axis=-1) if noisy else err < 1e-3
    off = err > 1.0
    wrong = ~right
    out: dict[str, float | None] = {
        "right": round(float(right.mean()), 4),
        "within_1mm": round(float((~off).mean()), 4),
        "wrong_flagged": round(float((wrong & (flags != 0)).sum() / wrong.sum()), 4) if wrong.any() else None,
        "ambiguous_flagged": round(float(((flags & IKFlags.AMBIGUOUS) != 0).mean()), 4),
        "max_error_mm": round(float(err.max()), 3),
    }
    if not noisy:  # the done criterion: noise-free, every PIP more than 1 mm off carries a flag
        out["off_gt_1mm_flagged"] = round(float(((flags != 0) & off).sum() / off.sum()), 4) if off.any() else None
    return out


def _grid_dof(pip_range: tuple[float, float], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Every (PIP, DIP) of the grid (1 deg x 2 deg steps) on every finger; other dof seeded-random."""
    p = np.arange(pip_range[0], pip_range[1] + 0.5, 1.0)
    q = np.arange(-10.0, 30.5, 2.0)
    pp, qq = (a.ravel() for a in np.meshgrid(p, q, indexing="ij"))
    dof = synthetic_dof(len(pp), rate_hz=3.0, seed=seed)  # 3 Hz sampling: well spread hand poses
    for f in range(5):
        dof[:, dof_index(f, 3)], dof[:, dof_index(f, 4)] = pp, qq
    return dof, np.stack([pp, qq], axis=1)


def _sequence_dof(pip_range: tuple[float, float], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """60 fps: per swept value (PIP, DIP) of the grid edge, the fingers go +30 -> value -> +30 in 4 s."""
    targets = [(p, q) for p in np.arange(pip_range[0], pip_range[1] + 0.5, 2.0) for q in (-10.0, 0.0, 10.0, 20.0, 30.0)]
    n_each = 240
    s = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n_each) / n_each)  # 0 -> 1 -> 0
    dof = synthetic_dof(n_each * len(targets), rate_hz=60.0, seed=seed)
    counted = np.zeros(len(dof), bool)
    for k, (p, q) in enumerate(targets):
        sl = slice(k * n_each, (k + 1) * n_each)
        pip = 30.0 + (p - 30.0) * s
        dip = 15.0 + (q - 15.0) * s
        for f in range(5):
            dof[sl, dof_index(f, 3)], dof[sl, dof_index(f, 4)] = pip, dip
        lo, hi = pip_range
        counted[sl] = (pip >= lo - 1e-9) & (pip <= hi + 1e-9)
    return dof, counted


def _run(shape: HandShape, pip_range: tuple[float, float], noise: tuple[float, float] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    dof, _ = _grid_dof(pip_range, seed=1)
    fk = forward_kinematics(shape, dof)
    pos, quat = fk.sensor_positions_mm, fk.sensor_quaternions_wxyz
    noisy = noise is not None
    if noise is not None:
        pos, quat = add_tracker_noise(pos, quat, position_rms_mm=noise[0], orientation_rms_deg=noise[1], seed=2)
    for name, opt in RULES.items():
        r = HandIK(shape, options=opt).solve_batch(pos, quat)
        out[name] = _score(r.joints_mm[:, PIPS], r.joint_flags[:, PIPS], fk.joints_mm, noisy)
    out["poses"] = len(dof)
    sdof, counted = _sequence_dof(pip_range, seed=3)
    sfk = forward_kinematics(shape, sdof)
    spos, squat = sfk.sensor_positions_mm, sfk.sensor_quaternions_wxyz
    if noise is not None:
        spos, squat = add_tracker_noise(spos, squat, position_rms_mm=noise[0], orientation_rms_deg=noise[1], seed=4)
    ik = HandIK(shape)
    state = PipContinuity()
    pips, flags = np.empty((len(sdof), 5, 3)), np.empty((len(sdof), 5), np.uint32)
    for i in range(len(sdof)):
        if i % 240 == 0:
            state.reset()  # each sweep value starts afresh (at +30 deg: unambiguous)
        fr = ik.solve(spos[i], squat[i], continuity=state)
        pips[i], flags[i] = fr.joints_mm[PIPS], fr.joint_flags[PIPS]
    out["prior_plus_continuity"] = _score(pips[counted], flags[counted], sfk.joints_mm[counted], noisy)
    alone = HandIK(shape).solve_batch(spos[counted], squat[counted])
    out["prior_plus_continuity"]["same_frames_prior_alone_right"] = _score(
        alone.joints_mm[:, PIPS], alone.joint_flags[:, PIPS], sfk.joints_mm[counted], noisy)["right"]
    out["sequence_frames_counted"] = int(counted.sum())
    return out


def _issue_case(shape: HandShape) -> dict[str, Any]:
    """PIP -5, DIP +20 deg on every finger (the issue's example): PIP error and flags per rule."""
    dof = synthetic_dof(1, seed=7)[0]
    for f in range(5):
        dof[dof_index(f, 3)], dof[dof_index(f, 4)] = -5.0, 20.0
    fk = forward_kinematics(shape, dof)
    out = {}
    for name, opt in RULES.items():
        fr = HandIK(shape, options=opt).solve(fk.sensor_positions_mm, fk.sensor_quaternions_wxyz)
        err = np.linalg.norm(fr.joints_mm[PIPS] - fk.joints_mm[PIPS], axis=-1)
        out[name] = {"index_pip_error_mm": round(float(err[1]), 3), "index_pip_ambiguity_mm": round(float(fr.pip_ambiguity_mm[1]), 3),
                     "index_pip_flags": [f.name for f in IKFlags if f and int(fr.joint_flags[PIP_IDX[1]]) & f]}  # fmt: skip
    return out


def main() -> None:
    """Run the benchmark and print the JSON object."""
    shape = HandShape.load(ROOT / "fixtures" / "hands" / "S01-hand.toml")
    print(json.dumps({
        "truth": "forward kinematics of fixtures/hands/S01-hand.toml; all five fingers at the swept PIP/DIP",
        **{f"{sweep}{suffix}": _run(shape, pips, noise)
           for suffix, noise in (("", None), ("_real_jitter_0.31mm_0.15deg", (0.31, 0.15)),
                                 ("_spec_noise_1.4mm_0.5deg", (1.4, 0.5)))
           for sweep, pips in (("hyperextended_pip_-20..0_dip_-10..30", (-20.0, 0.0)),
                               ("flexed_pip_0..20_dip_-10..30", (0.0, 20.0)))},
        "issue_case_pip_-5_dip_+20": _issue_case(shape),
        "machine": {"python": platform.python_version(), "numpy": np.__version__},
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
