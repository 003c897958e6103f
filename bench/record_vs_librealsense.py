"""Our default MCAP writer vs librealsense's own recorder, on the same real depth frames, in one run.

Frames: the real 640x480 depth PNGs of ../shared/data/depth, cycled, with seeded +-1 unit noise on valid
pixels so that no two frames are identical. Rounds alternate: librealsense (rs.software_device +
rs.recorder, its default: compression on, .db3 in 2.58+) then ours (RecordingWriter default config:
codec rvl + preview channel, no chunk compression, 40 ms chunks). CPU = process CPU (all threads: the recorder
and our writer thread both count) from the first frame to the file being closed. Prints one JSON object.
"""

from __future__ import annotations

import glob
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = (
    Path(os.environ.get("BIGHAND_SHARED_DATA", ROOT.parent / "shared" / "data"))
    / "depth"
)

from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig
from drivers.depth.frame import DepthFrame, TimestampDomain

ROUNDS = int(os.environ.get("BENCH_ROUNDS", "8"))  # 720 frames: run-to-run noise ~+-5 %
FRAMES_PER_ROUND = int(os.environ.get("BENCH_FRAMES", "90"))
W, H, FPS = 640, 480, 60


def make_frames(n: int, seed: int = 0) -> list[np.ndarray]:
    imgs = [
        cv2.imread(f, cv2.IMREAD_UNCHANGED)
        for f in sorted(glob.glob(str(DATA / "*.png")))
    ]
    if not imgs:
        raise SystemExit(f"no depth PNGs in {DATA}")
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        im = imgs[k % len(imgs)].astype(np.int32)
        noisy = np.where(
            im > 0, np.clip(im + rng.integers(-1, 2, im.shape), 1, 65535), 0
        )
        out.append(noisy.astype(np.uint16))
    return out


def run_librealsense(
    frames: list[np.ndarray], path: str, first_number: int
) -> tuple[float, float, int]:
    import pyrealsense2 as rs

    dev = rs.software_device()
    sensor = dev.add_sensor("Depth")
    intr = rs.intrinsics()
    intr.width, intr.height, intr.ppx, intr.ppy, intr.fx, intr.fy = (
        W,
        H,
        320.0,
        240.0,
        475.0,
        475.0,
    )
    intr.model = rs.distortion.none
    intr.coeffs = [0.0] * 5
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = rs.stream.depth, 0, 0
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = W, H, FPS, 2, rs.format.z16
    vs.intrinsics = intr
    profile = sensor.add_video_stream(vs)
    sensor.add_read_only_option(rs.option.depth_units, 0.001)
    done = threading.Event()
    got = [0]

    def on_frame(_f: object) -> None:
        got[0] += 1
        if got[0] == len(frames):
            done.set()

    rec = rs.recorder(path, dev)  # default: compression enabled
    rsensor = rec.query_sensors()[0]
    rsensor.open(profile)
    rsensor.start(on_frame)
    c0, w0 = time.process_time(), time.perf_counter()
    for k, img in enumerate(frames):
        f = rs.software_video_frame()
        f.pixels = img
        f.bpp, f.stride = 2, 2 * W
        f.timestamp = (first_number + k) * 1000.0 / FPS
        f.domain = rs.timestamp_domain.hardware_clock
        f.frame_number = first_number + k
        f.profile = profile.as_video_stream_profile()
        f.depth_units = 0.001
        sensor.on_video_frame(f)
    if not done.wait(60):
        raise RuntimeError(f"librealsense delivered {got[0]} of {len(frames)} frames")
    rsensor.stop()
    rsensor.close()
    del rsensor, rec  # closes the file
    c1, w1 = time.process_time(), time.perf_counter()
    out = Path(path)  # a .db3 file (2.58+) or a .bag / folder (older wheels)
    files = (
        [p for p in out.rglob("*") if p.is_file()]
        if out.is_dir()
        else list(out.parent.glob(out.name + "*"))
    )
    size = sum(p.stat().st_size for p in files)
    return c1 - c0, w1 - w0, size


def run_ours(
    frames: list[np.ndarray], path: Path, first_number: int
) -> tuple[float, float, int]:
    w = RecordingWriter(
        WriterConfig(path), SessionInfo(SessionInfo.current_offset_ns())
    )
    w.start()
    t0 = time.monotonic_ns()
    c0, w0 = time.process_time(), time.perf_counter()
    for k, img in enumerate(frames):
        n = first_number + k
        w.put_depth(
            DepthFrame(
                img,
                0.001,
                W,
                H,
                "Z16 ",
                n * 16_666_667,
                TimestampDomain.HARDWARE,
                n,
                t0 + k * 16_666_667,
            )
        )
    stats = w.close()
    c1, w1 = time.process_time(), time.perf_counter()
    if stats.dropped or stats.depth_frames != len(frames):
        raise RuntimeError(f"our writer dropped frames: {dict(stats.dropped)}")
    return c1 - c0, w1 - w0, path.stat().st_size


def librealsense_cpu_ms_per_frame(rounds: int = 4, frames_per_round: int = FRAMES_PER_ROUND) -> float:
    """librealsense's recorder alone on the real depth frames: process CPU ms per frame (after a warm-up).

    For a same-run reference in another benchmark (bench/service.py): call it when nothing else of the
    process runs, since it counts the whole process's CPU time.
    """
    frames = make_frames(frames_per_round * 2)
    with tempfile.TemporaryDirectory() as d:
        run_librealsense(frames[:5], str(Path(d) / "warm.db3"), 0)
        cpu = 0.0
        for r in range(rounds):
            chunk = frames[(r % 2) * frames_per_round : (r % 2 + 1) * frames_per_round]
            cpu += run_librealsense(chunk, str(Path(d) / f"rs{r}.db3"), r * frames_per_round)[0]
    return cpu / (rounds * frames_per_round) * 1e3


def main() -> None:
    frames = make_frames(FRAMES_PER_ROUND * 2)
    raw = sum(f.nbytes for f in frames[:FRAMES_PER_ROUND])
    # warm up both (numba JIT cache, librealsense init) outside the measurement
    with tempfile.TemporaryDirectory() as d:
        run_ours(frames[:5], Path(d) / "warm.mcap", 0)
        run_librealsense(frames[:5], str(Path(d) / "warm.db3"), 0)
    tot = {"ours": [0.0, 0.0, 0], "rs": [0.0, 0.0, 0]}
    with tempfile.TemporaryDirectory() as d:
        for r in range(ROUNDS):
            chunk = frames[(r % 2) * FRAMES_PER_ROUND : (r % 2 + 1) * FRAMES_PER_ROUND]
            for name in ("rs", "ours") if r % 2 == 0 else ("ours", "rs"):
                if name == "rs":
                    res = run_librealsense(
                        chunk, str(Path(d) / f"rs{r}.db3"), r * FRAMES_PER_ROUND
                    )
                else:
                    res = run_ours(
                        chunk, Path(d) / f"ours{r}.mcap", r * FRAMES_PER_ROUND
                    )
                for i in range(3):
                    tot[name][i] += res[i]
    n = ROUNDS * FRAMES_PER_ROUND
    ours_ms = tot["ours"][0] / n * 1e3
    rs_ms = tot["rs"][0] / n * 1e3
    print(
        json.dumps(
            {
                "ours_cpu_ms_per_frame": round(ours_ms, 3),
                "librealsense_cpu_ms_per_frame": round(rs_ms, 3),
                "cpu_ratio": round(rs_ms / ours_ms, 3),
                "ours_compression_ratio": round(raw * ROUNDS / tot["ours"][2], 3),
                "librealsense_compression_ratio": round(raw * ROUNDS / tot["rs"][2], 3),
                "ours_frames_per_s": round(n / tot["ours"][1], 1),
                "librealsense_frames_per_s": round(n / tot["rs"][1], 1),
                "frames": n,
                "ours_config": "depth_codec=rvl + preview (1/4 size, every 4th frame), chunk compression none (default), 40 ms chunks",
                "librealsense_version": __import__("pyrealsense2").__version__,
            }
        )
    )


if __name__ == "__main__":
    main()
