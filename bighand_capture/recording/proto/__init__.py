"""The project's own protobuf messages, built from descriptors at import time.

Why no generated ``*_pb2.py``: generated code pins the protobuf runtime to the protoc that made it
(protoc 25+ emits a runtime version check; newer runtimes drop old gencode), while pyproject allows
protobuf 4.25-7.x. Building the ``FileDescriptorProto`` here with ``descriptor_pb2`` and turning it into
classes with ``message_factory.GetMessageClass`` works on every runtime in that range, needs no protoc at
dev time, and the file descriptor set written into each MCAP schema record is exactly the same as protoc
would produce. ``bighand_recording.proto`` beside this file is written from the same spec by
``python -m bighand_capture.recording.proto.write_proto`` (a test checks it is current), for readers in
other languages and for review.
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE = "bighand.v1"
FILE_NAME = "bighand/v1/recording.proto"

_F = descriptor_pb2.FieldDescriptorProto
_TYPES = {
    "double": _F.TYPE_DOUBLE,
    "float": _F.TYPE_FLOAT,
    "int64": _F.TYPE_INT64,
    "uint64": _F.TYPE_UINT64,
    "int32": _F.TYPE_INT32,
    "uint32": _F.TYPE_UINT32,
    "sint64": _F.TYPE_SINT64,
    "sint32": _F.TYPE_SINT32,
    "bool": _F.TYPE_BOOL,
    "string": _F.TYPE_STRING,
    "bytes": _F.TYPE_BYTES,
}

# message name -> (doc, [(field name, type, repeated, doc)]); field numbers are the list positions + 1.
# Append new fields at the end only (wire compatibility with existing recordings).
SPEC: dict[str, tuple[str, list[tuple[str, str, bool, str]]]] = {
    "TrackerRawBatch": (
        "Transport reads of one trakSTAR unit, exactly as read, batched (one message per batch period).",
        [
            ("unit", "uint32", False, "unit index in the configuration (0-based)"),
            (
                "arrival_ns",
                "int64",
                True,
                "host CLOCK_MONOTONIC ns when each read returned",
            ),
            (
                "read_length",
                "uint32",
                True,
                "bytes of each read; data is their concatenation",
            ),
            ("data", "bytes", False, "concatenated bytes of all reads of the batch"),
            ("transport", "string", False, "'usb' | 'serial' | 'emulator' ..."),
        ],
    ),
    "TrackerCommand": (
        "One command written to a trakSTAR unit.",
        [
            ("unit", "uint32", False, "unit index (0-based)"),
            (
                "sent_ns",
                "int64",
                False,
                "host CLOCK_MONOTONIC ns when the write returned",
            ),
            (
                "data",
                "bytes",
                False,
                "the bytes written, including any 0xF1+i port prefix",
            ),
            (
                "text",
                "string",
                False,
                "human-readable name of the command, e.g. 'STREAM'",
            ),
        ],
    ),
    "TrackerSampleBatch": (
        "Decoded tracker records (all units and ports), columnar, one message per batch period.",
        [
            ("unit", "uint32", True, "unit index per sample"),
            ("port", "uint32", True, "sensor port per sample (0-based)"),
            ("counter", "uint64", True, "per-unit report counter"),
            (
                "arrival_ns",
                "int64",
                True,
                "host CLOCK_MONOTONIC ns of the delivering read",
            ),
            (
                "capture_ns",
                "int64",
                True,
                "measurement time mapped to capture time by the clock model, ns",
            ),
            (
                "position_mm",
                "double",
                True,
                "x, y, z per sample in the transmitter frame, mm (NaN if none)",
            ),
            (
                "quaternion_wxyz",
                "double",
                True,
                "w, x, y, z per sample, sensor -> transmitter (NaN if none)",
            ),
            ("flags", "uint32", True, "drivers.trakstar.types.SensorFlags per sample"),
            (
                "quality",
                "int32",
                True,
                "NDI quality word per sample, -1 when unavailable",
            ),
        ],
    ),
    "DepthFrameMeta": (
        "Timing and reader findings of one depth frame (the image is on /camera/depth*).",
        [
            ("sequence", "uint64", False, "device/driver frame sequence number"),
            (
                "capture_ns",
                "int64",
                False,
                "capture time (CLOCK_MONOTONIC ns) the frame is logged at",
            ),
            (
                "host_ns",
                "int64",
                False,
                "CLOCK_MONOTONIC ns when the reader received the frame",
            ),
            (
                "device_time_ns",
                "int64",
                False,
                "device timestamp on `domain`'s clock, ns",
            ),
            (
                "has_device_time",
                "bool",
                False,
                "false when the device gave no timestamp",
            ),
            ("domain", "string", False, "drivers.depth.frame.TimestampDomain value"),
            ("flags", "uint32", False, "drivers.depth.frame.FrameFlags"),
            (
                "dropped_before",
                "uint32",
                False,
                "frames lost between the previous frame and this one",
            ),
            ("width", "uint32", False, "pixels"),
            ("height", "uint32", False, "pixels"),
            ("pixel_format", "string", False, "fourcc as delivered, e.g. 'Z16 '"),
            ("depth_scale_m", "double", False, "metres per depth unit"),
            (
                "codec",
                "string",
                False,
                "how the image was stored: 'raw' | 'rvl' | 'delta-zstd'",
            ),
            (
                "metadata_json",
                "string",
                False,
                "reader-specific extras (DepthFrame.metadata) as JSON",
            ),
        ],
    ),
    "CompressedDepth": (
        "A depth image losslessly compressed by a depth codec (docs/FORMAT.md).",
        [
            (
                "capture_ns",
                "int64",
                False,
                "capture time (CLOCK_MONOTONIC ns), same as its DepthFrameMeta",
            ),
            (
                "sequence",
                "uint64",
                False,
                "frame sequence number, same as its DepthFrameMeta",
            ),
            ("frame_id", "string", False, "coordinate frame of the camera"),
            ("width", "uint32", False, "pixels"),
            ("height", "uint32", False, "pixels"),
            ("depth_scale_m", "double", False, "metres per depth unit"),
            ("codec", "string", False, "'rvl' | 'delta-zstd'"),
            (
                "data",
                "bytes",
                False,
                "the codec's output for the row-major uint16 image",
            ),
        ],
    ),
    "HandAnnotation": (
        "The annotation of one depth frame: sync result, joints, angles, validity.",
        [
            (
                "depth_sequence",
                "uint64",
                False,
                "sequence of the depth frame annotated",
            ),
            (
                "frame_capture_ns",
                "int64",
                False,
                "capture time of that depth frame, ns",
            ),
            ("sync_class", "string", False, "'paired' | 'interpolated' | 'rejected'"),
            (
                "sync_reason",
                "string",
                False,
                "why rejected (tracker_gap, sensor_unhealthy, too_late...)",
            ),
            (
                "sensor_gap_ns",
                "int64",
                True,
                "per sensor (6): tracker sample time - frame time, ns",
            ),
            (
                "joints_camera_mm",
                "double",
                True,
                "21 x (x, y, z) in camera coordinates, mm",
            ),
            ("uv_px", "double", True, "21 x (u, v) image coordinates, pixels"),
            (
                "angles_deg",
                "double",
                True,
                "31 joint angles (6 global + 5 per finger), deg",
            ),
            ("joint_valid", "bool", True, "21 per-joint validity flags"),
            ("joint_reason", "string", True, "21 per-joint reason ('' when valid)"),
            (
                "residuals_mm",
                "double",
                True,
                "IK / depth-check residuals, mm (see FORMAT.md)",
            ),
            (
                "annotated",
                "bool",
                False,
                "true when joints are present (sync accepted and IK ran)",
            ),
            (
                "timing_unlocked",
                "bool",
                False,
                "a clock model (camera or a tracker unit) was not yet locked when the frame was decided; "
                "false in files written before this field (which did not check)",
            ),
            (
                "pip_ambiguity_mm",
                "double",
                True,
                "per finger (5, thumb..little): distance from the PIP to its mirror solution about line MCP-DIP "
                "when that is anatomically possible, mm (0: none; NaN: PIP not computed); empty in files "
                "written before this field",
            ),
        ],
    ),
    "Status": (
        "Service status, once a second.",
        [
            ("capture_ns", "int64", False, "capture time of the status, ns"),
            ("state", "string", False, "service state, e.g. 'recording'"),
            (
                "values_json",
                "string",
                False,
                "all counters and health values as a JSON object",
            ),
        ],
    ),
    "SessionMarker": (
        "Session events: start, stop, operator marks, file rotation.",
        [
            ("capture_ns", "int64", False, "capture time of the event, ns"),
            (
                "kind",
                "string",
                False,
                "'start' | 'stop' | 'mark' | 'rotate' | 'disk_low' | 'error'",
            ),
            ("text", "string", False, "operator text or details"),
            ("file_index", "uint32", False, "index of this file in the rotated set"),
        ],
    ),
    "ClockPreroll": (
        "Clock observations before a recording's start, fed to its clock models first (timing/preroll.py).",
        [
            ("stream", "sint32", True, "per observation: tracker unit index (0-based), or -1 for the camera"),
            ("value", "int64", True, "per observation: the unit's report counter, or the camera's device time, ns"),
            ("host_ns", "int64", True, "per observation: host CLOCK_MONOTONIC ns of its arrival"),
            ("camera_domain", "string", False, "timestamp domain of the camera observations ('' if none)"),
        ],
    ),
    "TrackerPortFlags": (
        "The health flags put on one trakSTAR unit's records from one transport read on (the driver's "
        "health probes, or a mock session's); replay applies them to its decoder before decoding that read.",
        [
            ("unit", "uint32", False, "unit index in the configuration (0-based)"),
            (
                "before_read_ns",
                "int64",
                False,
                "arrival_ns of the unit's read (on /tracker/unitN/raw) the flags apply from",
            ),
            ("port", "uint32", True, "every port of the unit (0-based), in the decoder's order"),
            ("flags", "uint32", True, "per port: SensorFlags bits put on its records (0: healthy)"),
            (
                "stream_restarted",
                "bool",
                False,
                "the unit started a new stream before this read (reconnect, restart after a stop): the "
                "decoder restarts its report counter at 0 and flags the first report AFTER_RECONNECT",
            ),
            (
                "stream_resumed",
                "bool",
                False,
                "with stream_restarted: only commands that leave the unit measuring were sent since its last "
                "record (a health probe's stop, examine, stream), so the clock model tries to bridge the gap "
                "onto its current segment (timing/stream_bridge.py)",
            ),
        ],
    ),
    "ProtocolCoverage": (
        "The capture protocol's coverage of the recording subject, once a second while recording "
        "(bighand_capture/protocol; docs/PROTOCOL.md).",
        [
            ("capture_ns", "int64", False, "capture time of the snapshot, ns"),
            ("subject", "string", False, "subject id"),
            ("session", "string", False, "session name (the coverage entry this recording counts into)"),
            ("mode", "string", False, "'schemed' | 'random' | 'egocentric'"),
            ("values_json", "string", False, "the coverage snapshot as a JSON object (docs/FORMAT.md)"),
        ],
    ),
}


def build_file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    """The FileDescriptorProto of all project messages (deterministic, from ``SPEC``)."""
    fdp = descriptor_pb2.FileDescriptorProto(
        name=FILE_NAME, package=PACKAGE, syntax="proto3"
    )
    for msg_name, (_doc, fields) in SPEC.items():
        m = fdp.message_type.add(name=msg_name)
        for number, (name, type_name, repeated, _fdoc) in enumerate(fields, start=1):
            f = m.field.add(name=name, number=number, type=_TYPES[type_name])
            f.label = _F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL
            f.json_name = "".join(
                p if i == 0 else p.capitalize() for i, p in enumerate(name.split("_"))
            )
    return fdp


def proto_text() -> str:
    """The .proto source equivalent to ``build_file_descriptor()`` (for docs and other languages)."""
    lines = [
        "// Generated from bighand_capture/recording/proto/__init__.py SPEC by",
        "// `python -m bighand_capture.recording.proto.write_proto`; do not edit by hand.",
        'syntax = "proto3";',
        "",
        f"package {PACKAGE};",
        "",
    ]
    for msg_name, (doc, fields) in SPEC.items():
        lines.append(f"// {doc}")
        lines.append(f"message {msg_name} {{")
        for number, (name, type_name, repeated, fdoc) in enumerate(fields, start=1):
            rep = "repeated " if repeated else ""
            lines.append(f"  {rep}{type_name} {name} = {number};  // {fdoc}")
        lines.append("}")
        lines.append("")
    return "\n".join(lines)


_pool = descriptor_pool.DescriptorPool()
_file = _pool.Add(build_file_descriptor())
_fd = _pool.FindFileByName(FILE_NAME)


def _cls(name: str):
    return message_factory.GetMessageClass(_fd.message_types_by_name[name])


TrackerRawBatch = _cls("TrackerRawBatch")
TrackerCommand = _cls("TrackerCommand")
TrackerSampleBatch = _cls("TrackerSampleBatch")
DepthFrameMeta = _cls("DepthFrameMeta")
CompressedDepth = _cls("CompressedDepth")
HandAnnotation = _cls("HandAnnotation")
Status = _cls("Status")
SessionMarker = _cls("SessionMarker")
ClockPreroll = _cls("ClockPreroll")
ProtocolCoverage = _cls("ProtocolCoverage")
TrackerPortFlags = _cls("TrackerPortFlags")

__all__ = [
    "ClockPreroll",
    "CompressedDepth",
    "DepthFrameMeta",
    "HandAnnotation",
    "ProtocolCoverage",
    "SessionMarker",
    "Status",
    "TrackerCommand",
    "TrackerPortFlags",
    "TrackerRawBatch",
    "TrackerSampleBatch",
    "build_file_descriptor",
    "proto_text",
]
