"""`bighand-capture trakstar ...`: tools for the trakSTAR driver (decode raw captures, emulate a unit).

A subcommand group: ``decode``, ``emulate`` and ``extract`` live here; more (e.g. ``probe``) register in
``_SUBCOMMANDS`` the same way.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO, TextIO

from bighand_capture.cli.errors import CliError, UsageError, require_file
from drivers.trakstar.decoder import RecordDecoder
from drivers.trakstar.types import (
    DEFAULT_MATRIX_CONVENTION,
    DEFAULT_QUATERNION_CONVENTION,
    MatrixConvention,
    QuaternionConvention,
    RecordFormat,
    SensorFlags,
    TrackerRecord,
)

FORMAT_NAMES: dict[str, RecordFormat] = {
    "position": RecordFormat.POSITION,
    "angles": RecordFormat.ANGLES,
    "matrix": RecordFormat.MATRIX,
    "position-angles": RecordFormat.POSITION_ANGLES,
    "position-matrix": RecordFormat.POSITION_MATRIX,
    "quaternion": RecordFormat.QUATERNION,
    "position-quaternion": RecordFormat.POSITION_QUATERNION,
}

GROUP_DESCRIPTION = """\
Tools for the NDI/Ascension trakSTAR driver: decode a raw byte capture, extract one from a
recording, or run a virtual trakSTAR on a pseudo-terminal for dry runs without hardware.
"""

DECODE_DESCRIPTION = """\
Decode a raw trakSTAR byte stream (what the unit sent, e.g. a raw channel exported from a recording
or a fixture under fixtures/trakstar/) into JSON lines, one per record:

  {"port": 1, "counter": 17, "position_mm": [x, y, z], "quaternion": [w, x, y, z],
   "angles_deg": [azimuth, elevation, roll], "flags": []}

"port" appears in group mode (from each record's address byte); "angles_deg" and "matrix" appear
when the format carries them; "quaternion" is always the unit quaternion (w >= 0) of the sensor's
orientation in the transmitter frame. "counter" is the unit's report index; a record after skipped
bytes has the flag RECORDS_LOST_BEFORE and its counter jumps by the records lost.
Bytes that break the phasing (bit 7 set only on a record's first byte) are skipped up to the next
record start and counted: a summary goes to stderr.
"""

DECODE_EPILOG = """\
examples:
  bighand-capture trakstar decode fixtures/trakstar/group3_position_quaternion.bin \\
      --format position-quaternion --group-mode
  bighand-capture trakstar decode capture.bin --format position-angles --range-in 72 | head
"""

EMULATE_DESCRIPTION = """\
Run a virtual trakSTAR unit behind a pseudo-terminal. The FIRST line on stdout is the pty's device
path: open it with the serial transport (any baud; with --baud the emulator paces its output at that
line rate, without it bytes flow as fast as the unit produces them). The unit answers the Flock of
Birds command set byte-exactly, streams at the configured measurement rate with three reports per
cycle (rate 240 gives 720 records/s per sensor) and moves its sensors along a real recording
(--motion CSV) or synthetic motion. Runs until SIGINT or SIGTERM; statistics go to stderr.
"""

EMULATE_EPILOG = """\
examples:
  bighand-capture trakstar emulate --pty --sensors 3 --rate 240 \\
      --motion fixtures/trakstar/six-sensors-head.csv   # a real recording's first rows
  bighand-capture trakstar emulate --pty --baud 115200 --phase-error-rate 0.001
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `trakstar` command group and its subcommands."""
    parser = subparsers.add_parser(
        "trakstar",
        help="trakSTAR tools: decode raw bytes, extract them from a recording, emulate a unit",
        description=GROUP_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="trakstar_command", metavar="SUBCOMMAND")
    for add in _SUBCOMMANDS:
        add(sub)

    def _no_subcommand(args: argparse.Namespace) -> int:
        parser.print_help(sys.stderr)
        return 2

    parser.set_defaults(func=_no_subcommand)


# ---------------------------------------------------------------------------------------------------
# decode


def _add_decode(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "decode",
        help="raw trakSTAR bytes -> JSON lines",
        description=DECODE_DESCRIPTION,
        epilog=DECODE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", metavar="FILE", help="raw byte capture ('-' reads stdin)")
    p.add_argument(
        "--format",
        required=True,
        choices=list(FORMAT_NAMES),
        help="the record format the unit was set to (position-angles, position-matrix, position-quaternion, ...)",
    )
    p.add_argument("--group-mode", action="store_true", help="records end with an address byte (group mode)")
    p.add_argument(
        "--ports",
        default=None,
        help="comma-separated 0-based ports in report order (default: port 0; in group mode: the ports "
        "seen in the first records)",
    )
    p.add_argument("--range-in", type=int, choices=(36, 72), default=36, help="position range in inch (default 36)")
    p.add_argument("--button", action="store_true", help="records carry a button byte")
    p.add_argument("--unit", type=int, default=0, help="unit index to put on the records (default 0)")
    _add_convention_options(p, "how the unit's")
    p.set_defaults(func=cmd_decode)


def _add_convention_options(p: argparse.ArgumentParser, whose: str) -> None:
    p.add_argument("--quaternion-convention", choices=[c.value for c in QuaternionConvention],
                   default=DEFAULT_QUATERNION_CONVENTION.value,
                   help=f"{whose} QUATERNION words relate to the sensor rotation: conjugate (the public "
                   "record, default) or hamilton (what recordings made before version 0.2 assumed); "
                   "`devices --selftest` measures it")
    p.add_argument("--matrix-convention", choices=[c.value for c in MatrixConvention],
                   default=DEFAULT_MATRIX_CONVENTION.value,
                   help=f"{whose} MATRIX words are ordered: manual (the Flock guide's, default) or transposed")


def _parse_ports(text: str) -> tuple[int, ...]:
    try:
        ports = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise UsageError(f"--ports must be comma-separated integers, got {text!r}") from None
    if not ports:
        raise UsageError("--ports names no port")
    return ports


def _detect_ports(head: bytes, fmt: RecordFormat, range_in: int, button: bool) -> tuple[int, ...]:
    """Ports present in the first records of a group-mode stream, in report order."""
    trial = RecordDecoder(fmt, group_mode=True, ports=tuple(range(14)), range_in=range_in, button=button,
                          strict_addresses=False)
    seen: list[int] = []
    for rec in trial.feed(head, 0):
        if rec.port not in seen:
            seen.append(rec.port)
    return tuple(sorted(seen)) if seen else (0,)


def record_to_json(rec: TrackerRecord, *, group_mode: bool) -> dict:
    """The JSON object of one record as `trakstar decode` prints it."""
    obj: dict = {}
    if group_mode:
        obj["port"] = rec.port
    obj["counter"] = rec.counter
    if rec.position_mm is not None:
        obj["position_mm"] = list(rec.position_mm)
    if rec.quaternion_wxyz is not None:
        obj["quaternion"] = list(rec.quaternion_wxyz)
    if rec.angles_deg is not None:
        obj["angles_deg"] = list(rec.angles_deg)
    if rec.matrix is not None:
        obj["matrix"] = list(rec.matrix)
    if rec.button is not None:
        obj["button"] = rec.button
    obj["flags"] = [f.name for f in SensorFlags if f in rec.flags]
    return obj


def looks_like_group_mode(head: bytes, fmt: RecordFormat, range_in: int, button: bool) -> tuple[int, ...] | None:
    """The ports of ``head`` when it decodes as a group-mode stream without a phase error, else None.

    Why: a group-mode capture decoded without ``--group-mode`` loses one address byte per record, which
    shows only as a phase error per record (90 of 90 records) while everything else looks plausible.
    """
    trial = RecordDecoder(fmt, group_mode=True, ports=tuple(range(14)), range_in=range_in, button=button,
                          strict_addresses=False)
    records = list(trial.feed(head, 0))
    if len(records) < 4 or trial.stats()["phase_errors"]:
        return None
    return tuple(sorted({r.port for r in records}))


def decode_stream(
    src: BinaryIO,
    out: TextIO,
    *,
    fmt: RecordFormat,
    group_mode: bool,
    ports: tuple[int, ...] | None,
    range_in: int,
    button: bool,
    unit: int = 0,
    chunk_bytes: int = 1 << 16,
    quaternion_convention: QuaternionConvention = DEFAULT_QUATERNION_CONVENTION,
    matrix_convention: MatrixConvention = DEFAULT_MATRIX_CONVENTION,
) -> tuple[RecordDecoder, bytes]:
    """Decode ``src`` to JSON lines on ``out``; returns the decoder (for its stats) and the first chunk
    read (for a second look at the stream's head)."""
    first = src.read(chunk_bytes)
    if ports is None:
        ports = _detect_ports(first[:4096], fmt, range_in, button) if group_mode else (0,)
    try:
        decoder = RecordDecoder(fmt, unit=unit, group_mode=group_mode, ports=ports, range_in=range_in, button=button,
                                quaternion_convention=quaternion_convention, matrix_convention=matrix_convention)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    chunk = first
    while chunk:
        out.writelines(json.dumps(record_to_json(rec, group_mode=group_mode)) + "\n" for rec in decoder.feed(chunk, 0))
        chunk = src.read(chunk_bytes)
    decoder.close()
    return decoder, first


def cmd_decode(args: argparse.Namespace) -> int:
    fmt = FORMAT_NAMES[args.format]
    ports = _parse_ports(args.ports) if args.ports else None
    if ports is not None and not args.group_mode and len(ports) != 1:
        raise UsageError("without --group-mode a stream carries one port: give one --ports value")
    if args.file != "-":
        require_file(Path(args.file))
    try:
        src: BinaryIO = sys.stdin.buffer if args.file == "-" else Path(args.file).open("rb")
    except OSError as exc:
        raise CliError(f"cannot read {args.file}: {exc.strerror}") from None
    try:
        decoder, head = decode_stream(
            src,
            sys.stdout,
            fmt=fmt,
            group_mode=args.group_mode,
            ports=ports,
            range_in=args.range_in,
            button=args.button,
            unit=args.unit,
            quaternion_convention=QuaternionConvention(args.quaternion_convention),
            matrix_convention=MatrixConvention(args.matrix_convention),
        )
        sys.stdout.flush()
    except BrokenPipeError:  # `| head`: the reader has what it wanted
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        if src is not sys.stdin.buffer:
            src.close()
    s = decoder.stats()
    print(
        f"trakstar decode: {s['records']} records ({fmt.name}, {decoder.record_size} bytes each"
        f"{', group mode ports ' + ','.join(map(str, decoder.ports)) if args.group_mode else ''}); "
        f"phase errors {s['phase_errors']}, bytes discarded {s['bytes_discarded']}, "
        f"invalid records {s['invalid_records']}, records lost (estimated) {s['records_lost']}",
        file=sys.stderr,
    )
    group_ports = looks_like_group_mode(head, fmt, args.range_in, args.button) \
        if not args.group_mode and s["phase_errors"] else None
    if group_ports:
        raise CliError(
            f"{s['phase_errors']} phase errors in {s['records']} records: this is a group-mode capture (its "
            f"first {len(head)} bytes decode with --group-mode without one, ports "
            f"{','.join(map(str, group_ports))}): pass --group-mode")
    if s["records"] == 0 and s["bytes_discarded"] > 0:
        raise CliError(
            f"no record decoded from {s['bytes_discarded']} bytes: is --format {args.format} "
            f"{'with' if args.group_mode else 'without'} --group-mode right for this capture?"
        )
    return 0


# ---------------------------------------------------------------------------------------------------
# emulate


def _add_emulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "emulate",
        help="a virtual trakSTAR on a pty (dry runs)",
        description=EMULATE_DESCRIPTION,
        epilog=EMULATE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--pty", action="store_true", required=True, help="attach the unit to a new pseudo-terminal")
    p.add_argument("--rate", type=float, default=80.0, metavar="HZ", help="measurement rate 20..255 Hz (default 80)")
    p.add_argument("--sensors", type=int, default=1, metavar="N", help="sensor ports on the unit, 1..4 (default 1)")
    p.add_argument("--motion", default=None, metavar="CSV", help="six-sensor recording to replay (default synthetic)")
    p.add_argument("--still", action="store_true",
                   help="hold every sensor still at a pose turned away from the transmitter's axes (what the "
                        "first-contact self-test asks for; instead of --motion)")
    p.add_argument("--first-sensor", type=int, default=0, metavar="S",
                   help="recording sensor (0-based) that port 0 shows; ports follow in order (default 0)")
    p.add_argument("--baud", type=int, default=None, metavar="N", help="pace output at this line rate (default: no pacing)")
    p.add_argument("--serial-number", type=int, default=1001, help="unit serial number (default 1001)")
    p.add_argument("--phase-error-rate", type=float, default=0.0, help="fraction of reports with a corrupted byte")
    p.add_argument("--drop-rate", type=float, default=0.0, help="fraction of measurement reports skipped")
    p.add_argument("--seed", type=int, default=0, help="seed of the random faults (default 0)")
    g = p.add_argument_group("behaviours the public record leaves open (defaults: what it says)")
    _add_convention_options(g, "how the emulated unit's")
    g.add_argument("--no-group-stream", action="store_true",
                   help="'@' ignores group mode: one port's records, no address bytes")
    g.add_argument("--records-per-cycle", type=int, choices=(1, 3), default=3,
                   help="records per measurement cycle on the wire (default 3: rate 240 -> 720/s)")
    g.add_argument("--status-word", choices=("flock", "zero"), default="flock",
                   help="the status word's layout: the Flock guide's bits, or always 0x0000")
    g.add_argument("--transmitter-off", action="store_true",
                   help="the transmitter stays off until NEXT TRANSMITTER 0x30 0x00")
    g.add_argument("--cycle-on-stream", choices=("continuous", "restart"), default="continuous",
                   help="the measurement cycle runs on through a stream stop (default), or restarts at each "
                        "STREAM (the service's clock then cannot bridge a health probe's gap)")
    p.set_defaults(func=cmd_emulate)


def behaviour_from_args(args: argparse.Namespace):  # -> DeviceBehaviour
    """The emulator's ``DeviceBehaviour`` from `trakstar emulate`'s switches."""
    from drivers.trakstar.emulator import DeviceBehaviour

    return DeviceBehaviour(
        quaternion_convention=QuaternionConvention(args.quaternion_convention),
        matrix_convention=MatrixConvention(args.matrix_convention),
        group_stream=not args.no_group_stream,
        records_per_cycle=args.records_per_cycle,
        status_word=args.status_word,
        transmitter_on_at_power_on=not args.transmitter_off,
        cycle_on_stream=args.cycle_on_stream,
    )


def still_motion(n_sensors: int):  # -> StaticMotion
    """Sensors held still, each turned 20-60 deg about every axis (a pose the self-test can read)."""
    from drivers.trakstar.motion import Pose, StaticMotion

    return StaticMotion([Pose((150.0 + 15.0 * s, -40.0 + 10.0 * s, 80.0), (35.0 + 25.0 * s, 20.0 + 5.0 * s, -50.0 + 20.0 * s))
                         for s in range(n_sensors)])


def cmd_emulate(args: argparse.Namespace) -> int:
    from drivers.trakstar import commands
    from drivers.trakstar.emulator import EmulatedUnit, FaultPlan
    from drivers.trakstar.emulator.pty_link import PtyLink
    from drivers.trakstar.motion import load_motion

    if not 1 <= args.sensors <= 4:
        raise UsageError(f"--sensors must be 1..4 (ports of one trakSTAR), got {args.sensors}")
    if not commands.MIN_RATE_HZ <= args.rate <= commands.MAX_RATE_HZ:
        raise UsageError(f"--rate must be {commands.MIN_RATE_HZ:g}..{commands.MAX_RATE_HZ:g} Hz, got {args.rate:g}")
    for name in ("phase_error_rate", "drop_rate"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            raise UsageError(f"--{name.replace('_', '-')} must be 0..1, got {getattr(args, name)}")
    if args.baud is not None and args.baud <= 0:
        raise UsageError(f"--baud must be positive, got {args.baud}")
    if args.still and args.motion:
        raise UsageError("--still and --motion both say how the sensors move: give one")
    try:
        motion = (still_motion(args.first_sensor + args.sensors) if args.still
                  else load_motion(args.motion, n_sensors=args.first_sensor + args.sensors))
    except (OSError, ValueError) as exc:
        raise CliError(f"cannot load motion {args.motion}: {exc}") from None
    sensors = list(range(args.first_sensor, args.first_sensor + args.sensors))
    if sensors[-1] >= motion.n_sensors:
        raise UsageError(f"the motion source has sensors 0..{motion.n_sensors - 1}; ports need {sensors}")
    unit = EmulatedUnit.realtime(
        args.sensors,
        rate_hz=args.rate,
        motion=motion,
        motion_sensors=sensors,
        serial_number=args.serial_number,
        faults=FaultPlan(phase_error_rate=args.phase_error_rate, drop_rate=args.drop_rate, seed=args.seed),
        behaviour=behaviour_from_args(args),
    )
    done = threading.Event()

    def _on_signal(signum: int, frame: object) -> None:
        done.set()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    link = PtyLink(unit, baud=args.baud)
    try:
        link.start()
        print(link.slave_path, flush=True)
        print(
            f"trakstar emulate: {args.sensors} sensor(s), rate {args.rate:g} Hz "
            f"({args.records_per_cycle * args.rate:g} records/s per sensor), motion {args.motion or 'synthetic'}, "
            f"behaviour {json.dumps(unit.behaviour.to_json(), sort_keys=True)}, "
            f"{'baud ' + str(args.baud) if args.baud else 'no pacing'}; SIGINT/SIGTERM to stop",
            file=sys.stderr,
            flush=True,
        )
        while not done.wait(0.5):
            if link.error is not None:
                raise CliError(f"emulator link failed: {link.error}")
    finally:
        link.stop()
        for s, h in old.items():
            signal.signal(s, h)
    print(
        f"trakstar emulate: stopped; reports sent {unit.reports_sent}, records {unit.records_sent}, "
        f"bytes to host {link.bytes_to_host}, from host {link.bytes_from_host}, "
        f"overflow bytes {link.overflow_bytes + unit.overflow_bytes}",
        file=sys.stderr,
    )
    return 0


# ---------------------------------------------------------------------------------------------------
# extract

EXTRACT_DESCRIPTION = """\
Write the raw bytes one trakSTAR unit sent during a recording (its /tracker/unitN/raw channel: every
transport read, in arrival order, concatenated) to a file that `trakstar decode` reads. Prints the decode
command that fits the recording's configuration (record format; the service streams in group mode).
"""


def _add_extract(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "extract",
        help="a recording's raw tracker bytes -> a file `trakstar decode` reads",
        description=EXTRACT_DESCRIPTION,
        epilog="example:\n  bighand-capture trakstar extract s07/schemed-1/schemed-1.mcap --unit 1 -o unit1.bin",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("recording", type=Path, metavar="RECORDING.mcap", help="first file of the set (the rest is read too)")
    p.add_argument("--unit", type=int, default=0, help="tracker unit (0-based, default 0)")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="FILE.bin")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.set_defaults(func=cmd_extract)


def cmd_extract(args: argparse.Namespace) -> int:
    """`trakstar extract`: concatenate one unit's recorded transport reads into a file."""
    from bighand_capture.cli.errors import refuse_overwrite
    from bighand_capture.recording.reader import RecordingError, RecordingReader, TrackerRead

    require_file(args.recording)
    refuse_overwrite(args.output, args.force)
    if args.unit < 0:
        raise UsageError(f"--unit must be 0 or more, got {args.unit}")
    reads = size = 0
    partial = args.output.with_name(f".{args.output.name}.partial")
    try:
        reader = RecordingReader(args.recording)
        with open(partial, "wb") as out:
            for ev in reader.iter_raw(decode_images=False):
                if isinstance(ev, TrackerRead) and ev.unit == args.unit:
                    out.write(ev.data)
                    reads += 1
                    size += len(ev.data)
    except (RecordingError, OSError) as exc:
        partial.unlink(missing_ok=True)
        raise CliError(f"{args.recording}: {exc}") from None
    if not reads:
        partial.unlink(missing_ok=True)
        raise CliError(f"{args.recording} has no raw reads of tracker unit {args.unit} (/tracker/unit{args.unit}/raw)")
    partial.replace(args.output)
    for problem in reader.problems():
        print(f"warning: {problem}", file=sys.stderr)
    fmt = reader.metadata.get("session", {}).get("config.tracker.record_format", "")
    names = {f: n for n, f in FORMAT_NAMES.items()}
    flag = f"--format {names[RecordFormat[fmt]]}" if fmt in RecordFormat.__members__ else "--format FORMAT"
    print(f"wrote {args.output}: {size} bytes from {reads} reads of unit {args.unit}; decode with:\n"
          f"  bighand-capture trakstar decode {args.output} {flag} --group-mode --unit {args.unit}", file=sys.stderr)
    return 0


_SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_decode, _add_emulate, _add_extract]
