"""Per-subject hand shape: the constants the IK needs, validated on load, and a maker from measurements.

The shape is everything about a subject's hand that does not move (paper section 3.1, DESIGN.md 6):

- the wrist and the five MCP joints in the palm sensor's (S6) frame, mm (constraint (1) of the paper:
  wrist and MCPs are fixed relative to each other, so the palm sensor's pose places all six);
- per finger the three bone lengths MCP-PIP, PIP-DIP, DIP-TIP (mm), half the finger thickness ``r``
  (mm; the joint centres lie ``r`` under the nail), and ``l1`` = distance along the finger from the nail
  sensor to the TIP (``l2 = DIP-TIP - l1`` from the sensor back to the DIP);
- how each nail sensor is mounted: which sensor-frame axis runs along the finger towards the tip (V1) and
  which points from the nail into the finger (V2), both unit vectors in the sensor frame.

File format (TOML, ``format = "bighand-capture hand-shape"``, ``format_version = 1``)::

    subject = "S01"
    handedness = "right"                       # "right" | "left"
    source = "manual measurements ..."         # free text: how the numbers were obtained
    [palm]
    wrist_mm = [x, y, z]                       # in the S6 frame
    [fingers.thumb]                            # thumb, index, middle, ring, little: all five required
    mcp_mm = [x, y, z]                         # in the S6 frame
    bone_lengths_mm = [mcp_pip, pip_dip, dip_tip]
    half_thickness_mm = r
    sensor_to_tip_mm = l1                      # 0 < l1 < dip_tip
    sensor_axis_along_finger = [1, 0, 0]       # V1 in the nail sensor's frame
    sensor_axis_into_finger = [0, 0, 1]        # V2 in the nail sensor's frame, orthogonal to V1
    [measurements]                             # optional: the raw measurements the file was made from

Why hand-written validation: a handful of fixed keys whose errors must name the field and the allowed
range ("fingers.index.bone_lengths_mm[1]: 3.0 mm is not plausible (5..100 mm)").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np

from bighand_capture.calibration._toml import dumps as toml_dumps
from bighand_capture.docfile import read_document
from bighand_capture.hand.names import FINGERS

FORMAT_NAME = "bighand-capture hand-shape"
FORMAT_VERSION = 1

# Plausibility limits (mm). Wide enough for children and large adult hands; narrow enough to catch
# cm-vs-mm mistakes and swapped fields. Anthropometric reference: adult phalanges 15-55 mm, thumb
# metacarpal 40-50 mm, finger thickness 12-25 mm.
BONE_LENGTH_RANGE_MM = (5.0, 100.0)
HALF_THICKNESS_RANGE_MM = (2.0, 20.0)
WRIST_MCP_RANGE_MM = (15.0, 160.0)
MAX_DISTANCE_FROM_SENSOR_MM = 250.0
MIN_MCP_SEPARATION_MM = 4.0
MIN_PALM_WIDTH_MM = 15.0  # |IMCP - PMCP|
MIN_PALM_HEIGHT_MM = 20.0  # distance of the wrist from the line IMCP-PMCP
AXIS_TOLERANCE = 1e-3  # |norm - 1| and |V1.V2| allowed before we call an axis wrong

Handedness = Literal["right", "left"]


class HandShapeError(ValueError):
    """A hand-shape file or value is invalid; ``field`` is the dotted name of the offending entry."""

    def __init__(self, field_name: str, message: str, source: str | Path | None = None) -> None:
        self.field = field_name
        self.source = source
        self.detail = message
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field_name}: {message}")


def _naming_source(exc: HandShapeError, source: str | Path | None) -> HandShapeError:
    """``exc`` naming the file it came from (the validators deep down know only the field)."""
    if source is None or exc.source is not None:
        return exc
    return HandShapeError(exc.field, exc.detail, source)


@dataclass(frozen=True, slots=True)
class FingerShape:
    """One finger's constants (see the module docstring); vectors as float64 numpy arrays."""

    mcp_mm: np.ndarray  # (3,) MCP in the S6 frame
    bone_lengths_mm: tuple[float, float, float]  # MCP-PIP, PIP-DIP, DIP-TIP
    half_thickness_mm: float  # r
    sensor_to_tip_mm: float  # l1
    sensor_axis_along_finger: np.ndarray  # V1, unit, nail sensor frame
    sensor_axis_into_finger: np.ndarray  # V2, unit, orthogonal to V1, nail sensor frame

    @property
    def sensor_to_dip_mm(self) -> float:
        """l2 = DIP-TIP bone length - l1: from the nail sensor back to the DIP, along the finger."""
        return self.bone_lengths_mm[2] - self.sensor_to_tip_mm


@dataclass(frozen=True)
class HandShape:
    """A subject's hand shape, validated at construction (raises HandShapeError naming the field)."""

    subject: str
    handedness: Handedness
    wrist_mm: np.ndarray  # (3,) in the S6 frame
    fingers: tuple[FingerShape, ...]  # five, thumb..little
    source: str = ""
    created_utc: str = ""
    measurements: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        validate_shape(self)

    # -- stacked views used by the vectorised IK (computed on demand; cheap) --------------------------
    @property
    def mirror(self) -> float:
        """+1 for a right hand, -1 for a left hand (sign of abduction/twist, see kinematics)."""
        return 1.0 if self.handedness == "right" else -1.0

    @property
    def mcp_mm(self) -> np.ndarray:
        """(5, 3) MCP positions in the S6 frame."""
        return np.stack([f.mcp_mm for f in self.fingers])

    @property
    def bone_lengths_mm(self) -> np.ndarray:
        """(5, 3) bone lengths: MCP-PIP, PIP-DIP, DIP-TIP per finger."""
        return np.array([f.bone_lengths_mm for f in self.fingers], dtype=np.float64)

    @property
    def half_thickness_mm(self) -> np.ndarray:
        """(5,) r per finger."""
        return np.array([f.half_thickness_mm for f in self.fingers], dtype=np.float64)

    @property
    def sensor_to_tip_mm(self) -> np.ndarray:
        """(5,) l1 per finger."""
        return np.array([f.sensor_to_tip_mm for f in self.fingers], dtype=np.float64)

    @property
    def sensor_to_dip_mm(self) -> np.ndarray:
        """(5,) l2 per finger."""
        return np.array([f.sensor_to_dip_mm for f in self.fingers], dtype=np.float64)

    @property
    def sensor_v1(self) -> np.ndarray:
        """(5, 3) V1 per nail sensor (sensor frame)."""
        return np.stack([f.sensor_axis_along_finger for f in self.fingers])

    @property
    def sensor_v2(self) -> np.ndarray:
        """(5, 3) V2 per nail sensor (sensor frame)."""
        return np.stack([f.sensor_axis_into_finger for f in self.fingers])

    # -- (de)serialisation -----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The TOML document as plain Python types."""
        doc: dict[str, Any] = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "subject": self.subject,
            "handedness": self.handedness,
            "source": self.source,
            "created_utc": self.created_utc,
            "palm": {"wrist_mm": _floats(self.wrist_mm)},
            "fingers": {},
        }
        for name, f in zip(FINGERS, self.fingers, strict=True):
            doc["fingers"][name] = {
                "mcp_mm": _floats(f.mcp_mm),
                "bone_lengths_mm": _floats(f.bone_lengths_mm),
                "half_thickness_mm": float(f.half_thickness_mm),
                "sensor_to_tip_mm": float(f.sensor_to_tip_mm),
                "sensor_axis_along_finger": _floats(f.sensor_axis_along_finger),
                "sensor_axis_into_finger": _floats(f.sensor_axis_into_finger),
            }
        if self.measurements:
            doc["measurements"] = dict(self.measurements)
        return doc

    def to_toml(self) -> str:
        """The shape as TOML text."""
        header = (
            "# bighand-capture hand shape: positions in the palm sensor (S6) frame, lengths in mm.\n"
            "# See bighand_capture/hand/shape.py for every field; check with `bighand-capture hand check`.\n"
        )
        return header + toml_dumps(self.to_dict())

    def save(self, path: str | Path) -> None:
        """Write the shape as TOML to ``path``."""
        Path(path).write_text(self.to_toml(), encoding="utf-8")

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str | Path | None = None) -> HandShape:
        """Build and validate a shape from a parsed TOML document; errors name the field."""
        try:
            return _from_dict(doc)
        except HandShapeError as exc:
            raise _naming_source(exc, source) from None

    @classmethod
    def load(cls, path: str | Path) -> HandShape:
        """Read and validate a hand-shape TOML file."""
        p = Path(path)
        return cls.from_dict(read_document(p, HandShapeError), source=p)


def load_hand_shape(path: str | Path) -> HandShape:
    """Read and validate a hand-shape TOML file (same as ``HandShape.load``)."""
    return HandShape.load(path)


# ---------------------------------------------------------------------------------------------------
# validation


def _vec3(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise HandShapeError(name, f"expected three numbers [x, y, z], got {value!r}") from None
    if arr.shape != (3,):
        raise HandShapeError(name, f"expected three numbers [x, y, z], got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise HandShapeError(name, f"must be finite, got {value!r}")
    return arr


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise HandShapeError(name, f"expected a number, got {value!r}")
    if not math.isfinite(value):
        raise HandShapeError(name, f"must be finite, got {value!r}")
    return float(value)


def _in_range(value: float, lo: float, hi: float, name: str, unit: str = "mm") -> None:
    if not lo <= value <= hi:
        raise HandShapeError(name, f"{value:g} {unit} is not plausible ({lo:g}..{hi:g} {unit})")


def _unit_axis(value: np.ndarray, name: str) -> np.ndarray:
    norm = float(np.linalg.norm(value))
    if abs(norm - 1.0) > AXIS_TOLERANCE:
        raise HandShapeError(name, f"must be a unit vector in the sensor frame, has length {norm:.6g}")
    return value / norm


def _from_dict(doc: Mapping[str, Any]) -> HandShape:
    if not isinstance(doc, Mapping):
        raise HandShapeError("(document)", "expected a TOML table")
    fmt = doc.get("format", FORMAT_NAME)
    if fmt != FORMAT_NAME:
        raise HandShapeError("format", f"expected {FORMAT_NAME!r}, got {fmt!r} (is this a hand-shape file?)")
    version = doc.get("format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise HandShapeError("format_version", f"this software reads version {FORMAT_VERSION}, got {version!r}")
    known = {"format", "format_version", "subject", "handedness", "source", "created_utc", "palm", "fingers",
             "measurements"}  # fmt: skip
    unknown = sorted(set(doc) - known)
    if unknown:
        raise HandShapeError(unknown[0], f"unknown key (allowed: {', '.join(sorted(known))})")
    subject = doc.get("subject")
    if not isinstance(subject, str) or not subject.strip():
        raise HandShapeError("subject", f"required: a non-empty subject id string, got {subject!r}")
    handedness = doc.get("handedness")
    if handedness not in ("right", "left"):
        raise HandShapeError("handedness", f"must be 'right' or 'left', got {handedness!r}")
    palm = doc.get("palm")
    if not isinstance(palm, Mapping):
        raise HandShapeError("palm", "required table [palm] with wrist_mm")
    if "wrist_mm" not in palm:
        raise HandShapeError("palm.wrist_mm", "required: the wrist position in the S6 frame, mm")
    unknown = sorted(set(palm) - {"wrist_mm"})
    if unknown:
        raise HandShapeError(f"palm.{unknown[0]}", "unknown key (allowed: wrist_mm)")
    wrist = _vec3(palm["wrist_mm"], "palm.wrist_mm")
    fingers_doc = doc.get("fingers")
    if not isinstance(fingers_doc, Mapping):
        raise HandShapeError("fingers", f"required tables [fingers.<name>] for {', '.join(FINGERS)}")
    unknown = sorted(set(fingers_doc) - set(FINGERS))
    if unknown:
        raise HandShapeError(f"fingers.{unknown[0]}", f"unknown finger (allowed: {', '.join(FINGERS)})")
    fingers = []
    keys = ("mcp_mm", "bone_lengths_mm", "half_thickness_mm", "sensor_to_tip_mm", "sensor_axis_along_finger",
            "sensor_axis_into_finger")  # fmt: skip
    for name in FINGERS:
        prefix = f"fingers.{name}"
        fd = fingers_doc.get(name)
        if not isinstance(fd, Mapping):
            raise HandShapeError(prefix, "missing: all five fingers (thumb, index, middle, ring, little) are required")
        for key in keys:
            if key not in fd:
                raise HandShapeError(f"{prefix}.{key}", "required")
        unknown = sorted(set(fd) - set(keys))
        if unknown:
            raise HandShapeError(f"{prefix}.{unknown[0]}", f"unknown key (allowed: {', '.join(keys)})")
        bones = fd["bone_lengths_mm"]
        if not isinstance(bones, list | tuple) or len(bones) != 3:
            raise HandShapeError(f"{prefix}.bone_lengths_mm", f"expected [mcp_pip, pip_dip, dip_tip] in mm, got {bones!r}")
        fingers.append(
            FingerShape(
                mcp_mm=_vec3(fd["mcp_mm"], f"{prefix}.mcp_mm"),
                bone_lengths_mm=tuple(_number(b, f"{prefix}.bone_lengths_mm[{i}]") for i, b in enumerate(bones)),  # type: ignore[arg-type]
                half_thickness_mm=_number(fd["half_thickness_mm"], f"{prefix}.half_thickness_mm"),
                sensor_to_tip_mm=_number(fd["sensor_to_tip_mm"], f"{prefix}.sensor_to_tip_mm"),
                sensor_axis_along_finger=_vec3(fd["sensor_axis_along_finger"], f"{prefix}.sensor_axis_along_finger"),
                sensor_axis_into_finger=_vec3(fd["sensor_axis_into_finger"], f"{prefix}.sensor_axis_into_finger"),
            )
        )
    measurements = doc.get("measurements", {})
    if not isinstance(measurements, Mapping):
        raise HandShapeError("measurements", "must be a table")
    return HandShape(
        subject=subject,
        handedness=handedness,
        wrist_mm=wrist,
        fingers=tuple(fingers),
        source=str(doc.get("source", "")),
        created_utc=str(doc.get("created_utc", "")),
        measurements=dict(measurements),
    )


def validate_shape(shape: HandShape) -> None:
    """Check a shape for plausibility; raises HandShapeError naming the first bad field.

    Also normalises the sensor axes in place (unit length, V2 made exactly orthogonal to V1) once they
    pass the tolerance checks, so the IK works with an exact orthonormal mounting.
    """
    if shape.handedness not in ("right", "left"):
        raise HandShapeError("handedness", f"must be 'right' or 'left', got {shape.handedness!r}")
    if len(shape.fingers) != 5:
        raise HandShapeError("fingers", f"expected five fingers ({', '.join(FINGERS)}), got {len(shape.fingers)}")
    wrist = _vec3(shape.wrist_mm, "palm.wrist_mm")
    if np.linalg.norm(wrist) > MAX_DISTANCE_FROM_SENSOR_MM:
        raise HandShapeError("palm.wrist_mm", f"{np.linalg.norm(wrist):.1f} mm from the palm sensor is not plausible "
                             f"(<= {MAX_DISTANCE_FROM_SENSOR_MM:g} mm; are the units mm?)")  # fmt: skip
    for name, f in zip(FINGERS, shape.fingers, strict=True):
        prefix = f"fingers.{name}"
        mcp = _vec3(f.mcp_mm, f"{prefix}.mcp_mm")
        if np.linalg.norm(mcp) > MAX_DISTANCE_FROM_SENSOR_MM:
            raise HandShapeError(f"{prefix}.mcp_mm", f"{np.linalg.norm(mcp):.1f} mm from the palm sensor is not "
                                 f"plausible (<= {MAX_DISTANCE_FROM_SENSOR_MM:g} mm; are the units mm?)")  # fmt: skip
        _in_range(float(np.linalg.norm(mcp - wrist)), *WRIST_MCP_RANGE_MM, f"{prefix}.mcp_mm (distance to the wrist)")
        for i, b in enumerate(f.bone_lengths_mm):
            _number(b, f"{prefix}.bone_lengths_mm[{i}]")
            _in_range(b, *BONE_LENGTH_RANGE_MM, f"{prefix}.bone_lengths_mm[{i}]")
        _in_range(_number(f.half_thickness_mm, f"{prefix}.half_thickness_mm"), *HALF_THICKNESS_RANGE_MM,
                  f"{prefix}.half_thickness_mm")  # fmt: skip
        l1 = _number(f.sensor_to_tip_mm, f"{prefix}.sensor_to_tip_mm")
        if not 0.0 < l1 < f.bone_lengths_mm[2]:
            raise HandShapeError(f"{prefix}.sensor_to_tip_mm", f"{l1:g} mm must lie strictly between 0 and the "
                                 f"DIP-TIP length {f.bone_lengths_mm[2]:g} mm (the sensor sits on the nail)")  # fmt: skip
        v1 = _unit_axis(_vec3(f.sensor_axis_along_finger, f"{prefix}.sensor_axis_along_finger"),
                        f"{prefix}.sensor_axis_along_finger")  # fmt: skip
        v2 = _unit_axis(_vec3(f.sensor_axis_into_finger, f"{prefix}.sensor_axis_into_finger"),
                        f"{prefix}.sensor_axis_into_finger")  # fmt: skip
        dot = float(v1 @ v2)
        if abs(dot) > AXIS_TOLERANCE:
            raise HandShapeError(f"{prefix}.sensor_axis_into_finger",
                                 f"must be orthogonal to sensor_axis_along_finger (dot product {dot:.4g})")
        v2 = v2 - dot * v1
        v2 = v2 / np.linalg.norm(v2)
        object.__setattr__(f, "mcp_mm", mcp)
        object.__setattr__(f, "sensor_axis_along_finger", v1)
        object.__setattr__(f, "sensor_axis_into_finger", v2)
    object.__setattr__(shape, "wrist_mm", wrist)
    mcps = np.stack([f.mcp_mm for f in shape.fingers])
    for i in range(5):
        for j in range(i + 1, 5):
            sep = float(np.linalg.norm(mcps[i] - mcps[j]))
            if sep < MIN_MCP_SEPARATION_MM:
                raise HandShapeError(f"fingers.{FINGERS[j]}.mcp_mm", f"only {sep:.2f} mm from the {FINGERS[i]} MCP: "
                                     f"MCPs must be distinct (>= {MIN_MCP_SEPARATION_MM:g} mm)")  # fmt: skip
    # palm plane: wrist, index MCP, little MCP (the hand frame is built from them; see kinematics)
    imcp, pmcp = mcps[1], mcps[4]
    width = float(np.linalg.norm(pmcp - imcp))
    if width < MIN_PALM_WIDTH_MM:
        raise HandShapeError("fingers.little.mcp_mm", f"index and little MCPs are {width:.1f} mm apart: palm is "
                             f"degenerate (>= {MIN_PALM_WIDTH_MM:g} mm needed)")  # fmt: skip
    height = float(np.linalg.norm(np.cross(pmcp - imcp, wrist - imcp))) / width
    if height < MIN_PALM_HEIGHT_MM:
        raise HandShapeError("palm.wrist_mm", f"the wrist is {height:.1f} mm from the line index MCP - little MCP: "
                             f"palm is degenerate (>= {MIN_PALM_HEIGHT_MM:g} mm needed)")  # fmt: skip
    mmcp = mcps[2]
    if np.linalg.norm(mmcp - wrist) < WRIST_MCP_RANGE_MM[0]:  # pragma: no cover - caught by the range check
        raise HandShapeError("fingers.middle.mcp_mm", "coincides with the wrist")
    # the palm sensor sits on the back of the hand: its origin must be on the dorsal side of the palm
    # plane. A failure here almost always means the wrong handedness or a flipped sensor axis.
    sign = 1.0 if shape.handedness == "right" else -1.0
    palmar = sign * np.cross(imcp - wrist, pmcp - wrist)
    palmar /= np.linalg.norm(palmar)
    dorsal_distance = float(-(np.zeros(3) - wrist) @ palmar)
    if dorsal_distance < 0.0:
        raise HandShapeError("handedness", f"with handedness {shape.handedness!r} the palm sensor lies "
                             f"{-dorsal_distance:.1f} mm on the palmar side of the palm plane (wrist, index MCP, "
                             "little MCP); it sits on the back of the hand: check handedness and the S6 axes")  # fmt: skip
    for name, f in zip(FINGERS, shape.fingers, strict=True):
        mcp_h = f.mcp_mm - wrist
        off_plane = abs(float(mcp_h @ palmar))
        in_plane = float(np.linalg.norm(mcp_h - (mcp_h @ palmar) * palmar))
        if in_plane < 10.0:
            raise HandShapeError(f"fingers.{name}.mcp_mm", f"lies {in_plane:.1f} mm from the wrist within the palm "
                                 f"plane (and {off_plane:.1f} mm off it): its rest direction is undefined")  # fmt: skip


def _floats(values: Any) -> list[float]:
    return [float(v) for v in values]


# ---------------------------------------------------------------------------------------------------
# maker from manual measurements (paper figure 3 (c)-(d))


@dataclass(frozen=True)
class HandMeasurements:
    """What a lab measures on a subject's hand with a ruler/caliper (paper figure 3 (c) and (d)).

    All lengths mm. The palm sensor S6 is assumed mounted on the back of the hand, centred over the
    middle metacarpal, with its x axis along the hand towards the fingers and its z axis into the hand
    (palmar); ``palm_sensor_axes`` says otherwise if the mounting differs (see ``shape_from_measurements``).
    The joint centres are taken half-way through the palm (``palm_thickness_mm / 2`` under the sensor).

    Per finger (thumb..little): ``bone_lengths_mm`` (MCP-PIP, PIP-DIP, DIP-TIP, joint centre to joint
    centre, the last to the finger tip), ``finger_thickness_mm`` (dorsal-palmar at the DIP: r is half
    of it), ``sensor_to_tip_mm`` (from the nail sensor's centre to the tip, along the finger: l1),
    ``wrist_to_mcp_mm`` (straight-line wrist centre to MCP centre). Palm: ``palm_width_mm`` (index MCP
    to little MCP centres), ``palm_thickness_mm`` (at the palm sensor), ``sensor_from_wrist_mm``
    (wrist centre to the palm sensor along the hand axis), ``thumb_angle_deg`` (angle at the wrist
    between the middle finger's and the thumb's MCP, in the palm plane), ``thumb_palmar_offset_mm``
    (how far the thumb base lies palmar of the other MCPs).
    """

    subject: str
    handedness: Handedness
    bone_lengths_mm: tuple[tuple[float, float, float], ...]
    finger_thickness_mm: tuple[float, ...]
    sensor_to_tip_mm: tuple[float, ...]
    wrist_to_mcp_mm: tuple[float, ...]
    palm_width_mm: float
    palm_thickness_mm: float
    sensor_from_wrist_mm: float
    thumb_angle_deg: float = 45.0
    thumb_palmar_offset_mm: float = 10.0
    nail_sensor_axis_along_finger: tuple[float, float, float] = (1.0, 0.0, 0.0)
    nail_sensor_axis_into_finger: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def to_dict(self) -> dict[str, Any]:
        """Plain types, for the [measurements] table of the made file (provenance)."""
        return {
            "bone_lengths_mm": {n: list(b) for n, b in zip(FINGERS, self.bone_lengths_mm, strict=True)},
            "finger_thickness_mm": dict(zip(FINGERS, self.finger_thickness_mm, strict=True)),
            "sensor_to_tip_mm": dict(zip(FINGERS, self.sensor_to_tip_mm, strict=True)),
            "wrist_to_mcp_mm": dict(zip(FINGERS, self.wrist_to_mcp_mm, strict=True)),
            "palm_width_mm": self.palm_width_mm,
            "palm_thickness_mm": self.palm_thickness_mm,
            "sensor_from_wrist_mm": self.sensor_from_wrist_mm,
            "thumb_angle_deg": self.thumb_angle_deg,
            "thumb_palmar_offset_mm": self.thumb_palmar_offset_mm,
            "nail_sensor_axis_along_finger": list(self.nail_sensor_axis_along_finger),
            "nail_sensor_axis_into_finger": list(self.nail_sensor_axis_into_finger),
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str | Path | None = None) -> HandMeasurements:
        """Parse a measurements TOML document (layout of ``measurements_template()``).

        A key the layout does not have (a typo such as ``palm_widht_mm``, which would otherwise leave
        the default or a "required" error about the right name) is refused by name, as the service
        config does; every error names ``source``.
        """
        try:
            _refuse_unknown_keys(doc)
            return cls._parse(doc, source)
        except HandShapeError as exc:
            raise _naming_source(exc, source) from None

    @classmethod
    def _parse(cls, doc: Mapping[str, Any], source: str | Path | None) -> HandMeasurements:
        def per_finger(key: str, length: int | None = None) -> tuple[Any, ...]:
            table = doc.get(key)
            if not isinstance(table, Mapping):
                raise HandShapeError(key, f"required table with {', '.join(FINGERS)}", source)
            out = []
            for name in FINGERS:
                if name not in table:
                    raise HandShapeError(f"{key}.{name}", "required", source)
                v = table[name]
                if length is None:
                    out.append(_number(v, f"{key}.{name}"))
                else:
                    if not isinstance(v, list | tuple) or len(v) != length:
                        raise HandShapeError(f"{key}.{name}", f"expected {length} numbers, got {v!r}", source)
                    out.append(tuple(_number(x, f"{key}.{name}[{i}]") for i, x in enumerate(v)))
            return tuple(out)

        def number(key: str, default: float | None = None) -> float:
            if key not in doc:
                if default is None:
                    raise HandShapeError(key, "required", source)
                return default
            return _number(doc[key], key)

        subject = doc.get("subject")
        if not isinstance(subject, str) or not subject.strip():
            raise HandShapeError("subject", f"required: a non-empty subject id, got {subject!r}", source)
        handedness = doc.get("handedness")
        if handedness not in ("right", "left"):
            raise HandShapeError("handedness", f"must be 'right' or 'left', got {handedness!r}", source)
        along = tuple(float(x) for x in _vec3(doc.get("nail_sensor_axis_along_finger", (1.0, 0.0, 0.0)),
                                              "nail_sensor_axis_along_finger"))  # fmt: skip
        into = tuple(float(x) for x in _vec3(doc.get("nail_sensor_axis_into_finger", (0.0, 0.0, 1.0)),
                                             "nail_sensor_axis_into_finger"))  # fmt: skip
        return cls(
            subject=subject,
            handedness=handedness,
            bone_lengths_mm=per_finger("bone_lengths_mm", 3),
            finger_thickness_mm=per_finger("finger_thickness_mm"),
            sensor_to_tip_mm=per_finger("sensor_to_tip_mm"),
            wrist_to_mcp_mm=per_finger("wrist_to_mcp_mm"),
            palm_width_mm=number("palm_width_mm"),
            palm_thickness_mm=number("palm_thickness_mm"),
            sensor_from_wrist_mm=number("sensor_from_wrist_mm"),
            thumb_angle_deg=number("thumb_angle_deg", 45.0),
            thumb_palmar_offset_mm=number("thumb_palmar_offset_mm", 10.0),
            nail_sensor_axis_along_finger=along,  # type: ignore[arg-type]
            nail_sensor_axis_into_finger=into,  # type: ignore[arg-type]
        )


_MEASUREMENT_TABLES = ("bone_lengths_mm", "finger_thickness_mm", "sensor_to_tip_mm", "wrist_to_mcp_mm")
_MEASUREMENT_KEYS = frozenset((
    "subject", "handedness", "palm_width_mm", "palm_thickness_mm", "sensor_from_wrist_mm", "thumb_angle_deg",
    "thumb_palmar_offset_mm", "nail_sensor_axis_along_finger", "nail_sensor_axis_into_finger", *_MEASUREMENT_TABLES,
))


def _refuse_unknown_keys(doc: Mapping[str, Any]) -> None:
    """The first key of a measurements document (top level or a per-finger table) that is not in its layout."""
    hint = "unknown key (check the spelling; `bighand-capture hand make --template` writes every key)"
    unknown = sorted(set(doc) - _MEASUREMENT_KEYS)
    if unknown:
        raise HandShapeError(unknown[0], hint)
    for table in _MEASUREMENT_TABLES:
        value = doc.get(table)
        extra = sorted(set(value) - set(FINGERS)) if isinstance(value, Mapping) else []
        if extra:
            raise HandShapeError(f"{table}.{extra[0]}", f"unknown finger (expected {', '.join(FINGERS)})")


#: Lateral MCP positions across the palm as fractions of the index-little width, measured from the
#: middle MCP towards the little finger (typical adult MCP spacing 20/18/17 mm for a 58 mm palm).
_LATERAL_FRACTION = {1: -0.36, 2: 0.0, 3: 0.31, 4: 0.64}


def shape_from_measurements(m: HandMeasurements, *, source: str = "", created_utc: str | None = None) -> HandShape:
    """Build a hand shape from manual measurements (the paper's figure 3 (c)-(d) procedure).

    Geometry in the S6 frame (x along the hand towards the fingers, z palmar, y = z x x): the wrist
    lies ``sensor_from_wrist_mm`` behind the sensor, the joint centres ``palm_thickness_mm / 2`` under
    it; the four finger MCPs spread across ``palm_width_mm`` at their measured distances from the
    wrist; the thumb MCP at ``thumb_angle_deg`` from the hand axis on the radial side and
    ``thumb_palmar_offset_mm`` deeper. The result is validated like a loaded file. ``created_utc``
    defaults to now (pass a fixed value for reproducible fixtures).
    """
    depth = m.palm_thickness_mm / 2.0
    # y axis of S6 = z x x: for a right hand (palm down, fingers forward) it points to the little finger.
    ulnar = 1.0 if m.handedness == "right" else -1.0
    wrist = np.array([-m.sensor_from_wrist_mm, 0.0, depth])

    def place(width: float) -> list[np.ndarray]:
        out = []
        for f in range(5):
            length = m.wrist_to_mcp_mm[f]
            if f == 0:
                a = math.radians(m.thumb_angle_deg)
                extra = m.thumb_palmar_offset_mm
                if abs(extra) >= length:
                    raise HandShapeError("thumb_palmar_offset_mm", f"{extra:g} mm must be smaller than "
                                         f"wrist_to_mcp_mm.thumb ({length:g} mm)")  # fmt: skip
                planar = math.sqrt(length**2 - extra**2)  # so that |wrist - thumb MCP| is the measured length
                lateral, along = -planar * math.sin(a), planar * math.cos(a)
            else:
                lateral = _LATERAL_FRACTION[f] * width
                if abs(lateral) >= length:
                    raise HandShapeError(f"wrist_to_mcp_mm.{FINGERS[f]}", f"{length:g} mm is shorter than the MCP's "
                                         f"lateral offset {abs(lateral):.1f} mm implied by palm_width_mm")  # fmt: skip
                along, extra = math.sqrt(length**2 - lateral**2), 0.0
            out.append(wrist + np.array([along, ulnar * lateral, extra]))
        return out

    # the lateral spread is chosen so that |index MCP - little MCP| equals the measured palm width
    # (the MCPs also differ along the hand axis); bisection because the relation has no closed form
    lo, hi = 0.0, m.palm_width_mm
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        try:
            pts = place(mid)
        except HandShapeError:
            hi = mid
            continue
        lo, hi = (mid, hi) if np.linalg.norm(pts[1] - pts[4]) < m.palm_width_mm else (lo, mid)
    mcps = place(lo)
    fingers = tuple(
        FingerShape(
            mcp_mm=mcps[f],
            bone_lengths_mm=tuple(float(b) for b in m.bone_lengths_mm[f]),  # type: ignore[arg-type]
            half_thickness_mm=m.finger_thickness_mm[f] / 2.0,
            sensor_to_tip_mm=float(m.sensor_to_tip_mm[f]),
            sensor_axis_along_finger=np.asarray(m.nail_sensor_axis_along_finger, dtype=np.float64),
            sensor_axis_into_finger=np.asarray(m.nail_sensor_axis_into_finger, dtype=np.float64),
        )
        for f in range(5)
    )
    return HandShape(
        subject=m.subject,
        handedness=m.handedness,
        wrist_mm=wrist,
        fingers=fingers,
        source=source or "manual measurements (bighand-capture hand make)",
        created_utc=created_utc if created_utc is not None else datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        measurements=m.to_dict(),
    )


def measurements_template() -> str:
    """A commented measurements TOML for ``bighand-capture hand make`` (realistic adult values)."""
    return """\
# Manual hand measurements for `bighand-capture hand make --measurements THIS.toml -o shape.toml`.
# All lengths in mm, joint centre to joint centre (paper figure 3 (c)-(d)). Replace the example values.
subject = "S01"
handedness = "right"              # "right" | "left"
palm_width_mm = 58.0              # index MCP centre to little MCP centre
palm_thickness_mm = 28.0          # back of the hand to palm, at the palm sensor
sensor_from_wrist_mm = 45.0       # wrist centre to palm sensor, along the hand axis
thumb_angle_deg = 45.0            # at the wrist, between middle MCP and thumb MCP directions
thumb_palmar_offset_mm = 10.0     # thumb base below the other MCPs
# nail sensor mounting in the sensor's own frame (trakSTAR Model 180: x along the sensor body)
nail_sensor_axis_along_finger = [1.0, 0.0, 0.0]
nail_sensor_axis_into_finger = [0.0, 0.0, 1.0]

[bone_lengths_mm]                 # [MCP-PIP, PIP-DIP, DIP-TIP]
thumb = [46.0, 32.0, 27.0]
index = [43.0, 25.0, 22.0]
middle = [47.0, 28.0, 23.0]
ring = [44.0, 27.0, 22.0]
little = [35.0, 20.0, 20.0]

[finger_thickness_mm]             # dorsal-palmar at the DIP (r = half of it)
thumb = 18.0
index = 16.0
middle = 16.0
ring = 15.0
little = 14.0

[sensor_to_tip_mm]                # nail sensor centre to finger tip, along the finger (l1)
thumb = 11.0
index = 9.0
middle = 9.0
ring = 9.0
little = 8.0

[wrist_to_mcp_mm]                 # wrist centre to each MCP centre, straight line
thumb = 38.0
index = 88.0
middle = 86.0
ring = 80.0
little = 74.0
"""
