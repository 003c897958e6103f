"""Which orientation conventions a unit's words are read with: pinned, measured, or as a file was made.

The public record leaves the trakSTAR's QUATERNION and MATRIX conventions open (drivers.trakstar.types);
``tracker.quaternion_convention`` / ``tracker.matrix_convention`` pin them, "auto" takes what was measured:
the first-contact self-test on real units, or, for a recorded session (mock devices, replay), what the
file says it was made with. A file that says nothing was made before the conventions were reviewed and
read with the driver's old assumption (``LEGACY_QUATERNION_CONVENTION``).
"""

from __future__ import annotations

from collections.abc import Mapping

from bighand_capture.service.config import Config
from drivers.trakstar.types import (
    DEFAULT_MATRIX_CONVENTION,
    LEGACY_QUATERNION_CONVENTION,
    MatrixConvention,
    QuaternionConvention,
)

AUTO = "auto"


def recorded_conventions(metadata: Mapping[str, str], unit: int) -> tuple[QuaternionConvention, MatrixConvention]:
    """What a recording's session metadata says unit ``unit`` was read with (legacy when it says nothing).

    Looked up in order: the hardware source's per-unit finding (``device.tracker.unitN.*``), a mock
    source's (``device.trackerN.*``), the configuration it ran with (``config.tracker.*`` unless "auto").
    """
    out = []
    for name, enum, legacy in (("quaternion_convention", QuaternionConvention, LEGACY_QUATERNION_CONVENTION),
                               ("matrix_convention", MatrixConvention, DEFAULT_MATRIX_CONVENTION)):
        value = None
        for key in (f"device.tracker.unit{unit}.{name}", f"device.tracker{unit}.{name}", f"config.tracker.{name}"):
            v = metadata.get(key)
            if v and v != AUTO:
                value = v
                break
        try:
            out.append(enum(value) if value else legacy)
        except ValueError:
            raise ValueError(f"the recording's metadata {key} = {value!r} is not a {name.replace('_', ' ')} "
                             f"({', '.join(c.value for c in enum)})") from None
    return out[0], out[1]


def pinned_conventions(config: Config) -> tuple[QuaternionConvention | None, MatrixConvention | None]:
    """The conventions the configuration pins (None where it says "auto")."""
    tr = config.tracker
    return (None if tr.quaternion_convention == AUTO else QuaternionConvention(tr.quaternion_convention),
            None if tr.matrix_convention == AUTO else MatrixConvention(tr.matrix_convention))


def resolve_conventions(config: Config, metadata: Mapping[str, str], unit: int
                        ) -> tuple[QuaternionConvention, MatrixConvention]:
    """Pinned by the configuration where it pins them, else as the recording ``metadata`` says."""
    pq, pm = pinned_conventions(config)
    rq, rm = recorded_conventions(metadata, unit)
    return pq or rq, pm or rm


def recorded_mode(metadata: Mapping[str, str], unit: int) -> str:
    """How unit ``unit`` was read in a recording: "poll" (POINT answers, one port each: decoded by
    ``drivers.trakstar.polled.PolledDecoder``) or "stream" (group mode; also every file that says nothing)."""
    key = f"device.tracker.unit{unit}.mode"
    mode = metadata.get(key) or "stream"
    if mode not in ("stream", "poll"):
        raise ValueError(f"the recording's metadata {key} = {mode!r} is not a tracker mode (stream, poll)")
    return mode
