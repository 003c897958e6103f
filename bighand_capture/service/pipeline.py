"""The capture pipeline of DESIGN.md 2: a reader thread per device, one sync+IK thread, the writer.

::

    TrackerSource(unit 0) --DeviceThread--\\                         /--> Recorder (writer thread, MCAP)
    TrackerSource(unit 1) --DeviceThread---+--> sync_in queue --> SyncThread (Processor: timing, sync, IK)
    DepthSource           --DeviceThread--/            \\--raw bytes & frames straight to the Recorder

Rules kept here:

- A device thread never blocks on anything but its device: its puts into the bounded queues are
  non-blocking and a refused put is counted (per device and per queue) and shown in the status.
- Raw data (every transport read, every depth frame) goes to the recorder from the reader thread, so a
  recording is replayable even if the sync thread falls behind.
- Every thread is stopped by ``stop()``; the recorder is closed (file finished with summary and index)
  before ``stop()`` returns.
- The sync thread merges the devices' items by arrival time (``merge.ArrivalMerger``), not by the
  order the scheduler delivered them, and every record start/stop begins a new *epoch*: items are tagged
  with the epoch they were read in, a recording takes exactly its epoch's raw items and results, and the
  sync thread restarts timing, sync and IK at each epoch (mock tracker decoders restart too). So a
  recording's annotations depend only on what the recording holds, and ``replay`` reproduces them bit
  for bit (tests/e2e: a recording started and stopped mid-stream).

The pieces that do the work are injected: ``Processor`` (timing + sync + IK, see processing.py) and a
recorder factory (see recorder.py), so tests can run the pipeline with fakes and ``demo``/``run`` run it
with the real modules; only the device layer differs between ``run`` on hardware and the demo.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from bighand_capture.devices.sources import (
    DepthSource,
    DeviceDisconnected,
    DeviceError,
    DeviceNotFound,
    EndOfSession,
    TrackerChunk,
    TrackerSource,
)
from bighand_capture.service.merge import ArrivalMerger
from bighand_capture.service.queues import BoundedQueue
from bighand_capture.service.sessions import SessionInfo
from bighand_capture.service.status import RateMeter
from bighand_capture.timing.preroll import ClockPreroll
from drivers.depth.frame import DepthFrame, FrameFlags
from drivers.trakstar.types import SensorFlags

log = logging.getLogger(__name__)

# Stream time a silent device may hold the merge back (ArrivalMerger.stall_ns). Live, a reader thread starved
# longer than this by the scheduler is taken for stalled: its items are then released late (counted in the
# status as queues.sync.late) and a replay, which merges strictly by arrival, can differ for those frames.
# Tests of bit-for-bit replay on a loaded machine pass a larger value.
MERGE_STALL_NS = 100_000_000

ClockNs = Callable[[], int]
RECENT_NS = 10_000_000_000  # "recent" window of the status (drops in the last 10 s)
SYNC_WAIT_S = 0.1  # longest wait of the sync loop for input (its heartbeat turns at least this often)


class Processor(Protocol):
    """Timing + sync + IK: fed tracker chunks and depth frames in arrival order, emits frame results."""

    def add_tracker(self, chunk: TrackerChunk) -> list[Any]:
        """Take a unit's decoded records; return frame results that became decidable."""

    def add_depth(self, frame: DepthFrame) -> list[Any]:
        """Take a depth frame; return frame results that became decidable."""

    def flush(self) -> list[Any]:
        """Decide every pending frame (end of stream)."""

    def clock_preroll(self) -> ClockPreroll:
        ...

    def warm_clocks(self, preroll: ClockPreroll) -> None:
        ...

    def reset(self) -> None:
        """Forget all state (a recording starts)."""

    def status(self) -> dict[str, Any]:
        """The ``timing``, ``sync``, ``ik`` and ``sensors`` sections of the status."""


class Recorder(Protocol):
    """One open recording (a session): non-blocking puts, its own writer thread."""

    def put_tracker_raw(self, chunk: TrackerChunk) -> bool: ...
    def put_depth(self, frame: DepthFrame) -> bool: ...
    def put_results(self, results: list[Any]) -> bool: ...
    def put_status(self, status: dict[str, Any]) -> bool: ...
    def put_clock_preroll(self, capture_ns: int, preroll: ClockPreroll) -> bool: ...
    def put_marker(self, capture_ns: int, text: str) -> bool: ...
    def put_log(self, capture_ns: int, level: str, text: str, name: str = "service") -> bool: ...
    def close(self, reason: str) -> dict[str, Any]: ...
    def status(self) -> dict[str, Any]: ...
    @property
    def error(self) -> str | None: ...
    # live-view topics whose messages the recorder hands the live view itself (encoded once, for both)
    live_topics: frozenset[str]


RecorderFactory = Callable[[SessionInfo], Recorder]


@dataclass
class DeviceStats:
    """What a reader thread counts about its device."""

    state: str = "idle"  # idle | opening | streaming | disconnected | not_found | ended | stopped
    items: int = 0  # chunks (tracker) or frames (camera) delivered
    records: int = 0  # tracker records delivered (tracker only)
    drops: int = 0  # lost on the device side (records lost before, frame sequence gaps)
    reconnects: int = 0
    disconnects: int = 0
    gaps: int = 0  # time gaps no lost item explains: camera stalls (FrameFlags.STALLED_BEFORE), tracker streams restarted
    longest_gap_ns: int = 0
    overflow: int = 0  # items this reader could not hand on (a full queue)
    last_error: str | None = None
    rate: RateMeter = field(default_factory=RateMeter)


class DeviceThread:
    """Reads one device in a loop and hands each item on without blocking; reconnects after an unplug.

    ``deliver(thread, item)`` tags the item with the epoch it belongs to (see :meth:`adopt_epoch`): the
    pipeline does that under the lock that also starts and stops recordings, so no item read before a
    recording's start can be queued after one read after it.
    """

    def __init__(self, source: TrackerSource | DepthSource, deliver: Callable[[DeviceThread, Any], None], *,
                 clock_ns: ClockNs = time.monotonic_ns, reconnect_delay_s: float = 0.5,
                 on_event: Callable[[str, str], None] | None = None,
                 epoch_fn: Callable[[], int] = lambda: 0) -> None:
        self.source = source
        self.deliver = deliver
        self.epoch_fn = epoch_fn
        self.epoch = 0
        self.clock_ns = clock_ns
        self.reconnect_delay_s = reconnect_delay_s
        self.on_event = on_event or (lambda level, text: None)
        self.stats = DeviceStats()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"reader-{source.name}", daemon=True)
        self.ended = threading.Event()  # set when the source ended (mock session over) or the thread exits
        self._drop_hist: deque[tuple[int, int, int]] = deque(maxlen=64)  # (host ns, drops, gaps), ~1/s of items
        self._unit_host_ns: dict[int, int] = {}  # tracker: host time of each unit's latest read
        self._gone_since_ns: int | None = None  # when the device was unplugged, until its next item
        self.pending_gap: str | None = None  # the gap the item being delivered ends (a /session/markers "gap")

    @property
    def name(self) -> str:
        return self.source.name

    def start(self) -> None:
        self._thread.start()

    def request_stop(self) -> None:
        self._stop.set()

    def join(self, timeout_s: float) -> bool:
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _open(self) -> bool:
        self.stats.state = "opening"
        try:
            self.source.open()
        except DeviceNotFound as exc:
            if self.stats.state != "not_found":
                self.on_event("error", f"{self.name}: {exc}")
            self.stats.state = "not_found"
            self.stats.last_error = str(exc)
            return False
        except DeviceError as exc:
            self.stats.state = "disconnected"
            self.stats.last_error = str(exc)
            return False
        self.stats.state = "streaming"
        return True

    def _run(self) -> None:
        first = True
        try:
            while not self._stop.is_set():
                if self.stats.state not in ("streaming",):
                    if not first:
                        if self._stop.wait(self.reconnect_delay_s):
                            break
                    was_disconnected = not first
                    first = False
                    if not self._open():
                        continue
                    if was_disconnected:
                        self.stats.reconnects += 1
                        self.on_event("warning", f"{self.name}: reconnected")
                e = self.epoch_fn()
                if e != self.epoch:
                    # a recording started: restart the decoder so that the first recorded read is decoded
                    # from a clean state, exactly as replay will decode it
                    rebase = getattr(self.source, "rebase", None)
                    if rebase is not None:
                        rebase()
                    self.epoch = e
                try:
                    item = self.source.read(0.2)
                except DeviceDisconnected as exc:
                    if self._gone_since_ns is None:
                        self._gone_since_ns = self.clock_ns()
                    self.stats.disconnects += 1
                    self.stats.state = "disconnected"
                    self.stats.last_error = str(exc)
                    self.on_event("error", f"{self.name}: disconnected ({exc}); reconnecting")
                    try:
                        self.source.close()
                    except DeviceError:
                        pass
                    continue
                except EndOfSession:
                    self.stats.state = "ended"
                    break
                if item is None:
                    continue
                self._count(item)
                self.deliver(self, item)
        except Exception as exc:  # a reader bug: report loudly, the service's status turns red
            log.exception("%s reader failed", self.name)
            self.stats.state = "failed"
            self.stats.last_error = f"{type(exc).__name__}: {exc}"
            self.on_event("error", f"{self.name}: reader failed: {exc}")
        finally:
            try:
                self.source.close()
            except Exception:  # closing a failed device must not hide the original error
                log.debug("%s close failed", self.name, exc_info=True)
            if self.stats.state == "streaming":
                self.stats.state = "stopped"
            self.ended.set()

    def adopt_epoch(self, epoch: int, item: Any) -> Any:
        """``item`` was read in an earlier epoch than ``epoch`` (a recording started or stopped while this
        thread waited in read()): it belongs to the new one, decoded afresh like its first read. Called by
        the pipeline's delivery, under its gate."""
        redecode = getattr(self.source, "redecode", None)
        if redecode is not None:
            item = redecode(item)
        self.epoch = epoch
        return item

    def _count(self, item: Any) -> None:
        st = self.stats
        st.items += 1
        hist = self._drop_hist
        if not hist or item.host_ns - hist[-1][0] >= 1_000_000_000:  # before this item's counts: "recent" holds it
            hist.append((item.host_ns, st.drops, st.gaps))
        if self._gone_since_ns is not None:
            gap_ns, self._gone_since_ns = item.host_ns - self._gone_since_ns, None
            self._note_gap(f"{self.name}: nothing for {gap_ns / 1e6:.0f} ms (unplugged, reconnected)", gap_ns)
        if isinstance(item, TrackerChunk):
            n = len(item.records)
            st.records += n
            for r in item.records:
                if r.flags & SensorFlags.RECORDS_LOST_BEFORE:
                    st.drops += 1
            st.rate.add(item.host_ns, n)
            before_ns = self._unit_host_ns.get(item.unit)
            self._unit_host_ns[item.unit] = item.host_ns
            if item.stream_restarted and not item.stream_resumed:  # a reconnect or reconfiguration: a gap
                gap_ns = item.host_ns - before_ns if before_ns is not None else 0
                self._note_gap(f"{self.name} unit {item.unit}: stream restarted after {gap_ns / 1e6:.0f} ms "
                               "(new clock segment)", gap_ns)
        else:
            st.drops += item.dropped_before
            st.rate.add(item.host_ns, 1)
            if item.flags & FrameFlags.STALLED_BEFORE:
                gap_ns = int(item.metadata.get("stall_ns", 0))
                self._note_gap(f"{self.name}: no frame for {gap_ns / 1e6:.0f} ms before sequence {item.sequence} "
                               f"({item.dropped_before} lost): the camera stalled", gap_ns)

    def _note_gap(self, text: str, gap_ns: int) -> None:
        """A stall or a restarted stream: counted, told to the log (and the open recording's /log), and
        marked in the recording by the delivery of the item that ends it."""
        st = self.stats
        st.gaps += 1
        st.longest_gap_ns = max(st.longest_gap_ns, gap_ns)
        self.pending_gap = text
        self.on_event("warning", text)

    def status(self, now_ns: int) -> dict[str, Any]:
        st = self.stats
        src = self.source
        rate = st.rate.rate_hz(now_ns)
        if isinstance(src, TrackerSource):
            sensors = max(1, getattr(src, "sensor_count", 1))
            rate /= sensors
        state = st.state
        driver_state = getattr(src, "device_state", None)
        if state == "streaming" and driver_state is not None:
            state = driver_state() or state  # the driver reconnecting inside its own threads
        d: dict[str, Any] = {
            "name": self.name,
            "kind": "tracker" if isinstance(src, TrackerSource) else "camera",
            "state": state,
            "rate_hz": round(rate, 2),
            "expected_hz": src.expected_hz,
            "items": st.items,
            "drops": st.drops,
            "reconnects": st.reconnects,
            "disconnects": st.disconnects,
            "gaps": st.gaps,
            "longest_gap_ms": round(st.longest_gap_ns / 1e6, 1),
            "overflow": st.overflow,
            "last_error": st.last_error,
        }
        # the counts about once a second of the device's own time (sampled as items come, whoever asks for
        # status and when): what was counted in the last ~10 s is what the alert looks at
        hist = self._drop_hist
        base = next((h for h in reversed(hist) if now_ns - h[0] >= RECENT_NS), hist[0] if hist else (0, 0, 0))
        d["drops_recent"] = st.drops - base[1]  # lost in the last ~10 s: what the alert looks at
        d["gaps_recent"] = st.gaps - base[2]
        d.update(src.counters())
        return d


class _FlushRequest:
    """Posted into the sync queue: decide every pending frame now (end of a mock session), or, with an
    ``epoch``, close the current epoch (record stop): flush it, then start the next one afresh."""

    def __init__(self, epoch: int | None = None) -> None:
        self.epoch = epoch
        self.done = threading.Event()


#: the loggers whose records (INFO and above) go to the open recording's /log channel: the service's own
#: and the drivers' (a tracker reconnect, a camera error), so Foxglove's Log panel shows the take's story
LOGGED_TO_RECORDING = ("bighand_capture", "drivers")


class RecordingLogHandler(logging.Handler):
    """Every log record at INFO and above, while a recording is open, into its /log channel.

    Non-blocking (the writer's queue; a full queue counts the drop). A record logged while one is being
    put (the writer logging about its own queue) is not put again: no recursion.
    """

    WRITTEN = "bighand_in_recording"  # a record's attribute: already written to /log by Pipeline.event

    def __init__(self, pipeline: Pipeline) -> None:
        super().__init__(logging.INFO)
        self.pipeline = pipeline
        self._busy = threading.local()

    def handle(self, record: logging.LogRecord) -> bool:
        """Without the handler lock (``emit`` is thread-safe): a thread that logs while holding a lock the
        writer needs must not wait for another thread's emit, nor that one for it."""
        if record.levelno < self.level or not self.filter(record):
            return False
        self.emit(record)
        return True

    def emit(self, record: logging.LogRecord) -> None:
        rec = self.pipeline.recorder
        if rec is None or getattr(record, self.WRITTEN, False) or getattr(self._busy, "on", False):
            return
        self._busy.on = True
        try:
            rec.put_log(self.pipeline.clock_ns(), record.levelname, record.getMessage(), name=record.name)
        except Exception:  # noqa: BLE001 - logging must never break the caller
            self.handleError(record)
        finally:
            self._busy.on = False


class Pipeline:
    """All threads of a running service except the control server (which the Service owns)."""

    def __init__(self, trackers: list[TrackerSource], camera: DepthSource, processor: Processor,
                 recorder_factory: RecorderFactory, *, sync_queue_capacity: int = 8192,
                 clock_ns: ClockNs = time.monotonic_ns, status_interval_s: float = 1.0,
                 on_event: Callable[[str, str], None] | None = None, n_units: int | None = None,
                 initial_preroll: Callable[[], ClockPreroll] | None = None,
                 merge_stall_ns: int = MERGE_STALL_NS) -> None:
        self.clock_ns = clock_ns
        self.merge_stall_ns = merge_stall_ns
        # the clock history before the first item (mock devices playing a session that carries one), fed
        # to the clock models at start, before any item
        self.initial_preroll = initial_preroll
        self.processor = processor
        self.recorder_factory = recorder_factory
        self.status_interval_s = status_interval_s
        self.sync_in: BoundedQueue[Any] = BoundedQueue("sync", sync_queue_capacity)
        # merge index: tracker units 0..n-1 (a hardware source may carry several units), camera n
        self.n_trackers = n_units if n_units is not None else len(trackers)
        self.merger = ArrivalMerger(self.n_trackers + 1, merge_stall_ns)  # sync-thread only
        self._events: list[tuple[str, str]] = []
        self._event_cb = on_event
        # Epochs: each record start and stop begins a new one. Items are tagged with the epoch they were read
        # in; the recorder takes the raw items of its epoch and the results computed in it, and the sync
        # thread restarts timing/sync/IK at each epoch, so a recording holds exactly what its replay needs.
        self.epoch = 0
        self.raw_epoch = -1  # raw items of this epoch go to the open recorder
        self.results_epoch = -1  # results computed in this epoch go to the open recorder
        self._gate = threading.Lock()  # makes "record this item + queue it" atomic against record start/stop
        self._sync_epoch = 0
        # While the sync thread restarts the processor at an epoch switch (reset, then ~0.5 s of pre-roll
        # feeding), its state is half-built: status answers from the snapshot taken just before (under
        # _proc_lock, so no status read straddles the start of a switch)
        self._proc_lock = threading.Lock()
        self._proc_frozen: dict[str, Any] | None = None
        # items of an earlier epoch reaching the sync thread after a later one's: dropped. Should stay 0 (the
        # epoch is decided under the gate at delivery); counted, so that a regression shows in the status
        self.items_before_epoch = 0
        self.devices: list[DeviceThread] = [
            DeviceThread(src, self._deliver, clock_ns=clock_ns, on_event=self.event,
                         epoch_fn=self._current_epoch)
            for src in trackers
        ]
        self.camera_thread = DeviceThread(camera, self._deliver, clock_ns=clock_ns, on_event=self.event,
                                          epoch_fn=self._current_epoch)
        self.devices.append(self.camera_thread)
        self._lock = threading.RLock()  # guards recorder / session swaps
        self.recorder: Recorder | None = None
        self.session: SessionInfo | None = None
        self.last_session: dict[str, Any] | None = None
        self._stopping: dict[str, Any] | None = None  # the stop in progress (one at a time), as answered
        self._stop = threading.Event()
        self._sync_thread = threading.Thread(target=self._sync_loop, name="sync", daemon=True)
        self.results_total = 0
        self.latency_ns_window: list[int] = []  # arrival -> annotation, last N frames (bench)
        self.started_ns = clock_ns()
        self.sync_idle = threading.Event()
        self.on_results: Callable[[list[Any]], None] | None = None  # observers (demo summary, tests)
        self.live: Any = None  # the live view (live.server.LiveServer): started, fed and stopped with the pipeline
        self.protocol: Any = None  # protocol.service.ProtocolService: counts the recording's frames (coverage)
        self.sync_error: str | None = None
        # monotonic ns of the sync loop's latest turn (Service.not_alive stops the watchdog when it stalls)
        self.sync_beat_ns: int = time.monotonic_ns()
        self._log_handler = RecordingLogHandler(self)
        self.last_mark: dict[str, Any] | None = None  # the latest `mark` (the dashboard shows it)

    # -- events ---------------------------------------------------------------------------------------

    def event(self, level: str, text: str) -> None:
        """A service event: logged, kept for the status, written to the recording's log channel (whatever
        the log level: the log handler leaves these records to this method, so none is written twice)."""
        getattr(log, level if level in ("debug", "info", "warning", "error") else "info")(
            text, extra={RecordingLogHandler.WRITTEN: True})
        self._events.append((level, text))
        del self._events[:-20]
        rec = self.recorder
        if rec is not None:
            rec.put_log(self.clock_ns(), level, text)
        self.to_live("put_log", self.clock_ns(), level, text)
        if self._event_cb is not None:
            self._event_cb(level, text)

    # -- delivery (device threads; never block) -----------------------------------------------------------

    def _current_epoch(self) -> int:
        return self.epoch

    def _deliver(self, thread: DeviceThread, item: Any) -> None:
        """A reader thread's item: to the open recording (raw) and to the sync thread, tagged with its epoch.

        Under the gate (which start/stop_recording take to change the epoch): the epoch check, a rare
        re-decode and two non-blocking puts. So the items of an epoch all queue before any of the next, and
        the next recording's first tracker records follow the pre-roll's last ones without a gap.
        """
        with self._gate:
            e = self.epoch
            if e != thread.epoch:
                item = thread.adopt_epoch(e, item)
            rec = self.recorder
            recorded = False
            gap, thread.pending_gap = thread.pending_gap, None
            if gap is not None:
                self.to_live("put_marker", item.host_ns, gap, "gap")
                if rec is not None and e == self.raw_epoch:
                    rec.put_protocol_marker(item.host_ns, "gap", gap)
            if rec is not None and e == self.raw_epoch:
                if isinstance(item, TrackerChunk):
                    rec.put_tracker_raw(item)
                else:
                    recorded = rec.put_depth(item)
            live = self.live
            if live is not None and live.wanted and not isinstance(item, TrackerChunk):
                live.put_depth(item, rec.live_topics if recorded else frozenset())
            ok = self.sync_in.put((e, item))
        if not ok:
            thread.stats.overflow += 1

    # -- sync + IK thread ------------------------------------------------------------------------------

    def _sync_loop(self) -> None:
        try:
            while True:
                # heartbeat for the watchdog (Service.not_alive): set at the top of every turn; the bounded
                # wait below makes the loop turn at least every SYNC_WAIT_S even when no input comes
                self.sync_beat_ns = time.monotonic_ns()
                batch = self.sync_in.get_batch(256, SYNC_WAIT_S)
                if not batch:
                    if self._stop.is_set() and not len(self.sync_in):
                        break
                    self.sync_idle.set()
                    continue
                self.sync_idle.clear()
                for item in batch:
                    if isinstance(item, _FlushRequest):
                        if item.epoch is None:
                            self._flush_epoch()
                        elif item.epoch > self._sync_epoch:
                            # record stop: done once the recording's frames are decided and written, before
                            # the next epoch's clocks are warmed (~0.5 s the stop need not wait for)
                            self._switch_epoch(item.epoch, flushed=item.done.set)
                        item.done.set()
                        continue
                    epoch, item = item
                    if epoch != self._sync_epoch:
                        if epoch < self._sync_epoch:
                            self.items_before_epoch += 1  # read before the current epoch: not recorded
                            continue
                        self._switch_epoch(epoch)
                    if isinstance(item, TrackerChunk):
                        ready = self.merger.push(item.unit, item.host_ns, item)
                    else:
                        ready = self.merger.push(self.n_trackers, item.host_ns, item)
                    for it in ready:
                        self._process(it)
            for it in self.merger.flush():
                self._process(it)
            self._emit(self.processor.flush())
        except Exception as exc:
            log.exception("sync thread failed")
            self.sync_error = f"{type(exc).__name__}: {exc}"
            self.event("error", f"sync/IK failed: {exc}")
        finally:
            self.sync_idle.set()

    def _flush_epoch(self) -> None:
        """Process what the merger holds and decide every pending frame (its results still go to the
        recording of this epoch, as replay's end of data does)."""
        for it in self.merger.flush():
            self._process(it)
        self._emit(self.processor.flush())

    def _switch_epoch(self, epoch: int, flushed: Callable[[], None] | None = None) -> None:
        """End the current epoch and start ``epoch`` with fresh timing, sync and IK (as a replay starts),
        the clock models warmed by the pre-roll of what they saw before, which a recording of ``epoch``
        stores first (timing/preroll.py): its replay starts from the same clock state. ``flushed`` is
        called once the old epoch's results are out."""
        self._flush_epoch()
        if flushed is not None:
            flushed()
        self._sync_epoch = epoch
        self.merger = ArrivalMerger(self.n_trackers + 1, self.merge_stall_ns)
        # the sources restart their report counters at 0 in the new epoch (DeviceThread -> rebase)
        preroll = self.processor.clock_preroll().with_counters_restarted()
        rec = self.recorder
        if rec is not None and epoch == self.results_epoch:
            # queued before the feed below (~0.5 s of CPU for 30 s of observations): the readers have queued
            # the recording's first raw items already, and replay waits only so long for the pre-roll
            t = int(preroll.host_ns[-1]) if len(preroll) else self.clock_ns()
            if not rec.put_clock_preroll(t, preroll):
                self.event("warning", "the recording's clock pre-roll could not be queued: its replay will differ")
        with self._proc_lock:
            self._proc_frozen = self.processor.status()
        try:
            self.processor.reset()
            self.processor.warm_clocks(preroll)
        finally:
            with self._proc_lock:
                self._proc_frozen = None

    def _process(self, item: Any) -> None:
        if isinstance(item, TrackerChunk):
            results = self.processor.add_tracker(item)
        else:
            results = self.processor.add_depth(item)
        if results:
            self._emit(results)

    def _emit(self, results: list[Any]) -> None:
        if not results:
            return
        self.results_total += len(results)
        now = self.clock_ns()
        lat = self.latency_ns_window
        for r in results:
            arrival = getattr(r, "frame_host_ns", None)
            if arrival is not None:
                lat.append(now - arrival)
        del lat[:-4096]
        rec = self.recorder
        recorded = False
        if rec is not None and self._sync_epoch == self.results_epoch:  # not results of pre-recording items
            recorded = rec.put_results(results)
            if self.protocol is not None:
                self.protocol.observe(results, rec)
        live = self.live
        if live is not None and live.wanted:
            live.put_results(results, rec.live_topics if recorded and rec is not None else frozenset())
        if self.on_results is not None:
            self.on_results(results)

    def to_live(self, hook: str, *args: Any) -> None:
        """Hand an item to the live view if it runs and a client subscribed to something (its ``put_*``
        never block: bounded, counted); with no subscriber, one attribute test and nothing else."""
        live = self.live
        if live is not None and live.wanted:
            getattr(live, hook)(*args)

    # -- lifecycle --------------------------------------------------------------------------------------

    def start(self) -> None:
        if self.live is not None:
            self.live.start()  # first: an address in use stops the start before any thread runs
        self.started_ns = self.clock_ns()
        if self.initial_preroll is not None:
            pre = self.initial_preroll()
            if len(pre):
                self.processor.warm_clocks(pre)  # before the sync thread runs: nothing else touches it yet
                log.info("clock models started from the session's %.0f s clock pre-roll", pre.span_ns / 1e9)
        for name in LOGGED_TO_RECORDING:
            logging.getLogger(name).addHandler(self._log_handler)
        self._sync_thread.start()
        for d in self.devices:
            d.start()

    def healthy(self) -> bool:
        """True while the sync thread runs (the watchdog is fed only then: a dead pipeline gets restarted)."""
        return self._sync_thread.is_alive() and self.sync_error is None

    def devices_ended(self) -> bool:
        """True when every device thread has ended (mock sessions that do not loop)."""
        return all(d.ended.is_set() for d in self.devices)

    def wait_drained(self, timeout_s: float) -> bool:
        """Wait until every device ended and the sync queue is empty (demo, tests)."""
        deadline = time.monotonic() + timeout_s
        for d in self.devices:
            if not d.ended.wait(max(0.0, deadline - time.monotonic())):
                return False
        while len(self.sync_in) and time.monotonic() < deadline:
            self.sync_idle.wait(0.05)
        return not len(self.sync_in)

    def flush(self, timeout_s: float = 10.0, epoch: int | None = None) -> bool:
        """Have the sync thread decide every pending frame (after the devices ended); True when done."""
        if not self._sync_thread.is_alive():
            return False
        req = _FlushRequest(epoch)
        deadline = time.monotonic() + timeout_s
        while not self.sync_in.put(req):  # a full queue: wait for the sync thread to make room
            self.sync_in.overflow -= 1  # not a data loss: the request is retried
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return req.done.wait(max(0.0, deadline - time.monotonic()))

    def stop(self, timeout_s: float = 5.0) -> dict[str, Any] | None:
        """Stop readers, drain sync, finish the open recording; returns the closed session's summary."""
        for d in self.devices:
            d.request_stop()
        for d in self.devices:
            if not d.join(timeout_s):
                log.error("%s reader did not stop within %.1f s", d.name, timeout_s)
        self._stop.set()
        self.sync_in.close()
        self._sync_thread.join(timeout_s)
        summary = None
        if self.recorder is not None:
            summary = self.stop_recording("service stopped")
        for name in LOGGED_TO_RECORDING:
            logging.getLogger(name).removeHandler(self._log_handler)
        if self.live is not None:
            self.live.stop()
        return summary

    # -- recording control --------------------------------------------------------------------------------

    def start_recording(self, session: SessionInfo) -> SessionInfo:
        """Open a recorder for ``session``; raises RuntimeError when one is already open."""
        with self._lock:
            if self.recorder is not None:
                raise RuntimeError(f"already recording {self.session.subject}/{self.session.session}"
                                   if self.session else "already recording")
            rec = self.recorder_factory(session)
            if self.protocol is not None:  # ready before the recording's first frame reaches the sync thread
                self.protocol.session_started(session)
            with self._gate:
                self.raw_epoch = self.results_epoch = self.epoch + 1
                self.recorder = rec
                self.session = session
                self.epoch += 1  # items read from now on are this recording's
        self.event("info", f"recording started: {session.subject}/{session.session} ({session.mode})")
        self.to_live("put_marker", self.clock_ns(), f"{session.subject}/{session.session} ({session.mode})", "start")
        return session

    def stop_recording(self, reason: str = "record stop") -> dict[str, Any]:
        """Close the open recorder (its file finished); raises RuntimeError when not recording.

        One stop per recording: a second request while a stop is in progress (an operator's ``record stop``
        racing the automatic stop after a disk-full error) does not stop again, wait again or change the
        reason: it returns at once the stop in progress (``"stopping": true``, its ``stop_reason``). A
        failed writer's error is the reason whoever asks for the stop.
        """
        with self._lock:
            rec, sess = self.recorder, self.session
            if self._stopping is not None:
                return dict(self._stopping)
            if rec is None or sess is None:
                raise RuntimeError("not recording")
            reason = rec.error or reason
            self._stopping = sess.to_dict(self.clock_ns()) | {"stopping": True, "stop_reason": reason}
            # the sync thread finishes the recording's epoch (pending frames decided and written) before
            # the file is closed, so the recording ends exactly as its replay does; no raw item can slip
            # in behind the request
            req = _FlushRequest(self.epoch + 1)
            with self._gate:
                self.raw_epoch = -1
                self.epoch += 1  # items read from now on belong to no recording
                queued = self._sync_thread.is_alive() and self.sync_in.put(req)
        try:
            if queued:
                if not req.done.wait(10.0):
                    log.error("the sync thread did not finish the recording's last frames within 10 s")
            elif self._sync_thread.is_alive():
                log.warning("sync queue full at record stop: the last frames of the recording stay unannotated")
            with self._lock:
                self.recorder = None
                self.session = None
                self.results_epoch = -1
            reason = rec.error or reason  # the writer may have failed while the last frames were written
            sess.stopped_ns = self.clock_ns()
            sess.stop_reason = reason
            rec_summary = rec.close(reason)
            error = rec.error  # a stop on an error stays said (status alert) until the next record start
            self.to_live("put_marker", sess.stopped_ns, reason, "stop")
            if self.protocol is not None:
                self.protocol.session_stopped()
            summary = sess.to_dict() | {"writer": rec_summary, "error": error}
            self.last_session = summary
        finally:
            with self._lock:
                self._stopping = None
        log.info("recording stopped (%s): %s", reason, summary.get("file"))
        return summary

    def mark(self, text: str, at_monotonic_ns: int | None = None) -> int:
        """Write a session marker; returns its capture time (ns).

        At the current capture time, or at ``at_monotonic_ns`` (a CLOCK_MONOTONIC time on this machine:
        when the operator pressed Enter, sent by the client) mapped onto the pipeline's clock.
        """
        with self._lock:
            rec, sess = self.recorder, self.session
            if rec is None or sess is None:
                raise RuntimeError("not recording: a mark belongs to a session (record start first)")
            now = self.clock_ns()
            t = now if at_monotonic_ns is None else now - (time.monotonic_ns() - at_monotonic_ns)
            rec.put_marker(t, text)
            self.to_live("put_marker", t, text)
            sess.marks += 1
            self.last_mark = {"text": text, "into_recording_s": (t - sess.started_ns) / 1e9,
                              "session": f"{sess.subject}/{sess.session}"}
        return t

    def check_recorder(self) -> str | None:
        """If the open recorder failed (disk full, I/O error), stop it cleanly; returns the reason."""
        rec = self.recorder
        if rec is not None and rec.error and self._stopping is None:
            reason = rec.error
            self.event("error", f"recorder failed: {reason}; stopping the recording")
            try:
                self.stop_recording(reason)
            except RuntimeError:
                pass
            return reason
        return None

    # -- status ---------------------------------------------------------------------------------------------

    def processor_status(self) -> dict[str, Any]:
        """The processor's status sections (timing, sync, IK, sensors); during an epoch switch the snapshot
        taken just before it (the new epoch's state is half-built until its pre-roll is fed)."""
        with self._proc_lock:
            return self._proc_frozen if self._proc_frozen is not None else self.processor.status()

    def timing_readiness(self) -> tuple[bool, float]:
        """(every clock timing-locked, seconds of warm-up to go), from :meth:`processor_status`."""
        t = self.processor_status().get("timing", {})
        return bool(t.get("ready", False)), float(t.get("warmup_remaining_s") or 0.0)

    def status(self) -> dict[str, Any]:
        now = self.clock_ns()
        status: dict[str, Any] = {
            "devices": [d.status(now) for d in self.devices],
            "queues": {"sync": self.sync_in.stats() | {"held_for_merge": len(self.merger), "late": self.merger.late,
                               "before_epoch_dropped": self.items_before_epoch}},
            "events": [{"level": lv, "text": t} for lv, t in self._events[-10:]],
        }
        try:
            status.update(self.processor_status())
        except Exception as exc:  # status must always answer
            status["processor_error"] = str(exc)
        if self.sync_error:
            status["sync_error"] = self.sync_error
        if self.protocol is not None:
            status["protocol"] = self.protocol.snapshot()
        rec, sess = self.recorder, self.session
        if rec is not None and sess is not None:
            r = rec.status()
            if "queue" in r:
                status["queues"]["writer"] = r["queue"]
            status["recording"] = {"active": True} | sess.to_dict(now) | r
        else:
            status["recording"] = {"active": False, "last_session": self.last_session}
        shape = getattr(self.processor, "shape", None)
        calib = getattr(self.processor, "calibration", None)
        status["model"] = {"hand_subject": getattr(shape, "subject", None), "hand_source": getattr(shape, "source", None),
                           "calibration_rms_px": getattr(calib, "rms_px", None)}
        status["last_mark"] = self.last_mark
        if self.live is not None:
            status["live"] = self.live.status()
        lat = self.latency_ns_window
        if lat:
            import numpy as np

            a = np.asarray(lat[-1024:], dtype=np.float64) / 1e6
            status["latency_ms"] = {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99))}
        return status
