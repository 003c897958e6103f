"""A looped mock session is seamless for every device over many loops (issue 14 item 10a).

The devices' loop periods differ (each a whole number of its own periods: the demo fixture's camera loops
0.6 ms sooner than its trackers), so a playback that hands the events out in the file's order makes the
camera later and later against its own arrival times (after 20 minutes: 54 Hz shown, latency p50 184 ms).
The schedule is examined as the playback thread hands it out, at fast pace (no wall clock): every event
must be handed out at (never after) its arrival time, and every device's times must run on across each
loop boundary exactly as within a pass.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bighand_capture.devices.mock import MockWorld
from bighand_capture.sim.demo_fixture import write_session_mcap
from bighand_capture.sim.demo_session import DemoSpec, generate
from drivers.trakstar.types import RecordFormat

LOOPS = 100  # 48 s of a 0.48 s session: the camera drifts 72 us per loop against the trackers
PORTS = {0: (0, 1, 2, 3), 1: (0, 1)}


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("loop") / "short.mcap"
    write_session_mcap(path, generate(DemoSpec(duration_s=0.5, seed=3, lost_records=0, frame_loss_probability=0.0)))
    return path


def _world(session: Path) -> MockWorld:
    world = MockWorld(session, pace="fast", loop=True)
    for unit, ports in PORTS.items():
        world.tracker(unit, RecordFormat.POSITION_QUATERNION, ports, expected_hz=720.0)
    world.camera()
    return world


def _host(item: tuple) -> int:
    return item[1].host_ns if item[0] == "frame" else item[1]


def test_every_event_is_handed_out_at_its_arrival_time_over_many_loops(session: Path) -> None:
    world = _world(session)
    shifts = world.shift_ns
    # every device loops alike: the camera's images and the tracker's poses stay the same session instant
    assert len(set(shifts.values())) == 1
    handed = []  # (device, host ns) in the order the playback hands them out
    frames = []
    for name, item in world.schedule(base=0):
        handed.append((name, _host(item)))
        if item[0] == "frame":
            fr = item[1]
            frames.append((fr.host_ns, fr.device_time_ns, fr.sequence))
        if world.loops_done >= LOOPS:
            break
    # a playback that sleeps until each event's time hands an event out when the latest time so far is
    # reached: any event behind that is late by the difference (what the camera's latency showed)
    latest = late_max = 0
    late_by_device: dict[str, int] = {}
    for name, host in handed:
        latest = max(latest, host)
        late_by_device[name] = max(late_by_device.get(name, 0), latest - host)
        late_max = max(late_max, latest - host)
    assert late_max == 0, f"events handed out after their arrival time, worst per device (ns): {late_by_device}"
    # the camera: the same period, device period and sequence step across each loop boundary as inside a pass
    per_pass = world.counts["camera"]
    assert len(frames) >= LOOPS * per_pass
    seq = [s for _, _, s in frames]
    assert seq == list(range(seq[0], seq[0] + len(seq)))
    steps = [b[1] - a[1] for a, b in zip(frames, frames[1:], strict=False)]
    inside = {d for i, d in enumerate(steps) if (i + 1) % per_pass}  # steps within a pass
    assert max(inside) - min(inside) <= 1  # nominal 1/60 s, rounded to the ns
    seams = [d for i, d in enumerate(steps) if not (i + 1) % per_pass]  # one per loop boundary
    # at a seam the device clock moves as far as the host clock (the common shift): off the nominal step by
    # less than half a tracker report period, and the same at every seam
    assert seams and all(abs(d - min(inside)) < 700_000 for d in seams) and max(seams) - min(seams) <= 1
    first, last = frames[:per_pass], frames[(LOOPS - 1) * per_pass: LOOPS * per_pass]
    # the camera's arrival times in pass LOOPS-1 are its pass-0 times shifted by exactly its own periods
    assert [h - round((LOOPS - 1) * shifts["camera"]) for h, _, _ in last] == [h for h, _, _ in first]


def test_fast_pace_clock_never_runs_backwards(session: Path) -> None:
    """At fast pace the pipeline's clock is the time being played (``now_ns``): it follows the schedule."""
    world = _world(session)
    seen = []
    for _name, _item in world.schedule(base=0):
        seen.append(world.now_ns())
        if world.loops_done >= 20:
            break
    assert seen == sorted(seen)
