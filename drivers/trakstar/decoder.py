"""Incremental trakSTAR record decoder (bytes in -> TrackerRecord out) and its inverse, the record encoder.

Wire format (Flock of Birds binary records, DESIGN.md 3): a record is ``words`` 16-bit values, each sent
as two bytes, low byte first, 7 data bits per byte; bit 7 of the record's first byte is the phasing bit
(1), of every other byte 0. ``word = int16(((msb << 7) | (lsb & 0x7F)) << 2)``: a 14-bit value in the
top bits of an int16. After the words come, when enabled, one button byte (raw; flock.c reads the
button as ``byte >> 4``) and, in group mode, one address byte (FBB address = sensor port + 1); that
order is the one flock.c's ``fbGetBird`` reads. Scaling: position = word x R/32768 inch (R = 36 or 72),
angles = word x 180/32768 deg (azimuth, elevation, roll), matrix and quaternion elements = word/32768.

Orientation conventions (sources in ``docs/HARDWARE.md`` and the enums' docstrings):

- azimuth A, elevation E, roll R are Z-Y-X Euler angles (Flock guide p.62: "rotations about the Z, Y,
  and X axes"; p.63: "(signed int * 180) / 32768"): the sensor's orientation in the transmitter frame is
  ``Rot = Rz(A) @ Ry(E) @ Rx(R)`` (maps sensor-frame vectors to transmitter-frame vectors; guide
  p.77-78's M row 1 "COS(E)*COS(A) COS(E)*SIN(A) -SIN(E)" is the first row of Rot^T). Fully documented.
- MATRIX words: ``MatrixConvention.MANUAL`` (default) reads them as the guide's M = Rot^T sent column by
  column (p.78), so the 9 words in wire order are ``Rot`` row-major; ``TRANSPOSED`` reads them as Rot
  column-major. Either way :attr:`TrackerRecord.matrix` is Rot row-major.
- QUATERNION words are q0..q3 = w, x, y, z (guide p.92: "q 0 is the scaler component");
  ``QuaternionConvention.CONJUGATE`` (default, the trakSTAR-family record: NDI, IGSTK, trakstar_ros)
  reads them as conj(q(Rot)), ``HAMILTON`` as q(Rot). :attr:`TrackerRecord.quaternion_wxyz` is q(Rot).
- the encoder takes the same two conventions, so the emulator can model every variant; the
  first-contact self-test (``drivers.trakstar.selftest``) tells which one a unit uses.
- every quaternion leaving the decoder is unit length and canonical (w >= 0); quaternions from angles
  use exact half-angle tables, from a matrix Shepperd's method, from quaternion words a
  normalisation.

Validation: a record is emitted only when its phasing is right, its group address names a configured
port and continues the port sequence (a skip with no bytes lost before it is a corrupt address byte),
elevation is within +-90 deg, matrix rows are (near) orthonormal and right-handed, and quaternions have
(near) unit norm. Anything else is
bytes discarded: the decoder resynchronises at the next byte with bit 7 set, counts one phase error per
discarded run, advances the unit's report counter by the whole records the run held and sets
``SensorFlags.RECORDS_LOST_BEFORE`` on the next record. The result does not depend on how the stream
is chunked (one byte at a time gives the same records as all at once).

Speed: table driven pure Python (see the decoder section's comment and bench/trakstar_decode.py), with
a fast path for the common live case -- a chunk that is exactly N aligned, valid records continuing the
expected port sequence (one USB bulk read of one report) -- that checks the whole chunk's phasing and
addresses with two bytes compares and then decodes without per-record bookkeeping; any deviation falls
back to the general path, which gives the same records (the fast path changes no state before it knows
the whole chunk is good).
"""

from __future__ import annotations

import functools
import math
import re
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

from drivers.trakstar.types import (
    DEFAULT_MATRIX_CONVENTION,
    DEFAULT_QUATERNION_CONVENTION,
    MatrixConvention,
    QuaternionConvention,
    RecordFormat,
    SensorFlags,
    TrackerRecord,
)

__all__ = [
    "FORMAT_WORDS",
    "MM_PER_INCH",
    "RecordDecoder",
    "angles_deg_from_matrix",
    "encode_record",
    "matrix_from_angles_deg",
    "orientation_words",
    "pack_words",
    "quantize_words",
    "quaternion_from_angles_deg",
    "quaternion_from_matrix",
    "record_size",
]

MM_PER_INCH = 25.4

FORMAT_WORDS: dict[RecordFormat, int] = {
    RecordFormat.POSITION: 3,
    RecordFormat.ANGLES: 3,
    RecordFormat.MATRIX: 9,
    RecordFormat.POSITION_ANGLES: 6,
    RecordFormat.POSITION_MATRIX: 12,
    RecordFormat.QUATERNION: 4,
    RecordFormat.POSITION_QUATERNION: 7,
}


@dataclass(frozen=True, slots=True)
class _Layout:
    """Word offsets of each field in a format (None: field absent)."""

    words: int
    position: int | None
    angles: int | None
    matrix: int | None
    quaternion: int | None


_LAYOUTS: dict[RecordFormat, _Layout] = {
    RecordFormat.POSITION: _Layout(3, 0, None, None, None),
    RecordFormat.ANGLES: _Layout(3, None, 0, None, None),
    RecordFormat.MATRIX: _Layout(9, None, None, 0, None),
    RecordFormat.POSITION_ANGLES: _Layout(6, 0, 3, None, None),
    RecordFormat.POSITION_MATRIX: _Layout(12, 0, None, 3, None),
    RecordFormat.QUATERNION: _Layout(4, None, None, None, 0),
    RecordFormat.POSITION_QUATERNION: _Layout(7, 0, None, None, 3),
}

_ANGLE_DEG_PER_WORD = 180.0 / 32768.0  # exact in binary
_UNIT_PER_WORD = 1.0 / 32768.0  # exact in binary
_MAX_ELEVATION_WORD = 16384  # 90 deg
_NORM2_MIN = 0.81  # |v| >= 0.9
_NORM2_MAX = 1.21  # |v| <= 1.1
_MAX_ROW_DOT = 0.05  # |row_i . row_j| of a matrix record (a rotation's are 0)
_MIN_DET = 0.5  # det of a matrix record (a rotation's is 1)
_PHASE_RE = re.compile(rb"[\x80-\xff]")
_ORIGIN = (0.0, 0.0, 0.0)


def orientation_words(fmt: RecordFormat) -> str | None:
    """Which orientation words a format carries: "angles", "matrix", "quaternion" or None (position only).

    Angles are fully documented; matrix and quaternion words depend on the unit's conventions
    (``MatrixConvention``, ``QuaternionConvention``).
    """
    layout = _LAYOUTS[fmt]
    return ("angles" if layout.angles is not None else "matrix" if layout.matrix is not None
            else "quaternion" if layout.quaternion is not None else None)


def record_size(fmt: RecordFormat, group_mode: bool = False, button: bool = False) -> int:
    """Bytes per record on the wire: 2 per word, +1 button byte when enabled, +1 address byte in group mode."""
    return 2 * FORMAT_WORDS[fmt] + (1 if button else 0) + (1 if group_mode else 0)


def _position_scale_mm(range_in: int) -> float:
    if range_in not in (36, 72):
        raise ValueError(f"position range must be 36 or 72 inch, got {range_in}")
    return range_in * MM_PER_INCH / 32768.0


# ---------------------------------------------------------------------------------------------------
# conversions (Python floats; the emulator and tests use these)


def matrix_from_angles_deg(azimuth_deg: float, elevation_deg: float, roll_deg: float) -> tuple[float, ...]:
    """Row-major Rot = Rz(azimuth) Ry(elevation) Rx(roll): sensor -> transmitter frame."""
    a, e, r = math.radians(azimuth_deg), math.radians(elevation_deg), math.radians(roll_deg)
    ca, sa, ce, se, cr, sr = math.cos(a), math.sin(a), math.cos(e), math.sin(e), math.cos(r), math.sin(r)
    return (
        ca * ce, ca * se * sr - sa * cr, ca * se * cr + sa * sr,
        sa * ce, sa * se * sr + ca * cr, sa * se * cr - ca * sr,
        -se, ce * sr, ce * cr,
    )  # fmt: skip


def quaternion_from_angles_deg(
    azimuth_deg: float, elevation_deg: float, roll_deg: float
) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z), w >= 0, of Rz(azimuth) Ry(elevation) Rx(roll)."""
    ha, he, hr = (math.radians(v) / 2.0 for v in (azimuth_deg, elevation_deg, roll_deg))
    ca, sa, ce, se, cr, sr = math.cos(ha), math.sin(ha), math.cos(he), math.sin(he), math.cos(hr), math.sin(hr)
    q = (
        ca * ce * cr + sa * se * sr,
        ca * ce * sr - sa * se * cr,
        ca * se * cr + sa * ce * sr,
        sa * ce * cr - ca * se * sr,
    )
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def quaternion_from_matrix(m: Sequence[float]) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z), w >= 0, of a row-major 3x3 rotation (Shepperd's method)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = m
    t = r00 + r11 + r22
    big = max(t, r00, r11, r22)
    if big == t:
        s = 2.0 * math.sqrt(max(1.0 + t, 0.0))
        q = (s / 4.0, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif big == r00:
        s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 0.0))
        q = ((r21 - r12) / s, s / 4.0, (r01 + r10) / s, (r02 + r20) / s)
    elif big == r11:
        s = 2.0 * math.sqrt(max(1.0 - r00 + r11 - r22, 0.0))
        q = ((r02 - r20) / s, (r01 + r10) / s, s / 4.0, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(max(1.0 - r00 - r11 + r22, 0.0))
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, s / 4.0)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = 1.0 if q[0] >= 0.0 else -1.0
    return (sign * q[0] / n, sign * q[1] / n, sign * q[2] / n, sign * q[3] / n)


def angles_deg_from_matrix(m: Sequence[float]) -> tuple[float, float, float]:
    """(azimuth, elevation, roll) deg of a row-major Rot = Rz Ry Rx (inverse of matrix_from_angles_deg)."""
    r00, _r01, _r02, r10, _r11, _r12, r20, r21, r22 = m
    az = math.degrees(math.atan2(r10, r00))
    el = math.degrees(math.atan2(-r20, math.hypot(r00, r10)))
    roll = math.degrees(math.atan2(r21, r22))
    return az, el, roll


def _matrix_from_quaternion(q: Sequence[float]) -> tuple[float, ...]:
    w, x, y, z = q
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------------
# encoder (the codec in reverse: the emulator's record writer)


def _quantize(value: float, per_word: float) -> int:
    """Nearest representable word (multiple of 4 in int16) of value / per_word, saturated."""
    v14 = round(value / per_word / 4.0)
    v14 = max(-8192, min(8191, v14))
    return v14 * 4


def _quantize_angle(angle_deg: float) -> int:
    """Angle word with wrap-around at +-180 deg (angles are periodic, the word covers [-180, 180))."""
    v14 = round(angle_deg / _ANGLE_DEG_PER_WORD / 4.0)
    v14 = ((v14 + 8192) % 16384) - 8192
    return v14 * 4


def quantize_words(
    fmt: RecordFormat,
    *,
    position_mm: Sequence[float] | None = None,
    angles_deg: Sequence[float] | None = None,
    matrix: Sequence[float] | None = None,
    quaternion_wxyz: Sequence[float] | None = None,
    range_in: int = 36,
    quaternion_convention: QuaternionConvention = DEFAULT_QUATERNION_CONVENTION,
    matrix_convention: MatrixConvention = DEFAULT_MATRIX_CONVENTION,
) -> list[int]:
    """The int16 words of one record of ``fmt`` (values rounded to the 14-bit grid, saturated).

    Orientation may be given as angles, matrix (Rot row-major) or quaternion (q(Rot)); what the format
    needs is derived from what is given (angles are preferred as the source, like the device's own Euler
    output) and written in the given conventions (see the module docstring).
    """
    layout = _LAYOUTS[fmt]
    words = [0] * layout.words
    if layout.position is not None:
        if position_mm is None:
            raise ValueError(f"format {fmt.name} needs position_mm")
        scale = _position_scale_mm(range_in)
        for i in range(3):
            words[layout.position + i] = _quantize(float(position_mm[i]), scale)
    needs_orientation = layout.angles is not None or layout.matrix is not None or layout.quaternion is not None
    if needs_orientation and angles_deg is None and matrix is None and quaternion_wxyz is None:
        raise ValueError(f"format {fmt.name} needs an orientation (angles_deg, matrix or quaternion_wxyz)")
    if layout.angles is not None:
        if angles_deg is None:
            rot = matrix if matrix is not None else _matrix_from_quaternion(quaternion_wxyz)  # type: ignore[arg-type]
            angles_deg = angles_deg_from_matrix(rot)
        az, el, roll = (float(v) for v in angles_deg)
        el = max(-90.0, min(90.0, el))
        words[layout.angles] = _quantize_angle(az)
        words[layout.angles + 1] = _quantize(el, _ANGLE_DEG_PER_WORD)  # +-90 deg = +-16384 fits
        words[layout.angles + 2] = _quantize_angle(roll)
    if layout.matrix is not None:
        if matrix is None:
            matrix = (
                matrix_from_angles_deg(*angles_deg) if angles_deg is not None else _matrix_from_quaternion(quaternion_wxyz)  # type: ignore[arg-type]
            )
        if matrix_convention is MatrixConvention.TRANSPOSED:
            matrix = tuple(matrix[3 * (i % 3) + i // 3] for i in range(9))
        for i in range(9):
            words[layout.matrix + i] = _quantize(float(matrix[i]), _UNIT_PER_WORD)
    if layout.quaternion is not None:
        if quaternion_wxyz is None:
            quaternion_wxyz = (
                quaternion_from_angles_deg(*angles_deg) if angles_deg is not None else quaternion_from_matrix(matrix)  # type: ignore[arg-type]
            )
        if quaternion_convention is QuaternionConvention.CONJUGATE:
            w, x, y, z = quaternion_wxyz
            quaternion_wxyz = (w, -x, -y, -z)
        for i in range(4):
            words[layout.quaternion + i] = _quantize(float(quaternion_wxyz[i]), _UNIT_PER_WORD)
    return words


def pack_words(words: Sequence[int], *, button: int | None = None, group_address: int | None = None) -> bytes:
    """Wire bytes of a record: each word as (lsb, msb) 7-bit bytes, phasing bit on the first byte.

    ``words`` are int16 values (the low 2 bits are dropped, as the wire carries 14 bits);
    ``button`` (0..127) and ``group_address`` (FBB address 1..127) are appended when given.
    """
    out = bytearray(2 * len(words) + (button is not None) + (group_address is not None))
    for i, w in enumerate(words):
        if not -32768 <= w <= 32767:
            raise ValueError(f"record word {i} must fit int16, got {w}")
        v14 = (w >> 2) & 0x3FFF
        out[2 * i] = v14 & 0x7F
        out[2 * i + 1] = v14 >> 7
    out[0] |= 0x80
    k = 2 * len(words)
    if button is not None:
        if not 0 <= button <= 0x7F:
            raise ValueError(f"button byte must be 0..127, got {button}")
        out[k] = button
        k += 1
    if group_address is not None:
        if not 1 <= group_address <= 0x7F:
            raise ValueError(f"group address must be 1..127 (FBB address = port + 1), got {group_address}")
        out[k] = group_address
    return bytes(out)


def encode_record(
    fmt: RecordFormat,
    *,
    position_mm: Sequence[float] | None = None,
    angles_deg: Sequence[float] | None = None,
    matrix: Sequence[float] | None = None,
    quaternion_wxyz: Sequence[float] | None = None,
    range_in: int = 36,
    button: int | None = None,
    port: int | None = None,
    quaternion_convention: QuaternionConvention = DEFAULT_QUATERNION_CONVENTION,
    matrix_convention: MatrixConvention = DEFAULT_MATRIX_CONVENTION,
) -> bytes:
    """Wire bytes of one record; ``port`` given (0-based) appends the group-mode address byte port + 1."""
    words = quantize_words(
        fmt,
        position_mm=position_mm,
        angles_deg=angles_deg,
        matrix=matrix,
        quaternion_wxyz=quaternion_wxyz,
        range_in=range_in,
        quaternion_convention=quaternion_convention,
        matrix_convention=matrix_convention,
    )
    return pack_words(words, button=button, group_address=None if port is None else port + 1)


# ---------------------------------------------------------------------------------------------------
# decoder
#
# Hand-written because no library decodes Flock of Birds records. Pure Python, table driven: every
# 16-bit (lsb, msb) pair read with struct indexes a precomputed 65536-entry table of the scaled value
# (and of cos/sin of the half angle), so a record costs a few lookups and a dozen float operations.
# Measured faster than a numpy pass for the small chunks a live reader delivers and as fast for whole
# files (bench/trakstar_decode.py), and the result is bit-identical however the stream is chunked.


_HI_TABLE = bytes(0 if b < 0x80 else 1 for b in range(256))  # bytes.translate: phasing bit -> 1

_RECORD_FIELDS = ("unit", "port", "counter", "host_ns", "position_mm", "quaternion_wxyz", "angles_deg",
                  "matrix", "button", "flags", "quality", "request_ns")


def _record_setters() -> tuple[Callable[[TrackerRecord, object], None], ...] | None:
    """The slot setters of ``TrackerRecord``'s fields in ``_RECORD_FIELDS`` order, or None when its
    fields or slots are not exactly those (then records are built by the plain constructor)."""
    names = tuple(f.name for f in fields(TrackerRecord))
    slots = tuple(getattr(TrackerRecord, "__slots__", ()))
    if names != _RECORD_FIELDS or slots != _RECORD_FIELDS:
        return None
    return tuple(TrackerRecord.__dict__[n].__set__ for n in _RECORD_FIELDS)


_RECORD_SETTERS = _record_setters()


def _make_record_factory() -> Callable[..., TrackerRecord]:
    """A constructor of ``TrackerRecord`` about twice as fast as its dataclass ``__init__``.

    Why: a frozen dataclass's ``__init__`` sets each of its 11 fields through ``object.__setattr__`` by
    name; at 4320 records/s that is a measurable share of the live read path. This builds the same
    object (same type, same field values, so ``==``/``hash``/``repr`` are unchanged) by calling the slot
    descriptors directly. If ``TrackerRecord``'s fields ever differ from the ones expected here, the
    plain constructor is used instead (correct, only slower).
    """
    if _RECORD_SETTERS is None:
        def plain(unit, port, counter, host_ns, position_mm, quaternion_wxyz, angles_deg, matrix,
                  button, flags, request_ns=None):
            return TrackerRecord(unit, port, counter, host_ns, position_mm, quaternion_wxyz, angles_deg, matrix,
                                 button, flags, request_ns=request_ns)
        return plain
    new = object.__new__
    cls = TrackerRecord
    (s_unit, s_port, s_counter, s_host, s_pos, s_quat, s_ang, s_mat, s_button, s_flags, s_quality,
     s_request) = _RECORD_SETTERS

    def fast(unit, port, counter, host_ns, position_mm, quaternion_wxyz, angles_deg, matrix,
             button, flags, request_ns=None):
        r = new(cls)
        s_unit(r, unit)
        s_port(r, port)
        s_counter(r, counter)
        s_host(r, host_ns)
        s_pos(r, position_mm)
        s_quat(r, quaternion_wxyz)
        s_ang(r, angles_deg)
        s_mat(r, matrix)
        s_button(r, button)
        s_flags(r, flags)
        s_quality(r, None)
        s_request(r, request_ns)
        return r

    return fast


new_record: Callable[..., TrackerRecord] = _make_record_factory()
"""``new_record(unit, port, counter, host_ns, position_mm, quaternion_wxyz, angles_deg, matrix, button,
flags, request_ns=None)``: a ``TrackerRecord`` (quality None), built fast. Internal to the driver package (tracker.py uses
it for its re-stamped copies); everything else should call ``TrackerRecord`` itself."""


def record_with(r: TrackerRecord, counter: int, flags: SensorFlags) -> TrackerRecord:
    """``dataclasses.replace(r, counter=counter, flags=flags)``, fast (quality is kept). Driver-internal."""
    out = new_record(r.unit, r.port, counter, r.host_ns, r.position_mm, r.quaternion_wxyz, r.angles_deg, r.matrix,
                     r.button, flags, r.request_ns)
    if r.quality is not None:
        object.__setattr__(out, "quality", r.quality)
    return out


def _int16_word(v14: int) -> int:
    w = (v14 << 2) & 0xFFFF
    return w - 0x10000 if w & 0x8000 else w


def _pair_table(values14: list[float]) -> tuple[float, ...]:
    """Expand a 16384-entry table (by 14-bit value) to 65536 entries indexed by lsb | msb << 8."""
    return tuple(values14[((u >> 1) & 0x3F80) | (u & 0x7F)] for u in range(65536))


@functools.cache
def _scaled_table(per_word: float) -> tuple[float, ...]:
    return _pair_table([_int16_word(v) * per_word for v in range(16384)])


@functools.cache
def _half_angle_tables() -> tuple[tuple[float, ...], tuple[float, ...]]:
    half = [math.radians(_int16_word(v) * _ANGLE_DEG_PER_WORD) / 2.0 for v in range(16384)]
    return _pair_table([math.cos(h) for h in half]), _pair_table([math.sin(h) for h in half])


def _vector_sign(convention: QuaternionConvention) -> float:
    """The factor of the quaternion words' vector part that gives q(Rot): -1 for the conjugate (exact)."""
    return -1.0 if convention is QuaternionConvention.CONJUGATE else 1.0


def _make_orientation_decoder(layout: _Layout, quaternion_convention: QuaternionConvention,
                              matrix_convention: MatrixConvention):
    """A function u16-words -> (quaternion, angles, matrix) or None when the values are impossible."""
    if layout.angles is not None:
        a = layout.angles
        ang = _scaled_table(_ANGLE_DEG_PER_WORD)
        cos_h, sin_h = _half_angle_tables()

        def from_angles(u: tuple[int, ...]):
            ua, ue, ur = u[a], u[a + 1], u[a + 2]
            el = ang[ue]
            if el > 90.0 or el < -90.0:
                return None
            ca, sa, ce, se, cr, sr = cos_h[ua], sin_h[ua], cos_h[ue], sin_h[ue], cos_h[ur], sin_h[ur]
            w = ca * ce * cr + sa * se * sr
            x = ca * ce * sr - sa * se * cr
            y = ca * se * cr + sa * ce * sr
            z = sa * ce * cr - ca * se * sr
            q = (w, x, y, z) if w >= 0.0 else (-w, -x, -y, -z)
            return q, (ang[ua], el, ang[ur]), None

        return from_angles
    if layout.matrix is not None:
        mo = layout.matrix
        unit = _scaled_table(_UNIT_PER_WORD)

        transposed = matrix_convention is MatrixConvention.TRANSPOSED

        def from_matrix(u: tuple[int, ...]):
            if transposed:
                r00, r10, r20, r01, r11, r21, r02, r12, r22 = (unit[v] for v in u[mo : mo + 9])
                m = (r00, r01, r02, r10, r11, r12, r20, r21, r22)
            else:
                m = tuple(unit[v] for v in u[mo : mo + 9])
                r00, r01, r02, r10, r11, r12, r20, r21, r22 = m
            for n2 in (
                r00 * r00 + r01 * r01 + r02 * r02,
                r10 * r10 + r11 * r11 + r12 * r12,
                r20 * r20 + r21 * r21 + r22 * r22,
            ):
                if not _NORM2_MIN <= n2 <= _NORM2_MAX:
                    return None
            # rows of a rotation are orthogonal and right-handed: a bit-flipped word breaks that even
            # where the row lengths still pass (the 14-bit grid keeps a true rotation within ~1e-3)
            if (abs(r00 * r10 + r01 * r11 + r02 * r12) > _MAX_ROW_DOT
                    or abs(r00 * r20 + r01 * r21 + r02 * r22) > _MAX_ROW_DOT
                    or abs(r10 * r20 + r11 * r21 + r12 * r22) > _MAX_ROW_DOT
                    or r00 * (r11 * r22 - r12 * r21) - r01 * (r10 * r22 - r12 * r20)
                    + r02 * (r10 * r21 - r11 * r20) < _MIN_DET):
                return None
            t = r00 + r11 + r22
            big = max(t, r00, r11, r22)
            if big == t:
                s = 1.0 + t
            elif big == r00:
                s = 1.0 + r00 - r11 - r22
            elif big == r11:
                s = 1.0 - r00 + r11 - r22
            else:
                s = 1.0 - r00 - r11 + r22
            if s <= 0.25:  # a rotation has s >= 1 for the largest case; this is not a rotation
                return None
            s = 2.0 * math.sqrt(s)
            if big == t:
                q = (s / 4.0, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
            elif big == r00:
                q = ((r21 - r12) / s, s / 4.0, (r01 + r10) / s, (r02 + r20) / s)
            elif big == r11:
                q = ((r02 - r20) / s, (r01 + r10) / s, s / 4.0, (r12 + r21) / s)
            else:
                q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, s / 4.0)
            n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
            if not _NORM2_MIN <= n2 <= _NORM2_MAX:
                return None
            n = math.sqrt(n2) if q[0] >= 0.0 else -math.sqrt(n2)
            return (q[0] / n, q[1] / n, q[2] / n, q[3] / n), None, m

        return from_matrix
    if layout.quaternion is not None:
        qo = layout.quaternion
        unit = _scaled_table(_UNIT_PER_WORD)

        vs = _vector_sign(quaternion_convention)

        def from_quaternion(u: tuple[int, ...]):
            w, x, y, z = unit[u[qo]], unit[u[qo + 1]], unit[u[qo + 2]], unit[u[qo + 3]]
            n2 = w * w + x * x + y * y + z * z
            if not _NORM2_MIN <= n2 <= _NORM2_MAX:
                return None
            n = math.sqrt(n2) if w >= 0.0 else -math.sqrt(n2)
            return (w / n, vs * x / n, vs * y / n, vs * z / n), None, None

        return from_quaternion
    return None


class RecordDecoder:
    """Incremental decoder of one unit's record stream.

    ``feed(data, host_ns)`` takes any chunk of bytes and returns the records it completed, each stamped
    with that ``host_ns``. ``ports`` lists the unit's streaming sensor ports (0-based) in report order;
    without group mode it must be one port (the one records are attributed to). ``counter`` is the
    per-unit report index: in group mode all ports of one report share it, and a missing address in the
    port sequence (a lost record) advances it as the gap says. A stream that starts in the middle of a
    report is not counted as a loss.

    Stats (attributes): ``records`` emitted, ``phase_errors`` (discarded runs: each run of bytes skipped
    between two good records counts once), ``bytes_discarded``, ``invalid_records`` (phasing right but
    values impossible: treated as bad bytes), ``records_lost`` (estimated: whole records in discarded
    runs plus gaps in the group-mode address sequence).

    Health: the wire carries no health bits; unit control reads error codes and serial numbers and
    calls :meth:`set_port_flags` so that records of an unhealthy port leave flagged. One finding of the
    decoder's own: a position of exactly (0, 0, 0), the transmitter's centre where no sensor can be, gets
    ``SensorFlags.ZERO_POSE`` (no public source says what a unit sends for a missing sensor, so this is
    not called NOT_ATTACHED; it makes unit control probe the health).

    ``quaternion_convention`` / ``matrix_convention``: how the unit's orientation words relate to Rot
    (module docstring); every record leaves in the canonical form whatever the wire's.
    ``strict_addresses=False`` takes any configured group address, skipping ports or not (to find which
    ports a capture holds); by default an address that skips ports with no byte lost is corrupt.
    """

    def __init__(
        self,
        fmt: RecordFormat,
        *,
        unit: int = 0,
        group_mode: bool = False,
        ports: Sequence[int] = (0,),
        range_in: int = 36,
        button: bool = False,
        quaternion_convention: QuaternionConvention = DEFAULT_QUATERNION_CONVENTION,
        matrix_convention: MatrixConvention = DEFAULT_MATRIX_CONVENTION,
        strict_addresses: bool = True,
    ) -> None:
        if not isinstance(fmt, RecordFormat):
            raise TypeError(f"fmt must be a RecordFormat, got {fmt!r}")
        ports = tuple(int(p) for p in ports)
        if not ports:
            raise ValueError("ports must name at least one sensor port")
        if len(set(ports)) != len(ports) or any(not 0 <= p < 126 for p in ports):
            raise ValueError(f"ports must be distinct 0-based port numbers below 126, got {ports}")
        if not group_mode and len(ports) != 1:
            raise ValueError(f"without group mode a stream carries one port; got ports={ports} (enable group_mode)")
        self.fmt = fmt
        self.unit = unit
        self.group_mode = group_mode
        self.ports = ports
        self.range_in = range_in
        self.button = button
        layout = _LAYOUTS[fmt]
        self._layout = layout
        self._size = record_size(fmt, group_mode, button)
        self._row_pattern = b"\x01" + b"\x00" * (self._size - 1)
        self._struct = struct.Struct("<" + "H" * layout.words + ("B" if button else "") + ("B" if group_mode else ""))
        self._pos_table = _scaled_table(_position_scale_mm(range_in)) if layout.position is not None else None
        self.strict_addresses = strict_addresses  # False: any configured address is taken (port discovery)
        self.quaternion_convention = QuaternionConvention(quaternion_convention)
        self.matrix_convention = MatrixConvention(matrix_convention)
        self._orient = _make_orientation_decoder(layout, self.quaternion_convention, self.matrix_convention)
        self._slot_of_addr: dict[int, int] = {port + 1: slot for slot, port in enumerate(ports)}
        self._pending = b""
        self._next_g = 0  # index (in records) of the next expected record of the unit
        self._started = False
        self._run_bytes = 0  # bytes discarded since the last emitted record
        self._in_run = False
        self._port_flags: dict[int, SensorFlags] = {p: SensorFlags.NONE for p in ports}
        self._lost_flags: dict[int, SensorFlags] = {p: SensorFlags.RECORDS_LOST_BEFORE for p in ports}
        # fast path (see feed): per-slot flags, the expected phasing pattern per record count, the
        # address bytes of the port sequence (repeated as needed), the layout-specialised loop
        self._slot_flags: list[SensorFlags] = [SensorFlags.NONE] * len(ports)
        self._fast_shapes: dict[int, tuple[int, bytes]] = {}  # aligned chunk length -> (records, phasing)
        self._fast_ready = False  # started, nothing pending, no discarded run open: the fast path may go
        self._restart_flags = SensorFlags.NONE  # put on the first report after restart_stream()
        self._restart_left = 0  # records of that report still to come
        self._addr_cycle = bytes(p + 1 for p in ports)
        self._fast_loop = self._make_fast_loop()
        self.records = 0
        self.phase_errors = 0
        self.bytes_discarded = 0
        self.invalid_records = 0
        self.records_lost = 0

    # -- public ------------------------------------------------------------------------------------

    @property
    def record_size(self) -> int:
        """Bytes per record of this stream."""
        return self._size

    @property
    def pending_bytes(self) -> int:
        """Bytes held back as the start of an incomplete record."""
        return len(self._pending)

    def set_port_flags(self, port: int, flags: SensorFlags) -> None:
        """Health flags to put on every following record of ``port`` (replaces the previous flags)."""
        if port not in self._port_flags:
            raise ValueError(f"port {port} is not one of this decoder's ports {self.ports}")
        self._port_flags[port] = SensorFlags(flags)
        self._lost_flags[port] = SensorFlags(flags) | SensorFlags.RECORDS_LOST_BEFORE
        self._slot_flags[self.ports.index(port)] = SensorFlags(flags)

    def port_flags(self, port: int) -> SensorFlags:
        """The health flags currently put on records of ``port``."""
        return self._port_flags[port]

    def stats(self) -> dict[str, int]:
        """The counters as a dict (for status reports)."""
        return {
            "records": self.records,
            "phase_errors": self.phase_errors,
            "bytes_discarded": self.bytes_discarded,
            "invalid_records": self.invalid_records,
            "records_lost": self.records_lost,
            "pending_bytes": len(self._pending),
        }

    def reset(self) -> None:
        """Forget pending bytes and restart the report counter (after a unit reset or a new stream)."""
        self._fast_ready = False
        self._restart_left = 0
        self._pending = b""
        self._next_g = 0
        self._started = False
        self._run_bytes = 0
        self._in_run = False

    def restart_stream(self, flags: SensorFlags = SensorFlags.AFTER_RECONNECT) -> None:
        """The unit started a new stream (after a reconnect or a stop): its report counter restarts at
        0, so the clock sees a new segment, and every record of the first report gets ``flags``.

        Bytes held back from before are dropped (counted as discarded): they cannot continue a record of
        the new stream.
        """
        if self._pending:
            self._discard(len(self._pending))
            self._pending = b""
        self.reset()
        self._restart_flags = SensorFlags(flags)
        self._restart_left = len(self.ports)

    def close(self) -> int:
        """End of stream: count pending bytes of a truncated record as discarded; returns their number."""
        n = len(self._pending)
        if n:
            self._discard(n)
            self._pending = b""
            self._fast_ready = False  # a discarded run is open now
        return n

    def feed(self, data: bytes, host_ns: int) -> list[TrackerRecord]:
        """Decode ``data`` (any chunk); returns the records completed by it, stamped with ``host_ns``."""
        if type(data) is not bytes:
            data = bytes(data)
        if self._fast_ready:
            # fast path: the chunk is exactly k aligned records, phasing right, addresses continuing the
            # expected port sequence (one USB bulk read of whole reports, the common live case)
            n = len(data)
            shape = self._fast_shapes.get(n)
            if shape is None and n % self._size == 0 and n:
                shape = self._fast_shapes[n] = (n // self._size, self._row_pattern * (n // self._size))
            if shape is not None and data.translate(_HI_TABLE) == shape[1]:
                out = self._fast_loop(data, shape[0], host_ns)
                if out is not None:
                    return out
        out = self._feed_general(data, host_ns)
        if self._restart_left and out:
            out = self._flag_restart(out)
        self._fast_ready = self._started and not self._pending and not self._in_run and not self._restart_left
        return out

    def _flag_restart(self, out: list[TrackerRecord]) -> list[TrackerRecord]:
        """Put the restart flags on the records of the new stream's first report (counter 0)."""
        flagged = []
        for r in out:
            if self._restart_left and r.counter == 0:
                r = record_with(r, r.counter, r.flags | self._restart_flags)
                self._restart_left -= 1
            elif r.counter > 0:
                self._restart_left = 0  # the first report is over (some of its records were lost)
            flagged.append(r)
        return flagged

    def _feed_general(self, data: bytes, host_ns: int) -> list[TrackerRecord]:
        """Any chunk: resynchronise on bad bytes, hold back an incomplete record (see the class doc)."""
        buf = self._pending + data if self._pending else data
        n = len(buf)
        size = self._size
        out: list[TrackerRecord] = []
        pos = 0
        while pos < n:
            if buf[pos] < 0x80:
                pos = self._resync(buf, pos)
                continue
            k = (n - pos) // size
            if k == 0:
                break
            good = self._decode_block(buf, pos, k, host_ns, out)
            pos += good * size
            if good < k:
                pos = self._resync(buf, pos)
        self._pending = buf[pos:] if pos < n else b""
        return out

    # -- internals ---------------------------------------------------------------------------------

    def _expected_addresses(self, slot: int, k: int) -> bytes:
        """Group-address bytes of ``k`` records starting at port slot ``slot`` of the sequence."""
        nports = len(self.ports)
        need = slot + k
        cycle = self._addr_cycle
        if len(cycle) < need:
            base = bytes(p + 1 for p in self.ports)
            cycle = self._addr_cycle = base * (need // nports + 1)
        return cycle[slot:need]

    def _make_fast_loop(self) -> Callable[[bytes, int, int], list[TrackerRecord] | None]:
        """The fast path's decode loop for this stream's layout: records, or None to use the general path.

        Called only with ``k`` whole records whose phasing is right and with no loss pending; it checks
        the group addresses against the expected sequence and every record's values, and returns None
        (having changed nothing) at the first deviation. The arithmetic is the general path's, operation
        for operation, so the values are bit-identical.
        """
        layout = self._layout
        size = self._size
        group = self.group_mode
        button = self.button
        nw = layout.words
        ports = self.ports
        nports = len(ports)
        unit = self.unit
        po = layout.position
        ptab = self._pos_table
        orient = self._orient
        iter_unpack = self._struct.iter_unpack
        slot_flags = self._slot_flags
        not_attached = SensorFlags.ZERO_POSE
        origin = _ORIGIN
        make = new_record
        expected_addresses = self._expected_addresses
        sqrt = math.sqrt
        nmin, nmax = _NORM2_MIN, _NORM2_MAX

        def commit(g: int, k: int) -> None:
            self._next_g = g + k
            self.records += k

        setters = _RECORD_SETTERS
        vs = _vector_sign(self.quaternion_convention)
        if layout is _LAYOUTS[RecordFormat.POSITION_QUATERNION] and group and not button and setters is not None:
            # the production stream: POSITION/QUATERNION in group mode. Written out for speed: the 8
            # values of a record unpacked by the for statement, the record's slots set directly (as
            # new_record does, without its call)
            ut = _scaled_table(_UNIT_PER_WORD)
            new = object.__new__
            cls = TrackerRecord
            (s_unit, s_port, s_counter, s_host, s_pos, s_quat, s_ang, s_mat, s_button, s_flags, s_quality,
             s_request) = setters

            def loop_position_quaternion(data: bytes, k: int, host_ns: int) -> list[TrackerRecord] | None:
                g = self._next_g
                slot = g % nports
                cycle = self._addr_cycle
                if len(cycle) < slot + k:  # a longer chunk than any before: extend the cycle
                    expected_addresses(slot, k)
                    cycle = self._addr_cycle
                if data[size - 1 :: size] != cycle[slot : slot + k]:
                    return None
                out = []
                append = out.append
                for p0, p1, p2, q0, q1, q2, q3, _address in iter_unpack(data):
                    w, x, y, z = ut[q0], ut[q1], ut[q2], ut[q3]
                    n2 = w * w + x * x + y * y + z * z
                    if not nmin <= n2 <= nmax:
                        return None
                    n = sqrt(n2) if w >= 0.0 else -sqrt(n2)
                    slot = g % nports
                    flags = slot_flags[slot]
                    position = (ptab[p0], ptab[p1], ptab[p2])  # type: ignore[index]
                    if position == origin:  # the transmitter's centre: no sensor can be there
                        flags = flags | not_attached
                    r = new(cls)
                    s_unit(r, unit)
                    s_port(r, ports[slot])
                    s_counter(r, g // nports)
                    s_host(r, host_ns)
                    s_pos(r, position)
                    s_quat(r, (w / n, vs * x / n, vs * y / n, vs * z / n))
                    s_ang(r, None)
                    s_mat(r, None)
                    s_button(r, None)
                    s_flags(r, flags)
                    s_quality(r, None)
                    s_request(r, None)
                    append(r)
                    g += 1
                self._next_g = g
                self.records += k
                return out

            return loop_position_quaternion

        def loop_generic(data: bytes, k: int, host_ns: int) -> list[TrackerRecord] | None:
            g = self._next_g
            if group and data[size - 1 :: size] != expected_addresses(g % nports, k):
                return None
            out = []
            append = out.append
            for u in iter_unpack(data):
                o = orient(u) if orient is not None else (None, None, None)
                if o is None:
                    return None
                slot = g % nports
                flags = slot_flags[slot]
                if po is not None:
                    position = (ptab[u[po]], ptab[u[po + 1]], ptab[u[po + 2]])  # type: ignore[index]
                    if position == origin:
                        flags = flags | not_attached
                else:
                    position = None
                append(make(unit, ports[slot], g // nports, host_ns, position, o[0], o[1], o[2],
                            u[nw] if button else None, flags))
                g += 1
            commit(g - k, k)
            return out

        return loop_generic

    def _discard(self, nbytes: int) -> None:
        self.bytes_discarded += nbytes
        self._run_bytes += nbytes
        if not self._in_run:
            self._in_run = True
            self.phase_errors += 1

    def _resync(self, buf: bytes, pos: int) -> int:
        """Discard from ``pos`` to the next phasing byte after it; returns the new position."""
        m = _PHASE_RE.search(buf, pos + 1)
        end = m.start() if m else len(buf)
        self._discard(end - pos)
        return end

    def _decode_block(self, buf: bytes, pos: int, k: int, host_ns: int, out: list[TrackerRecord]) -> int:
        """Decode up to ``k`` aligned records at ``pos``; returns how many were good (a good prefix)."""
        size = self._size
        end = pos + k * size
        row = self._row_pattern
        hi = buf[pos:end].translate(_HI_TABLE)
        if hi != row * k:
            k_ok = 0
            while hi[k_ok * size : (k_ok + 1) * size] == row:
                k_ok += 1
            k = k_ok
            if k == 0:
                return 0
            end = pos + k * size
        layout = self._layout
        po = layout.position
        ptab = self._pos_table
        orient = self._orient
        group = self.group_mode
        button = self.button
        nw = layout.words
        ports = self.ports
        nports = len(ports)
        slot_of = self._slot_of_addr
        pf = self._port_flags
        lf = self._lost_flags
        unit = self.unit
        lost_pending = self._in_run
        good = 0
        port = ports[0]
        for u in self._struct.iter_unpack(memoryview(buf)[pos:end]):
            if group:
                slot = slot_of.get(u[-1])
                if slot is None:
                    self.invalid_records += 1
                    break
            o = orient(u) if orient is not None else (None, None, None)
            if o is None:
                self.invalid_records += 1
                break
            # the record is good: account for what was lost before it
            lost = lost_pending
            if lost_pending:
                whole = self._run_bytes // size
                self._next_g += whole
                self.records_lost += whole
                self._run_bytes = 0
                self._in_run = False
                lost_pending = False
            nxt = self._next_g
            if group:
                gi = nxt + ((slot - nxt) % nports)
                if gi != nxt and self._started:
                    if not lost and self.strict_addresses:
                        # the address skips ports with no byte lost before it: the address byte itself is
                        # corrupt (a serial line has no CRC), not a record lost: an impossible value
                        self.invalid_records += 1
                        break
                    lost = True
                    self.records_lost += gi - nxt
                counter = gi // nports
                self._next_g = gi + 1
                port = ports[slot]
            else:
                counter = nxt
                self._next_g = nxt + 1
            self._started = True
            flags = lf[port] if lost else pf[port]
            if po is not None:
                position = (ptab[u[po]], ptab[u[po + 1]], ptab[u[po + 2]])  # type: ignore[index]
                if position == _ORIGIN:  # the transmitter's centre: no sensor can be there
                    flags = flags | SensorFlags.ZERO_POSE
            else:
                position = None
            out.append(new_record(unit, port, counter, host_ns, position, o[0], o[1], o[2],
                                  u[nw] if button else None, flags))
            good += 1
        self.records += good
        return good
