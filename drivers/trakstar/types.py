"""Typed values that leave the trakSTAR driver: records, formats, sensor health flags.

These are the driver's public contract with the rest of the system (timing, sync, recording), so they
stay small and stable.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class RecordFormat(enum.Enum):
    """Output record formats of the Flock of Birds command set; the value is the selecting command byte."""

    POSITION = 0x56  # 'V'
    ANGLES = 0x57  # 'W'
    MATRIX = 0x58  # 'X'
    POSITION_ANGLES = 0x59  # 'Y'
    POSITION_MATRIX = 0x5A  # 'Z'
    QUATERNION = 0x5C  # '\\'
    POSITION_QUATERNION = 0x5D  # ']'


class SensorFlags(enum.IntFlag):
    """Health of one sensor at one record.

    The low bits are the ATC3DG API's per-sensor status bits, values as in its header (ATC3DG.h,
    e.g. Fontys-engineering/smart-scan): NOT_ATTACHED 0x2, SATURATED 0x4, BAD_EEPROM 0x8, HARDWARE 0x10,
    NON_EXISTENT 0x20, NO_TRANSMITTER_ATTACHED 0x800, OUT_OF_MOTIONBOX 0x1000. The Bird wire protocol
    carries none of them: the driver sets them from error codes and presence reads. The high bits are
    the driver's own findings.
    """

    NONE = 0
    GLOBAL_ERROR = 0x1  # the unit reported an error code while this record was current
    NOT_ATTACHED = 0x2
    SATURATED = 0x4
    BAD_EEPROM = 0x8
    HARDWARE_FAULT = 0x10
    NON_EXISTENT = 0x20  # the port does not exist on this unit
    TRANSMITTER_NOT_ATTACHED = 0x800  # ATC3DG NO_TRANSMITTER_ATTACHED (recordings before 0.2 used 0x20)
    OUT_OF_MOTIONBOX = 0x1000
    # driver findings (not device bits)
    RECORDS_LOST_BEFORE = 0x10000  # bytes were discarded (phase error / garbage) just before this record
    AFTER_RECONNECT = 0x20000  # first record after a transport reconnect: a gap precedes it
    OVER_TEMPERATURE = 0x40000
    ZERO_POSE = 0x80000  # position exactly (0, 0, 0): the transmitter's centre, where no sensor can be
    CONVENTION_UNKNOWN = 0x100000  # orientation words whose convention the self-test has not settled
    POLLED = 0x200000  # answer to a POINT (a polled unit): timed by its round trip, not by the unit's cycle

    @property
    def unhealthy(self) -> bool:
        """True when the pose of this record must not be trusted for annotation."""
        return bool(self & UNHEALTHY_FLAGS)


UNHEALTHY_FLAGS = (
    SensorFlags.NOT_ATTACHED
    | SensorFlags.SATURATED
    | SensorFlags.HARDWARE_FAULT
    | SensorFlags.NON_EXISTENT
    | SensorFlags.TRANSMITTER_NOT_ATTACHED
    | SensorFlags.OUT_OF_MOTIONBOX
    | SensorFlags.ZERO_POSE
    | SensorFlags.CONVENTION_UNKNOWN
)


class QuaternionConvention(enum.Enum):
    """How the QUATERNION words relate to the sensor's rotation Rot (sensor -> transmitter).

    The Flock manual (p.92) derives them from M = Rot^T; NDI's vtkAscension3DGTracker (mfoste/NDIAPI)
    says "the quaternion returned is the [conjugate] of the orientation returned via euler angles",
    IGSTK's igstkAscension3DGTracker.cxx negates it and seanyun/trakstar_ros builds (-q1, -q2, -q3, q0)
    from the raw USB wire: the public record says CONJUGATE. No trakSTAR manual settles it; the
    first-contact self-test (``drivers.trakstar.selftest``) measures it per unit.
    """

    HAMILTON = "hamilton"  # the words are q(Rot)
    CONJUGATE = "conjugate"  # the words are conj(q(Rot)) = q(M)


class MatrixConvention(enum.Enum):
    """How the 9 MATRIX words relate to Rot.

    MANUAL: the Flock manual's M = Rot^T sent column by column (FOBM p.78 byte table "M(1,1) M(2,1)
    M(3,1) M(1,2) ..."; p.140 "XS = XB + XO * M(1,1) + YO * M(2,1) + ZO * M(3,1)"), i.e. the words are
    Rot row-major. TRANSPOSED: the words are Rot column-major (what a unit sending M row by row would
    give). Unverified on a trakSTAR; the self-test measures it.
    """

    MANUAL = "manual"
    TRANSPOSED = "transposed"


DEFAULT_QUATERNION_CONVENTION = QuaternionConvention.CONJUGATE
"""What the public record says (see ``QuaternionConvention``)."""

LEGACY_QUATERNION_CONVENTION = QuaternionConvention.HAMILTON
"""What this driver assumed before the public record was reviewed: files whose metadata names no
convention were decoded (and, when made by the emulator, encoded) with it."""

DEFAULT_MATRIX_CONVENTION = MatrixConvention.MANUAL


@dataclass(frozen=True, slots=True)
class TrackerRecord:
    """One decoded pose of one sensor, as it leaves the driver.

    ``counter`` counts measurement reports per unit from the start of streaming (all ports of one
    group-mode report share it); skipped wire bytes advance it by the number of whole records they held,
    so a gap in the counter is a known loss. ``host_ns`` is the host CLOCK_MONOTONIC time (ns) of the
    transport read that delivered the record's last byte: an arrival time, not the measurement time.
    """

    unit: int  # unit index in the configuration (0-based)
    port: int  # sensor port on the unit (0-based)
    counter: int  # per-unit report counter
    host_ns: int  # CLOCK_MONOTONIC ns of the delivering read
    position_mm: tuple[float, float, float] | None  # x, y, z in the transmitter frame, mm
    quaternion_wxyz: tuple[float, float, float, float] | None  # unit quaternion, sensor -> transmitter
    angles_deg: tuple[float, float, float] | None = None  # azimuth, elevation, roll, deg (formats with angles)
    matrix: tuple[float, ...] | None = None  # 3x3 row-major rotation (formats with a matrix)
    button: int | None = None  # button byte when enabled
    flags: SensorFlags = SensorFlags.NONE
    quality: int | None = None  # NDI quality word when available (higher = more distortion)
    # polled records (flag POLLED): CLOCK_MONOTONIC ns when the POINT that asked for it was written
    # (drivers.trakstar.polled); None for streamed records
    request_ns: int | None = None
