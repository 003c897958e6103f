"""The live view: a Foxglove WebSocket server inside the service (foxglove-sdk), fed by the pipeline.

It publishes the channels a recording carries, with the same schemas and the same message builders
(recording/messages.py), whether or not a recording runs, so the Foxglove app shows the depth image
with the skeleton on it while sensors are fitted. It must never slow the capture:

- with no client subscribed the pipeline calls nothing here (it tests ``wanted``, the subscribed topics);
  the hooks (``put_*``, called from the camera reader, the sync thread and the main loop) only append to
  a bounded queue (``service.queues.BoundedQueue``: a full queue drops the item and counts it), and only
  when a client subscribed to a channel the item feeds;
- a frame is encoded once: while a recording runs, the writer hands the live view the bytes it has just
  written (``publish``, the writer's ``MessageTap``) for the full-resolution depth, the annotations and
  the skeletons, and the pipeline tells the hooks which topics the recording feeds, so the live thread
  does not encode them again;
- everything else costly (depth coding, protobuf) runs in the live thread, and only for channels someone
  subscribed to (``Channel.has_sinks``); the preview at most ``preview_hz``;
- the server buffers at most ``client_backlog`` messages per client and drops the oldest data message
  for a slow client (foxglove-sdk's per-client backlog), so a client that does not read holds nothing up;
  the SDK does not count those drops: ``accounting`` says what the status can count instead.

Latched channels (calibrations, /tf) are sent again to each new subscriber.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from bighand_capture.calibration.file import Calibration
from bighand_capture.live.accounting import ClientLedger, SdkOutboxReports
from bighand_capture.live.settings import LiveConfig, LiveUnavailable
from bighand_capture.recording import messages as M
from bighand_capture.recording import schemas as S
from bighand_capture.recording.codecs import DEFAULT_CODEC, DepthEncoder
from bighand_capture.service.processing import FrameResult
from bighand_capture.service.queues import BoundedQueue
from bighand_capture.service.recorder import intrinsics_k, status_state, tracker_transform
from drivers.depth.frame import DepthFrame

log = logging.getLogger(__name__)

TOPICS = (
    S.TOPIC_DEPTH_PREVIEW, S.TOPIC_DEPTH_PREVIEW_CALIBRATION, S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_DEPTH,
    S.TOPIC_CALIBRATION, S.TOPIC_TF, S.TOPIC_ANNOTATION, S.TOPIC_SKELETON, S.TOPIC_STATUS, S.TOPIC_LOG,
    S.TOPIC_MARKERS,
)
LATCHED = (S.TOPIC_CALIBRATION, S.TOPIC_DEPTH_PREVIEW_CALIBRATION, S.TOPIC_TF)
FULL_DEPTH_TOPICS = (S.TOPIC_DEPTH_COMPRESSED, S.TOPIC_DEPTH)
RESULT_TOPICS = (S.TOPIC_ANNOTATION, S.TOPIC_SKELETON)


def _foxglove() -> Any:
    try:
        import foxglove
    except ImportError as exc:  # an optional extra: say how to get it
        raise LiveUnavailable("[live] enabled = true needs foxglove-sdk: pip install 'bighand-capture[live]'") from exc
    return foxglove


class LiveServer:
    """The Foxglove WebSocket server and its publisher thread; implements the pipeline's live hooks.

    ``calibration`` returns the calibration in use (read again for each latched send, so a reloaded model
    shows); ``realtime_offset_ns`` turns capture times (CLOCK_MONOTONIC ns) into the epoch ns Foxglove shows.
    """

    def __init__(self, config: LiveConfig, calibration: Callable[[], Calibration], *,
                 clock_ns: Callable[[], int] = time.monotonic_ns, realtime_offset_ns: int | None = None) -> None:
        self.config = config
        self.calibration = calibration
        self.clock_ns = clock_ns
        self.offset_ns = time.time_ns() - clock_ns() if realtime_offset_ns is None else realtime_offset_ns
        self.queue: BoundedQueue[tuple[str, tuple]] = BoundedQueue("live", config.queue_items)
        self.published: Counter[str] = Counter()  # messages the live thread handed to the server, per topic
        self.reused: Counter[str] = Counter()  # messages the recording's writer handed over (publish), per topic
        self.wanted: frozenset[str] = frozenset()  # topics some client subscribed to (replaced, never mutated)
        self.clients = ClientLedger(lambda t: self.published[t] + self.reused[t])
        self.outbox_reports = SdkOutboxReports()
        self.invalid = 0  # items that could not be encoded (flagged in the log, counted)
        self.errors = 0  # publisher failures (logged with their traceback; the live thread goes on)
        self._encoders = {S.TOPIC_DEPTH_COMPRESSED: DepthEncoder(DEFAULT_CODEC), S.TOPIC_DEPTH: DepthEncoder("raw")}
        self._preview_period_ns = int(1e9 / config.preview_hz)
        self._next_preview_ns: int | None = None  # capture time (ns) from which the next preview is due
        self._subs: dict[str, set[int]] = {t: set() for t in TOPICS}  # topic -> subscribed client ids
        self._subs_lock = threading.Lock()
        self._resend: set[str] = set()  # latched topics a client just subscribed to
        self._stop = threading.Event()
        self._handlers: dict[str, Callable[..., None]] = {
            "depth": self._on_depth, "results": self._on_results, "status": self._on_status, "log": self._on_log,
            "marker": self._on_marker}
        self._thread: threading.Thread | None = None
        self._server: Any = None
        self._channels: dict[str, Any] = {}
        self.port: int | None = None

    # -- lifecycle ---------------------------------------------------------------------------------------

    def start(self) -> None:
        """Advertise the channels and listen on ``host:port``; raises LiveUnavailable when it cannot."""
        fg = _foxglove()
        self.outbox_reports.install(fg)
        ctx = self._ctx = fg.Context()  # the service's own: channels of other contexts (tests, a second service) stay apart
        for topic in TOPICS:
            cls = S.message_class_for(topic)
            schema = fg.Schema(name=cls.DESCRIPTOR.full_name, encoding="protobuf", data=S.schema_bytes(cls))
            self._channels[topic] = fg.Channel(topic, schema=schema, message_encoding="protobuf", context=ctx)
        c = self.config
        try:
            self._server = fg.start_server(name="bighand-capture", host=c.host, port=c.port, context=ctx,
                                           server_listener=self, message_backlog_size=c.client_backlog)
        except Exception as exc:  # foxglove raises its own error type for a taken port / bad address
            raise LiveUnavailable(f"live view: cannot listen on {c.host}:{c.port}: {exc}") from exc
        self.port = self._server.port
        self._thread = threading.Thread(target=self._run, name="live", daemon=True)
        self._thread.start()
        log.info("live view: Foxglove WebSocket server on ws://%s:%d", c.host, self.port)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the publisher thread and the server (clients are disconnected)."""
        self._stop.set()
        self.queue.close()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("live view: publisher thread did not stop within %.1f s", timeout_s)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        for ch in self._channels.values():
            ch.close()
        self.wanted = frozenset()
        self.outbox_reports.remove()

    # -- ServerListener (foxglove-sdk calls these from its own threads) ----------------------------------

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._subs_lock:
            self._subs.setdefault(channel.topic, set()).add(client.id)
            self.wanted = frozenset(t for t, c in self._subs.items() if c)
            if channel.topic in LATCHED:
                self._resend.add(channel.topic)
        self.clients.subscribe(client.id, channel.topic)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self._subs_lock:
            self._subs.get(channel.topic, set()).discard(client.id)
            self.wanted = frozenset(t for t, c in self._subs.items() if c)
        self.clients.unsubscribe(client.id, channel.topic)

    # -- hooks (capture threads; never block) ---------------------------------------------------------------

    def _put(self, kind: str, topics: tuple[str, ...], args: tuple) -> bool:
        wanted = self.wanted
        if not any(t in wanted for t in topics):
            return True  # nobody looks: nothing queued, nothing encoded
        return self.queue.put((kind, args))

    def put_depth(self, frame: DepthFrame, fed: frozenset[str] = frozenset()) -> bool:
        """A depth frame from the camera reader (the array is not modified after; not copied). ``fed``: the
        topics the recording publishes for this frame itself (``publish``): not encoded again here.

        The preview's schedule is kept here, on the camera's thread: a client that watches only the preview
        (the shipped layout) has a frame queued at the preview rate, not at the camera's."""
        wanted = self.wanted
        preview = False
        if S.TOPIC_DEPTH_PREVIEW in wanted:
            due, capture_ns = self._next_preview_ns, frame.host_ns
            if due is None or capture_ns >= due:
                # the schedule advances by whole periods (not from this frame): preview_hz on average
                period = self._preview_period_ns
                self._next_preview_ns = capture_ns + period if due is None else max(due + period, capture_ns - period)
                preview = True
        if not preview and not any(t in wanted and t not in fed for t in FULL_DEPTH_TOPICS):
            return True  # nobody looks at this frame: nothing queued, nothing encoded
        return self.queue.put(("depth", (frame, fed, preview)))

    def put_results(self, results: list[Any], fed: frozenset[str] = frozenset()) -> bool:
        """The sync thread's results; the frame results feed /hand/annotation and /hand/skeleton (``fed``:
        those the recording publishes for these results itself)."""
        topics = RESULT_TOPICS if not fed else tuple(t for t in RESULT_TOPICS if t not in fed)
        wanted = self.wanted
        if not any(t in wanted for t in topics):
            return True
        frames = [r for r in results if isinstance(r, FrameResult)]
        return self.queue.put(("results", (frames, fed))) if frames else True

    def publish(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """The recording writer's tap (its thread): the message it has just written, published as is, so
        the live view does not encode it again. Never raises into the writer (logged and counted)."""
        try:
            self._channels[topic].log(bytes(data), log_time=log_time_ns)
            self.reused[topic] += 1
        except Exception:  # the recording must never fail for the live view
            self.errors += 1
            log.exception("live view: publishing the recording's %s message failed", topic)

    def put_status(self, status: dict[str, Any]) -> bool:
        """The service status snapshot (once per status interval)."""
        return self._put("status", (S.TOPIC_STATUS,), (self.clock_ns(), status))

    def put_log(self, capture_ns: int, level: str, text: str) -> bool:
        """A service event for /log."""
        return self._put("log", (S.TOPIC_LOG,), (capture_ns, level, text))

    def put_marker(self, capture_ns: int, text: str, kind: str = "mark") -> bool:
        """A session marker (mark, start, stop) for /session/markers."""
        return self._put("marker", (S.TOPIC_MARKERS,), (capture_ns, kind, text))

    # -- publisher thread ----------------------------------------------------------------------------------------

    def _run(self) -> None:
        self._send_latched(set(LATCHED))
        while not self._stop.is_set():
            batch = self.queue.get_batch(64, 0.1)
            with self._subs_lock:
                resend, self._resend = self._resend, set()
            try:
                if resend:
                    self._send_latched(resend)
                for kind, args in batch:
                    self._handle(kind, args)
            except Exception:  # the live view must never take the service down: log, count, go on
                self.errors += 1
                log.exception("live view: publishing failed")

    def _handle(self, kind: str, args: tuple) -> None:
        try:
            self._handlers[kind](*args)
        except ValueError as exc:  # a bad frame or annotation: flagged and counted, not sent
            self.invalid += 1
            log.warning("live view: invalid %s item not published: %s", kind, exc)

    def _log(self, topic: str, data: Any, t: int) -> None:
        self._channels[topic].log(bytes(data), log_time=t)
        self.published[topic] += 1

    def _send_latched(self, topics: set[str]) -> None:
        now = self.clock_ns()
        t = now + self.offset_ns
        cal = self.calibration()
        intr = cal.intrinsics
        full = M.calibration(intr.width, intr.height, intrinsics_k(cal), list(intr.distortion))
        full.timestamp.CopyFrom(S.timestamp(t))
        if S.TOPIC_CALIBRATION in topics:
            self._log(S.TOPIC_CALIBRATION, full.SerializeToString(), t)
        if S.TOPIC_DEPTH_PREVIEW_CALIBRATION in topics:
            prev = S.downsampled_calibration(full, self.config.preview_downsample, S.CAMERA_FRAME_ID)
            self._log(S.TOPIC_DEPTH_PREVIEW_CALIBRATION, prev.SerializeToString(), t)
        if S.TOPIC_TF in topics:
            self._log(S.TOPIC_TF, M.transforms(t, [tracker_transform(cal)]), t)

    def _on_depth(self, frame: DepthFrame, fed: frozenset[str], preview: bool) -> None:
        if frame.depth.shape != (frame.height, frame.width):
            raise ValueError(f"depth frame {frame.sequence}: image {frame.depth.shape} is not "
                             f"({frame.height}, {frame.width})")
        capture_ns = frame.host_ns  # the recorder logs depth at arrival time too
        t = capture_ns + self.offset_ns
        ch = self._channels
        if S.TOPIC_DEPTH_COMPRESSED not in fed and ch[S.TOPIC_DEPTH_COMPRESSED].has_sinks():
            self._log(S.TOPIC_DEPTH_COMPRESSED, M.compressed_depth(self._encoders[S.TOPIC_DEPTH_COMPRESSED],
                                                                   frame, capture_ns), t)
        if S.TOPIC_DEPTH not in fed and ch[S.TOPIC_DEPTH].has_sinks():
            self._log(S.TOPIC_DEPTH, M.raw_depth(self._encoders[S.TOPIC_DEPTH], frame, t), t)
        if preview and ch[S.TOPIC_DEPTH_PREVIEW].has_sinks():
            self._log(S.TOPIC_DEPTH_PREVIEW, M.depth_preview(frame, t, self.config.preview_downsample), t)

    def _on_results(self, frames: list[FrameResult], fed: frozenset[str]) -> None:
        annotation = S.TOPIC_ANNOTATION not in fed and self._channels[S.TOPIC_ANNOTATION].has_sinks()
        skeleton = S.TOPIC_SKELETON not in fed and self._channels[S.TOPIC_SKELETON].has_sinks()
        for r in frames:
            ann = r.annotation
            ann.validate()
            t = ann.frame_capture_ns + self.offset_ns
            if annotation:
                self._log(S.TOPIC_ANNOTATION, S.annotation_to_proto(ann).SerializeToString(), t)
            if skeleton and ann.annotated:
                self._log(S.TOPIC_SKELETON, S.skeleton_scene_bytes(ann, t), t)

    def _on_status(self, capture_ns: int, status: dict[str, Any]) -> None:
        self._log(S.TOPIC_STATUS, M.status(capture_ns, status_state(status), status), capture_ns + self.offset_ns)

    def _on_log(self, capture_ns: int, level: str, text: str) -> None:
        t = capture_ns + self.offset_ns
        self._log(S.TOPIC_LOG, M.log(t, level, "service", text), t)

    def _on_marker(self, capture_ns: int, kind: str, text: str) -> None:
        self._log(S.TOPIC_MARKERS, M.marker(capture_ns, kind, text), capture_ns + self.offset_ns)

    # -- status ---------------------------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The ``live`` section of the service status: address, clients, subscriptions, what was sent and
        what was dropped, as far as it can be known (docs/OPERATIONS.md, "Live view"; live/accounting.py):
        ``queue.overflow`` items the live thread could not take in time (exact); ``published`` messages
        handed to the server per topic, ``reused`` of them the recording's own bytes; ``clients`` what was
        offered to each; ``sdk_outbox_full_reports`` the SDK's slow-client reports per client address
        (episodes of dropped messages, at most one per 30 s: the SDK counts no drops)."""
        with self._subs_lock:
            subs = {t: len(c) for t, c in self._subs.items() if c}
            clients = len(set().union(*self._subs.values()))
        reused = dict(self.reused)
        return {
            "address": f"{self.config.host}:{self.port}",
            "subscribed_clients": clients,
            "subscriptions": subs,
            "published": dict(self.published + Counter(reused)),
            "reused": reused,
            "clients": self.clients.snapshot(),
            "clients_gone": self.clients.clients_gone,
            "sdk_outbox_full_reports": dict(self.outbox_reports.by_client),
            "queue": self.queue.stats(),
            "invalid": self.invalid,
            "errors": self.errors,
        }
