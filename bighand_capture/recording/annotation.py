"""The annotation a recording stores per depth frame, as a plain dataclass the pipeline fills in."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

N_JOINTS = 21
N_SENSORS = 6
N_ANGLES = 31
N_FINGERS = 5

# BigHand2.2M joint order (DESIGN.md 6).
JOINT_NAMES = (
    "Wrist",
    "TMCP",
    "IMCP",
    "MMCP",
    "RMCP",
    "PMCP",
    "TPIP",
    "TDIP",
    "TTIP",
    "IPIP",
    "IDIP",
    "ITIP",
    "MPIP",
    "MDIP",
    "MTIP",
    "RPIP",
    "RDIP",
    "RTIP",
    "PPIP",
    "PDIP",
    "PTIP",
)
# Bones as joint index pairs: wrist to each MCP, then MCP-PIP, PIP-DIP, DIP-TIP per finger.
BONES = tuple((0, m) for m in range(1, 6)) + tuple(
    pair
    for finger in range(5)
    for pair in (
        (1 + finger, 6 + 3 * finger),
        (6 + 3 * finger, 7 + 3 * finger),
        (7 + 3 * finger, 8 + 3 * finger),
    )
)

SYNC_CLASSES = ("paired", "interpolated", "rejected")


@dataclass(slots=True)
class FrameAnnotation:
    """Sync + IK result for one depth frame (what /hand/annotation carries).

    A rejected frame (no tracker record within the bound, sensor unhealthy, too late) is still
    annotated with ``sync_class="rejected"``, its ``sync_reason`` and no joints, so that the file
    counts every frame's fate. Arrays may be given as any array-like; the writer checks shapes.
    """

    depth_sequence: int  # sequence of the depth frame (DepthFrame.sequence)
    frame_capture_ns: int  # capture time of that frame (CLOCK_MONOTONIC ns)
    sync_class: str  # one of SYNC_CLASSES
    sync_reason: str = ""  # why rejected ('' when paired)
    sensor_gap_ns: np.ndarray | None = (
        None  # (6,) int64 tracker sample time - frame time, ns
    )
    joints_camera_mm: np.ndarray | None = None  # (21, 3) float64 camera coordinates, mm
    uv_px: np.ndarray | None = None  # (21, 2) float64 image coordinates, px
    angles_deg: np.ndarray | None = None  # (31,) float64 joint angles, deg
    joint_valid: np.ndarray | None = None  # (21,) bool
    joint_reason: tuple[str, ...] = ()  # 21 reasons, '' when valid
    residuals_mm: np.ndarray = field(
        default_factory=lambda: np.zeros(0)
    )  # IK/depth-check residuals, mm
    # every clock model (camera, tracker units) locked when the frame was decided: False while one
    # warms up (a fitted camera clock needs 25 s, see bighand_capture.timing.camera_clock) or re-locks
    timing_locked: bool = True
    # (5,) per finger (thumb..little), mm: distance from the reported PIP to the other PIP position that
    # fits the sensors equally and is anatomically possible (hand.ik: AMBIGUOUS above 1 mm); 0 when there is
    # none, NaN when the PIP was not computed; None in files written before the field
    pip_ambiguity_mm: np.ndarray | None = None

    @property
    def annotated(self) -> bool:
        """True when the frame carries joints."""
        return self.joints_camera_mm is not None

    def validate(self) -> None:
        """Raise ValueError naming the field whose shape or value is wrong."""
        if self.sync_class not in SYNC_CLASSES:
            raise ValueError(
                f"FrameAnnotation.sync_class {self.sync_class!r} is not one of {SYNC_CLASSES}"
            )
        shapes = {
            "sensor_gap_ns": (N_SENSORS,),
            "joints_camera_mm": (N_JOINTS, 3),
            "uv_px": (N_JOINTS, 2),
            "angles_deg": (N_ANGLES,),
            "joint_valid": (N_JOINTS,),
            "pip_ambiguity_mm": (N_FINGERS,),
        }
        for name, shape in shapes.items():
            value = getattr(self, name)
            if value is not None and np.shape(value) != shape:
                raise ValueError(
                    f"FrameAnnotation.{name} has shape {np.shape(value)}, expected {shape}"
                )
        if self.joint_reason and len(self.joint_reason) != N_JOINTS:
            raise ValueError(
                f"FrameAnnotation.joint_reason has {len(self.joint_reason)} entries, expected 21"
            )
