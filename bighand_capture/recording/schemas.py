"""Channel topics, their schemas, and conversion between pipeline values and protobuf messages.

Every topic is documented field by field in docs/FORMAT.md. All messages are protobuf: the Foxglove
standard messages from foxglove-schemas-protobuf, the rest from ``recording.proto``.
"""

from __future__ import annotations

import json
import logging
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.timestamp_pb2 import Timestamp
from mcap_protobuf.schema import build_file_descriptor_set

from bighand_capture.recording import proto
from bighand_capture.recording.annotation import BONES, FrameAnnotation
from bighand_capture.timing.preroll import ClockPreroll

PROFILE = "bighand"  # MCAP header profile of these files
FORMAT_VERSION = "1"

# topic -> message class
TOPIC_TRACKER_RAW = "/tracker/unit{unit}/raw"  # TrackerRawBatch, one channel per unit
TOPIC_TRACKER_COMMANDS = "/tracker/unit{unit}/commands"  # TrackerCommand
TOPIC_TRACKER_PORT_FLAGS = "/tracker/unit{unit}/port_flags"  # TrackerPortFlags, when the driver's flags change
TOPIC_TRACKER_SAMPLES = "/tracker/samples"  # TrackerSampleBatch
TOPIC_DEPTH = (
    "/camera/depth"  # foxglove.RawImage, full rate, as delivered (codec 'raw')
)
TOPIC_DEPTH_COMPRESSED = (
    "/camera/depth/compressed"  # bighand.v1.CompressedDepth (codec rvl / delta-zstd)
)
TOPIC_DEPTH_PREVIEW = (
    "/camera/depth/preview"  # foxglove.RawImage, 16UC1 mm, reduced size and rate
)
TOPIC_DEPTH_META = "/camera/depth/meta"  # DepthFrameMeta, every frame
TOPIC_CALIBRATION = "/camera/calibration"  # foxglove.CameraCalibration
TOPIC_DEPTH_PREVIEW_CALIBRATION = "/camera/depth/preview/calibration"  # foxglove.CameraCalibration of the preview size
TOPIC_ANNOTATION = "/hand/annotation"  # HandAnnotation
TOPIC_SKELETON = "/hand/skeleton"  # foxglove.SceneUpdate
TOPIC_TF = "/tf"  # foxglove.FrameTransforms
TOPIC_STATUS = "/status"  # Status
TOPIC_LOG = "/log"  # foxglove.Log
TOPIC_MARKERS = "/session/markers"  # SessionMarker
TOPIC_CLOCK_PREROLL = "/timing/clock_preroll"  # ClockPreroll, once, at a recording's start
TOPIC_PROTOCOL_COVERAGE = "/protocol/coverage"  # ProtocolCoverage, 1 Hz while recording (bighand_capture/protocol)

CAMERA_FRAME_ID = "camera_depth"

MESSAGE_CLASSES: dict[str, Any] = {
    TOPIC_TRACKER_SAMPLES: proto.TrackerSampleBatch,
    TOPIC_DEPTH: RawImage,
    TOPIC_DEPTH_COMPRESSED: proto.CompressedDepth,
    TOPIC_DEPTH_PREVIEW: RawImage,
    TOPIC_DEPTH_META: proto.DepthFrameMeta,
    TOPIC_CALIBRATION: CameraCalibration,
    TOPIC_DEPTH_PREVIEW_CALIBRATION: CameraCalibration,
    TOPIC_ANNOTATION: proto.HandAnnotation,
    TOPIC_SKELETON: SceneUpdate,
    TOPIC_TF: FrameTransforms,
    TOPIC_STATUS: proto.Status,
    TOPIC_LOG: Log,
    TOPIC_MARKERS: proto.SessionMarker,
    TOPIC_CLOCK_PREROLL: proto.ClockPreroll,
    TOPIC_PROTOCOL_COVERAGE: proto.ProtocolCoverage,
}


def message_class_for(topic: str) -> Any:
    """The protobuf class of a topic (per-unit tracker topics included)."""
    if topic.startswith("/tracker/unit"):
        if topic.endswith("/commands"):
            return proto.TrackerCommand
        if topic.endswith("/port_flags"):
            return proto.TrackerPortFlags
        return proto.TrackerRawBatch
    try:
        return MESSAGE_CLASSES[topic]
    except KeyError:
        raise KeyError(
            f"unknown topic {topic!r} (docs/FORMAT.md lists the channels)"
        ) from None


def schema_bytes(message_class: Any) -> bytes:
    """The serialized FileDescriptorSet for an MCAP protobuf schema record."""
    return build_file_descriptor_set(message_class).SerializeToString()


def with_bytes_field(serialized: bytes, field_number: int, payload: Any) -> bytes:
    """``serialized`` plus one length-delimited field, for big payloads (depth images).

    Protobuf parsers accept fields in any order and merge concatenated encodings, so this equals
    setting the field and serialising, minus two copies of the payload (about 0.06 ms each per frame).
    """
    n = len(payload)
    head = bytearray(serialized)
    head += _varint((field_number << 3) | 2)
    head += _varint(n)
    return b"".join((head, payload))


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        b = value & 0x7F
        value >>= 7
        if value:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


COMPRESSED_DEPTH_DATA_FIELD = proto.CompressedDepth.DESCRIPTOR.fields_by_name[
    "data"
].number
RAW_IMAGE_DATA_FIELD = RawImage.DESCRIPTOR.fields_by_name["data"].number


def downsampled_calibration(
    full: Any, step: int, frame_id: str = CAMERA_FRAME_ID
) -> Any:
    """The CameraCalibration of an image that keeps every ``step``-th row and column of ``full``'s
    (the depth preview): preview pixel (i, j) is full pixel (step * i, step * j), so the rows of K and
    P that map to u and v are divided by ``step``; D and R are unchanged (normalised coordinates);
    width/height are those of ``image[::step, ::step]``. ``frame_id`` is the preview images' frame.
    """
    if step < 1:
        raise ValueError(f"downsampled_calibration: step must be >= 1, got {step}")
    msg = CameraCalibration(
        frame_id=frame_id,
        width=-(-full.width // step),
        height=-(-full.height // step),
        distortion_model=full.distortion_model,
    )
    msg.timestamp.CopyFrom(full.timestamp)
    msg.K.extend([v / step if i < 6 else v for i, v in enumerate(full.K)])
    msg.D.extend(full.D)
    msg.R.extend(full.R)
    msg.P.extend([v / step if i < 8 else v for i, v in enumerate(full.P)])
    return msg


def timestamp(epoch_ns: int) -> Timestamp:
    """google.protobuf.Timestamp from epoch ns."""
    return Timestamp(seconds=epoch_ns // 1_000_000_000, nanos=epoch_ns % 1_000_000_000)


# ---------------------------------------------------------------------------------------------- annotation
def annotation_to_proto(ann: FrameAnnotation) -> Any:
    """FrameAnnotation -> HandAnnotation (arrays flattened row-major)."""
    msg = proto.HandAnnotation(
        depth_sequence=int(ann.depth_sequence),
        frame_capture_ns=int(ann.frame_capture_ns),
        sync_class=ann.sync_class,
        sync_reason=ann.sync_reason,
        annotated=ann.annotated,
        timing_unlocked=not ann.timing_locked,
    )
    if ann.sensor_gap_ns is not None:
        msg.sensor_gap_ns.extend(np.asarray(ann.sensor_gap_ns, np.int64).tolist())
    if ann.joints_camera_mm is not None:
        msg.joints_camera_mm.extend(
            np.asarray(ann.joints_camera_mm, np.float64).ravel().tolist()
        )
    if ann.uv_px is not None:
        msg.uv_px.extend(np.asarray(ann.uv_px, np.float64).ravel().tolist())
    if ann.angles_deg is not None:
        msg.angles_deg.extend(np.asarray(ann.angles_deg, np.float64).tolist())
    if ann.joint_valid is not None:
        msg.joint_valid.extend(np.asarray(ann.joint_valid, bool).tolist())
    msg.joint_reason.extend(ann.joint_reason)
    msg.residuals_mm.extend(np.asarray(ann.residuals_mm, np.float64).ravel().tolist())
    if ann.pip_ambiguity_mm is not None:
        msg.pip_ambiguity_mm.extend(np.asarray(ann.pip_ambiguity_mm, np.float64).tolist())
    return msg


def preroll_to_proto(pre: ClockPreroll) -> Any:
    """ClockPreroll -> the /timing/clock_preroll message (packed repeated fields)."""
    msg = proto.ClockPreroll(camera_domain=pre.camera_domain)
    msg.stream.extend(pre.stream.tolist())
    msg.value.extend(pre.value.tolist())
    msg.host_ns.extend(pre.host_ns.tolist())
    return msg


def preroll_from_proto(msg: Any) -> ClockPreroll:
    """The /timing/clock_preroll message -> ClockPreroll (ValueError naming what is inconsistent)."""
    return ClockPreroll(np.asarray(msg.stream, np.int64), np.asarray(msg.value, np.int64),
                        np.asarray(msg.host_ns, np.int64), msg.camera_domain)


def annotation_from_proto(msg: Any) -> FrameAnnotation:
    """HandAnnotation -> FrameAnnotation (None for arrays the message does not carry)."""

    def arr(values: Any, dtype: Any, shape: tuple[int, ...]) -> np.ndarray | None:
        return np.asarray(values, dtype).reshape(shape) if len(values) else None

    return FrameAnnotation(
        depth_sequence=msg.depth_sequence,
        frame_capture_ns=msg.frame_capture_ns,
        sync_class=msg.sync_class,
        sync_reason=msg.sync_reason,
        sensor_gap_ns=arr(msg.sensor_gap_ns, np.int64, (-1,)),
        joints_camera_mm=arr(msg.joints_camera_mm, np.float64, (-1, 3)),
        uv_px=arr(msg.uv_px, np.float64, (-1, 2)),
        angles_deg=arr(msg.angles_deg, np.float64, (-1,)),
        joint_valid=arr(msg.joint_valid, bool, (-1,)),
        joint_reason=tuple(msg.joint_reason),
        residuals_mm=np.asarray(msg.residuals_mm, np.float64),
        timing_locked=not msg.timing_unlocked,
        pip_ambiguity_mm=arr(msg.pip_ambiguity_mm, np.float64, (-1,)),
    )


_VALID_RGBA = (0.1, 0.9, 0.2, 1.0)
_INVALID_RGBA = (0.95, 0.15, 0.1, 1.0)
_BONE_RGBA = (1.0, 1.0, 1.0, 0.9)


def _skeleton_template(frame_id: str) -> Any:
    scene = SceneUpdate()
    entity = scene.entities.add(id="hand", frame_id=frame_id, frame_locked=False)
    lines = entity.lines.add(
        type=2, thickness=3.0, scale_invariant=True
    )  # 2 = LINE_LIST
    lines.pose.orientation.w = 1.0
    lines.color.r, lines.color.g, lines.color.b, lines.color.a = _BONE_RGBA
    for _ in range(2 * len(BONES)):
        lines.points.add()
    for _ in range(21):
        s = entity.spheres.add()
        s.pose.orientation.w = 1.0
        s.size.x = s.size.y = s.size.z = 0.008
    return scene


_TEMPLATES: dict[str, Any] = {}
_BONE_POINT_JOINTS = [j for pair in BONES for j in pair]


def skeleton_scene(
    ann: FrameAnnotation, epoch_ns: int, frame_id: str = CAMERA_FRAME_ID
) -> Any:
    """foxglove.SceneUpdate drawing the 21 joints (spheres, red when invalid) and 20 bones, in metres.

    Built by filling a cached template (protobuf field-by-field construction cost ~0.7 ms per frame).
    """
    if ann.joints_camera_mm is None:
        scene = SceneUpdate()
        entity = scene.entities.add(id="hand", frame_id=frame_id)
        entity.timestamp.CopyFrom(timestamp(epoch_ns))
        return scene
    template = _TEMPLATES.get(frame_id)
    if template is None:
        template = _TEMPLATES[frame_id] = _skeleton_template(frame_id)
    scene = SceneUpdate()
    scene.CopyFrom(template)
    entity = scene.entities[0]
    entity.timestamp.seconds, entity.timestamp.nanos = divmod(epoch_ns, 1_000_000_000)
    joints_m = (np.asarray(ann.joints_camera_mm, np.float64) / 1000.0).tolist()
    valid = (
        [True] * len(joints_m)
        if ann.joint_valid is None
        else np.asarray(ann.joint_valid, bool).tolist()
    )
    for p, j in zip(entity.lines[0].points, _BONE_POINT_JOINTS):
        p.x, p.y, p.z = joints_m[j]
    for s, xyz, ok in zip(entity.spheres, joints_m, valid):
        pos = s.pose.position
        pos.x, pos.y, pos.z = xyz
        c = s.color
        c.r, c.g, c.b, c.a = _VALID_RGBA if ok else _INVALID_RGBA
    return scene


class _SkeletonLayout:
    """Where the doubles of an annotated skeleton sit in its serialised SceneUpdate, for one frame_id.

    Why hand-placed bytes: filling ~270 protobuf fields costs ~0.35 ms per frame in the writer
    thread. With every double non-zero, the serialisation has a fixed layout (proto3 leaves out zero
    scalars, so a zero would shift it): the template is serialised once with distinct sentinel values,
    the sentinels' byte offsets are found, and a frame is the template with its 267 doubles
    (40 bone end points, 21 sphere positions, 21 RGBA colours) scattered in; the entity's timestamp
    (varints, variable length) goes in front. Checked against ``skeleton_scene`` when built; frames
    with a zero coordinate, or of another joint count, take ``skeleton_scene``.
    """

    N_VALUES = 3 * 2 * len(BONES) + 3 * 21 + 4 * 21

    def __init__(self, frame_id: str) -> None:
        self.frame_id = frame_id
        rng = np.random.default_rng(12345)
        probe = rng.uniform(1.0, 2.0, self.N_VALUES)  # distinct mantissas: unique 8-byte patterns
        template = SceneUpdate()
        template.CopyFrom(_skeleton_template(frame_id))
        entity = template.entities[0]
        points = probe[: 3 * 2 * len(BONES)].reshape(-1, 3).tolist()
        pos = probe[3 * 2 * len(BONES): 3 * 2 * len(BONES) + 63].reshape(-1, 3).tolist()
        rgba = probe[3 * 2 * len(BONES) + 63:].reshape(-1, 4).tolist()
        for p, xyz in zip(entity.lines[0].points, points, strict=True):
            p.x, p.y, p.z = xyz
        for sp, xyz, c in zip(entity.spheres, pos, rgba, strict=True):
            sp.pose.position.x, sp.pose.position.y, sp.pose.position.z = xyz
            sp.color.r, sp.color.g, sp.color.b, sp.color.a = c
        entity_bytes = entity.SerializeToString()  # no timestamp set: the rest of the entity
        offsets = []
        for v in probe.tolist():
            pattern = np.float64(v).tobytes()
            at = entity_bytes.find(pattern)
            if at < 0 or entity_bytes.find(pattern, at + 1) >= 0:
                raise RuntimeError("skeleton layout: a sentinel double is not unique in the template")
            offsets.append(at)
        self.rest = np.frombuffer(entity_bytes, np.uint8).copy()
        self.index = (np.asarray(offsets, np.intp)[:, None] + np.arange(8)).ravel()
        self.bone_joints = np.asarray(_BONE_POINT_JOINTS, np.intp)
        self.valid_rgba = np.asarray(_VALID_RGBA, np.float64)
        self.invalid_rgba = np.asarray(_INVALID_RGBA, np.float64)

    def encode(self, joints_m: np.ndarray, valid: np.ndarray | None, epoch_ns: int) -> bytes | None:
        """The serialised SceneUpdate, or None when the fixed layout does not apply (zero, shape)."""
        if joints_m.shape != (21, 3) or (valid is not None and valid.shape != (21,)):
            return None
        values = np.empty(self.N_VALUES, np.float64)
        n_pts = 3 * 2 * len(BONES)
        values[:n_pts] = joints_m[self.bone_joints].ravel()
        values[n_pts: n_pts + 63] = joints_m.ravel()
        colours = values[n_pts + 63:].reshape(21, 4)
        if valid is None:
            colours[:] = self.valid_rgba
        else:
            colours[:] = np.where(valid[:, None], self.valid_rgba, self.invalid_rgba)
        if not values[:n_pts + 63].all():  # a zero (or -0.0) would be left out by protobuf
            return None
        buf = self.rest.copy()
        buf[self.index] = values.view(np.uint8)
        ts = timestamp(epoch_ns).SerializeToString()
        body = b"".join((b"\x0a", _varint(len(ts)), ts, buf.tobytes()))  # field 1 (timestamp) first
        return b"".join((b"\x12", _varint(len(body)), body))  # SceneUpdate.entities (field 2)


_LAYOUTS: dict[str, _SkeletonLayout | None] = {}


def skeleton_scene_bytes(ann: FrameAnnotation, epoch_ns: int, frame_id: str = CAMERA_FRAME_ID) -> bytes:
    """``skeleton_scene(ann, epoch_ns, frame_id).SerializeToString()``, the same bytes, ~10x faster.

    Uses ``_SkeletonLayout`` when it applies (checked against ``skeleton_scene`` on this frame the first
    time a layout is built; a mismatch disables the fast path for that frame_id, with a warning; the
    result is always the protobuf serialisation's bytes).
    """
    if ann.joints_camera_mm is not None:
        layout = _LAYOUTS.get(frame_id, False)
        if layout is False:
            try:
                layout = _SkeletonLayout(frame_id)
            except RuntimeError as exc:
                logging.getLogger(__name__).warning("skeleton fast path off for %r: %s", frame_id, exc)
                layout = None
            _LAYOUTS[frame_id] = layout
            if layout is not None:
                fast = _encode_skeleton(layout, ann, epoch_ns)
                if fast is not None and fast != skeleton_scene(ann, epoch_ns, frame_id).SerializeToString():
                    logging.getLogger(__name__).warning(
                        "skeleton fast path off for %r: its bytes differ from protobuf's", frame_id)
                    _LAYOUTS[frame_id] = layout = None
        if layout is not None:
            fast = _encode_skeleton(layout, ann, epoch_ns)
            if fast is not None:
                return fast
    return skeleton_scene(ann, epoch_ns, frame_id).SerializeToString()


def _encode_skeleton(layout: _SkeletonLayout, ann: FrameAnnotation, epoch_ns: int) -> bytes | None:
    joints_m = np.asarray(ann.joints_camera_mm, np.float64) / 1000.0
    valid = None if ann.joint_valid is None else np.asarray(ann.joint_valid, bool)
    return layout.encode(joints_m, valid, epoch_ns)


def dumps_json(value: Any) -> str:
    """Compact JSON for the *_json string fields (numpy scalars converted)."""
    return json.dumps(
        value,
        separators=(",", ":"),
        sort_keys=True,
        default=lambda o: o.item() if hasattr(o, "item") else str(o),
    )
