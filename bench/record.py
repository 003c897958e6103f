"""Writer throughput and CPU for a full live load, per depth codec + chunk compression.

Load per depth frame (60 fps): one real 640x480 depth frame (../shared/data/depth, cycled, seeded +-1
noise on valid pixels), 72 tracker samples (6 sensors x 720 Hz / 60) in 8 put calls with 8 raw reads
(two units, as the USB reads arrive), one annotation (+ skeleton), a status per 60 frames. Items are
pushed as fast as the writer takes them; CPU = process CPU (producer + writer thread) / frames.
cpu_cores_at_60fps = CPU seconds per frame x 60. Prints one JSON object {CONFIG: {...}}.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from record_vs_librealsense import make_frames

from bighand_capture.recording.annotation import FrameAnnotation
from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig
from drivers.depth.frame import DepthFrame, TimestampDomain
from drivers.trakstar.types import TrackerRecord

N_FRAMES = int(os.environ.get("BENCH_FRAMES", "240"))
CONFIGS = {
    "rvl+none": ("rvl", "none"),
    "rvl+lz4": ("rvl", "lz4"),
    "rvl+zstd": ("rvl", "zstd"),
    "delta-zstd+none": ("delta-zstd", "none"),
    "raw+none": ("raw", "none"),
    "raw+lz4": ("raw", "lz4"),
    "raw+zstd": ("raw", "zstd"),
}
FRAME_NS = 16_666_667


def main() -> None:
    frames = make_frames(120)
    rng = np.random.default_rng(0)
    records = [
        [
            TrackerRecord(
                unit=s // 4,
                port=s % 4,
                counter=k,
                host_ns=0,
                position_mm=tuple(rng.normal(0, 100, 3)),
                quaternion_wxyz=(1.0, 0.0, 0.0, 0.0),
                quality=3,
            )
            for s in range(6)
            for _ in range(1)
        ]
        for k in range(12)
    ]
    ann = FrameAnnotation(
        0,
        0,
        "paired",
        sensor_gap_ns=np.zeros(6, np.int64),
        joints_camera_mm=rng.normal(0, 50, (21, 3)),
        uv_px=rng.uniform(0, 640, (21, 2)),
        angles_deg=rng.normal(0, 10, 31),
        joint_valid=np.ones(21, bool),
        joint_reason=("",) * 21,
        residuals_mm=np.zeros(6),
    )
    raw_read = bytes(rng.integers(0, 256, 4 * 14 * 3, dtype=np.uint8).tolist())
    out = {}
    with tempfile.TemporaryDirectory() as d:
        for codec in (
            "rvl",
            "delta-zstd",
            "raw",
        ):  # warm-up: numba cache load, allocations; not measured
            w = RecordingWriter(
                WriterConfig(Path(d) / f"warm-{codec}.mcap", depth_codec=codec),
                SessionInfo(0),
            )
            w.start()
            for k in range(5):
                w.put_depth(
                    DepthFrame(
                        frames[k],
                        0.001,
                        640,
                        480,
                        "Z16 ",
                        k,
                        TimestampDomain.HARDWARE,
                        k,
                        k,
                    ),
                    k,
                )
                w.put_tracker_records(records[k][:6], [k] * 6)
                w.put_annotation(ann)
            w.close()
        for name, (codec, comp) in CONFIGS.items():
            path = Path(d) / f"{name}.mcap"
            w = RecordingWriter(
                WriterConfig(path, depth_codec=codec, chunk_compression=comp),
                SessionInfo(0),
            )
            w.start()
            c0, w0 = time.process_time(), time.perf_counter()
            raw_bytes = 0
            for k in range(N_FRAMES):
                t = 10**9 + k * FRAME_NS
                for j in range(8):
                    tr = t + j * FRAME_NS // 8
                    w.put_tracker_raw(j % 2, raw_read[: 126 if j % 2 == 0 else 63], tr)
                    batch = (
                        records[(k + j) % 12]
                        + records[(k + j + 1) % 12][: 3 + (j % 2) * 0]
                    )
                    w.put_tracker_records(batch[:9], [tr] * 9)
                img = frames[k % len(frames)]
                raw_bytes += img.nbytes
                w.put_depth(
                    DepthFrame(
                        img, 0.001, 640, 480, "Z16 ", k, TimestampDomain.HARDWARE, k, t
                    ),
                    t,
                )
                # a new annotation per frame: queued items must not be modified after the put
                w.put_annotation(replace(ann, depth_sequence=k, frame_capture_ns=t))
                if k % 60 == 0:
                    w.put_status(t, "recording", {"fps": 60.0})
                while (
                    w.queue_depth > 2000
                ):  # producer back-pressure: do not count drops as speed
                    time.sleep(0.0005)
            stats = w.close()
            c1, w1 = time.process_time(), time.perf_counter()
            if stats.dropped:
                raise RuntimeError(f"{name}: dropped {dict(stats.dropped)}")
            cpu_per_frame = (c1 - c0) / N_FRAMES
            out[name] = {
                "frames_per_s": round(N_FRAMES / (w1 - w0), 1),
                "cpu_cores_at_60fps": round(cpu_per_frame * 60, 4),
                "cpu_ms_per_frame": round(cpu_per_frame * 1e3, 3),
                "compression_ratio": round(raw_bytes / path.stat().st_size, 3),
                "file_mb_per_min_at_60fps": round(
                    path.stat().st_size / N_FRAMES * 3600 / 1e6, 1
                ),
            }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
