"""Dataset build speed: ``export`` of annotated demo-sized recordings, per worker, over workers, on Ray.

Inputs: the bundled session (fixtures/demo/session.mcap, raw channels only) replayed once with its config
(``service.replay.replay_recording``: 239 annotated 640x480 depth frames, the annotations ``export``
needs), copied to ``--files`` recordings of distinct names (one output folder each). Every figure is
``image_D*.png`` frames written per second:

- ``frames_per_s_per_worker``: one unit of work (``dataset.unit.run_unit``, a whole folder: read, decode,
  PNG, text files, hashes, marker, rename) run in this process, by its CPU time (``resource`` self
  user + system), best of ``--repeats``. CPU time: on this shared 2-core machine wall time is another
  engineer's load as much as ours.
- ``png_encode_floor_frames_per_s``: the floor, ``cv2.imwrite`` alone of the same 16-bit depth frames
  (decoded beforehand, outside the timing) to PNG files in a temporary folder, by CPU time, best of
  ``--repeats``, its passes alternated with ours: the work no export can skip. ``png_imencode_frames_per_s`` is ``cv2.imencode`` of the
  same frames (the encode without the file write), for reference.
- ``overhead_ratio``: floor / ours (= our CPU per frame / the floor's), per worker; 1.0 would be
  nothing but PNG writing.
- ``scaling``: the whole build (``dataset.runner.run``, process pool of 1 and 2 workers, all the files)
  by wall time from submitting to the pool's shutdown, best of ``--build-repeats`` (1 and 2 alternated);
  ``scaling_2_over_1`` the ratio of the two. Wall time is the point here (parallelism), so it is only
  meaningful on an otherwise idle machine: ``load_avg_1m`` says how idle it was.
  ``build_frames_per_cpu_s``: the same builds' frames per CPU second of this process and its workers
  together, and ``cpu_bound_scaling_2_over_1`` = 2 x that of 2 workers / that of 1: the speed-up two
  free cores would give (what the extra worker costs in CPU: its start, contention), whatever else runs.
- ``ray_local_frames_per_s``: the same build on a local Ray instance of 2 CPUs started before the timing
  (``runner.run(use_ray=True)`` into the running instance), wall time, after one untimed warm-up build
  (Ray's workers start and import on first use).

Prints one JSON object. Usage: ``python bench/export.py [--files 6] [--repeats 5] [--build-repeats 2] [--no-ray]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from bighand_capture.dataset import runner  # noqa: E402
from bighand_capture.dataset.unit import run_unit  # noqa: E402
from bighand_capture.recording.reader import RecordingReader  # noqa: E402
from bighand_capture.service.replay import replay_recording  # noqa: E402

RAY_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def make_inputs(tmp: Path, n: int) -> list[Path]:
    """The demo session replayed once (annotated), copied to ``n`` files take00.mcap, take01.mcap, ..."""
    demo = ROOT / "fixtures" / "demo"
    annotated = tmp / "annotated.mcap"
    replay_recording(demo / "session.mcap", annotated, config=demo / "config.toml")
    rec = tmp / "rec"
    rec.mkdir()
    files = []
    for i in range(n):
        f = rec / f"take{i:02d}.mcap"
        shutil.copyfile(annotated, f)
        files.append(f)
    return files


def decoded_frames(src: Path) -> list:
    """The 16-bit depth frames ``export`` writes for ``src``, in memory (the floor's input)."""
    return [fr.depth_mm for fr in RecordingReader([src], rotated=False).iter_annotated_frames()]


def png_pass(frames: list, scratch: Path) -> tuple[float, float]:
    """CPU s of ``cv2.imwrite`` of every frame to a fresh folder, and of ``cv2.imencode`` of every frame."""
    scratch.mkdir()
    c0 = cpu_s()
    for k, img in enumerate(frames):
        if not cv2.imwrite(str(scratch / f"image_D{k + 1:08d}.png"), img):
            raise OSError("imwrite failed")
    write = cpu_s() - c0
    c0 = cpu_s()
    for img in frames:
        ok, _buf = cv2.imencode(".png", img)
        assert ok
    encode = cpu_s() - c0
    shutil.rmtree(scratch)
    return write, encode


def unit_pass(src: Path, out: Path) -> tuple[float, int]:
    """CPU s of one unit (one folder) run in this process, and its frames."""
    (unit,) = runner.plan("export", [str(src)], str(out))
    c0 = cpu_s()
    res = run_unit(unit)
    spent = cpu_s() - c0
    assert res.status == "done", res.error
    shutil.rmtree(out)
    return spent, res.record["frames"]


def per_worker(src: Path, tmp: Path, repeats: int) -> tuple[float, float, float, int]:
    """(ours, imwrite floor, imencode) frames/s by CPU time, best of ``repeats`` each, the passes of the
    three interleaved (so that a burst of other load hits them alike), after an untimed warm-up of each."""
    frames = decoded_frames(src)
    unit_pass(src, tmp / "warm")
    png_pass(frames, tmp / "png-warm")
    ours = write = encode = float("inf")
    for r in range(repeats):
        spent, n = unit_pass(src, tmp / f"unit{r}")
        assert n == len(frames)
        ours = min(ours, spent)
        w, e = png_pass(frames, tmp / f"png{r}")
        write, encode = min(write, w), min(encode, e)
    n = len(frames)
    return n / ours, n / write, n / encode, n


def children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def build(files: list[Path], out: Path, **how: object) -> tuple[float, float]:
    """One whole build of ``files`` into ``out`` (removed after): (frames/s by wall time, frames per CPU s
    of this process and its pool workers together; the workers are reaped when the pool shuts down)."""
    units = runner.plan("export", [str(f) for f in files], str(out))
    c0 = cpu_s() + children_cpu_s()
    t0 = time.perf_counter()
    results = runner.run(units, **how)
    wall = time.perf_counter() - t0
    cpu = cpu_s() + children_cpu_s() - c0
    bad = [r.error for r in results if r.status != "done"]
    assert not bad, bad
    frames = sum(r.record["frames"] for r in results)
    shutil.rmtree(out)
    return frames / wall, frames / cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=6, help="recordings in the scaling and Ray builds")
    ap.add_argument("--repeats", type=int, default=5, help="passes of the per-worker figures")
    ap.add_argument("--build-repeats", type=int, default=2, help="builds per scaling / Ray figure")
    ap.add_argument("--no-ray", action="store_true", help="leave out the Ray figure")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-export-"))
    try:
        files = make_inputs(tmp, args.files)
        ours, floor_write, floor_encode, frames = per_worker(files[0], tmp, args.repeats)
        scaling: dict[str, float] = {}
        cpu_eff: dict[str, float] = {}
        for r in range(args.build_repeats):
            for jobs in (1, 2):  # alternated, so that a burst of other load hits both alike
                wall_fps, cpu_fps = build(files, tmp / f"pool{jobs}-{r}", jobs=jobs)
                scaling[str(jobs)] = max(scaling.get(str(jobs), 0.0), wall_fps)
                cpu_eff[str(jobs)] = max(cpu_eff.get(str(jobs), 0.0), cpu_fps)
        ray_fps = None
        if not args.no_ray:
            os.environ.update(RAY_ENV)
            import ray

            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
            try:
                build(files, tmp / "ray-warm", use_ray=True)
                ray_fps = max(build(files, tmp / f"ray{r}", use_ray=True)[0] for r in range(args.build_repeats))
            finally:
                ray.shutdown()
        print(json.dumps({
            "frames_per_s_per_worker": round(ours, 1),
            "png_encode_floor_frames_per_s": round(floor_write, 1),
            "png_imencode_frames_per_s": round(floor_encode, 1),
            "overhead_ratio": round(floor_write / ours, 3),
            "scaling": {k: round(v, 1) for k, v in scaling.items()},
            "scaling_2_over_1": round(scaling["2"] / scaling["1"], 3),
            "build_frames_per_cpu_s": {k: round(v, 1) for k, v in cpu_eff.items()},
            "cpu_bound_scaling_2_over_1": round(2 * cpu_eff["2"] / cpu_eff["1"], 3),
            "ray_local_frames_per_s": None if ray_fps is None else round(ray_fps, 1),
            "frames_per_file": frames,
            "files": args.files,
            "frame_size": "640x480 uint16",
            "cpu_count": os.cpu_count(),
            "load_avg_1m": round(os.getloadavg()[0], 2),
        }))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
