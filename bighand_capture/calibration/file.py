"""The calibration file: tracker -> camera extrinsics, the intrinsics they were solved with, quality
figures and provenance. TOML, validated on load (rotation orthonormal, units named).

Layout::

    format = "bighand-capture calibration"
    format_version = 1
    [tracker_to_camera]          # X_cam = rotation @ X_tracker + translation_mm
    rotation = [[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]]
    translation_mm = [tx, ty, tz]
    [intrinsics]                 # as in intrinsics.py (the depth camera)
    [quality]
    rms_px = 0.61                # over the inliers
    n_points = 40
    n_inliers = 36
    residuals_px = [...]         # per input correspondence, in input order
    inliers = [true, ...]
    method = "..."
    warnings = [...]
    [timing]                     # optional (files before it: no latency, camera_latency_us reads as 0)
    camera_latency_us = 12003.5  # what the camera clock subtracts from a frame's mapped time (see below)
    tracker_latency_us = 1200.0  # the tracker latency it was measured against
    ci95_us = [11850.0, 12160.0] # 95 % interval (bootstrap over segments)
    offset_us = 12003.5          # the offset measured in the recording (camera_latency_us - recorded_camera_latency_us)
    recorded_camera_latency_us = 0.0  # the camera latency the recording's frames were mapped with
    peak_r = 0.997               # stage A: speed-norm cross-correlation peak, its sharpness (1/ms^2)
    peak_sharpness_per_ms2 = 0.0003
    residual_before_px = 3.1     # reprojection RMS of the best pose without / with the latency
    residual_after_px = 1.1
    method = "..."
    recording = "path"           # the waving recording, its sha256, the probe, when
    recording_sha256 = "..."
    sensor = "S2 (unit 0, port 1)"
    created_utc = "..."
    [provenance]
    created_utc = "2026-12-14T05:00:00Z"
    software = "bighand-capture 0.1.0"
    tracker = "trakSTAR serial ..."   # which devices
    camera = "SR300 serial ..."
    correspondences = "path"          # and its sha256
    correspondences_sha256 = "..."
    recording = "path"                # calibrate --from-recording only: the recording, its sha256,
    recording_sha256 = "..."          # the probe sensor and the account of its frames
    sensor = "S2 (unit 0, port 1)"
    frames_total = "1200"
    frames_used = "640"
    frames_rejected = "probe did not move: 400, sync: no_record_within_bound: 12, ..."
    host = "..."
    command = "..."
    notes = ""
"""

from __future__ import annotations

import hashlib
import math
import platform
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from bighand_capture import __version__
from bighand_capture.calibration._toml import dumps as toml_dumps
from bighand_capture.calibration.intrinsics import Intrinsics, IntrinsicsError
from bighand_capture.calibration.pnp import PnPResult
from bighand_capture.docfile import read_document

FORMAT_NAME = "bighand-capture calibration"
FORMAT_VERSION = 1


class CalibrationFileError(ValueError):
    """Invalid calibration file; ``field`` names the bad entry."""

    def __init__(self, field_name: str, message: str, source: str | Path | None = None) -> None:
        self.field = field_name
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field_name}: {message}")


@dataclass(frozen=True)
class Provenance:
    """Where a calibration came from."""

    created_utc: str = ""
    software: str = f"bighand-capture {__version__}"
    tracker: str = ""
    camera: str = ""
    correspondences: str = ""
    correspondences_sha256: str = ""
    host: str = field(default_factory=platform.node)
    command: str = ""
    notes: str = ""
    # collected from a recording (calibrate --from-recording); empty for a CSV calibration
    recording: str = ""  # the first file of the recording (its rotated set was read)
    recording_sha256: str = ""  # per file for a rotated set
    sensor: str = ""  # the probe, e.g. "S2 (unit 0, port 1)"
    frames_total: str = ""  # depth frames in the recording
    frames_used: str = ""  # frames that gave a correspondence
    frames_rejected: str = ""  # "reason: n, ..." for every frame not used


NO_TIMING_NOTE = ("the calibration file has no [timing] table (no latency calibration): camera latency 0 us; "
                  "annotations of moving hands are off by the uncalibrated latency (1 mm per ms at 1 m/s): run "
                  "`bighand-capture calibrate latency`")  # fmt: skip


@dataclass(frozen=True)
class TimingCalibration:
    """The camera-tracker latency measured from a waving recording (``calibration.latency``), with provenance.

    ``camera_latency_us``: the camera latency the camera clock subtracts from a frame's mapped time (the
    clock's ``latency_ns``) so that the frame's capture time marks what its image shows, measured against
    tracker capture times computed with ``tracker_latency_us``. Applied with another tracker latency, the
    difference is added (only the two latencies' difference is observable): see ``camera_latency_ns``.
    """

    camera_latency_us: float
    tracker_latency_us: float = 0.0
    ci95_us: tuple[float, float] = (math.nan, math.nan)
    offset_us: float = math.nan
    recorded_camera_latency_us: float = 0.0
    peak_r: float = math.nan
    peak_sharpness_per_ms2: float = math.nan
    residual_before_px: float = math.nan
    residual_after_px: float = math.nan
    method: str = ""
    recording: str = ""
    recording_sha256: str = ""
    sensor: str = ""
    created_utc: str = ""

    def __post_init__(self) -> None:
        for name in ("camera_latency_us", "tracker_latency_us", "recorded_camera_latency_us"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and abs(v) <= 1e6):
                raise CalibrationFileError(f"timing.{name}", f"expected a finite number of us within +-1 s, got {v!r}")
        if len(self.ci95_us) != 2:
            raise CalibrationFileError("timing.ci95_us", f"expected [low, high], got {list(self.ci95_us)}")

    def camera_latency_ns(self, tracker_latency_us: float) -> int:
        """The camera latency (ns) to use with a tracker latency of ``tracker_latency_us``."""
        return int(round((self.camera_latency_us + (tracker_latency_us - self.tracker_latency_us)) * 1000.0))

    def to_dict(self) -> dict[str, Any]:
        """The [timing] table (figures not measured, NaN, are left out and read back as NaN)."""
        d = asdict(self)
        d["ci95_us"] = [float(x) for x in self.ci95_us]
        if not all(math.isfinite(x) for x in self.ci95_us):
            del d["ci95_us"]
        return {k: v for k, v in d.items() if not (isinstance(v, float) and not math.isfinite(v))}

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str | Path | None = None) -> TimingCalibration:
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(doc) - known)
        if unknown:
            raise CalibrationFileError(f"timing.{unknown[0]}", f"unknown key (allowed: {', '.join(sorted(known))})", source)
        if "camera_latency_us" not in doc:
            raise CalibrationFileError("timing.camera_latency_us", "required in a [timing] table", source)
        kw: dict[str, Any] = {}
        for k, v in doc.items():
            if k in ("method", "recording", "recording_sha256", "sensor", "created_utc"):
                kw[k] = str(v)
            elif k == "ci95_us":
                if not isinstance(v, list) or len(v) != 2 or not all(isinstance(x, int | float) for x in v):
                    raise CalibrationFileError("timing.ci95_us", f"expected [low, high] in us, got {v!r}", source)
                kw[k] = (float(v[0]), float(v[1]))
            else:
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise CalibrationFileError(f"timing.{k}", f"expected a number, got {v!r}", source)
                kw[k] = float(v)
        try:
            return cls(**kw)
        except CalibrationFileError as exc:
            if source is None:
                raise
            raise CalibrationFileError(exc.field, str(exc).split(": ", 1)[1], source) from None


@dataclass(frozen=True)
class Calibration:
    """Tracker -> camera rigid transform (mm) with intrinsics, quality and provenance."""

    rotation: np.ndarray  # (3, 3)
    translation_mm: np.ndarray  # (3,)
    intrinsics: Intrinsics
    rms_px: float = math.nan
    residuals_px: tuple[float, ...] = ()
    inliers: tuple[bool, ...] = ()
    method: str = ""
    warnings: tuple[str, ...] = ()
    provenance: Provenance = field(default_factory=Provenance)
    timing: TimingCalibration | None = None  # None: a file without [timing] (latency 0, ``timing_note``)

    @property
    def timing_note(self) -> str:
        """Why the latency is 0 ('' when the file has a latency calibration)."""
        return "" if self.timing is not None else NO_TIMING_NOTE

    def camera_latency_ns(self, tracker_latency_us: float) -> int:
        """The calibrated camera latency (ns) for a tracker latency of ``tracker_latency_us`` (0 without [timing])."""
        return 0 if self.timing is None else self.timing.camera_latency_ns(tracker_latency_us)

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=np.float64)
        t = np.asarray(self.translation_mm, dtype=np.float64)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise CalibrationFileError("tracker_to_camera.rotation", f"expected a finite 3x3 matrix, got shape {r.shape}")
        err = float(np.abs(r.T @ r - np.eye(3)).max())
        if err > 1e-6 or np.linalg.det(r) < 0:
            raise CalibrationFileError("tracker_to_camera.rotation", f"not a rotation (|R^T R - I| = {err:.2g}, "
                                       f"det {np.linalg.det(r):.4f})")  # fmt: skip
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise CalibrationFileError("tracker_to_camera.translation_mm", f"expected three finite numbers, got {t}")
        if np.linalg.norm(t) > 10_000:
            raise CalibrationFileError("tracker_to_camera.translation_mm", f"{np.linalg.norm(t):.0f} mm is not "
                                       "plausible for a tracker and a camera on one bench (units mm?)")  # fmt: skip
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation_mm", t)

    @classmethod
    def from_pnp(cls, result: PnPResult, intrinsics: Intrinsics, provenance: Provenance | None = None) -> Calibration:
        """Wrap a PnP solution (provenance.created_utc filled with now when empty)."""
        prov = provenance or Provenance()
        if not prov.created_utc:
            prov = replace(prov, created_utc=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))
        return cls(
            rotation=result.rotation,
            translation_mm=result.translation_mm,
            intrinsics=intrinsics,
            rms_px=result.rms_px,
            residuals_px=tuple(float(x) for x in result.residuals_px),
            inliers=tuple(bool(x) for x in result.inliers),
            method=result.method,
            warnings=result.warnings,
            provenance=prov,
        )

    def tracker_to_camera(self, points_mm: np.ndarray) -> np.ndarray:
        """Tracker-frame points (..., 3) mm -> camera frame (..., 3) mm (NaN stays NaN)."""
        p = np.asarray(points_mm, dtype=np.float64)
        return p @ self.rotation.T + self.translation_mm

    def camera_to_tracker(self, points_mm: np.ndarray) -> np.ndarray:
        """Camera-frame points (..., 3) mm -> tracker frame."""
        p = np.asarray(points_mm, dtype=np.float64)
        return (p - self.translation_mm) @ self.rotation

    def to_dict(self) -> dict[str, Any]:
        """Plain types, the file layout."""
        return {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "tracker_to_camera": {
                "rotation": [[float(x) for x in row] for row in self.rotation],
                "translation_mm": [float(x) for x in self.translation_mm],
            },
            "intrinsics": self.intrinsics.to_dict(),
            "quality": {
                "rms_px": float(self.rms_px) if math.isfinite(self.rms_px) else -1.0,
                "n_points": len(self.residuals_px),
                "n_inliers": int(sum(self.inliers)),
                "residuals_px": [float(x) if math.isfinite(x) else -1.0 for x in self.residuals_px],
                "inliers": [bool(x) for x in self.inliers],
                "method": self.method,
                "warnings": list(self.warnings),
            },
            **({"timing": self.timing.to_dict()} if self.timing is not None else {}),
            "provenance": asdict(self.provenance),
        }

    def to_toml(self) -> str:
        """TOML text."""
        return "# bighand-capture calibration: X_cam = rotation @ X_tracker + translation_mm (mm).\n" + toml_dumps(
            self.to_dict()
        )

    def save(self, path: str | Path) -> None:
        """Write the TOML file."""
        Path(path).write_text(self.to_toml(), encoding="utf-8")

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str | Path | None = None) -> Calibration:
        """Parse and validate the file layout."""

        def need(table: Mapping[str, Any], key: str, prefix: str) -> Any:
            if key not in table:
                raise CalibrationFileError(f"{prefix}{key}", "required", source)
            return table[key]

        if doc.get("format") != FORMAT_NAME:
            raise CalibrationFileError("format", f"expected {FORMAT_NAME!r}, got {doc.get('format')!r}", source)
        if doc.get("format_version") != FORMAT_VERSION:
            raise CalibrationFileError("format_version", f"this software reads {FORMAT_VERSION}, got "
                                       f"{doc.get('format_version')!r}", source)  # fmt: skip
        ext = need(doc, "tracker_to_camera", "")
        intr_doc = need(doc, "intrinsics", "")
        try:
            intr = Intrinsics.from_dict(intr_doc)
        except IntrinsicsError as exc:
            raise CalibrationFileError(f"intrinsics.{exc.field}", str(exc).split(": ", 1)[1], source) from None
        q = doc.get("quality", {})
        prov_doc = doc.get("provenance", {})
        known = set(Provenance.__dataclass_fields__)
        unknown = sorted(set(prov_doc) - known)
        if unknown:
            raise CalibrationFileError(f"provenance.{unknown[0]}", f"unknown key (allowed: {', '.join(sorted(known))})",
                                       source)  # fmt: skip
        try:
            rot = np.asarray(need(ext, "rotation", "tracker_to_camera."), dtype=np.float64)
            trans = np.asarray(need(ext, "translation_mm", "tracker_to_camera."), dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise CalibrationFileError("tracker_to_camera", f"expected numbers: {exc}", source) from None
        timing_doc = doc.get("timing")
        if timing_doc is not None and not isinstance(timing_doc, Mapping):
            raise CalibrationFileError("timing", f"expected a table, got {timing_doc!r}", source)
        timing = TimingCalibration.from_dict(timing_doc, source) if timing_doc is not None else None
        try:
            return cls(
                timing=timing,
                rotation=rot,
                translation_mm=trans,
                intrinsics=intr,
                rms_px=float(q.get("rms_px", math.nan)),
                residuals_px=tuple(float(x) for x in q.get("residuals_px", [])),
                inliers=tuple(bool(x) for x in q.get("inliers", [])),
                method=str(q.get("method", "")),
                warnings=tuple(str(x) for x in q.get("warnings", [])),
                provenance=Provenance(**{k: str(v) for k, v in prov_doc.items()}),
            )
        except CalibrationFileError as exc:
            if source is None:
                raise
            raise CalibrationFileError(exc.field, str(exc).split(": ", 1)[1], source) from None

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read and validate a calibration TOML file."""
        p = Path(path)
        return cls.from_dict(read_document(p, CalibrationFileError), p)


def load_calibration(path: str | Path) -> Calibration:
    """Read and validate a calibration TOML file (same as ``Calibration.load``)."""
    return Calibration.load(path)


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file (provenance of the correspondences)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 16), b""):
            h.update(block)
    return h.hexdigest()
