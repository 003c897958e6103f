"""Hand model (per-subject shape), IK (21 joints, 31 dof), forward kinematics, per-frame checks.

Public API (see each module):
  shape:      HandShape, HandShapeError, HandMeasurements, shape_from_measurements, load_hand_shape,
              measurements_template
  ik:         HandIK (solve per frame, solve_batch), IKOptions, IKFlags, IKFrame, IKBatch, PipContinuity,
              describe_flags, sensor_valid_mask (driver SensorFlags -> validity mask)
  limits:     ANATOMICAL_LIMITS_DEG (the IK's prior and check_angle_limits)
  kinematics: forward_kinematics, ForwardResult, angles_from_joints, hand_frame, quat_to_matrix
  synthetic:  synthetic_dof, add_tracker_noise
  checks:     check_frame, joints_to_camera, project_joints, depth_consistency, check_angle_limits
  names:      JOINT_NAMES, DOF_NAMES, SENSOR_NAMES, FINGERS
"""

from bighand_capture.hand.ik import (
    HandIK,
    IKBatch,
    IKFlags,
    IKFrame,
    IKOptions,
    PipContinuity,
    describe_flags,
    sensor_valid_mask,
    solve_ik,
)
from bighand_capture.hand.kinematics import ForwardResult, angles_from_joints, forward_kinematics
from bighand_capture.hand.names import DOF_NAMES, FINGERS, JOINT_NAMES, SENSOR_NAMES
from bighand_capture.hand.shape import (
    HandMeasurements,
    HandShape,
    HandShapeError,
    load_hand_shape,
    measurements_template,
    shape_from_measurements,
)
from bighand_capture.hand.synthetic import add_tracker_noise, synthetic_dof

__all__ = [
    "DOF_NAMES",
    "FINGERS",
    "JOINT_NAMES",
    "SENSOR_NAMES",
    "ForwardResult",
    "HandIK",
    "HandMeasurements",
    "HandShape",
    "HandShapeError",
    "IKBatch",
    "IKFlags",
    "IKFrame",
    "IKOptions",
    "PipContinuity",
    "add_tracker_noise",
    "angles_from_joints",
    "describe_flags",
    "forward_kinematics",
    "load_hand_shape",
    "measurements_template",
    "sensor_valid_mask",
    "shape_from_measurements",
    "solve_ik",
    "synthetic_dof",
]
