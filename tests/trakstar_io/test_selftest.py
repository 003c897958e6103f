"""The first-contact self-test against every emulator variant of what the public record leaves open.

The emulator is driven with a known truth (static poses, each a rotation far from the identity); the
self-test must name the variant, and records decoded with what it found must carry the true rotation.
"""

from __future__ import annotations

import itertools
import math

import pytest

from drivers.trakstar.decoder import matrix_from_angles_deg, quaternion_from_angles_deg
from drivers.trakstar.emulator import DeviceBehaviour
from drivers.trakstar.motion import Pose, StaticMotion, SyntheticMotion
from drivers.trakstar.selftest import INCONCLUSIVE, run_selftest
from drivers.trakstar.types import MatrixConvention, QuaternionConvention, RecordFormat
from drivers.trakstar.unit import TrakstarUnit, UnitConfig
from drivers.trakstar.usb_transport import UsbTransport

from .rig import usb_rig

TRUTH = [Pose((150.0, -40.0, 80.0), (35.0, 20.0, -50.0)), Pose((160.0, -10.0, 90.0), (-120.0, -35.0, 70.0)),
         Pose((170.0, 20.0, 100.0), (80.0, 60.0, 150.0))]


def _unit(behaviour: DeviceBehaviour, motion=None) -> tuple[TrakstarUnit, object]:
    rig = usb_rig(1, 3, behaviour=behaviour, motion=motion or StaticMotion(TRUTH))
    clock = rig.clocks[0]
    t = UsbTransport.open(backend=rig.backend, clock_ns=clock)
    return TrakstarUnit(t, clock_ns=clock, wait_s=clock.sleep_s), rig


VARIANTS = [
    DeviceBehaviour(quaternion_convention=q, matrix_convention=m, group_stream=g, records_per_cycle=k)
    for q, m, g, k in itertools.product(QuaternionConvention, MatrixConvention, (True, False), (3, 1))
]


@pytest.mark.parametrize("behaviour", VARIANTS, ids=lambda b: "-".join(str(v) for v in b.to_json().values()))
def test_selftest_identifies_each_variant_and_its_findings_decode_the_truth(behaviour: DeviceBehaviour) -> None:
    unit, _rig = _unit(behaviour)
    try:
        report = run_selftest(unit, rate_hz=240.0, stream_s=0.5)
        assert report.quaternion is behaviour.quaternion_convention, report.to_text()
        assert report.matrix is behaviour.matrix_convention, report.to_text()
        assert report.recommended_mode == ("stream" if behaviour.group_stream else "poll"), report.to_text()
        if behaviour.group_stream:
            assert report.records_per_cycle == behaviour.records_per_cycle
        assert report.ok == (behaviour.records_per_cycle == 3 or not behaviour.group_stream), report.to_text()
        assert report.identity["revision"] == [3, 71]
        # what it found, used to read the unit, gives the true orientation in every format
        for fmt in (RecordFormat.POSITION_QUATERNION, RecordFormat.POSITION_MATRIX):
            unit.configure(UnitConfig(rate_hz=240.0, fmt=fmt, mode="poll", quaternion_convention=report.quaternion,
                                      matrix_convention=report.matrix))
            for r in unit.poll():
                truth_q = quaternion_from_angles_deg(*TRUTH[r.port].angles_deg)
                dot = abs(sum(a * b for a, b in zip(r.quaternion_wxyz, truth_q)))
                assert math.degrees(2 * math.acos(min(1.0, dot))) < 0.1, (fmt, r)
                if r.matrix is not None:
                    truth_m = matrix_from_angles_deg(*TRUTH[r.port].angles_deg)
                    assert max(abs(a - b) for a, b in zip(r.matrix, truth_m)) < 1e-3
    finally:
        unit.close()


def test_the_old_reading_of_a_conjugate_unit_is_caught() -> None:
    # the finding: a unit sending the conjugate, read as Hamilton, gives another rotation
    unit, _rig = _unit(DeviceBehaviour())
    try:
        unit.configure(UnitConfig(fmt=RecordFormat.POSITION_QUATERNION, mode="poll",
                                  quaternion_convention=QuaternionConvention.HAMILTON))
        r = unit.poll()[0]
        truth = quaternion_from_angles_deg(*TRUTH[0].angles_deg)
        assert abs(sum(a * b for a, b in zip(r.quaternion_wxyz, truth))) < 0.9
    finally:
        unit.close()


def test_a_moving_sensor_or_a_pose_near_the_identity_is_inconclusive() -> None:
    unit, _rig = _unit(DeviceBehaviour(), motion=SyntheticMotion(3, frequency_hz=2.0))
    try:
        report = run_selftest(unit, stream_s=0.2)
        assert report.quaternion_convention == INCONCLUSIVE and report.matrix_convention == INCONCLUSIVE
        assert all(s.moved_deg > 0.5 for s in report.sensors)
        assert any("inconclusive" in n for n in report.notes)
    finally:
        unit.close()
    near_identity = [Pose((150.0 + 10 * i, 0.0, 50.0), (0.5, 0.0, 0.2)) for i in range(3)]
    unit, _rig = _unit(DeviceBehaviour(), motion=StaticMotion(near_identity))
    try:
        report = run_selftest(unit, stream_s=0.2)
        assert report.quaternion is None and report.matrix is None
        assert report.ok  # inconclusive is not an inconsistency
    finally:
        unit.close()


def test_status_word_layout_and_a_transmitter_that_starts_off() -> None:
    unit, rig = _unit(DeviceBehaviour(status_word="zero", transmitter_on_at_power_on=False))
    try:
        report = run_selftest(unit, stream_s=0.3)
        assert report.status_word_follows_flock is False
        assert report.quaternion is QuaternionConvention.CONJUGATE
        assert unit.transmitter_selected  # NEXT TRANSMITTER 0x30 0x00 was sent (and 0x30 0xFF at close)
        text = report.to_text()
        assert "MATRIX words: manual; QUATERNION words: conjugate" in text
    finally:
        unit.close()
    assert not rig.system.units[0].transmitter_running


@pytest.mark.parametrize("behaviour", VARIANTS, ids=lambda b: "-".join(str(v) for v in b.to_json().values()))
def test_the_driver_reads_every_variant_right_after_its_first_contact_self_test(behaviour: DeviceBehaviour) -> None:
    """The driver's reader thread: self-test at connect, then streaming (or polling, where group-mode
    streaming does not deliver) with what it found; every record carries the true rotation."""
    from dataclasses import replace

    from drivers.trakstar.tracker import Tracker

    from .rig import collect, options

    rig = usb_rig(1, 3, behaviour=behaviour, motion=StaticMotion(TRUTH))
    fmt = RecordFormat.POSITION_QUATERNION if behaviour.group_stream else RecordFormat.POSITION_MATRIX
    spec = replace(rig.spec(0, UnitConfig(rate_hz=240.0, fmt=fmt)), selftest=True, selftest_stream_s=0.3,
                   auto_quaternion=True, auto_matrix=True)
    events: list = []
    tracker = Tracker([spec], {"S1": (0, 0), "S2": (0, 1), "S3": (0, 2)}, options=options(), on_event=events.append)
    with tracker:
        records = collect(tracker, {0: 300})[0]
    st = tracker.unit_stats()[0]
    assert st.selftest is not None and st.config is not None
    assert st.config.quaternion_convention is behaviour.quaternion_convention
    assert st.config.matrix_convention is behaviour.matrix_convention
    assert st.config.mode == ("stream" if behaviour.group_stream else "poll")
    assert any(e.kind in ("selftest", "warning") and "self-test" in e.message for e in events)
    for r in records:
        truth_q = quaternion_from_angles_deg(*TRUTH[r.port].angles_deg)
        dot = abs(sum(a * b for a, b in zip(r.quaternion_wxyz, truth_q)))
        assert math.degrees(2 * math.acos(min(1.0, dot))) < 0.1, r
        assert not r.flags.unhealthy


@pytest.mark.parametrize("fmt", [RecordFormat.POSITION_QUATERNION, RecordFormat.POSITION_ANGLES])
def test_an_inconclusive_self_test_flags_the_records_that_depend_on_it(fmt: RecordFormat) -> None:
    """Sensors moving during the self-test: quaternion records are flagged (no annotation from them),
    angles records, fully documented, are not."""
    from dataclasses import replace

    from drivers.trakstar.tracker import Tracker
    from drivers.trakstar.types import SensorFlags

    from .rig import collect, options

    rig = usb_rig(1, 3, motion=SyntheticMotion(3, frequency_hz=2.0))
    spec = replace(rig.spec(0, UnitConfig(rate_hz=240.0, fmt=fmt)), selftest=True, selftest_stream_s=0.2,
                   auto_quaternion=True, auto_matrix=True)
    events: list = []
    tracker = Tracker([spec], {"S1": (0, 0), "S2": (0, 1), "S3": (0, 2)}, options=options(), on_event=events.append)
    with tracker:
        records = collect(tracker, {0: 90})[0]
    unknown = fmt is RecordFormat.POSITION_QUATERNION
    assert tracker.unit_stats()[0].conventions_unknown is unknown
    assert all(bool(r.flags & SensorFlags.CONVENTION_UNKNOWN) is unknown for r in records)
    assert any("CONVENTION_UNKNOWN" in e.message for e in events) is unknown
