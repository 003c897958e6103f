"""The sync thread's work on a synthetic session with known truth: decode -> timing -> sync -> IK."""

from __future__ import annotations

import itertools
import threading

import numpy as np
import pytest

from bighand_capture.sim.demo_fixture import demo_calibration
from bighand_capture.sim.demo_session import SENSOR_PORTS, DemoSpec, generate
from bighand_capture.devices.sources import DepthSource, EndOfSession, TrackerChunk
from bighand_capture.service.merge import ArrivalMerger
from bighand_capture.service.pipeline import Pipeline
from bighand_capture.service.processing import FrameProcessor, FrameResult, ProcessorSettings
from drivers.depth.frame import DepthFrame, TimestampDomain
from drivers.trakstar.decoder import RecordDecoder
from drivers.trakstar.types import RecordFormat

SPEC = DemoSpec(duration_s=1.5, seed=5)


@pytest.fixture(scope="module")
def session():
    return generate(SPEC)


def run(session, mode: str, ik_batch: int = 6, **settings: int) -> tuple[FrameProcessor, list[FrameResult]]:
    ports = {f"S{i + 1}": p for i, p in enumerate(SENSOR_PORTS)}
    proc = FrameProcessor(ProcessorSettings(sensor_ports=ports, tracker_latency_ns=SPEC.tracker_floor_ns[0],
                                            camera_latency_ns=SPEC.camera_floor_ns, sync_mode=mode, **settings),
                          session.shape, demo_calibration(session), ik_batch=ik_batch)
    out = feed(proc, merged_items(session))
    out += proc.flush()
    return proc, [r for r in out if isinstance(r, FrameResult)]


def merged_items(session) -> list:
    """The session's decoded tracker chunks and (imageless) depth frames in the sync thread's order."""
    dec = {0: RecordDecoder(RecordFormat.POSITION_QUATERNION, unit=0, group_mode=True, ports=(0, 1, 2, 3)),
           1: RecordDecoder(RecordFormat.POSITION_QUATERNION, unit=1, group_mode=True, ports=(0, 1))}
    merger = ArrivalMerger(3)
    items: list = []
    blank = np.zeros((0, 0), np.uint16)
    for r in session.reads:
        chunk = TrackerChunk(r.unit, r.host_ns, r.data, dec[r.unit].feed(r.data, r.host_ns))
        items += merger.push(r.unit, r.host_ns, chunk)
    for i in range(len(session.frame_host_ns)):
        f = DepthFrame(blank, 0.000125, 640, 480, "Z16 ", int(session.frame_device_ns[i]), TimestampDomain.HARDWARE,
                       int(session.frame_sequence[i]), int(session.frame_host_ns[i]))
        items += merger.push(2, f.host_ns, f)
    return items + merger.flush()


def feed(proc: FrameProcessor, items: list) -> list:
    out: list = []
    for it in items:
        out += proc.add_tracker(it) if isinstance(it, TrackerChunk) else proc.add_depth(it)
    return out


def _errors(session, results: list[FrameResult]) -> np.ndarray:
    idx = {int(s): i for i, s in enumerate(session.frame_sequence)}
    return np.concatenate([np.linalg.norm(r.annotation.joints_camera_mm - session.truth_joints_cam_mm[idx[r.annotation.depth_sequence]], axis=1)
                           for r in results if r.annotation.joints_camera_mm is not None])


def test_every_frame_gets_one_result_and_joints_match_the_truth(session) -> None:
    proc, results = run(session, "nearest")
    assert sorted(r.annotation.depth_sequence for r in results) == sorted(int(s) for s in session.frame_sequence)
    st = proc.status()
    assert st["sync"]["paired"] >= len(results) - 6  # only frames before the tracker's first records
    assert st["ik"]["valid_pct"] == 100.0
    assert st["sync"]["gap_us"]["max"] <= 700.0
    err = _errors(session, results)
    assert err.mean() < 0.5  # mm: 14-bit quantisation + up to 0.7 ms of hand motion
    assert {s["name"] for s in st["timing"]["streams"]} == {"tracker0", "tracker1", "camera"}


def test_interpolation_is_at_least_as_close_to_the_truth(session) -> None:
    _, near = run(session, "nearest")
    _, interp = run(session, "interpolate")
    assert _errors(session, interp).mean() <= _errors(session, near).mean() + 1e-9
    assert any(r.annotation.sync_class == "interpolated" for r in interp)


def test_ik_batching_does_not_change_the_annotations(session) -> None:
    _, one = run(session, "nearest", ik_batch=1)
    _, six = run(session, "nearest", ik_batch=6)
    assert [r.annotation.depth_sequence for r in one] == [r.annotation.depth_sequence for r in six]
    for a, b in zip(one, six, strict=True):
        if a.annotation.joints_camera_mm is not None:
            np.testing.assert_allclose(a.annotation.joints_camera_mm, b.annotation.joints_camera_mm, rtol=0, atol=1e-9)


class _EndedCamera(DepthSource):
    """A camera whose session is over at once: the pipeline's sync loop then only idles."""

    def open(self) -> None:
        pass

    def read(self, timeout_s: float) -> DepthFrame | None:
        raise EndOfSession

    def close(self) -> None:
        pass


class _NullProcessor:
    def add_tracker(self, chunk: TrackerChunk) -> list:
        return []

    def add_depth(self, frame: DepthFrame) -> list:
        return []

    def flush(self) -> list:
        return []

    def reset(self) -> None:
        pass

    def clock_preroll(self):
        from bighand_capture.timing.preroll import ClockPreroll

        return ClockPreroll.empty()

    def warm_clocks(self, preroll) -> None:
        pass

    def status(self) -> dict:
        return {}


def test_sync_loop_heartbeat_advances_while_idle() -> None:
    """The sync loop sets ``sync_beat_ns`` at every turn and waits boundedly (<= 1 s) when idle, so the
    watchdog check (Service.not_alive) sees a live idle thread turning."""
    pipe = Pipeline([], _EndedCamera(), _NullProcessor(), lambda session: None)  # type: ignore[arg-type]
    turns: list[tuple[int, float | None]] = []
    three = threading.Event()
    get_batch = pipe.sync_in.get_batch

    def spy(max_items: int, timeout_s: float | None) -> list:
        turns.append((pipe.sync_beat_ns, timeout_s))
        if len(turns) >= 3:
            three.set()
        return get_batch(max_items, timeout_s)

    pipe.sync_in.get_batch = spy  # type: ignore[method-assign]
    before = pipe.sync_beat_ns
    pipe.start()
    try:
        assert three.wait(30.0), "the idle sync loop did not turn three times"
    finally:
        pipe.stop(5.0)
    beats = [b for b, _ in turns]
    assert beats[0] >= before
    assert all(b1 > b0 for b0, b1 in itertools.pairwise(beats))
    assert all(t is not None and 0 < t <= 1.0 for _, t in turns)


def test_annotations_say_whether_the_clocks_had_locked() -> None:
    """A frame is timing-locked when the clocks that mapped it were: the camera clock warmed up (3 s of
    device time here) when it mapped the frame, not merely by the time the frame was decided (up to the
    deadline later); the tracker clocks warmed up (2 s here) before its records arrived. Counted."""
    session = generate(DemoSpec(duration_s=4.0, seed=6))
    proc, results = run(session, "nearest", camera_warmup_ns=3_000_000_000, tracker_warmup_ns=2_000_000_000)
    device_s = {int(s): (int(d) - int(session.frame_device_ns[0])) / 1e9
                for s, d in zip(session.frame_sequence, session.frame_device_ns)}
    ordered = sorted(results, key=lambda r: device_s[r.annotation.depth_sequence])
    flags = [r.annotation.timing_locked for r in ordered]
    assert flags == [device_s[r.annotation.depth_sequence] >= 3.0 for r in ordered]
    st = proc.status()
    assert st["timing"]["frames_timing_unlocked"] == flags.count(False) > 0
    cam = next(s for s in st["timing"]["streams"] if s["name"] == "camera")
    assert cam["locked"] and cam["warmup_remaining_s"] == 0.0
    assert st["timing"]["ready"] and st["timing"]["warmup_remaining_s"] == 0.0
    # the default warm-up (25 s) is not reached in 4 s: no frame counts as locked, and the status says so
    proc, results = run(session, "nearest")
    assert not any(r.annotation.timing_locked for r in results)
    cam = next(s for s in proc.status()["timing"]["streams"] if s["name"] == "camera")
    assert cam["locked"] is False and 20.0 < cam["warmup_remaining_s"] < 22.0
    assert not proc.status()["timing"]["ready"] and proc.status()["timing"]["warmup_remaining_s"] > 20.0


def test_annotations_carry_the_live_ik_pip_ambiguity(session) -> None:
    """Each annotated frame has the IK's per-finger pip_ambiguity_mm, its PIP reason says so above 1 mm, and
    the per-frame path keeps the IK's PIP continuity (every finger's history known at the end)."""
    proc, results = run(session, "nearest", ik_batch=1)
    annotated = [r.annotation for r in results if r.annotation.joints_camera_mm is not None]
    assert annotated
    n_amb = 0
    for a in annotated:
        assert a.pip_ambiguity_mm is not None and a.pip_ambiguity_mm.shape == (5,)
        flagged = ["PIP ambiguous" in a.joint_reason[6 + 3 * f] for f in range(5)]
        assert flagged == (a.pip_ambiguity_mm > 1.0).tolist()
        n_amb += sum(flagged)
    assert n_amb > 0  # the demo's thumb bends little: its mirror solution is possible
    assert np.isfinite(proc.pip_continuity.tracked).all()
    proc.reset()
    assert np.isnan(proc.pip_continuity.tracked).all()
