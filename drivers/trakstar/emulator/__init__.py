"""A virtual trakSTAR for tests and dry runs: the real codec in reverse, on an injected clock.

API (stable; ``usb_backend.py`` and the tests build on it)
-----------------------------------------------------------
``EmulatedUnit(n_ports=1, *, rate_hz=80.0, motion=None, motion_sensors=None, cycle_clock=None,
clock=None, faults=None, name="unit0", serial_number=1001, sensor_serials=None, transmitter_serial=5001,
model_id="TRAKSTAR", reset_settle_ns=0, max_buffer_bytes=1 << 20, behaviour=None)``

``behaviour`` (``DeviceBehaviour``) holds a switch for every behaviour the public record leaves open
(quaternion and matrix conventions, group-mode streaming, records per cycle, the status word's layout,
whether the transmitter runs at power-on); its defaults are what the record says.

- ``receive(data: bytes, now_ns: int | None = None) -> None``: host -> device bytes. Commands are parsed
  with the command table of ``drivers.trakstar.commands`` (prefix 0xF1+i addresses port i) and take
  effect at ``now_ns``, after every report due by then has been produced.
- ``read(max_bytes: int, now_ns: int | None = None) -> bytes``: up to ``max_bytes`` of what the unit has
  produced by ``now_ns`` (answers and streamed records, in order).
- ``now_ns=None`` means ``clock()`` when a clock callable was given, else the latest time the unit saw.
  Tests drive a virtual clock (deterministic); dry runs use ``EmulatedUnit.realtime()``
  (``time.monotonic_ns``).
- ``next_report_ns()``: when the next streamed report is due (None when not streaming);
  ``pending_output(now_ns)``: bytes ready.
- Both calls raise ``EmulatedUnitGone`` (an ``OSError`` with errno ENODEV) while the unit is unplugged.
- Thread-safe (one internal lock), so a test may inject faults while a link thread reads.

Behaviour
---------
- Measurement rate 20..255 Hz (CHANGE VALUE 0x07, Hz x 256); three reports per measurement cycle (or
  ``behaviour.records_per_cycle``), so rate 240 gives 720 reports/s. Report k is due at ``cycle_clock.origin_ns + k * 256e9 // (3 * word)``:
  units sharing a ``CycleClock`` (``EmulatedSystem``) report at the same instants (sync cable).
- STREAM '@' starts reports at the next grid instant; 0x3F and POINT 'B' stop it. In group mode
  (CHANGE 0x23 = 1) a report holds one record per port that had a sensor at the last FBB
  auto-config 0x32 (which also resets every port to POSITION/ANGLES and ignores input for 600 ms), each
  followed by its address byte (port + 1); without group mode a report is the record of the port
  that prefixed '@' (default port 0). POINT answers at once (one record, or one per active port in group
  mode without a prefix).
- Output formats V W X Y Z 0x5C ] per port (an unprefixed format command sets every port), position
  scaling 36/72 in, button mode 'M' (button byte 0), hemisphere 'L' or CHANGE 0x16 (stored, does not
  change the motion; EXAMINE 0x16 shows only a value set by CHANGE VALUE, guide p.123), NEXT
  TRANSMITTER 0x30 (0xFF off). EXAMINE answers every parameter of ``commands.RESPONSE_SIZES`` with exactly that many bytes;
  CHANGE of an unknown value is stored and read back. Unknown commands raise error 6, an address
  beyond the unit's ports error 13.
- Records come from a motion source (``drivers.trakstar.motion``: CSV recordings or synthetic), encoded
  by ``decoder.quantize_words``/``pack_words`` (the decoder's exact inverse).

Faults (``FaultPlan`` events at report slots, random rates with a seed, or the inject methods):
phase errors (one byte's bit 7 flipped), dropped reports (a cycle skipped), error codes
(``inject_error``: fatal codes stop measuring until RESET and stay readable; warnings clear when read),
sensor unplugged (zero pose + error 5, sensor serial 0, FBB status without the sensor), saturated (error 32),
transmitter missing (zero pose on every port + error 4), the whole unit unplugged (``unplug``/``replug``:
ENODEV), going silent (``go_silent``), garbage (``set_garbage``: random bytes instead of answers and
records). Conditions (unplugged, saturated, no transmitter) re-raise their warning after it is read,
for as long as they last; the status word's error bit shows them.

Attachments: ``pty_link.PtyLink`` (a pty for pyserial) and ``usb_backend`` (a pyusb backend, owned by
the USB transport's author).
"""

from drivers.trakstar.emulator.device import (
    RECORDS_PER_CYCLE,
    CycleClock,
    DeviceBehaviour,
    EmulatedUnit,
    EmulatedUnitGone,
    FaultEvent,
    FaultKind,
    FaultPlan,
)
from drivers.trakstar.emulator.system import EmulatedSystem

__all__ = [
    "RECORDS_PER_CYCLE",
    "CycleClock",
    "DeviceBehaviour",
    "EmulatedSystem",
    "EmulatedUnit",
    "EmulatedUnitGone",
    "FaultEvent",
    "FaultKind",
    "FaultPlan",
]
