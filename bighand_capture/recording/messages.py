"""Serialised messages of the recording's channels, built once for every sink that carries them.

The MCAP writer (writer.py) and the live Foxglove server (bighand_capture.live) publish the same
channels with the same schemas (docs/FORMAT.md); these builders are the one place that turns frames,
annotations and service events into those bytes, so a live client and a recording never disagree.
Every ``t`` below is the message's log time in epoch ns (capture time + the session's realtime offset).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

from bighand_capture.recording import proto
from bighand_capture.recording import schemas as S
from bighand_capture.recording.codecs import DepthEncoder, preview_mm
from drivers.depth.frame import DepthFrame

# foxglove.Log levels by the names the service uses (unknown names: 0, UNKNOWN)
LOG_LEVELS: dict[str, int] = {
    "DEBUG": 1, "INFO": 2, "WARNING": 3, "WARN": 3, "ERROR": 4, "FATAL": 5, "CRITICAL": 5,
}


@dataclass(slots=True)
class Transform:
    """One parent <- child transform of /tf (translation in mm, rotation as a unit quaternion w, x, y, z)."""

    parent_frame_id: str
    child_frame_id: str
    translation_mm: tuple[float, float, float]
    rotation_wxyz: tuple[float, float, float, float]


def compressed_depth(encoder: DepthEncoder, frame: DepthFrame, capture_ns: int) -> memoryview:
    """/camera/depth/compressed (bighand.v1.CompressedDepth) of ``frame`` in ``encoder``'s codec.

    The header goes in front of the payload in the encoder's buffer: the returned view is valid until the
    encoder's next call (copy it to keep it)."""
    msg = proto.CompressedDepth(
        capture_ns=capture_ns, sequence=frame.sequence, frame_id=S.CAMERA_FRAME_ID, width=frame.width,
        height=frame.height, depth_scale_m=frame.depth_scale_m, codec=encoder.codec,
    )
    return encoder.encode_field(frame.depth, msg.SerializeToString(), S.COMPRESSED_DEPTH_DATA_FIELD)


def _raw_image(t: int, image: Any, width: int, height: int) -> bytes:
    """foxglove.RawImage 16UC1 (little-endian uint16) of ``image`` (a bytes-like of width x height pixels)."""
    msg = RawImage(frame_id=S.CAMERA_FRAME_ID, width=width, height=height, encoding="16UC1", step=2 * width)
    msg.timestamp.CopyFrom(S.timestamp(t))
    return S.with_bytes_field(msg.SerializeToString(), S.RAW_IMAGE_DATA_FIELD, image)


def raw_depth(encoder: DepthEncoder, frame: DepthFrame, t: int) -> bytes:
    """/camera/depth (foxglove.RawImage, device units) of ``frame``: the full-rate raw codec."""
    return _raw_image(t, encoder.encode_view(frame.depth), frame.width, frame.height)


def depth_preview(frame: DepthFrame, t: int, downsample: int) -> bytes:
    """/camera/depth/preview (foxglove.RawImage in mm, every ``downsample``-th row and column)."""
    mm = preview_mm(frame.depth, downsample, frame.depth_scale_m * 1000.0)
    return _raw_image(t, memoryview(np.ascontiguousarray(mm)).cast("B"), mm.shape[1], mm.shape[0])


def calibration(width: int, height: int, k: Sequence[float], d: Sequence[float] = (),
                distortion_model: str = "plumb_bob", frame_id: str = S.CAMERA_FRAME_ID) -> Any:
    """foxglove.CameraCalibration of intrinsics K (row-major 3x3) and distortion D; no timestamp yet."""
    k = [float(v) for v in k]
    if len(k) != 9:
        raise ValueError(f"camera calibration: K must have 9 values (row-major 3x3), got {len(k)}")
    msg = CameraCalibration(frame_id=frame_id, width=width, height=height, distortion_model=distortion_model)
    msg.K.extend(k)
    msg.D.extend(float(v) for v in d)
    msg.R.extend([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0])
    msg.P.extend([k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0])
    return msg


def transforms(t: int, items: Iterable[Transform]) -> bytes:
    """/tf (foxglove.FrameTransforms; translations converted mm -> m)."""
    msg = FrameTransforms()
    for tr in items:
        ft = msg.transforms.add(parent_frame_id=tr.parent_frame_id, child_frame_id=tr.child_frame_id)
        ft.timestamp.CopyFrom(S.timestamp(t))
        ft.translation.x, ft.translation.y, ft.translation.z = (v / 1000.0 for v in tr.translation_mm)
        ft.rotation.w, ft.rotation.x, ft.rotation.y, ft.rotation.z = tr.rotation_wxyz
    return msg.SerializeToString()


def status(capture_ns: int, state: str, values: dict[str, Any]) -> bytes:
    """/status (bighand.v1.Status): the service state and its status snapshot as JSON."""
    return proto.Status(capture_ns=capture_ns, state=state, values_json=S.dumps_json(values)).SerializeToString()


def log(t: int, level: str, name: str, message: str) -> bytes:
    """/log (foxglove.Log)."""
    msg = Log(level=LOG_LEVELS.get(level.upper(), 0), name=name, message=message)
    msg.timestamp.CopyFrom(S.timestamp(t))
    return msg.SerializeToString()


def marker(capture_ns: int, kind: str, text: str, file_index: int = 0) -> bytes:
    """/session/markers (bighand.v1.SessionMarker)."""
    return proto.SessionMarker(capture_ns=capture_ns, kind=kind, text=text, file_index=file_index).SerializeToString()
