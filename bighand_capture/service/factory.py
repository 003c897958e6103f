"""Build a running service from a validated config: devices, processor, recorder factory, pipeline.

``build_service`` is shared by ``run`` (hardware or mock, per ``[devices]``), ``demo`` (mock, fast, no
loop) and the end-to-end tests; only the device layer differs between them.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from bighand_capture.calibration.file import Calibration
from bighand_capture.hand.shape import HandShape
from bighand_capture.protocol.service import ProtocolService
from bighand_capture.service.config import Config
from bighand_capture.devices.conventions import resolve_conventions
from bighand_capture.service.daemon import Service
from bighand_capture.devices.sources import DepthSource, TrackerSource
from bighand_capture.devices.mock import MockWorld
from bighand_capture.service.pipeline import MERGE_STALL_NS, Pipeline
from bighand_capture.calibration.live_latency import LiveLatencySettings
from bighand_capture.service.processing import FrameProcessor, ProcessorSettings
from bighand_capture.service.recorder import SessionRecorder
from bighand_capture.service.sessions import SessionInfo
from bighand_capture.timing.preroll import preroll_span_ns
from drivers.trakstar.types import RecordFormat

log = logging.getLogger(__name__)


def processor_settings(config: Config) -> ProcessorSettings:
    """The processor's view of the config (replay overrides parts of it)."""
    return ProcessorSettings(
        sensor_ports={n: (m.unit, m.port) for n, m in config.tracker.sensors.items()},
        units=tuple(range(len(config.tracker.units))),
        measurement_rate_hz=config.tracker.measurement_rate_hz,
        tracker_latency_ns=int(config.tracker.latency_us * 1000),
        # unset: the calibration file's [timing] latency (FrameProcessor.camera_latency)
        camera_latency_ns=None if config.camera.latency_us is None else int(config.camera.latency_us * 1000),
        camera_warmup_ns=int(config.camera.clock_warmup_s * 1e9),
        # a pre-roll shorter than the warm-up could never carry a locked camera clock into a recording
        clock_preroll_ns=preroll_span_ns(int(config.camera.clock_warmup_s * 1e9)),
        sync_mode=config.sync.mode,
        bound_ns=int(config.sync.bound_us * 1000),
        live_latency=LiveLatencySettings(threshold_us=config.camera.live_latency_threshold_us)
        if config.camera.live_latency else None,
    )


def unit_ports(config: Config, unit: int) -> tuple[int, ...]:
    """The sensor ports streaming on ``unit`` (from the S1..S6 mapping)."""
    return tuple(sorted(m.port for m in config.tracker.sensors.values() if m.unit == unit))


@dataclass
class Built:
    """A built service and the parts tests and the demo reach into."""

    service: Service
    pipeline: Pipeline
    processor: FrameProcessor
    world: MockWorld | None


def build_devices(config: Config, *, pace: str | None = None, loop: bool | None = None,
                  usb_backend: Any = None, v4l2_os_layer: Any = None,
                  ) -> tuple[list[TrackerSource], DepthSource, MockWorld | None]:
    """The device layer: mocks playing a session, or the real drivers.

    ``usb_backend`` / ``v4l2_os_layer`` (real mode only) replace the lowest layer of the real drivers: the
    pyusb backend of the USB trakSTAR units and the V4L2 reader's system calls (None: real hardware)."""
    fmt = RecordFormat[config.tracker.record_format]
    if config.devices.mode == "mock":
        mk = config.devices.mock
        assert mk.session is not None
        world = MockWorld(mk.session, pace=pace or mk.pace, loop=mk.loop if loop is None else loop)
        trackers = [world.tracker(u, fmt, unit_ports(config, u), config.tracker.records_per_s,
                                  resolve_conventions(config, world.session_metadata, u))
                    for u in range(len(config.tracker.units))]
        return trackers, world.camera(float(config.camera.fps)), world
    from bighand_capture.devices.hardware import build_hardware_devices

    trackers, camera = build_hardware_devices(config, fmt, usb_backend=usb_backend, v4l2_os_layer=v4l2_os_layer)
    return trackers, camera, None


def warm_up_codecs() -> None:
    """Compile the depth codecs (numba) now, not at the first ``record start``: loading or compiling them
    takes seconds, which a control request must not wait for. The writer's own warm-up (``codecs.warm_up``:
    every codec, the preview, read-only frames and bytes payloads) is the one run here, so a record start
    compiles nothing more."""
    from bighand_capture.recording.codecs import warm_up

    warm_up()


def build_service(config: Config, shape: HandShape, calibration: Calibration, *, pace: str | None = None,
                  loop: bool | None = None, control: bool = True,
                  disk_free_bytes: Callable[[Path], int] | None = None,
                  open_file: Callable[[Path], Any] | None = None,
                  trackers: list[TrackerSource] | None = None, camera: DepthSource | None = None,
                  usb_backend: Any = None, v4l2_os_layer: Any = None, session_preroll: bool = True,
                  merge_stall_ns: int = MERGE_STALL_NS) -> Built:
    """Wire devices -> pipeline -> service for ``config`` (devices may be passed in by tests).

    ``usb_backend`` / ``v4l2_os_layer``: see ``build_devices`` (None: real hardware). ``session_preroll``:
    mock devices start the clocks from their session's clock pre-roll (False: a cold start).
    ``merge_stall_ns``: see ``pipeline.MERGE_STALL_NS`` (tests of bit-for-bit replay under load raise it)."""
    world = None
    if trackers is None or camera is None:
        trackers, camera, world = build_devices(config, pace=pace, loop=loop, usb_backend=usb_backend,
                                                v4l2_os_layer=v4l2_os_layer)
    clock_ns = world.now_ns if world is not None else time.monotonic_ns
    processor = FrameProcessor(processor_settings(config), shape, calibration)
    lat_ns, lat_source = processor.camera_latency()
    if calibration.timing is None and config.camera.latency_us is None:
        log.warning("camera latency 0 us: %s", calibration.timing_note)
    else:
        log.info("camera latency %.1f us from %s", lat_ns / 1000.0, lat_source)
    rc = config.recording

    def devices_info() -> dict[str, str]:
        """What the devices say about themselves now (a real unit's self-test finishes after start-up)."""
        out: dict[str, str] = {}
        for src in [*trackers, camera]:
            for k, v in src.info().items():
                out[f"{src.name}.{k}"] = str(v)
        return out

    # The attachments are the files the pipeline actually runs with, read once now (next to when the caller
    # loaded ``shape``/``calibration``), not re-read at each record start: an edited hand file or config that
    # was not reloaded must not be attached to a recording annotated with the old one (replay uses them).
    # A SIGHUP that loads a new model replaces hand.toml/calibration.toml when the model is applied
    # (Service.record_start); config.toml stays the start-up one, which the pipeline keeps running with.
    model_files: dict[str, bytes] = {}
    for name, path in (("hand.toml", config.hand.shape), ("calibration.toml", config.hand.calibration),
                       ("config.toml", config.source)):
        if path is not None and Path(path).is_file():
            model_files[name] = Path(path).read_bytes()

    def recorder_factory(session: SessionInfo) -> SessionRecorder:
        attachments = [(name, "application/toml", data) for name, data in model_files.items()]
        return SessionRecorder(
            session, compression=rc.compression, depth_codec=rc.depth_codec, rotate_duration_s=rc.rotate_duration_s,
            rotate_size_mb=rc.rotate_size_mb, min_free_disk_mb=rc.min_free_disk_mb,
            fsync_interval_s=rc.fsync_interval_s, chunk_max_duration_ms=rc.chunk_max_duration_ms,
            queue_capacity=config.queues.writer_messages,
            calibration=processor.calibration, attachments=attachments, devices=devices_info(), config=config.to_dict(),
            clock_ns=clock_ns, disk_free_bytes=disk_free_bytes, open_file=open_file,
            live_tap=pipeline.live,  # the live view (or None), as it is when the recording starts
            realtime_offset_ns=None if world is None or world.pace == "realtime" else time.time_ns() - clock_ns(),
        )

    pipeline = Pipeline(trackers, camera, processor, recorder_factory, sync_queue_capacity=config.queues.sync_items,
                        clock_ns=clock_ns, status_interval_s=config.service.status_interval_s,
                        n_units=len(config.tracker.units), merge_stall_ns=merge_stall_ns,
                        initial_preroll=world.clock_preroll if world is not None and session_preroll else None)
    if config.live.enabled:
        from bighand_capture.live.server import LiveServer  # foxglove-sdk: the optional ``live`` extra

        pipeline.live = LiveServer(config.live, lambda: processor.calibration, clock_ns=clock_ns)
    # the capture protocol's coverage (docs/PROTOCOL.md), kept beside the recordings
    pipeline.protocol = ProtocolService(config.recording.directory, mirror=lambda: processor.shape.mirror)
    service = Service(config, pipeline, control=control, warm_up=warm_up_codecs)
    service.model_files = model_files  # the same dict: record_start updates it when a reloaded model applies
    return Built(service, pipeline, processor, world)


def with_overrides(config: Config, *, recording_dir: Path | None = None, socket: Path | None = None) -> Config:
    """A copy of ``config`` with the recording directory and/or control socket replaced (demo, tests)."""
    if recording_dir is not None:
        config = replace(config, recording=replace(config.recording, directory=recording_dir))
    if socket is not None:
        config = replace(config, control=replace(config.control, socket=socket))
    return config

