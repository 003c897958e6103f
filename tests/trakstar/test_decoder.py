"""The incremental record decoder: every format, exact quantisation, chunking invariance, group mode,
phase errors and resync, loss accounting, validation, and a property/fuzz test."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.trakstar.decoder import (
    RecordDecoder,
    angles_deg_from_matrix,
    encode_record,
    matrix_from_angles_deg,
    pack_words,
    quantize_words,
    quaternion_from_angles_deg,
    quaternion_from_matrix,
    record_size,
)
from drivers.trakstar.types import RecordFormat, SensorFlags, TrackerRecord

ALL_FORMATS = list(RecordFormat)
POSITION_STEP_MM_36 = 36 * 25.4 / 8192  # one 14-bit step: 0.1116 mm
ANGLE_STEP_DEG = 180 / 8192  # 0.02197 deg


def _rotation_angle_deg(q1: tuple[float, ...], q2: tuple[float, ...]) -> float:
    dot = abs(sum(a * b for a, b in zip(q1, q2)))
    return math.degrees(2 * math.acos(min(1.0, dot)))


def _pose_stream(fmt: RecordFormat, n: int, *, group_ports: tuple[int, ...] | None = None, seed: int = 1,
                 button: bool = False) -> tuple[bytes, list[tuple]]:
    rng = random.Random(seed)
    out = bytearray()
    poses = []
    for _ in range(n):
        for port in group_ports or (None,):
            pos = (rng.uniform(-800, 800), rng.uniform(-800, 800), rng.uniform(-800, 800))
            ang = (rng.uniform(-180, 180), rng.uniform(-89, 89), rng.uniform(-180, 180))
            out += encode_record(fmt, position_mm=pos, angles_deg=ang, port=port, button=5 if button else None)
            poses.append((port, pos, ang))
    return bytes(out), poses


def test_record_sizes_match_design() -> None:
    sizes = {RecordFormat.POSITION: 6, RecordFormat.ANGLES: 6, RecordFormat.MATRIX: 18,
             RecordFormat.POSITION_ANGLES: 12, RecordFormat.POSITION_MATRIX: 24,
             RecordFormat.QUATERNION: 8, RecordFormat.POSITION_QUATERNION: 14}  # fmt: skip
    for fmt, n in sizes.items():
        assert record_size(fmt) == n
        assert record_size(fmt, group_mode=True) == n + 1
        assert record_size(fmt, group_mode=True, button=True) == n + 2
        assert RecordDecoder(fmt).record_size == n


def test_word_formula_on_known_bytes() -> None:
    # word = int16(((msb << 7) | (lsb & 0x7F)) << 2), low byte first, phasing bit on byte 0
    # position x: lsb 0x80 | 0x00, msb 0x20 -> (0x20 << 7) << 2 = 0x4000 = 16384 -> 18 in = 457.2 mm
    data = bytes([0x80, 0x20, 0x7F, 0x7F, 0x00, 0x40]) + bytes([0x00, 0x00, 0x00, 0x20, 0x00, 0x00])
    (rec,) = RecordDecoder(RecordFormat.POSITION_ANGLES).feed(data, 7)
    assert rec.position_mm == pytest.approx((457.2, -4 * 36 * 25.4 / 32768, -914.4))
    assert rec.angles_deg == (0.0, 90.0, 0.0)
    assert rec.host_ns == 7 and rec.counter == 0 and rec.port == 0 and rec.unit == 0


@pytest.mark.parametrize("fmt", ALL_FORMATS)
def test_round_trip_exact_to_quantisation(fmt: RecordFormat) -> None:
    data, poses = _pose_stream(fmt, 200)
    dec = RecordDecoder(fmt)
    recs = dec.feed(data, 1)
    assert len(recs) == 200 and dec.phase_errors == 0 and dec.bytes_discarded == 0
    for i, (rec, (_, pos, ang)) in enumerate(zip(recs, poses)):
        assert rec.counter == i
        if fmt in (RecordFormat.POSITION, RecordFormat.POSITION_ANGLES, RecordFormat.POSITION_MATRIX,
                   RecordFormat.POSITION_QUATERNION):
            assert rec.position_mm is not None
            for got, want in zip(rec.position_mm, pos):
                assert abs(got - want) <= POSITION_STEP_MM_36 / 2 + 1e-9
        else:
            assert rec.position_mm is None
        if fmt is RecordFormat.POSITION:
            assert rec.quaternion_wxyz is None
            continue
        q = rec.quaternion_wxyz
        assert q is not None and abs(sum(v * v for v in q) - 1) < 1e-12 and q[0] >= 0
        want_q = quaternion_from_angles_deg(*ang)
        tol = 0.05 if fmt in (RecordFormat.MATRIX, RecordFormat.POSITION_MATRIX, RecordFormat.QUATERNION,
                              RecordFormat.POSITION_QUATERNION) else 0.03
        assert _rotation_angle_deg(q, want_q) < tol
        if rec.angles_deg is not None:
            for got, want in zip(rec.angles_deg, ang):
                d = (got - want + 180) % 360 - 180
                assert abs(d) <= ANGLE_STEP_DEG / 2 + 1e-9
        if rec.matrix is not None:
            want_m = matrix_from_angles_deg(*ang)
            assert max(abs(a - b) for a, b in zip(rec.matrix, want_m)) <= 2 / 8192


@pytest.mark.parametrize("fmt", ALL_FORMATS)
def test_decode_equals_encoder_words_exactly(fmt: RecordFormat) -> None:
    """Decoding recovers exactly the quantised words (x scale) that the encoder put on the wire."""
    rng = random.Random(3)
    for _ in range(50):
        pos = [rng.uniform(-900, 900) for _ in range(3)]
        ang = (rng.uniform(-180, 180), rng.uniform(-90, 90), rng.uniform(-180, 180))
        words = quantize_words(fmt, position_mm=pos, angles_deg=ang, range_in=72)
        (rec,) = RecordDecoder(fmt, range_in=72).feed(pack_words(words), 0)
        flat = []
        for field in (rec.position_mm, rec.angles_deg, rec.matrix):
            flat.extend(field or ())
        scales = []
        if rec.position_mm is not None:
            scales += [72 * 25.4 / 32768] * 3
        if rec.angles_deg is not None:
            scales += [180 / 32768] * 3
        if rec.matrix is not None:
            scales += [1 / 32768] * 9
        recovered = [v / s for v, s in zip(flat, scales)]
        expected = [w for w in words[: len(recovered)]]
        assert recovered == pytest.approx(expected, abs=1e-9)


def test_conventions_agree_with_each_other() -> None:
    """Z-Y-X Euler: matrix and quaternion from the same angles describe the same rotation."""
    rng = random.Random(5)
    for _ in range(200):
        ang = (rng.uniform(-180, 180), rng.uniform(-89.9, 89.9), rng.uniform(-180, 180))
        m = matrix_from_angles_deg(*ang)
        q1 = quaternion_from_angles_deg(*ang)
        q2 = quaternion_from_matrix(m)
        assert max(abs(a - b) for a, b in zip(q1, q2)) < 1e-9
        back = angles_deg_from_matrix(m)
        for a, b in zip(back, ang):
            assert abs((a - b + 180) % 360 - 180) < 1e-7
    # azimuth 90 deg turns the sensor's x axis onto the transmitter's y axis
    m = matrix_from_angles_deg(90, 0, 0)
    assert (m[0], m[3], m[6]) == pytest.approx((0, 1, 0), abs=1e-12)


@pytest.mark.parametrize("fmt", [RecordFormat.POSITION_ANGLES, RecordFormat.POSITION_MATRIX,
                                 RecordFormat.POSITION_QUATERNION, RecordFormat.ANGLES])
def test_chunking_invariance_byte_by_byte(fmt: RecordFormat) -> None:
    data, _ = _pose_stream(fmt, 40, group_ports=(0, 1, 2))
    bad = bytearray(data)
    bad[30] |= 0x80  # a phase error inside the third record
    bad[100] = 0x13  # and a byte lost its phasing bit (if it was a first byte) or changed value
    bad = bytes(bad[:200]) + bytes(bad[207:])  # and 7 bytes went missing
    whole = RecordDecoder(fmt, group_mode=True, ports=(0, 1, 2))
    ref = whole.feed(bad, 0)
    ref_stats = whole.stats()
    for chunks in (1, 2, 7, 13, 64):
        dec = RecordDecoder(fmt, group_mode=True, ports=(0, 1, 2))
        got: list[TrackerRecord] = []
        for i in range(0, len(bad), chunks):
            got += dec.feed(bad[i : i + chunks], 0)
        assert got == ref, chunks
        assert dec.stats() == ref_stats


def test_host_ns_is_that_of_the_completing_chunk() -> None:
    data, _ = _pose_stream(RecordFormat.POSITION_ANGLES, 2)
    dec = RecordDecoder(RecordFormat.POSITION_ANGLES)
    assert dec.feed(data[:5], 100) == []
    r1 = dec.feed(data[5:12], 200)
    r2 = dec.feed(data[12:], 300)
    assert [r.host_ns for r in r1 + r2] == [200, 300]
    assert dec.pending_bytes == 0


def test_group_mode_ports_and_shared_counter() -> None:
    data, _ = _pose_stream(RecordFormat.POSITION_QUATERNION, 10, group_ports=(0, 1, 3))
    dec = RecordDecoder(RecordFormat.POSITION_QUATERNION, unit=1, group_mode=True, ports=(0, 1, 3))
    recs = dec.feed(data, 0)
    assert [r.port for r in recs] == [0, 1, 3] * 10
    assert [r.counter for r in recs] == [k for k in range(10) for _ in range(3)]
    assert all(r.unit == 1 and r.flags == SensorFlags.NONE for r in recs)


def test_group_mode_address_skip_without_byte_loss_is_a_corrupt_address() -> None:
    fmt = RecordFormat.POSITION_ANGLES
    recs_bytes = [encode_record(fmt, position_mm=(1, 2, 3), angles_deg=(0, 0, 0), port=p) for p in (0, 1, 2)]
    # report 0 complete; then aligned records whose addresses skip ports with no byte lost before them:
    # no source says a unit omits one sensor of a report, so the address byte is taken as corrupt (the
    # record is discarded as an impossible value) and the report counter never shifts
    stream = b"".join(recs_bytes) + recs_bytes[0] + recs_bytes[2] + recs_bytes[0] + recs_bytes[1] + recs_bytes[1]
    dec = RecordDecoder(fmt, group_mode=True, ports=(0, 1, 2))
    recs = dec.feed(stream, 0)
    assert [(r.port, r.counter) for r in recs] == [(0, 0), (1, 0), (2, 0), (0, 1), (0, 2), (1, 2)]
    lost = [SensorFlags.RECORDS_LOST_BEFORE in r.flags for r in recs]
    assert lost == [False, False, False, False, True, False]
    assert dec.invalid_records == 2 and dec.records_lost == 2


def test_stream_starting_mid_report_is_not_a_loss() -> None:
    fmt = RecordFormat.POSITION_ANGLES
    data, _ = _pose_stream(fmt, 3, group_ports=(0, 1, 2))
    dec = RecordDecoder(fmt, group_mode=True, ports=(0, 1, 2))
    recs = dec.feed(data[13:], 0)  # starts with port 1's record
    assert [(r.port, r.counter) for r in recs][:3] == [(1, 0), (2, 0), (0, 1)]
    assert all(r.flags == SensorFlags.NONE for r in recs)


def test_button_byte() -> None:
    data, _ = _pose_stream(RecordFormat.POSITION_ANGLES, 3, group_ports=(0, 1), button=True)
    recs = RecordDecoder(RecordFormat.POSITION_ANGLES, group_mode=True, ports=(0, 1), button=True).feed(data, 0)
    assert [r.button for r in recs] == [5] * 6 and [r.port for r in recs] == [0, 1] * 3


def test_phase_error_resyncs_counts_and_flags() -> None:
    fmt = RecordFormat.POSITION_ANGLES
    data, _ = _pose_stream(fmt, 10)
    bad = bytearray(data)
    bad[3 * 12 + 5] |= 0x80  # record 3 gets a phasing bit in its 6th byte
    dec = RecordDecoder(fmt)
    recs = dec.feed(bytes(bad), 0)
    assert [r.counter for r in recs] == [0, 1, 2, 4, 5, 6, 7, 8, 9]
    assert recs[3].flags == SensorFlags.RECORDS_LOST_BEFORE
    assert all(r.flags == SensorFlags.NONE for i, r in enumerate(recs) if i != 3)
    assert dec.phase_errors == 1 and dec.bytes_discarded == 12 and dec.records_lost == 1


def test_missing_phasing_bit_and_leading_garbage() -> None:
    fmt = RecordFormat.POSITION_QUATERNION
    data, _ = _pose_stream(fmt, 5)
    bad = bytearray(data)
    bad[2 * 14] &= 0x7F  # record 2 lost its phasing bit
    dec = RecordDecoder(fmt)
    recs = dec.feed(b"\x01\x02\x03" + bytes(bad), 0)
    assert [r.counter for r in recs] == [0, 1, 3, 4]
    assert SensorFlags.RECORDS_LOST_BEFORE in recs[0].flags  # the leading bytes were discarded
    assert SensorFlags.RECORDS_LOST_BEFORE in recs[2].flags
    assert dec.phase_errors == 2 and dec.bytes_discarded == 3 + 14


def test_impossible_values_are_discarded_not_emitted() -> None:
    ok = encode_record(RecordFormat.POSITION_ANGLES, position_mm=(1, 0, 0), angles_deg=(0, 0, 0))
    bad_el = pack_words([0, 0, 0, 0, 100 * 32768 // 180, 0])  # elevation 100 deg
    zero_q = pack_words([0] * 7)
    dec = RecordDecoder(RecordFormat.POSITION_ANGLES)
    assert len(dec.feed(ok + bad_el + ok, 0)) == 2 and dec.invalid_records == 1
    dq = RecordDecoder(RecordFormat.POSITION_QUATERNION)
    assert dq.feed(zero_q, 0) == [] and dq.invalid_records == 1 and dq.bytes_discarded == 14
    bad_addr = encode_record(RecordFormat.POSITION_ANGLES, position_mm=(0, 0, 0), angles_deg=(0, 0, 0), port=5)
    dg = RecordDecoder(RecordFormat.POSITION_ANGLES, group_mode=True, ports=(0, 1))
    assert dg.feed(bad_addr, 0) == [] and dg.invalid_records == 1


def test_zero_position_is_flagged_zero_pose_not_not_attached() -> None:
    # no public source says a missing sensor reads (0, 0, 0): the decoder names what it sees
    zero = encode_record(RecordFormat.POSITION_ANGLES, position_mm=(0, 0, 0), angles_deg=(0, 0, 0))
    near = encode_record(RecordFormat.POSITION_ANGLES, position_mm=(0.2, 0, 0), angles_deg=(0, 0, 0))
    recs = RecordDecoder(RecordFormat.POSITION_ANGLES).feed(zero + near, 0)
    assert [r.flags for r in recs] == [SensorFlags.ZERO_POSE, SensorFlags.NONE]
    assert recs[0].flags.unhealthy


def test_close_counts_a_truncated_tail() -> None:
    data, _ = _pose_stream(RecordFormat.POSITION_ANGLES, 2)
    dec = RecordDecoder(RecordFormat.POSITION_ANGLES)
    assert len(dec.feed(data[:-4], 0)) == 1
    assert dec.pending_bytes == 8
    assert dec.close() == 8 and dec.bytes_discarded == 8 and dec.pending_bytes == 0


def test_port_flags_are_applied() -> None:
    data, _ = _pose_stream(RecordFormat.POSITION_ANGLES, 2, group_ports=(0, 1))
    dec = RecordDecoder(RecordFormat.POSITION_ANGLES, group_mode=True, ports=(0, 1))
    dec.set_port_flags(1, SensorFlags.SATURATED | SensorFlags.GLOBAL_ERROR)
    recs = dec.feed(data, 0)
    assert [r.flags.unhealthy for r in recs] == [False, True, False, True]
    with pytest.raises(ValueError, match="port 7"):
        dec.set_port_flags(7, SensorFlags.NONE)


def test_constructor_errors() -> None:
    with pytest.raises(ValueError, match="enable group_mode"):
        RecordDecoder(RecordFormat.POSITION_ANGLES, ports=(0, 1))
    with pytest.raises(ValueError, match="36 or 72"):
        RecordDecoder(RecordFormat.POSITION_ANGLES, range_in=48)
    with pytest.raises(ValueError, match="distinct"):
        RecordDecoder(RecordFormat.POSITION_ANGLES, group_mode=True, ports=(1, 1))


def _check_invariants(dec: RecordDecoder, recs: list[TrackerRecord], total_bytes: int) -> None:
    size = dec.record_size
    assert dec.records == len(recs)
    # every byte is accounted for: emitted, discarded or pending
    assert len(recs) * size + dec.bytes_discarded + dec.pending_bytes == total_bytes
    assert dec.phase_errors <= dec.bytes_discarded
    last = -1
    for r in recs:
        assert r.port in dec.ports
        assert r.counter >= last
        last = r.counter
        if r.position_mm is not None:
            assert all(math.isfinite(v) and abs(v) <= dec.range_in * 25.4 for v in r.position_mm)
        if r.quaternion_wxyz is not None:
            q = r.quaternion_wxyz
            assert all(math.isfinite(v) for v in q)
            assert abs(sum(v * v for v in q) - 1.0) < 1e-9 and q[0] >= 0.0
        if r.angles_deg is not None:
            az, el, roll = r.angles_deg
            assert -180 <= az < 180 and -90 <= el <= 90 and -180 <= roll < 180
        if r.matrix is not None:
            assert all(math.isfinite(v) and abs(v) <= 1.0 for v in r.matrix)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    fmt=st.sampled_from(ALL_FORMATS),
    group=st.booleans(),
    button=st.booleans(),
    data=st.binary(min_size=0, max_size=600),
    chunk=st.integers(min_value=1, max_value=97),
)
def test_fuzz_random_bytes(fmt: RecordFormat, group: bool, button: bool, data: bytes, chunk: int) -> None:
    ports = (0, 1, 2) if group else (0,)
    dec = RecordDecoder(fmt, group_mode=group, ports=ports, button=button)
    recs: list[TrackerRecord] = []
    for i in range(0, len(data), chunk):
        recs += dec.feed(data[i : i + chunk], i)
    _check_invariants(dec, recs, len(data))
    whole = RecordDecoder(fmt, group_mode=group, ports=ports, button=button)
    assert whole.feed(data, 0) == [r.__class__(**{**_asdict(r), "host_ns": 0}) for r in recs]


def _asdict(r: TrackerRecord) -> dict:
    return {f: getattr(r, f) for f in r.__dataclass_fields__}


@settings(max_examples=150, deadline=None)
@given(
    fmt=st.sampled_from(ALL_FORMATS),
    seed=st.integers(min_value=0, max_value=2**32 - 1),
    n_mutations=st.integers(min_value=0, max_value=8),
    chunk=st.integers(min_value=1, max_value=50),
)
def test_fuzz_mutated_streams(fmt: RecordFormat, seed: int, n_mutations: int, chunk: int) -> None:
    data, _ = _pose_stream(fmt, 30, group_ports=(0, 1), seed=seed)
    rng = random.Random(seed)
    buf = bytearray(data)
    for _ in range(n_mutations):
        op = rng.randrange(3)
        i = rng.randrange(len(buf))
        if op == 0:
            buf[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            del buf[i : i + rng.randrange(1, 20)]
        else:
            buf[i:i] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 20)))
    dec = RecordDecoder(fmt, group_mode=True, ports=(0, 1))
    recs: list[TrackerRecord] = []
    for i in range(0, len(buf), chunk):
        recs += dec.feed(bytes(buf[i : i + chunk]), 0)
    _check_invariants(dec, recs, len(buf))
    if n_mutations == 0:
        assert len(recs) == 60 and dec.phase_errors == 0
    # records untouched by a mutation keep their exact clean value: every record emitted after a
    # mutation-free stream prefix equals the clean decode
    clean = RecordDecoder(fmt, group_mode=True, ports=(0, 1)).feed(data, 0)
    prefix = 0
    while prefix < len(buf) and prefix < len(data) and buf[prefix] == data[prefix]:
        prefix += 1
    intact = prefix // dec.record_size
    assert recs[:intact] == clean[:intact]


def test_a_corrupt_group_address_is_an_impossible_value_not_a_lost_record() -> None:
    # one flipped bit turns port 1's address byte (2) into port 2's (3): no byte was lost, so the record
    # is not "port 2 after a lost port 1" but a record with a corrupt address (a serial line has no CRC)
    fmt = RecordFormat.POSITION_ANGLES
    reports = [b"".join(encode_record(fmt, position_mm=(100 + k, 10 * p, 5), angles_deg=(10 * p, 5, k), port=p)
                        for p in range(3)) for k in range(4)]
    size = len(reports[0]) // 3
    bad = bytearray(reports[1])
    bad[2 * size - 1] ^= 0x01  # address 2 -> 3
    dec = RecordDecoder(fmt, group_mode=True, ports=(0, 1, 2))
    recs = dec.feed(reports[0] + bytes(bad) + reports[2] + reports[3], 0)
    assert dec.invalid_records == 1
    assert [(r.counter, r.port) for r in recs] == [(k, p) for k in range(4) for p in range(3) if (k, p) != (1, 1)]
    after = next(r for r in recs if (r.counter, r.port) == (1, 2))
    assert after.flags & SensorFlags.RECORDS_LOST_BEFORE and dec.records_lost == 1


def test_a_matrix_that_is_not_a_rotation_is_rejected() -> None:
    from drivers.trakstar.decoder import matrix_from_angles_deg

    fmt = RecordFormat.POSITION_MATRIX
    good = matrix_from_angles_deg(30.0, 20.0, -40.0)
    sheared = list(good)
    sheared[1] += 0.3  # rows keep a plausible length (|row| within 0.9..1.1) but are no longer orthogonal
    sheared[0] -= 0.05
    mirrored = [-v for v in good]  # orthonormal, det -1: a reflection, not a rotation
    dec = RecordDecoder(fmt)
    out = dec.feed(b"".join(encode_record(fmt, position_mm=(100, 0, 0), matrix=m) for m in (good, sheared, mirrored, good)), 0)
    assert len(out) == 2 and dec.invalid_records == 2


def test_restart_stream_restarts_the_counter_and_flags_the_first_report() -> None:
    fmt = RecordFormat.POSITION_ANGLES
    report = b"".join(encode_record(fmt, position_mm=(100, 10 * p, 5), angles_deg=(10, 5, 1), port=p) for p in range(3))
    dec = RecordDecoder(fmt, group_mode=True, ports=(0, 1, 2))
    before = dec.feed(report * 3 + report[:5], 0)  # a record cut by the stop
    assert [r.counter for r in before] == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    dec.restart_stream()
    after = dec.feed(report[:20], 1) + dec.feed(report[20:] + report, 2)  # the first report split across reads
    assert [(r.counter, r.port) for r in after] == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    assert [bool(r.flags & SensorFlags.AFTER_RECONNECT) for r in after] == [True] * 3 + [False] * 3
    assert dec.bytes_discarded == 5 and dec.records_lost == 0  # the cut record's head, not a loss


def test_orientation_words_of_each_format() -> None:
    from drivers.trakstar.decoder import orientation_words

    assert [orientation_words(f) for f in RecordFormat] == [
        None, "angles", "matrix", "angles", "matrix", "quaternion", "quaternion"]
