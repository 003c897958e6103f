"""IK benchmark: batched throughput, live per-frame latency, and noise propagation.

Prints one JSON object:
  batched_frames_per_s   HandIK.solve_batch on 100k synthetic frames (best of 5 runs; median alongside)
  live_frame_us_p50/p99  HandIK.solve, one frame at a time (2000 frames after 200 warm-up)
  *_cpu                  the same by this process's CPU time (process_time / thread_time): on the shared
                         machine the wall-clock figures move with the other engineers' load, these much less
  noise                  sensor noise (trakSTAR spec 1.4 mm / 0.5 deg RMS; real resting-sensor jitter) -> mean/RMS
                         joint error (mm) per joint class and RMS angle errors (deg), for the paper's T-D-M
                         plane ("tdm") and the nail sensor's plane ("sensor")
  exact_max_joint_error_mm  noise-free round trip on the same frames
Run: python bench/ik.py > bench/results/ik.json
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import numpy as np

from bighand_capture.hand.ik import HandIK, IKFlags, IKOptions
from bighand_capture.hand.kinematics import forward_kinematics
from bighand_capture.hand.names import DIP_IDX, MCP_IDX, PIP_IDX, TIP_IDX, WRIST
from bighand_capture.hand.shape import HandShape
from bighand_capture.hand.synthetic import add_tracker_noise, synthetic_dof

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    """Run the benchmark and print the JSON object."""
    shape = HandShape.load(ROOT / "fixtures" / "hands" / "S01-hand.toml")
    n = 100_000
    dof = synthetic_dof(n, seed=1)
    fk = forward_kinematics(shape, dof)
    ik = HandIK(shape)
    pos, quat = fk.sensor_positions_mm, fk.sensor_quaternions_wxyz
    valid = np.ones((n, 6), bool)

    times, cpu = [], []
    for _ in range(5):  # best of 5 (timeit practice): the machine is shared, the minimum is the least disturbed
        t0, c0 = time.perf_counter(), time.process_time()
        res = ik.solve_batch(pos, quat, valid)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    batched = n / float(np.min(times))
    batched_median = n / float(np.median(times))
    exact_err = float(np.abs(res.joints_mm - fk.joints_mm).max())
    exact_dof_err = float(np.abs(res.dof - dof).max())

    lat, lat_cpu = [], []
    for i in range(2200):
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        ik.solve(pos[i], quat[i], valid[i])
        lat.append(time.perf_counter_ns() - t0)
        lat_cpu.append(time.thread_time_ns() - c0)
    lat_us = np.array(lat[200:]) / 1000.0
    lat_cpu_us = np.array(lat_cpu[200:]) / 1000.0

    m = 20_000
    # noise cases: the trakSTAR accuracy spec (what the brief asks for), and the jitter of a real resting
    # palm sensor (S6 in ../shared/data/trakstar/six-sensors-two-units-3.csv, quietest 1 s window: 0.31 mm,
    # 0.15 deg, an upper bound: it includes the subject's tremor)
    # and a flat hand (PIP and DIP flexion 0-5 deg), where the paper's T-D-M plane is ill-conditioned
    cases = {"spec_1.4mm_0.5deg": (1.4, 0.5, False), "real_jitter_0.31mm_0.15deg": (0.31, 0.15, False),
             "spec_1.4mm_0.5deg_flat_hand": (1.4, 0.5, True)}  # fmt: skip
    flat_dof = dof[:m].copy()
    rng = np.random.default_rng(3)
    for f in range(5):
        for k in (3, 4):
            flat_dof[:, 6 + 5 * f + k] = rng.uniform(0.0, 5.0, m)
    flat_fk = forward_kinematics(shape, flat_dof)
    noise: dict[str, dict[str, dict[str, float]]] = {}
    classes = {"wrist": [WRIST], "mcp": list(MCP_IDX), "pip": list(PIP_IDX), "dip": list(DIP_IDX), "tip": list(TIP_IDX)}
    for case, (pos_rms, ang_rms, flat) in cases.items():
        src = flat_fk if flat else fk
        true_dof = flat_dof if flat else dof[:m]
        true_joints = src.joints_mm[:m]
        npos, nquat = add_tracker_noise(src.sensor_positions_mm[:m], src.sensor_quaternions_wxyz[:m],
                                        position_rms_mm=pos_rms, orientation_rms_deg=ang_rms, seed=2)  # fmt: skip
        noise[case] = {}
        for plane in ("tdm", "sensor"):
            r = HandIK(shape, options=IKOptions(pip_plane=plane)).solve_batch(npos, nquat)
            err = np.linalg.norm(r.joints_mm - true_joints, axis=-1)
            ok = r.valid
            entry: dict[str, float] = {
                "mean_joint_error_mm": float(np.nanmean(np.where(ok, err, np.nan))),
                "rms_joint_error_mm": float(np.sqrt(np.nanmean(np.where(ok, err**2, np.nan)))),
                "valid_joint_fraction": float(ok.mean()),
            }
            for name, idx in classes.items():
                entry[f"mean_{name}_error_mm"] = float(np.nanmean(np.where(ok[:, idx], err[:, idx], np.nan)))
            d_err = r.dof[:, 6:] - true_dof[:, 6:]
            entry["rms_finger_angle_error_deg"] = float(np.sqrt(np.nanmean(d_err**2)))
            entry["rms_pip_flexion_error_deg"] = float(np.sqrt(np.nanmean(d_err.reshape(m, 5, 5)[..., 3] ** 2)))
            pip_flags = r.joint_flags[:, list(PIP_IDX)]
            for flag in (IKFlags.COLLINEAR, IKFlags.SIDE_CONFLICT, IKFlags.BEYOND_REACH, IKFlags.NOT_COMPUTED,
                         IKFlags.AMBIGUOUS):  # fmt: skip
                entry[f"pip_{flag.name.lower()}_fraction"] = float(np.mean((pip_flags & flag) != 0))
            noise[case][plane] = entry

    print(json.dumps({
        "batched_frames_per_s": round(batched),
        "live_frame_us_p50": round(float(np.percentile(lat_us, 50)), 1),
        "live_frame_us_p99": round(float(np.percentile(lat_us, 99)), 1),
        "batched_frames_per_s_median": round(batched_median),
        "batched_frames_per_s_cpu": round(n / float(np.min(cpu))),
        "live_frame_us_p50_cpu": round(float(np.percentile(lat_cpu_us, 50)), 1),
        "batched_frames": n,
        "exact_max_joint_error_mm": exact_err,
        "exact_max_dof_error": exact_dof_err,
        "noise_frames": m,
        "noise": noise,
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "cpu_count_shared": 2},
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
