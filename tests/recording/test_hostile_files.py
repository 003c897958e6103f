"""Hostile files (issue 14 items 3 and 4): memory bombs are refused before allocating, bad messages on known
topics are counted and skipped, and the rest of the file is still read.

Peak allocation is measured with tracemalloc (allocation sizes, not timings: deterministic).
"""

from __future__ import annotations

import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from bighand_capture.recording.inspection import inspect_recording
from bighand_capture.recording.reader import (
    MAX_CHUNK_UNCOMPRESSED_BYTES,
    Integrity,
    RecordingReader,
    scan_records,
)
from bighand_capture.recording.recover import recover_file
from bighand_capture.sim.faults import bad_messages, lying_zstd_chunk, splice_after_header, zstd_bomb_chunk

from .helpers import write_session

MiB = 1 << 20


def _peak_bytes(fn: Callable[[], Any]) -> tuple[int, Any]:
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        out = fn()
        return tracemalloc.get_traced_memory()[1], out
    finally:
        tracemalloc.stop()


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("clean") / "clean.mcap"
    write_session(path, n_frames=20)
    return path


@pytest.mark.parametrize("bomb", ["honest", "lying_frame_header"])
def test_chunk_bomb_is_refused_before_decompressing(tmp_path: Path, clean: Path, bomb: str) -> None:
    declared = 4 * MAX_CHUNK_UNCOMPRESSED_BYTES
    chunk = zstd_bomb_chunk(declared) if bomb == "honest" else lying_zstd_chunk(declared)
    assert len(chunk.data) < MiB  # a small file ...
    hostile = tmp_path / "bomb.mcap"
    at = splice_after_header(clean, hostile, [chunk])
    integ = Integrity(hostile)
    peak, recs = _peak_bytes(lambda: list(scan_records(hostile, integ)))
    assert peak < MAX_CHUNK_UNCOMPRESSED_BYTES // 4, f"peak {peak / MiB:.0f} MiB"  # ... costs no bomb
    assert integ.chunks_bad == 1
    assert any(f"corrupt chunk at byte {at}" in e and "declares" in e for e in integ.errors), integ.errors
    clean_integ = Integrity(clean)
    n_clean = sum(type(r).__name__ == "Message" for r in scan_records(clean, clean_integ))
    assert sum(type(r).__name__ == "Message" for r in recs) == n_clean == integ.messages  # the rest is read


def test_recover_skips_the_bomb_and_keeps_the_rest(tmp_path: Path, clean: Path) -> None:
    hostile = tmp_path / "bomb.mcap"
    splice_after_header(clean, hostile, [zstd_bomb_chunk(4 * MAX_CHUNK_UNCOMPRESSED_BYTES)])
    peak, report = _peak_bytes(lambda: recover_file(hostile, tmp_path / "out.mcap"))
    assert peak < MAX_CHUNK_UNCOMPRESSED_BYTES // 4, f"peak {peak / MiB:.0f} MiB"
    assert report.source.chunks_bad == 1
    n_clean = sum(type(r).__name__ == "Message" for r in scan_records(clean))
    assert sum(report.messages_recovered.values()) == n_clean


def test_depth_bomb_and_bad_messages_are_counted_and_skipped(tmp_path: Path, clean: Path) -> None:
    hostile = tmp_path / "bad.mcap"
    splice_after_header(clean, hostile, bad_messages())
    want = RecordingReader(clean)
    n_frames = sum(1 for _ in want.iter_annotated_frames())
    assert n_frames > 0

    reader = RecordingReader(hostile)
    peak, frames = _peak_bytes(lambda: list(reader.iter_annotated_frames()))
    assert peak < 64 * MiB, f"peak {peak / MiB:.0f} MiB"  # the 30000x30000 frame would be 1.8 GB
    assert len(frames) == n_frames
    (integ,) = reader.integrity
    # the bomb image, the invalid DepthFrameMeta, the JSON annotation: each named
    assert integ.messages_undecodable == 3, integ.errors
    assert any("30000x30000" in e for e in integ.errors)
    assert any("bighand.v1.DepthFrameMeta" in e for e in integ.errors)
    assert any("encoding 'json'" in e for e in integ.errors)
    assert not integ.ok and "3 undecodable messages skipped" in integ.describe()

    raw = RecordingReader(hostile)
    events = list(raw.iter_raw())
    assert len(events) == len(list(RecordingReader(clean).iter_raw()))
    assert raw.integrity[0].messages_undecodable == 2  # iter_raw reads no annotations

    report = inspect_recording([hostile])
    assert report["ok"] is False
    assert report["integrity"][0]["messages_undecodable"] >= 2


def test_raw_depth_image_of_the_wrong_size_is_a_codec_error() -> None:
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    from bighand_capture.recording.codecs import DepthCodecError
    from bighand_capture.recording.reader import _raw_image_array

    img = RawImage(width=4, height=2, step=8, encoding="16UC1", data=bytes(15))
    with pytest.raises(DepthCodecError, match="4x2, step 8 does not match its 15 bytes"):
        _raw_image_array(img)
    with pytest.raises(DepthCodecError, match="more than"):
        _raw_image_array(RawImage(width=60000, height=60000, step=120000, encoding="16UC1", data=b""))
