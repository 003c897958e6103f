"""Tracker -> camera calibration (PnP), camera intrinsics, the calibration file (DESIGN.md 7).

Collecting correspondences from a recording: ``bighand_capture.calibration.from_recording`` (not
imported here: it pulls in the MCAP reader). The camera-tracker latency: ``calibration.latency`` (the
estimate) and ``calibration.exposure`` (frame timestamps to mid-exposure).
"""

from bighand_capture.calibration.correspondences import (
    Blob,
    CorrespondenceCollector,
    CorrespondenceError,
    Correspondences,
    nearest_blob,
    nearest_blob_px,
    read_correspondences,
    write_correspondences,
)
from bighand_capture.calibration.file import (
    Calibration,
    CalibrationFileError,
    Provenance,
    TimingCalibration,
    load_calibration,
)
from bighand_capture.calibration.intrinsics import (
    D435_DEPTH_640X480,
    PRESETS,
    SR300_DEPTH_640X480,
    Intrinsics,
    IntrinsicsError,
    load_intrinsics,
)
from bighand_capture.calibration.pnp import CalibrationError, PnPResult, project_points, solve_pnp

__all__ = [
    "D435_DEPTH_640X480",
    "PRESETS",
    "SR300_DEPTH_640X480",
    "Blob",
    "Calibration",
    "CalibrationError",
    "CalibrationFileError",
    "CorrespondenceCollector",
    "CorrespondenceError",
    "Correspondences",
    "Intrinsics",
    "IntrinsicsError",
    "PnPResult",
    "Provenance",
    "TimingCalibration",
    "load_calibration",
    "load_intrinsics",
    "nearest_blob",
    "nearest_blob_px",
    "project_points",
    "read_correspondences",
    "solve_pnp",
    "write_correspondences",
]
