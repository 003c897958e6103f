"""HandAnnotation.pip_ambiguity_mm (field 14): round trip, NaN kept, older messages read as None."""

from __future__ import annotations

import numpy as np
import pytest

from bighand_capture.recording import proto
from bighand_capture.recording import schemas as S
from bighand_capture.recording.annotation import FrameAnnotation


def _ann(amb: np.ndarray | None) -> FrameAnnotation:
    return FrameAnnotation(depth_sequence=7, frame_capture_ns=123, sync_class="paired",
                           joints_camera_mm=np.ones((21, 3)), joint_valid=np.ones(21, bool), pip_ambiguity_mm=amb)


def test_round_trip_keeps_values_and_nan() -> None:
    amb = np.array([0.0, 3.25, np.nan, 0.5, 12.0])
    msg = proto.HandAnnotation.FromString(S.annotation_to_proto(_ann(amb)).SerializeToString())
    back = S.annotation_from_proto(msg)
    assert back.pip_ambiguity_mm is not None
    np.testing.assert_array_equal(back.pip_ambiguity_mm, amb)  # NaN where NaN
    field = proto.HandAnnotation.DESCRIPTOR.fields_by_name["pip_ambiguity_mm"]
    assert field.number == 14 and field.type == field.TYPE_DOUBLE  # repeated: it took five values above


def test_message_without_the_field_reads_as_before() -> None:
    """A file written before the field: the bytes of a message without it decode to None, the rest unchanged."""
    old = S.annotation_to_proto(_ann(None))
    assert not old.pip_ambiguity_mm
    back = S.annotation_from_proto(proto.HandAnnotation.FromString(old.SerializeToString()))
    assert back.pip_ambiguity_mm is None and back.depth_sequence == 7 and back.joints_camera_mm.shape == (21, 3)


def test_wrong_shape_is_named() -> None:
    with pytest.raises(ValueError, match="pip_ambiguity_mm"):
        _ann(np.zeros(4)).validate()
