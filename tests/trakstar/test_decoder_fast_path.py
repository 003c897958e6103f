"""The decoder's fast path (a chunk of exactly N aligned records) against its general path.

The fast path must give exactly what the general path gives (records, counters, flags, stats), whatever
the format, mode, chunking and corruption; it must actually be taken for the common live chunk (one
report per USB read); and the fast record constructor must build records equal to the dataclass's.
"""

from __future__ import annotations

import dataclasses
import random

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.trakstar.decoder import (
    RecordDecoder,
    encode_record,
    new_record,
    record_size,
    record_with,
)
from drivers.trakstar.types import RecordFormat, SensorFlags, TrackerRecord

ALL_FORMATS = list(RecordFormat)


class GeneralOnly(RecordDecoder):
    """The reference: every chunk through the general path."""

    def feed(self, data: bytes, host_ns: int) -> list[TrackerRecord]:
        return self._feed_general(bytes(data), host_ns)


class Counting(RecordDecoder):
    """Counts the chunks that fell back to the general path."""

    general_calls = 0

    def _feed_general(self, data: bytes, host_ns: int) -> list[TrackerRecord]:
        self.general_calls += 1
        return super()._feed_general(data, host_ns)


def _stream(fmt: RecordFormat, reports: int, ports: tuple[int, ...] | None, seed: int, button: bool = False,
            zero_every: int = 0) -> bytes:
    rng = random.Random(seed)
    out = bytearray()
    i = 0
    for _ in range(reports):
        for port in ports or (None,):
            i += 1
            zero = zero_every and i % zero_every == 0
            pos = (0.0, 0.0, 0.0) if zero else tuple(rng.uniform(-800, 800) for _ in range(3))
            ang = (rng.uniform(-180, 180), rng.uniform(-89, 89), rng.uniform(-180, 180))
            out += encode_record(fmt, position_mm=pos, angles_deg=ang, port=port, button=3 if button else None)
    return bytes(out)


def _mutate(data: bytes, rng: random.Random, n: int) -> bytes:
    buf = bytearray(data)
    for _ in range(n):
        op = rng.randrange(4)
        i = rng.randrange(len(buf))
        if op == 0:
            buf[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            del buf[i : i + rng.randrange(1, 20)]
        elif op == 2:
            buf[i:i] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 20)))
        else:  # a whole record missing: an address gap with intact phasing
            del buf[i : i + 15]
    return bytes(buf)


def _decode(dec: RecordDecoder, data: bytes, chunks: list[int]) -> list[TrackerRecord]:
    out: list[TrackerRecord] = []
    pos = 0
    i = 0
    while pos < len(data):
        n = chunks[i % len(chunks)]
        out += dec.feed(data[pos : pos + n], pos)
        pos += n
        i += 1
    return out


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    fmt=st.sampled_from(ALL_FORMATS),
    group=st.booleans(),
    button=st.booleans(),
    seed=st.integers(min_value=0, max_value=2**32 - 1),
    n_mutations=st.integers(min_value=0, max_value=6),
    records_per_chunk=st.lists(st.integers(min_value=1, max_value=5), min_size=1, max_size=4),
    odd_chunk=st.booleans(),
)
def test_fast_path_equals_general_path(fmt: RecordFormat, group: bool, button: bool, seed: int, n_mutations: int,
                                       records_per_chunk: list[int], odd_chunk: bool) -> None:
    ports = (0, 1, 2) if group else (1,)
    rng = random.Random(seed)
    data = _mutate(_stream(fmt, 20, ports if group else None, seed, button, zero_every=7), rng, n_mutations)
    size = record_size(fmt, group, button)
    chunks = [k * size for k in records_per_chunk] + ([size + 3] if odd_chunk else [])  # aligned, then not
    fast = RecordDecoder(fmt, unit=1, group_mode=group, ports=ports, button=button)
    ref = GeneralOnly(fmt, unit=1, group_mode=group, ports=ports, button=button)
    fast.set_port_flags(ports[-1], SensorFlags.SATURATED)
    ref.set_port_flags(ports[-1], SensorFlags.SATURATED)
    got = _decode(fast, data, chunks)
    want = _decode(ref, data, chunks)
    assert got == want
    assert fast.stats() == ref.stats()
    assert fast.invalid_records == ref.invalid_records
    # and chunking invariance holds with the fast path in play
    whole = GeneralOnly(fmt, unit=1, group_mode=group, ports=ports, button=button)
    whole.set_port_flags(ports[-1], SensorFlags.SATURATED)
    assert whole.feed(data, 0) == [dataclasses.replace(r, host_ns=0) for r in got]


def test_fast_path_is_taken_for_one_report_per_read() -> None:
    fmt = RecordFormat.POSITION_QUATERNION
    ports = (0, 1, 2)
    data = _stream(fmt, 50, ports, seed=3)
    report = 3 * record_size(fmt, True)
    dec = Counting(fmt, group_mode=True, ports=ports)
    recs = _decode(dec, data, [report])
    assert len(recs) == 150
    assert dec.general_calls == 1  # only the first read (the stream's start) goes the general way
    assert [r.counter for r in recs] == [k for k in range(50) for _ in ports]
    assert dec.records == 150 and dec.phase_errors == 0 and dec.records_lost == 0


def test_fast_path_hands_a_deviating_chunk_to_the_general_path() -> None:
    fmt = RecordFormat.POSITION_QUATERNION
    ports = (0, 1, 2)
    size = record_size(fmt, True)
    recs_bytes = [data for data in (_stream(fmt, 1, (p,), seed=p) for p in ports)]
    report = b"".join(recs_bytes)
    # an aligned two-record chunk whose addresses skip port 1 with no byte lost: the second address is
    # corrupt (the decoder's general path discards that record); the counter does not shift
    stream = [report, recs_bytes[0] + recs_bytes[2], report]
    dec = Counting(fmt, group_mode=True, ports=ports)
    out = [dec.feed(chunk, i) for i, chunk in enumerate(stream)]
    assert [(r.port, r.counter) for r in out[1]] == [(0, 1)]
    assert dec.invalid_records == 1 and dec.general_calls == 3
    assert [(r.port, r.counter) for r in out[2]] == [(p, 2) for p in ports]
    assert SensorFlags.RECORDS_LOST_BEFORE in out[2][0].flags and dec.records_lost == 2
    assert len(stream[1]) == 2 * size


def test_fast_path_flags_zero_position_and_port_health() -> None:
    fmt = RecordFormat.POSITION_QUATERNION
    ports = (0, 1, 2)
    dec = Counting(fmt, group_mode=True, ports=ports)
    first = _stream(fmt, 1, ports, seed=1)
    dec.feed(first, 0)
    dec.set_port_flags(2, SensorFlags.TRANSMITTER_NOT_ATTACHED)
    zero = b"".join(encode_record(fmt, position_mm=(0, 0, 0), angles_deg=(10, 0, 0), port=p) for p in ports)
    recs = dec.feed(zero, 1)
    assert dec.general_calls == 1
    assert [r.flags for r in recs] == [SensorFlags.ZERO_POSE, SensorFlags.ZERO_POSE,
                                       SensorFlags.ZERO_POSE | SensorFlags.TRANSMITTER_NOT_ATTACHED]
    assert all(type(r.flags) is SensorFlags for r in recs)


def test_new_record_and_record_with_equal_the_dataclass() -> None:
    args = (1, 2, 3, 4, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0), None, None, 7, SensorFlags.SATURATED)
    fast = new_record(*args)
    slow = TrackerRecord(*args)
    assert type(fast) is TrackerRecord
    assert fast == slow and hash(fast) == hash(slow) and repr(fast) == repr(slow)
    with_quality = dataclasses.replace(slow, quality=9)
    assert record_with(with_quality, 11, SensorFlags.NONE) == dataclasses.replace(
        with_quality, counter=11, flags=SensorFlags.NONE)
    assert record_with(slow, 5, SensorFlags.AFTER_RECONNECT) == dataclasses.replace(
        slow, counter=5, flags=SensorFlags.AFTER_RECONNECT)
