"""Re-annotation from the raw channels: decode, timing, sync and IK re-run on a recording.

``replay_recording(in, out, ...)`` reads every raw tracker read and depth frame of a recording (or a
rotated set) in arrival order, decodes the bytes with the driver's decoder, and runs them through the
same ``FrameProcessor`` and ``ArrivalMerger`` as the live sync thread, then writes a new recording: the
raw channels again (so the output is replayable too), tracker samples, annotations, skeleton. With the
recording's own configuration, hand model and calibration (its attachments) the annotations come out
bit for bit as they were recorded; with ``--hand``/``--calibration``/``--sync-mode`` a session is
re-annotated without a new capture.
"""

from __future__ import annotations

import heapq
import math
import logging
import time
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Message

from bighand_capture import __version__
from bighand_capture.calibration.file import Calibration, load_calibration
from bighand_capture.hand.shape import HandShape, load_hand_shape
from bighand_capture.recording import schemas as S
from bighand_capture.recording.reader import (
    Integrity,
    RecordingError,
    RecordingReader,
    _add_error,
    decode_or_flag,
    port_flags_change,
    scan_records,
)
from bighand_capture.recording.writer import RecordingWriter, SessionInfo, WriterConfig
from bighand_capture.service.config import Config, load_config, parse_config
from bighand_capture.devices.sources import TrackerChunk
from bighand_capture.devices.conventions import recorded_conventions, recorded_mode, resolve_conventions
from bighand_capture.devices.hardware import make_unit_decoder
from bighand_capture.service.factory import processor_settings, unit_ports
from bighand_capture.service.merge import ArrivalMerger
from bighand_capture.service.processing import FrameProcessor, FrameResult, SampleBatch
from drivers.depth.frame import DepthFrame, FrameFlags, TimestampDomain
from drivers.trakstar.polled import PolledDecoder
from drivers.trakstar.types import MatrixConvention, QuaternionConvention, RecordFormat, SensorFlags

log = logging.getLogger(__name__)


PASSTHROUGH_TOPICS = (S.TOPIC_DEPTH_META, S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_DEPTH, S.TOPIC_DEPTH_PREVIEW,
                      S.TOPIC_CALIBRATION, S.TOPIC_TF, S.TOPIC_LOG, S.TOPIC_MARKERS, S.TOPIC_STATUS)
_NO_IMAGE = np.zeros((0, 0), dtype=np.uint16)


class _PassthroughWriter(RecordingWriter):
    """The recording writer plus one item kind: an already-serialised message copied verbatim.

    Replay copies the depth images, calibration, transforms, markers and logs of the input as they are
    (decoding and re-encoding every depth image would cost most of the replay's time). Uses the writer's
    internal ``_add``; recording/writer.py could offer this as a public ``put_encoded`` (asked for).
    """

    def put_encoded(self, topic: str, log_time_ns: int, data: bytes) -> bool:
        return self._put("encoded", (topic, int(log_time_ns), data))

    def _on_encoded(self, topic: str, log_time_ns: int, data: bytes) -> None:
        self._add(topic, log_time_ns, data)


#: how long into a recording replay holds its raw items back waiting for the clock pre-roll: the sync
#: thread queues it when it reaches the recording's first item, while the readers queue that item's raw
#: bytes at once, so the pre-roll lands in the file as late as the sync thread's backlog (its queue holds
#: 8192 items, ~5 s of input); the reorder window alone (2 s) would let the first reads through before it
PREROLL_WAIT_NS = 10_000_000_000


def _iter_input(reader: RecordingReader, reorder_window_ns: int = 2_000_000_000,
                preroll_wait_ns: int = PREROLL_WAIT_NS,
                images: dict[int, tuple[int, str, Any, Integrity]] | None = None) -> Any:
    """Raw reads, commands, depth metadata (no image decoding) and passthrough messages, by arrival time.

    Yields ("read", unit, arrival_ns, data, transport), ("command", unit, sent_ns, data) -- sorted before a
    read of the same ns --, ("depth", meta, log_time), ("port_flags", TrackerPortFlags
    message) -- sorted before the read of its unit arriving at its ``before_read_ns``, whatever the order of
    the messages in the file --, ("preroll", ClockPreroll message)
    at once when the file has one (it precedes the reads and frames it must be applied before: they
    wait in the heap), and ("copy", topic, log_time, data)
    for every message the output keeps verbatim (raw batches, commands, depth, calibration, transforms,
    logs, markers, status, the pre-roll, the port flags); messages are written batched, so a heap
    reorders them within ``reorder_window_ns`` (as ``RecordingReader.iter_raw`` does), and within
    ``preroll_wait_ns`` of the first arrival until the pre-roll has come (see PREROLL_WAIT_NS). This is the
    only pass over the messages: ``reader.integrity`` is filled here (``reader.problems()`` after it).
    """
    # (arrival ns, 0 for a flag change / 1 for the rest, file order, event): a flag change comes before the
    # read it was recorded for (same arrival ns), which its message precedes in the file anyway
    heap: list[tuple[int, int, int, tuple[Any, ...]]] = []
    seq = 0
    first_arrival: int | None = None
    waiting = True  # for the pre-roll: until it comes, or preroll_wait_ns of arrivals have gone by
    reader.integrity = []
    for path in reader.paths:
        integ = Integrity(path)
        reader.integrity.append(integ)
        channels: dict[int, tuple[str, str]] = {}
        for rec in scan_records(path, integ):
            if isinstance(rec, Channel):
                channels[rec.id] = (rec.topic, rec.message_encoding)
                continue
            if not isinstance(rec, Message):
                continue
            topic, encoding = channels.get(rec.channel_id, (None, ""))
            if topic is None:
                _add_error(integ, f"message on unknown channel id {rec.channel_id}")
                continue
            try:
                cls = S.message_class_for(topic)
            except KeyError:
                continue  # not a channel of ours: neither replayed nor copied
            # an invalid message (or one of another encoding) is flagged, counted and skipped, not copied
            msg = decode_or_flag(integ, topic, rec.log_time, rec.data, encoding, cls)
            if msg is None:
                continue
            latest = None
            if topic.startswith("/tracker/unit") and topic.endswith("/raw"):
                yield ("copy", topic, rec.log_time, rec.data)  # the output keeps the raw bytes as recorded
                off = 0
                data = msg.data
                if len(msg.arrival_ns) != len(msg.read_length) or sum(msg.read_length) != len(data):
                    raise ReplayError(f"{path}: a {topic} batch is inconsistent (reads {len(msg.arrival_ns)}, "
                                      f"lengths {len(msg.read_length)}, {len(data)} bytes)")
                for arrival, n in zip(msg.arrival_ns, msg.read_length, strict=True):
                    heapq.heappush(heap, (arrival, 1, seq, ("read", msg.unit, arrival, data[off: off + n],
                                                            msg.transport)))
                    seq += 1
                    off += n
                    latest = arrival
            elif topic.startswith("/tracker/unit") and topic.endswith("/commands"):
                yield ("copy", topic, rec.log_time, rec.data)
                # before a read of the same ns: a command is written before the read that answers it
                heapq.heappush(heap, (msg.sent_ns, 0, seq, ("command", msg.unit, msg.sent_ns, bytes(msg.data))))
                seq += 1
            elif topic.startswith("/tracker/unit") and topic.endswith("/port_flags"):
                yield ("copy", topic, rec.log_time, rec.data)
                try:
                    change = port_flags_change(msg, path, topic)
                except RecordingError as exc:
                    raise ReplayError(str(exc)) from None
                heapq.heappush(heap, (change.before_read_ns, 0, seq, ("port_flags", change)))
                seq += 1
            elif topic == S.TOPIC_CLOCK_PREROLL:
                yield ("copy", topic, rec.log_time, rec.data)
                yield ("preroll", msg)
                waiting = False
            elif topic in PASSTHROUGH_TOPICS:
                yield ("copy", topic, rec.log_time, rec.data)
                if images is not None and topic in (S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_DEPTH):
                    _keep_image(images, topic, msg, integ, rec.log_time)
                if topic == S.TOPIC_DEPTH_META:
                    meta = msg
                    heapq.heappush(heap, (meta.host_ns, 1, seq, ("depth", meta, rec.log_time)))
                    seq += 1
                    latest = meta.host_ns
            if latest is not None:
                if first_arrival is None:
                    first_arrival = latest
                if waiting and latest - first_arrival >= preroll_wait_ns:
                    waiting = False
                window = preroll_wait_ns if waiting else reorder_window_ns
                while heap and heap[0][0] < latest - window:
                    yield heapq.heappop(heap)[3]
    while heap:
        yield heapq.heappop(heap)[3]


#: how long replay --live-latency holds a depth image for its metadata's turn (the heap holds items for
#: at most PREROLL_WAIT_NS plus the reorder window); an older one has no metadata and is let go
_HOLD_IMAGE_NS = PREROLL_WAIT_NS + 5_000_000_000


def _keep_image(images: dict[int, tuple[int, str, Any, Integrity]], topic: str, msg: Any, integ: Integrity,
                log_time: int) -> None:
    """Hold one depth image, still encoded, for replay's live latency estimate, keyed by its sequence (a
    RawImage, which has none, by its log time: its metadata's), until its metadata is replayed."""
    key = int(msg.sequence) if topic == S.TOPIC_DEPTH_COMPRESSED else -int(log_time) - 1
    images[key] = (int(log_time), topic, msg, integ)
    while images:
        first = next(iter(images))
        if images[first][0] >= log_time - _HOLD_IMAGE_NS:
            break
        del images[first]


def _decode_held(held: tuple[int, str, Any, Integrity]) -> np.ndarray:
    """The image of a held depth message; a payload that does not decode is flagged in its file's
    integrity and its frame replayed without an image (the estimate counts it in ``frames_without_depth``)."""
    from bighand_capture.recording.codecs import DepthCodecError, decode_depth

    log_time, topic, msg, integ = held
    try:
        if topic == S.TOPIC_DEPTH_COMPRESSED:
            return decode_depth(msg.data, msg.codec, msg.width, msg.height)
        return np.frombuffer(msg.data, dtype="<u2").reshape(msg.height, msg.width)  # foxglove RawImage 16UC1
    except (DepthCodecError, ValueError) as exc:
        _add_error(integ, f"{topic} at {log_time}: image not decoded for the live latency estimate: {exc}")
        return _NO_IMAGE


def _frame_from_meta(meta: Any, images: dict[int, tuple[int, str, Any, Integrity]] | None = None,
                     log_time: int = 0) -> DepthFrame:
    """The DepthFrame the reader delivered; without its image (timing and sync need only the metadata)
    unless ``images`` holds it (replay --live-latency: by sequence, or for a RawImage by the metadata's
    ``log_time``)."""
    try:
        domain = TimestampDomain(meta.domain)
    except ValueError:
        domain = TimestampDomain.REPLAY
    image = _NO_IMAGE
    if images is not None:
        held = images.pop(int(meta.sequence), None) or images.pop(-int(log_time) - 1, None)
        if held is not None:
            image = _decode_held(held)
    return DepthFrame(depth=image, depth_scale_m=meta.depth_scale_m, width=meta.width, height=meta.height,
                      pixel_format=meta.pixel_format, device_time_ns=meta.device_time_ns if meta.has_device_time else None,
                      domain=domain, sequence=meta.sequence, host_ns=meta.host_ns, flags=FrameFlags(meta.flags),
                      dropped_before=meta.dropped_before)


class ReplayError(RuntimeError):
    """The recording cannot be replayed as asked; the message says what is missing."""


@dataclass
class ReplayResult:
    frames: int
    annotated: int
    rejected: dict[str, int]
    reads: int
    output: Path
    wall_s: float
    session_s: float
    status: dict[str, Any]

    @property
    def realtime_factor(self) -> float:
        return self.session_s / self.wall_s if self.wall_s > 0 else float("inf")


def _recording_config(reader: RecordingReader, config_path: Path | None) -> Config:
    if config_path is not None:
        return load_config(config_path)
    att = reader.attachments.get("config.toml")
    if att is None:
        raise ReplayError("the recording has no config.toml attachment (it was not made by the service): pass "
                          "--config with the configuration it was recorded with")
    src = reader.paths[0]
    return parse_config(tomllib.loads(att.decode()), source=src, base_dir=src.parent)


def _config_toml(reader: RecordingReader, config_path: Path | None, sync_mode: str | None,
                 recorded_mode: str) -> bytes:
    """The configuration the replay ran with, for the output's config.toml attachment.

    The input's own attachment (or the ``--config`` file) verbatim; with a ``--sync-mode`` override the
    document is rewritten with that mode (comments are lost), so replaying the output again runs the
    same settings it was annotated with.
    """
    data = config_path.read_bytes() if config_path is not None else reader.attachments["config.toml"]
    if sync_mode is None or sync_mode == recorded_mode:
        return data
    import tomli_w

    doc = tomllib.loads(data.decode())
    doc.setdefault("sync", {})["mode"] = sync_mode
    return tomli_w.dumps(doc).encode()


def _output_session(reader: RecordingReader, inp: Path, cfg: Config, *, config_path: Path | None,
                    sync_mode: str, hand: Path | None, calibration: Path | None, shape: HandShape,
                    calib: Calibration, conventions: dict[int, tuple[QuaternionConvention, MatrixConvention]],
                    recorded_names: dict[str, str] | None = None) -> SessionInfo:
    """The session metadata and attachments of the output: as complete as a recorded file's.

    Subject, session, mode, realtime offset and ``device.*`` come from the input, with the orientation
    conventions replay read each unit with (``device.tracker.unitN.*``, FORMAT.md); ``config.*`` is the
    configuration replay ran with (flattened as the recorder does) plus ``replay.*`` (what was re-run,
    from what); the attachments are the config, hand model and calibration it ran with, and every other
    attachment of the input. So the output replays again, to the same annotations. ``recorded_names``
    (keys ``source``, ``hand``, ``calibration``) names the files as the caller knows them (a URL fetched to
    a scratch copy), so the output does not depend on where a worker staged its inputs.
    """
    from bighand_capture.service.recorder import flatten

    info = SessionInfo.from_metadata(reader.metadata.get("session", {}))
    config = flatten(cfg.to_dict())
    config["sync.mode"] = sync_mode
    if config_path is None and "source" in info.config:  # the attachment is that file: name it, not the input
        config["source"] = info.config["source"]
    config.update({"replay.source": str(inp), "replay.sync_mode": sync_mode,
                   "replay.hand": str(hand or "attachment"), "replay.calibration": str(calibration or "attachment")})
    for key, name in (recorded_names or {}).items():
        config[f"replay.{key}"] = name
    ran_with = {"config.toml": _config_toml(reader, config_path, sync_mode, cfg.sync.mode),
                "hand.toml": shape.to_toml().encode(), "calibration.toml": calib.to_toml().encode()}
    others = [(name, "application/octet-stream", data) for name, data in reader.attachments.items()
              if name not in ran_with]
    # the conventions each unit was read with, where they are not what the input's metadata already says
    # (an override): the output then resolves to the same ones (recorded_conventions, FORMAT.md)
    meta = reader.metadata.get("session", {})
    devices = dict(info.devices)
    for u, (q, m) in conventions.items():
        if (q, m) != recorded_conventions(meta, u):
            devices[f"tracker.unit{u}.quaternion_convention"] = q.value
            devices[f"tracker.unit{u}.matrix_convention"] = m.value
    return replace(info, software_version=__version__, config=config, devices=devices,
                   attachments=[(name, "application/toml", data) for name, data in ran_with.items()] + others)


def _attachment_or_file(reader: RecordingReader, name: str, override: Path | None, loader: Any, parser: Any,
                        fallback: Path | None) -> Any:
    if override is not None:
        return loader(override)
    att = reader.attachments.get(name)
    if att is not None:
        return parser(tomllib.loads(att.decode()), source=f"{reader.paths[0]}:{name}")
    if fallback is not None and fallback.is_file():
        return loader(fallback)
    option = "--hand" if name == "hand.toml" else "--calibration"
    raise ReplayError(f"the recording has no {name} attachment and the config's file is missing: pass {option} FILE")


def replay_recording(input_path: str | Path, output_path: str | Path, *, hand: Path | None = None,
                     calibration: Path | None = None, sync_mode: str | None = None, config: Path | None = None,
                     compression: str = "lz4", quaternion_convention: str | None = None,
                     matrix_convention: str | None = None, recorded_names: dict[str, str] | None = None,
                     live_latency: bool = False) -> ReplayResult:
    """Re-run decode, timing, sync and IK on ``input_path``'s raw channels; write ``output_path``.

    ``live_latency``: decode every depth image too and recompute the live residual-latency estimate
    (``ReplayResult.status["timing"]["live_latency"]``); without it the estimate is not computed (the
    copied ``/status`` keeps the live service's).
    ``quaternion_convention`` / ``matrix_convention`` override how the units' orientation words are read
    (a file recorded before the conventions were settled: re-annotate it with the right one).
    ``recorded_names``: see ``_output_session``."""
    inp = Path(input_path)
    out = Path(output_path)
    if out.resolve() == inp.resolve():
        raise ReplayError(f"--out {out} is the input file: write the re-annotation to a new file")
    reader = RecordingReader(inp)
    # metadata and attachments: the writer puts them before the first message (one pass over the
    # messages is then enough); a file written otherwise gets the full pass it used to
    reader.load_head()
    if "session" not in reader.metadata:
        for _ in reader.iter_encoded(["/session/markers"]):
            pass
    cfg = _recording_config(reader, config)
    shape: HandShape = _attachment_or_file(reader, "hand.toml", hand, load_hand_shape, HandShape.from_dict, cfg.hand.shape)
    calib: Calibration = _attachment_or_file(reader, "calibration.toml", calibration, load_calibration,
                                             Calibration.from_dict, cfg.hand.calibration)
    settings = processor_settings(cfg)
    if sync_mode is not None:
        settings = replace(settings, sync_mode=sync_mode)
    if not live_latency:
        settings = replace(settings, live_latency=None)
    elif settings.live_latency is None:
        raise ReplayError("--live-latency: the configuration sets camera.live_latency = false")
    images: dict[int, tuple[int, str, Any, Integrity]] | None = {} if live_latency else None
    processor = FrameProcessor(settings, shape, calib)
    fmt = RecordFormat[cfg.tracker.record_format]
    n_units = len(cfg.tracker.units)
    meta = reader.metadata.get("session", {})
    conventions = {}
    for u in range(n_units):
        q, m = resolve_conventions(cfg, meta, u)
        conventions[u] = (QuaternionConvention(quaternion_convention) if quaternion_convention else q,
                          MatrixConvention(matrix_convention) if matrix_convention else m)
    try:
        polled = {u: recorded_mode(meta, u) == "poll" for u in range(n_units)}
    except ValueError as exc:
        raise ReplayError(f"{inp}: {exc}") from None
    decoders = {u: make_unit_decoder(fmt, u, unit_ports(cfg, u), conventions[u][0], conventions[u][1], polled=polled[u])
                for u in range(n_units)}
    resumed: dict[int, bool] = {}  # per unit: its next read starts a resumed stream (port flags said so)
    sent: dict[int, list[tuple[int, bytes]]] = {u: [] for u in range(n_units)}  # commands before a polled unit's next read
    writer = _PassthroughWriter(
        # chunks closed by size alone, never by wall time: an offline output has no crash-loss bound to keep,
        # and its bytes then depend only on its input (the dataset build compares outputs by content hash)
        WriterConfig(path=out, chunk_compression=compression, min_free_bytes=0, queue_max_items=1 << 20,
                     chunk_max_duration_ms=math.inf),
        _output_session(reader, inp, cfg, config_path=config, sync_mode=settings.sync_mode, hand=hand,
                        calibration=calibration, shape=shape, calib=calib, conventions=conventions,
                        recorded_names=recorded_names),
    )
    merger = ArrivalMerger(n_units + 1)
    frames = annotated = reads = prerolls = 0
    first_ns: int | None = None
    last_ns = 0
    t0 = time.perf_counter()
    writer.start()

    put_encoded, put_records, put_annotation = writer.put_encoded, writer.put_tracker_records, writer.put_annotation

    def put(method: Any, *args: Any) -> None:
        while not method(*args):  # the queue is huge; never drop in an offline tool
            if not writer.running:
                raise ReplayError(f"the writer stopped: {writer.stats.stop_reason}")
            time.sleep(0.001)

    def handle(results: list[Any]) -> None:
        nonlocal frames, annotated
        for r in results:
            if isinstance(r, SampleBatch):
                put(put_records, r.records, r.capture_ns)
            elif isinstance(r, FrameResult):
                frames += 1
                annotated += r.annotation.joints_camera_mm is not None
                put(put_annotation, r.annotation)

    def process(item: Any) -> None:
        if isinstance(item, TrackerChunk):
            handle(processor.add_tracker(item))
        else:
            handle(processor.add_depth(item))

    try:
        for ev in _iter_input(reader, images=images):
            kind = ev[0]
            if kind == "copy":
                if not put_encoded(ev[1], ev[2], ev[3]):
                    put(put_encoded, ev[1], ev[2], ev[3])
                continue
            if kind == "preroll":
                if first_ns is not None or prerolls:
                    raise ReplayError(f"{inp}: a clock pre-roll after the recording's first items (or a second "
                                      "one): the file was not written by one recording")
                try:
                    pre = S.preroll_from_proto(ev[1])
                    processor.warm_clocks(pre)
                except ValueError as exc:
                    raise ReplayError(f"{inp}: {S.TOPIC_CLOCK_PREROLL}: {exc}") from None
                prerolls += 1
                continue
            if kind == "port_flags":
                # the driver's health flags from this read of the unit on, as live (HardwareTrackerSource)
                change = ev[1]
                if change.unit not in decoders:
                    raise ReplayError(f"port flags of unit {change.unit} but the config has {n_units} unit(s)")
                try:
                    for port, flags in change.flags.items():
                        decoders[change.unit].set_port_flags(port, SensorFlags(flags))
                except ValueError as exc:
                    raise ReplayError(f"{inp}: unit {change.unit} port flags: {exc}") from None
                if change.stream_restarted:  # the unit started a new stream at this read, as live
                    decoders[change.unit].restart_stream()
                    resumed[change.unit] = change.stream_resumed
                continue
            if kind == "command":
                _, unit, sent_ns, cmd = ev
                if unit in sent and polled[unit]:  # what a polled unit's next read answers (as live)
                    sent[unit].append((sent_ns, cmd))
                continue
            if kind == "read":
                _, unit, t, data, _transport = ev
                if unit not in decoders:
                    raise ReplayError(f"raw channel of unit {unit} but the config has {n_units} unit(s)")
                reads += 1
                dec = decoders[unit]
                if isinstance(dec, PolledDecoder):
                    before, sent[unit] = sent[unit], []
                    records = dec.feed(data, t, before)
                else:
                    records = dec.feed(data, t)
                ready = merger.push(unit, t, TrackerChunk(unit, t, data, records,
                                                          stream_resumed=resumed.pop(unit, False)))
            else:
                frame = _frame_from_meta(ev[1], images, ev[2])
                t = frame.host_ns
                ready = merger.push(n_units, t, frame)
            first_ns = t if first_ns is None else first_ns
            last_ns = max(last_ns, t)
            for it in ready:
                process(it)
        for it in merger.flush():
            process(it)
        handle(processor.flush())
    finally:
        writer.close(timeout_s=600)
    wall = time.perf_counter() - t0
    st = processor.status()
    problems = reader.problems()
    if problems:
        log.warning("input not whole: %s", "; ".join(problems))
    return ReplayResult(frames=frames, annotated=annotated, rejected={k: v for k, v in st["sync"]["rejected"].items() if v},
                        reads=reads, output=out, wall_s=wall,
                        session_s=(last_ns - (first_ns or last_ns)) / 1e9, status=st)
