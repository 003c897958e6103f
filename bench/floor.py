"""The floor of the live path: the work no implementation of it can skip, measured alone on the same data.

Used by bench/service.py and bench/replay.py so that their CPU figures come with a same-run floor (on this
shared machine the absolute figures move ~2x with the other engineers' load; a ratio to a floor measured
in the same process a moment later moves much less). The floor of one second of the session:

- ``rvl_encode``: the depth codec encoding each frame (``recording.codecs.DepthEncoder``, the recording
  default ``rvl``): the service's writer must do it, replay copies the encoded frames and does not;
- ``tracker_decode``: the driver's decoder on every raw tracker read (``drivers.trakstar.decoder``);
- ``ik``: one ``HandIK.solve`` per depth frame (the per-frame scalar path the sync thread uses), on the
  decoded sensor poses nearest before each frame.

Each part is timed by this thread's CPU time (``time.thread_time``), best of ``repeats`` passes.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from bighand_capture.calibration.file import load_calibration
from bighand_capture.hand.ik import HandIK
from bighand_capture.hand.names import SENSOR_NAMES
from bighand_capture.hand.shape import load_hand_shape
from bighand_capture.recording.codecs import DepthEncoder
from bighand_capture.recording.reader import DepthEvent, RecordingReader, TrackerRead
from bighand_capture.service.config import load_config
from bighand_capture.service.factory import unit_ports
from drivers.trakstar.decoder import RecordDecoder
from drivers.trakstar.types import RecordFormat


def _best_cpu_s(fn: Any, repeats: int) -> float:
    """Smallest thread CPU time (s) of ``repeats`` calls of ``fn()`` (the least disturbed pass)."""
    best = float("inf")
    for _ in range(repeats):
        c0 = time.thread_time()
        fn()
        best = min(best, time.thread_time() - c0)
    return best


def measure_floor(session: Path, config: Path, *, repeats: int = 3, encode: bool = True) -> dict[str, Any]:
    """CPU cores (CPU s per session second) of the floor's parts on ``session``, and their sum.

    ``encode``: include the RVL encode of the depth frames (the service's writer does it; replay copies
    the encoded frames). Returns {"parts": {name: cores}, "floor_cores": sum, "session_s": span}.
    """
    cfg = load_config(config)
    fmt = RecordFormat[cfg.tracker.record_format]
    reads: list[TrackerRead] = []
    images: list[np.ndarray] = []
    frame_host: list[int] = []
    for ev in RecordingReader(session).iter_raw(decode_images=encode):
        if isinstance(ev, TrackerRead):
            reads.append(ev)
        elif isinstance(ev, DepthEvent):
            frame_host.append(ev.frame.host_ns)
            if encode:
                images.append(ev.frame.depth)
    if not reads or not frame_host:
        raise ValueError(f"{session}: the floor needs raw tracker reads and depth frames")
    t_all = [r.arrival_ns for r in reads] + frame_host
    session_s = (max(t_all) - min(t_all)) / 1e9
    n_units = len(cfg.tracker.units)

    def decoders() -> dict[int, RecordDecoder]:
        return {u: RecordDecoder(fmt, unit=u, group_mode=True, ports=unit_ports(cfg, u)) for u in range(n_units)}

    def decode_all() -> list[Any]:
        dec = decoders()
        return [dec[r.unit].feed(r.data, r.arrival_ns) for r in reads if r.unit in dec]

    parts: dict[str, float] = {}
    parts["tracker_decode"] = _best_cpu_s(decode_all, repeats) / session_s
    if encode:
        enc = DepthEncoder("rvl")
        parts["rvl_encode"] = _best_cpu_s(lambda: [enc.encode_view(im) for im in images], repeats) / session_s

    # IK inputs: per frame, the newest decoded pose of each sensor that arrived before it
    sensors = cfg.tracker.sensors
    sensor_of = {(sensors[name].unit, sensors[name].port): i for i, name in enumerate(SENSOR_NAMES)}
    pos = np.full((6, 3), np.nan)
    quat = np.full((6, 4), np.nan)
    frames_in: list[tuple[np.ndarray, np.ndarray]] = []
    recs = sorted(((r.host_ns, r) for chunk in decode_all() for r in chunk), key=lambda t: t[0])
    k = 0
    for t in sorted(frame_host):
        while k < len(recs) and recs[k][0] <= t:
            r = recs[k][1]
            s = sensor_of.get((r.unit, r.port))
            if s is not None and r.position_mm is not None and r.quaternion_wxyz is not None:
                pos[s] = r.position_mm
                quat[s] = r.quaternion_wxyz
            k += 1
        if np.isfinite(pos).all():
            frames_in.append((pos.copy(), quat.copy()))
    if not frames_in:
        raise ValueError(f"{session}: no frame has a pose of every sensor before it")
    ik = HandIK(load_hand_shape(cfg.hand.shape), load_calibration(cfg.hand.calibration))
    per_frame = _best_cpu_s(lambda: [ik.solve(p, q) for p, q in frames_in], repeats) / len(frames_in)
    parts["ik"] = per_frame * len(frame_host) / session_s
    return {"parts": {k: round(v, 5) for k, v in parts.items()}, "floor_cores": round(sum(parts.values()), 5),
            "session_s": round(session_s, 3)}
