"""Depth in millimetres: the look-up table, the conversion while decoding, and frames read in mm.

The truth is numpy's formula, ``rint(depth * scale * 1000)`` clipped to uint16, computed here, not the
code under test."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from helpers import write_session  # noqa: E402

from bighand_capture.recording.codecs import CODECS, decode_depth, depth_to_mm, encode_depth  # noqa: E402
from bighand_capture.recording.reader import MM_SCALE_M, RecordingReader  # noqa: E402


def numpy_mm(depth: np.ndarray, scale_m: float) -> np.ndarray:
    return np.rint(depth.astype(np.float64) * (scale_m * 1000.0)).clip(0, 65535).astype(np.uint16)


def image(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 65536, (48, 64)).astype(np.uint16)
    img[rng.random(img.shape) < 0.3] = 0
    img[0, :8] = [0, 1, 3, 4, 5, 12, 65534, 65535]  # halves (4 x 1/8 = 0.5: to even) and the ends
    return img


# SR300's 1/8 mm, a D400's 1 mm, 0.1 mm, and a scale past 1 mm whose products clip at 65535
SCALES = [0.000125, 0.001, 0.0001, 0.0025]


@pytest.mark.parametrize("scale_m", SCALES)
def test_depth_to_mm_is_numpys_formula(scale_m: float) -> None:
    img = image(1)
    assert np.array_equal(depth_to_mm(img, scale_m), numpy_mm(img, scale_m))


@pytest.mark.parametrize("codec", CODECS)
@pytest.mark.parametrize("scale_m", SCALES)
def test_decoding_to_mm_gives_the_same_pixels_as_decoding_then_converting(codec: str, scale_m: float) -> None:
    img = image(2)
    data = encode_depth(img, codec)
    assert np.array_equal(decode_depth(data, codec, 64, 48), img)  # the plain decode is untouched
    assert np.array_equal(decode_depth(data, codec, 64, 48, scale_m), numpy_mm(img, scale_m))


@pytest.mark.parametrize("codec", CODECS)  # raw: the foxglove.RawImage topic, whose image carries no scale
def test_frames_read_in_mm_are_the_frames_depth_mm(tmp_path: Path, codec: str) -> None:
    path = tmp_path / f"{codec}.mcap"
    write_session(path, n_frames=12, seed=5, depth_codec=codec)
    device = list(RecordingReader(path).iter_annotated_frames())
    mm = list(RecordingReader(path).iter_annotated_frames(in_mm=True))
    assert len(mm) == len(device) >= 10  # the session rejects a few of its 12 frames
    for want, fr in zip(device, mm):
        assert fr.meta.sequence == want.meta.sequence and fr.depth_scale_m == MM_SCALE_M
        assert fr.depth_mm is fr.depth
        assert np.array_equal(fr.depth, numpy_mm(want.depth, want.meta.depth_scale_m))
