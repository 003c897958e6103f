"""Collecting PnP correspondences from an MCAP recording (``bighand-capture calibrate --from-recording``).

A calibration recording is an ordinary session in which one sensor (the probe) is moved through the
camera's view as the nearest object. Each depth frame is paired with the probe's tracker position and
fed to ``CorrespondenceCollector`` (which finds the probe as the nearest blob in the depth image).

Pairing: the recorded ``/tracker/samples`` (capture times from the clock model) and the frames'
``/camera/depth/meta`` capture times go through ``bighand_capture.sync.Synchroniser`` in "nearest" mode
with the paper's 0.7 ms bound, fed in arrival order like the live service, so a frame is paired by the
same rule the dataset uses. Why not the recorded ``/hand/annotation``: its joints are in the camera frame
computed with the *previous* calibration (useless for a new one), it holds no tracker-frame position, and
a calibration session may have no annotation at all (no hand shape loaded, IK off).

Two passes keep memory bounded on long files: pass 1 reads only the tracker samples of the probe and
the depth metadata (small) and decides the pairing; pass 2 decodes only the images of paired frames.
Every frame not used is counted with its reason.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bighand_capture.calibration.correspondences import CorrespondenceCollector, Correspondences
from bighand_capture.calibration.latency import BLOB_BAND_MM, WavingData, probe_blob
from bighand_capture.recording import schemas as S
from bighand_capture.recording.codecs import DepthCodecError, decode_depth
from bighand_capture.recording.reader import RecordingError, RecordingReader
from bighand_capture.sync import Synchroniser, SyncStatus
from drivers.depth.frame import FrameFlags
from drivers.trakstar.types import UNHEALTHY_FLAGS

PAIRING_BOUND_NS = 700_000  # paper: a frame is paired with tracker records within 0.7 ms
_SENSOR_NAMES = ("S1", "S2", "S3", "S4", "S5", "S6")
_FEED_BLOCK = 256  # records added to the synchroniser per call between polls (bounds its ring use)


class RecordingCollectionError(ValueError):
    """The recording cannot give correspondences (no such sensor, no depth channel, ...); says why."""


@dataclass(frozen=True)
class ProbeSensor:
    """The probe: its logical name (``S1``..``S6`` or ``unit:port``) and where it is plugged (0-based)."""

    name: str
    unit: int
    port: int

    def describe(self) -> str:
        return f"{self.name} (unit {self.unit}, port {self.port})"


@dataclass
class RecordingCollection:
    """What ``collect_from_recording`` found: the correspondences and the account of every frame."""

    correspondences: Correspondences
    sensor: ProbeSensor
    paths: tuple[Path, ...]
    frames_total: int = 0
    frames_used: int = 0
    rejected: Counter[str] = field(default_factory=Counter)  # reason -> frames
    probe_records: int = 0
    integrity_problems: tuple[str, ...] = ()
    # the recording's own /camera/calibration (last one), to cross-check the intrinsics given: (fx, fy, cx, cy)
    recorded_intrinsics: tuple[float, float, float, float] | None = None
    recorded_size: tuple[int, int] | None = None  # (width, height) of that calibration

    def rejected_text(self) -> str:
        """``reason: n, reason: n`` (largest first), or ``none``."""
        return ", ".join(f"{k}: {v}" for k, v in self.rejected.most_common()) or "none"


def resolve_sensor(spec: str, session_config: dict[str, str]) -> ProbeSensor:
    """``S1``..``S6`` (looked up in the recording's ``tracker.sensors`` config) or an explicit ``UNIT:PORT``."""
    s = spec.strip()
    if ":" in s:
        try:
            unit, port = (int(x) for x in s.split(":"))
        except ValueError:
            raise RecordingCollectionError(f"sensor {spec!r}: expected S1..S6 or UNIT:PORT (0-based numbers)") from None
        if unit < 0 or not 0 <= port <= 3:
            raise RecordingCollectionError(f"sensor {spec!r}: unit must be >= 0 and port 0..3")
        return ProbeSensor(s, unit, port)
    name = s.upper()
    if name not in _SENSOR_NAMES:
        raise RecordingCollectionError(f"sensor {spec!r}: expected one of {', '.join(_SENSOR_NAMES)} or UNIT:PORT")
    unit_s = session_config.get(f"tracker.sensors.{name}.unit")
    port_s = session_config.get(f"tracker.sensors.{name}.port")
    if unit_s is None or port_s is None:
        known = sorted({k.split(".")[2] for k in session_config if k.startswith("tracker.sensors.")})
        raise RecordingCollectionError(
            f"sensor {name}: the recording's configuration does not map it to a unit/port "
            f"(mapped: {', '.join(known) or 'none'}); name the port directly, e.g. --sensor 0:1")
    try:
        return ProbeSensor(name, int(unit_s), int(port_s))
    except ValueError:
        raise RecordingCollectionError(f"sensor {name}: recorded mapping unit={unit_s!r} port={port_s!r} is not numeric") from None


@dataclass
class _Frame:
    key: tuple[Path, int]  # (file, log_time): joins the meta to its image
    sequence: int
    capture_ns: int
    host_ns: int
    depth_scale_m: float
    flags: int
    width: int
    height: int



@dataclass
class _Scanned:
    """Pass 1 over a recording: the probe's records (sorted by arrival) and every frame's metadata."""

    rec_cap: np.ndarray
    rec_arr: np.ndarray
    rec_pos: np.ndarray
    healthy: np.ndarray
    frames: list[_Frame]
    rec_intr: tuple[float, float, float, float] | None
    rec_size: tuple[int, int] | None


def _scan(reader: RecordingReader, probe: ProbeSensor, progress: Callable[[str, int, int | None], None] | None) -> _Scanned:
    """Read the probe's tracker samples and the depth metadata (no images); refuse a recording without them."""
    t_cap: list[np.ndarray] = []
    t_arr: list[np.ndarray] = []
    pos: list[np.ndarray] = []
    flg: list[np.ndarray] = []
    ports_seen: set[tuple[int, int]] = set()
    frames: list[_Frame] = []
    n_msgs = 0
    rec_intr: tuple[float, float, float, float] | None = None
    rec_size: tuple[int, int] | None = None
    topics = {S.TOPIC_TRACKER_SAMPLES, S.TOPIC_DEPTH_META, S.TOPIC_CALIBRATION}
    for topic, log_time, msg, path in reader.iter_messages(topics):
        n_msgs += 1
        if progress is not None and n_msgs % 512 == 0:
            progress("scan", len(frames), None)
        if topic == S.TOPIC_DEPTH_META:
            frames.append(_Frame((path, log_time), int(msg.sequence), int(msg.capture_ns), int(msg.host_ns),
                                 float(msg.depth_scale_m), int(msg.flags), int(msg.width), int(msg.height)))  # fmt: skip
            continue
        if topic == S.TOPIC_CALIBRATION:
            if len(msg.K) == 9:
                rec_intr = (float(msg.K[0]), float(msg.K[4]), float(msg.K[2]), float(msg.K[5]))
                rec_size = (int(msg.width), int(msg.height))
            continue
        unit = np.asarray(msg.unit, dtype=np.int64)
        port = np.asarray(msg.port, dtype=np.int64)
        if unit.size == 0:
            continue
        ports_seen.update((int(c) // 4, int(c) % 4) for c in np.unique(unit * 4 + port))  # ports are 0..3
        sel = (unit == probe.unit) & (port == probe.port)
        if not sel.any():
            continue
        n = unit.size
        t_cap.append(np.asarray(msg.capture_ns, dtype=np.int64)[sel])
        t_arr.append(np.asarray(msg.arrival_ns, dtype=np.int64)[sel])
        pos.append(np.asarray(msg.position_mm, dtype=np.float64).reshape(n, 3)[sel])
        flg.append(np.asarray(msg.flags, dtype=np.int64)[sel])
    if not frames:
        raise RecordingCollectionError(f"{reader.paths[0]}: no depth channel ({S.TOPIC_DEPTH_META} has no frames): "
                                       "a calibration needs the depth images")  # fmt: skip
    if not t_cap:
        present = ", ".join(f"{u}:{p}" for u, p in sorted(ports_seen)) or "none"
        raise RecordingCollectionError(f"sensor {probe.describe()}: no tracker samples in the recording "
                                       f"(unit:port with samples: {present})")  # fmt: skip
    rec_cap = np.concatenate(t_cap)
    rec_arr = np.concatenate(t_arr)
    rec_pos = np.concatenate(pos)
    rec_flags = np.concatenate(flg)
    healthy = (rec_flags & int(UNHEALTHY_FLAGS)) == 0  # SensorFlags.unhealthy, vectorised

    order = np.argsort(rec_arr, kind="stable")
    return _Scanned(rec_cap[order], rec_arr[order], rec_pos[order], healthy[order], frames, rec_intr, rec_size)


def collect_from_recording(
    paths: Path | str | Sequence[Path | str],
    sensor: str,
    *,
    collector: CorrespondenceCollector | None = None,
    bound_ns: int = PAIRING_BOUND_NS,
    image_size: tuple[int, int] | None = None,
    progress: Callable[[str, int, int | None], None] | None = None,
    frame_shift_ns: float = 0.0,
) -> RecordingCollection:
    """Pair every depth frame of a recording with the probe sensor's position and collect correspondences.

    ``paths``: one file (its rotated set is read too) or the files. ``sensor``: ``S1``..``S6`` or
    ``UNIT:PORT``. ``image_size`` (width, height): the intrinsics' image size; frames of another size are
    rejected (the intrinsics would not describe them). ``progress(phase, done, total)`` is called now and then (phase "scan" then "images").
    ``frame_shift_ns``: the camera latency offset measured in this recording (``calibration.latency``):
    each frame is paired at its capture time minus it, the instant its image shows.
    Raises ``RecordingCollectionError`` (no such sensor / no samples of it / no depth channel) and
    ``RecordingError`` / ``FileNotFoundError`` for files that are not recordings.
    """
    reader = RecordingReader(paths)
    col = collector if collector is not None else CorrespondenceCollector()
    probe = resolve_sensor(sensor, dict(reader.read_session().config))
    sc = _scan(reader, probe, progress)
    frames = sc.frames
    rec_cap, rec_arr, rec_pos, healthy = sc.rec_cap, sc.rec_arr, sc.rec_pos, sc.healthy
    rec_intr, rec_size = sc.rec_intr, sc.rec_size

    # ---- pairing: the live synchroniser's rule, fed in arrival order (records: read arrival; frames: host_ns)
    sync = Synchroniser([probe.name], bound_ns=bound_ns, mode="nearest")
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(rec_cap), 1))  # orientation is not used by the calibration
    frame_order = sorted(range(len(frames)), key=lambda i: frames[i].host_ns)
    results: dict[int, Any] = {}
    r = 0
    for i in frame_order:
        f = frames[i]
        # records that arrived by this frame's arrival, in blocks (the ring holds 4096)
        while r < len(rec_cap) and rec_arr[r] <= f.host_ns:
            end = min(int(np.searchsorted(rec_arr, f.host_ns, side="right")), r + _FEED_BLOCK)
            sync.add_records(probe.name, rec_cap[r:end], rec_pos[r:end], quat[r:end], healthy[r:end], rec_arr[r:end])
            r = end
            for res in sync.poll(int(rec_arr[r - 1])):
                results[res.frame_id] = res
        sync.add_frame(i, f.capture_ns - int(frame_shift_ns))
        for res in sync.poll(f.host_ns):
            results[res.frame_id] = res
    while r < len(rec_cap):
        end = min(r + _FEED_BLOCK, len(rec_cap))
        sync.add_records(probe.name, rec_cap[r:end], rec_pos[r:end], quat[r:end], healthy[r:end], rec_arr[r:end])
        r = end
        for res in sync.poll(int(rec_arr[r - 1])):
            results[res.frame_id] = res
    last = max(int(rec_arr[-1]), max(f.host_ns for f in frames))
    for res in sync.flush(last + sync.deadline_ns):
        results[res.frame_id] = res

    # ---- pass 2: decode only the paired frames' images, feed the collector in frame (file) order
    rejected: Counter[str] = Counter()
    wanted: dict[tuple[Path, int], tuple[int, np.ndarray]] = {}
    for i, f in enumerate(frames):
        res = results.get(i)
        if res is None:  # every added frame is decided by flush(); kept as a guard, counted not dropped
            rejected["sync: undecided"] += 1
        elif not res.paired:
            rejected[f"sync: {SyncStatus(res.status).name.lower()}"] += 1
        elif (why := _unusable(f, image_size)) is not None:
            rejected[why] += 1
        else:
            wanted[f.key] = (i, res.positions_mm[0].copy())
    n_wanted = len(wanted)
    done = 0
    for key, depth in _images(reader, wanted, rejected):
        i, position = wanted[key]
        f = frames[i]
        col.add(position, depth, f.depth_scale_m, label=f"frame {f.sequence} {probe.name}")
        done += 1
        if progress is not None and (done % 16 == 0 or done == n_wanted):
            progress("images", done, n_wanted)
    for reason, n in col.rejected.items():
        rejected[reason] += n
    corr = col.correspondences()
    return RecordingCollection(
        correspondences=corr, sensor=probe, paths=tuple(reader.paths), frames_total=len(frames),
        frames_used=len(corr), rejected=rejected, probe_records=len(rec_cap),
        integrity_problems=tuple(reader.problems()), recorded_intrinsics=rec_intr, recorded_size=rec_size,
    )  # fmt: skip


def _unusable(f: _Frame, image_size: tuple[int, int] | None) -> str | None:
    """Why a frame's image cannot be used (corrupt, another size than the intrinsics'), or None."""
    if f.flags & int(FrameFlags.CORRUPT):
        return "depth frame flagged corrupt"
    if image_size is not None and (f.width, f.height) != tuple(image_size):
        return f"depth frame {f.width}x{f.height}, intrinsics {image_size[0]}x{image_size[1]}"
    return None


def _images(reader: RecordingReader, wanted: Collection[tuple[Path, int]],
            rejected: Counter[str]) -> Iterator[tuple[tuple[Path, int], np.ndarray]]:  # fmt: skip
    """(frame key, decoded image) of each wanted frame, once, in file order; undecodable and missing images
    are counted in ``rejected`` (a salvaged, cut message: counted, the rest goes on)."""
    seen: set[tuple[Path, int]] = set()
    for topic, log_time, data, path in reader.iter_encoded({S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_DEPTH}):
        key = (path, log_time)
        if key not in wanted or key in seen:
            continue
        seen.add(key)
        try:
            depth = _decode_image(topic, data)
        except (DepthCodecError, RecordingError, ValueError):
            rejected["depth image undecodable"] += 1
            continue
        yield key, depth
    if len(wanted) > len(seen):
        rejected["depth image missing"] += len(wanted) - len(seen)


def _decode_image(topic: str, data: bytes) -> np.ndarray:
    """The (height, width) uint16 image of a /camera/depth/compressed or /camera/depth message."""
    msg = S.message_class_for(topic).FromString(data)
    if topic == S.TOPIC_DEPTH_COMPRESSED:
        return decode_depth(msg.data, msg.codec, msg.width, msg.height)
    if msg.encoding not in ("16UC1", "mono16"):
        raise RecordingError(f"{topic} RawImage has encoding {msg.encoding!r}, expected 16UC1")
    # RawImage is the foxglove schema; rows may be padded (step >= 2 * width)
    return np.frombuffer(msg.data, np.uint16).reshape(msg.height, msg.step // 2)[:, : msg.width].copy()


def sha256_files(paths: Sequence[Path]) -> str:
    """``sha256`` of one file, or ``name:sha256`` per file joined by ``; `` for a rotated set."""
    out = []
    for p in paths:
        h = hashlib.sha256()
        with open(p, "rb") as fh:
            for block in iter(lambda fh=fh: fh.read(1 << 20), b""):
                h.update(block)
        out.append(h.hexdigest())
    if len(out) == 1:
        return out[0]
    return "; ".join(f"{p.name}:{d}" for p, d in zip(paths, out, strict=True))


@dataclass
class WavingRecording:
    """What ``read_waving_data`` found: the latency input, the probe, and the account of every frame."""

    data: WavingData
    sensor: ProbeSensor
    paths: tuple[Path, ...]
    rejected: Counter[str] = field(default_factory=Counter)  # frames without a usable blob, by reason
    integrity_problems: tuple[str, ...] = ()
    recorded_camera_latency_us: float = 0.0  # what the recording's frames were mapped with
    recorded_tracker_latency_us: float = 0.0
    recorded_latency_source: str = ""

    def rejected_text(self) -> str:
        """``reason: n, reason: n`` (largest first), or ``none``."""
        return ", ".join(f"{k}: {v}" for k, v in self.rejected.most_common()) or "none"


def recorded_latencies_us(session: Any) -> tuple[float, float, str]:
    """(camera latency, tracker latency, where the camera one came from) a recording was mapped with.

    ``session``: the recording's ``writer.SessionInfo``. The camera latency is the configuration's
    explicit ``camera.latency_us`` when it set one, else the attached calibration's [timing] latency, else 0.
    """
    cfg = session.config

    def number(key: str) -> float | None:
        v = cfg.get(key)
        if v in (None, "", "None"):
            return None
        try:
            return float(v)
        except ValueError:
            raise RecordingCollectionError(f"the recording's config.{key} = {v!r} is not a number") from None

    tracker_us = number("tracker.latency_us") or 0.0
    cam_us = number("camera.latency_us")
    if cam_us is not None:
        return cam_us, tracker_us, "the recording's configuration (camera.latency_us)"
    for name, _media, data in session.attachments:
        if name == "calibration.toml":
            import tomllib

            from bighand_capture.calibration.file import Calibration, CalibrationFileError

            try:
                cal = Calibration.from_dict(tomllib.loads(data.decode()), source="calibration.toml attachment")
            except (CalibrationFileError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
                raise RecordingCollectionError(f"the recording's calibration.toml attachment: {exc}") from None
            if cal.timing is None:
                return 0.0, tracker_us, "the recording's calibration (no [timing]: 0)"
            return cal.camera_latency_ns(tracker_us) / 1000.0, tracker_us, "the recording's calibration.toml [timing]"
    return 0.0, tracker_us, "none recorded (0)"


def read_waving_data(
    paths: Path | str | Sequence[Path | str],
    sensor: str,
    *,
    image_size: tuple[int, int] | None = None,
    band_mm: float = BLOB_BAND_MM,
    min_pixels: int = 4,
    progress: Callable[[str, int, int | None], None] | None = None,
) -> WavingRecording:
    """The latency calibration's input from a recording: every healthy probe record, every frame's blob.

    The blob is the nearest one within ``band_mm`` (``latency.probe_blob``); a frame whose blob touches the
    image border, or that is corrupt, of another size than ``image_size``, undecodable or without a blob, gets
    none (NaN) and is counted with its reason. Raises like ``collect_from_recording``.
    """
    reader = RecordingReader(paths)
    session = reader.read_session()
    probe = resolve_sensor(sensor, dict(session.config))
    sc = _scan(reader, probe, progress)
    cam_us, trk_us, source = recorded_latencies_us(session)
    frames = sc.frames
    index = {f.key: i for i, f in enumerate(frames)}
    uv = np.full((len(frames), 2), np.nan)
    depth_mm = np.full(len(frames), np.nan)
    rejected: Counter[str] = Counter()
    wanted = set()
    for f in frames:
        why = _unusable(f, image_size)
        if why is not None:
            rejected[why] += 1
        else:
            wanted.add(f.key)
    for n, (key, depth) in enumerate(_images(reader, wanted, rejected), start=1):
        i = index[key]
        blob = probe_blob(depth, frames[i].depth_scale_m, band_mm=band_mm, min_pixels=min_pixels)
        if isinstance(blob, str):
            rejected[blob] += 1
        else:
            uv[i] = blob[:2]
            depth_mm[i] = blob[2]
        if progress is not None and n % 16 == 0:
            progress("images", n, len(wanted))
    healthy = sc.healthy
    data = WavingData(sc.rec_cap[healthy], sc.rec_pos[healthy], np.array([f.capture_ns for f in frames], dtype=np.int64),
                      uv, depth_mm)  # fmt: skip
    return WavingRecording(data=data, sensor=probe, paths=tuple(reader.paths), rejected=rejected,
                           integrity_problems=tuple(reader.problems()), recorded_camera_latency_us=cam_us,
                           recorded_tracker_latency_us=trk_us, recorded_latency_source=source)  # fmt: skip
