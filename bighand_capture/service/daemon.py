"""The service process: pipeline + control server + systemd integration + signals.

``Service.run()`` is what ``bighand-capture run`` (and so systemd) executes:

1. start-up checks (checks.py) already passed (the caller runs them, to print what to fix);
2. start the pipeline threads and the control socket; sd_notify READY=1;
3. loop on the main thread: once per ``status_interval_s`` a status snapshot (to the recording, to
   systemd's STATUS=, alerts to the log), the watchdog ping, the recorder health check (disk nearly full
   or a write error stops the recording cleanly);
4. SIGTERM/SIGINT: STOPPING=1, stop readers, drain sync, finish the open file (summary + index), exit 0.
   SIGHUP: reload what can be reloaded (log level; hand model and calibration, applied at the next
   ``record start``), reopen log handlers.

The control handler runs on the control thread and only touches the pipeline through its thread-safe
entry points (start/stop recording, mark, status).
"""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from bighand_capture import __version__
from bighand_capture.service.config import Config, load_config
from bighand_capture.service.config import socket_path_for  # noqa: F401 - moved to config.py (light for the clients); kept importable here
from bighand_capture.control.socket_protocol import ControlError, ControlServer
from bighand_capture.service.pipeline import Pipeline
from bighand_capture.service.sdnotify import SdNotifier
from bighand_capture.service.sessions import (
    SessionError,
    SessionInfo,
    default_session_name,
    session_directory,
    validate_mark,
    validate_mode,
    validate_name,
)
from bighand_capture.service.status import Thresholds, assess

log = logging.getLogger(__name__)

COMMANDS = ("status", "record.start", "record.stop", "mark", "protocol")


MARK_MAX_AGE_NS = 60_000_000_000  # a client's key-press time older than this is not a key press of now


def _mark_time(value: object) -> int | None:
    """The client's CLOCK_MONOTONIC time of the key press (``at_ns``), checked: an int of this machine's
    clock, not in the future, at most a minute old. None when the client sent none (mark at arrival)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise SessionError("at_ns", f"expected an integer CLOCK_MONOTONIC time in ns, got {value!r}")
    now = time.monotonic_ns()
    if not now - MARK_MAX_AGE_NS <= value <= now:
        raise SessionError("at_ns", f"{value} is not a CLOCK_MONOTONIC time of this machine within the last "
                                    f"{MARK_MAX_AGE_NS // 10**9} s (now {now})")
    return value


MAX_HAND_TEXT_CHARS = 32_000  # a hand-shape file is ~2 kB; the control line holds 64 KiB


def _hand_from_request(value: object) -> tuple[Any, str] | None:
    """``record start``'s ``hand`` (a hand-shape file's TOML text): parsed and validated, or None."""
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip() or len(value) > MAX_HAND_TEXT_CHARS:
        raise SessionError("hand", f"expected the text of a hand-shape file (at most {MAX_HAND_TEXT_CHARS} "
                                   f"characters)")
    import tomllib

    from bighand_capture.hand.shape import HandShape, HandShapeError

    try:
        return HandShape.from_dict(tomllib.loads(value), source="record start --hand"), value
    except tomllib.TOMLDecodeError as exc:
        raise SessionError("hand", f"not valid TOML: {exc}") from None
    except HandShapeError as exc:
        raise SessionError("hand", str(exc)) from None


class Service:
    """One running capture service (a pipeline and its control socket)."""

    def __init__(self, config: Config, pipeline: Pipeline, *, notifier: SdNotifier | None = None,
                 thresholds: Thresholds = Thresholds(), control: bool = True,
                 on_reload: Callable[[Config], None] | None = None,
                 warm_up: Callable[[], None] | None = None) -> None:
        self.config = config
        self.warm_up = warm_up
        self.pipeline = pipeline
        self.notifier = notifier or SdNotifier()
        self.thresholds = thresholds
        self.on_reload = on_reload
        self.state = "starting"
        self.started_wall = time.time()
        self.started_ns = time.monotonic_ns()
        self._stop = threading.Event()
        self._reload = threading.Event()
        self.stop_reason: str | None = None
        self.control: ControlServer | None = None
        if control:
            self.control = ControlServer(config.control.socket, self.handle, mode=config.control.socket_mode,
                                         group=config.control.socket_group)
        self._last_alert_keys: set[str] = set()
        self.pending_model: tuple[Any, Any] | None = None  # (shape, calibration) loaded by SIGHUP
        # the file bytes of pending_model ({"hand.toml": ..., "calibration.toml": ...}), and of the model in use
        # (what a recording attaches; build_service shares its dict here)
        self.pending_files: dict[str, bytes] | None = None
        self.model_files: dict[str, bytes] = {}
        self._next_status = 0.0
        self._watchdog_withheld: str | None = None  # why the last tick did not ping (logged once)

    # -- control requests (control thread) ---------------------------------------------------------------

    def handle(self, request: dict[str, Any]) -> dict[str, Any]:
        """Run one control request; raises ControlError for anything the operator got wrong."""
        cmd = request["cmd"]
        allowed = {"cmd", "id"} | {
            "status": set(),
            "record.start": {"subject", "session", "mode", "force", "hand"},
            "record.stop": set(),
            "mark": {"text", "at_ns"},
            "protocol": {"subject", "mode"},
        }.get(cmd, set())
        if cmd not in COMMANDS:
            raise ControlError("unknown_command", f"{cmd!r} is not one of {', '.join(COMMANDS)}")
        extra = sorted(set(request) - allowed)
        if extra:
            raise ControlError("bad_request", f"{cmd}: unexpected field {extra[0]!r}")
        try:
            if cmd == "status":
                return self.status()
            if cmd == "protocol":
                return self.protocol_status(request.get("subject"), request.get("mode"))
            if cmd == "record.start":
                return self.record_start(request.get("subject"), request.get("session"),
                                         request.get("mode", "schemed"), force=request.get("force", False),
                                         hand=request.get("hand"))
            if cmd == "record.stop":
                try:
                    return self.pipeline.stop_recording("record stop")
                except RuntimeError as exc:
                    raise ControlError("not_recording", str(exc)) from None
            text = validate_mark(request.get("text"))
            at = _mark_time(request.get("at_ns"))
            try:
                t = self.pipeline.mark(text, at)
            except RuntimeError as exc:
                raise ControlError("not_recording", str(exc)) from None
            sess = self.pipeline.session
            return {"time_ns": t, "text": text,
                    "into_recording_s": (t - sess.started_ns) / 1e9 if sess is not None else None,
                    "session": f"{sess.subject}/{sess.session}" if sess is not None else None}
        except SessionError as exc:
            raise ControlError("bad_request", str(exc)) from None

    def record_start(self, subject: object, session: object, mode: object, *, force: object = False,
                     hand: object = None) -> dict[str, Any]:
        """Validate names and start a session; errors name the bad field.

        During a clock warm-up the start is refused with how long to wait, unless ``force`` (the take's
        frames are then timing_unlocked). ``hand``: the text of a hand-shape file (``record start --hand
        FILE`` sends it), used from this recording on (and attached to it) instead of the configured one:
        switching subjects needs no edit of the service's config. A hand model made for another subject
        than the recording's is said (a warning in the log, the recording's /log and the answer's
        ``warnings``).
        """
        if self.state != "running":
            raise ControlError("not_ready", f"the service is {self.state}")
        if not isinstance(force, bool):
            raise ControlError("bad_request", f"record.start: force must be true or false, not {force!r}")
        if not force:
            self._refuse_during_warmup()
        subject_s = validate_name("subject", subject)
        session_s = validate_name("session", session if session is not None else default_session_name())
        mode_s = validate_mode(mode)
        directory = session_directory(self.config.recording.directory, subject_s, session_s)
        if directory.exists() and any(directory.glob("*.mcap")):
            raise ControlError("session_exists", f"{subject_s}/{session_s} already has recordings in "
                                                 f"{directory}; choose another --session")
        new_hand = _hand_from_request(hand)
        sess = self.pipeline.session
        if self.pipeline.recorder is not None and sess is not None:  # before any model change: not mid-take
            raise ControlError("already_recording", f"already recording {sess.subject}/{sess.session}")
        if self.pending_model is not None:
            shape, calibration = self.pending_model
            self.pipeline.processor.set_model(shape, calibration)  # type: ignore[attr-defined]
            if self.pending_files is not None:
                self.model_files.update(self.pending_files)  # the recording attaches the model it runs with
            self.pending_model = None
            self.pending_files = None
            log.info("recording with the reloaded hand model and calibration")
        processor: Any = self.pipeline.processor
        if new_hand is not None:
            shape, text = new_hand
            processor.set_model(shape, processor.calibration)
            self.model_files["hand.toml"] = text.encode()
            log.info("hand model of subject %s from record start --hand (%s)", shape.subject, shape.source)
        warnings = []
        model_subject = getattr(getattr(processor, "shape", None), "subject", None)
        if model_subject is not None and model_subject.casefold() != subject_s.casefold():
            warnings.append(f"the hand model is for subject {model_subject!r}, not {subject_s!r}: joints will be "
                            f"wrong unless that is intended (record start --hand FILE takes the subject's)")
        info = SessionInfo(subject=subject_s, session=session_s, mode=mode_s, directory=directory,
                           started_ns=self.pipeline.clock_ns(), started_wall=time.time())
        try:
            self.pipeline.start_recording(info)
        except RuntimeError as exc:
            raise ControlError("already_recording", str(exc)) from None
        except OSError as exc:
            raise ControlError("io_error", f"cannot open the recording in {directory}: {exc}") from None
        self.notifier.status(f"recording {subject_s}/{session_s}")
        for w in warnings:
            self.pipeline.event("warning", w)
        return {**info.to_dict(), "warnings": warnings, "hand_subject": model_subject}

    def _refuse_during_warmup(self) -> None:
        """Raise ``warming_up`` naming how long to wait and which clocks, while any clock is not timing-locked.

        Why refuse rather than record: every frame of a take started now would be annotated timing_unlocked
        (its pose times outside the 20 us figure), and an operator learns that only from inspect afterwards;
        realsense-viewer and ros2 bag start at once, but they record raw streams with no timing figure to
        keep. ``--force`` records anyway (e.g. a test take), flagged as such."""
        ready, left_s = self.pipeline.timing_readiness()
        if ready:
            return
        streams = self.pipeline.processor_status().get("timing", {}).get("streams", [])
        polled = [s for s in streams if s.get("polled")]
        if polled and not left_s:
            raise ControlError("polled_timing", (
                f"{', '.join(s['name'] for s in polled)} polled (group-mode streaming does not deliver on the unit: "
                "first-contact self-test): its records are timed by their POINT round trips, "
                f"+-{max(s.get('uncertainty_us') or 0.0 for s in polled):.0f} us, not the 20 us figure, so every "
                "frame is annotated timing_unlocked (docs/HARDWARE.md); record start --force to record anyway"))
        waiting = [f"{s['name']} {math.ceil(s.get('warmup_remaining_s') or 1.0)} s" for s in streams
                   if not s.get("locked") and not s.get("polled")]
        if not any(s.get("name") == "camera" for s in streams):
            waiting.append("camera: no frame yet")
        raise ControlError("warming_up", f"the clock models are warming up: {math.ceil(left_s)} s to go ({', '.join(waiting)}); "
                                         "every frame recorded before is annotated timing_unlocked. Wait for "
                                         "'ready' in the status, or record start --force to record anyway")

    def protocol_status(self, subject: object, mode: object) -> dict[str, Any]:
        """The capture protocol's coverage and next steps (the recording subject's, or ``subject``'s saved
        coverage) for ``mode`` (default: the recording's, else schemed)."""
        proto = getattr(self.pipeline, "protocol", None)
        if proto is None:
            raise ControlError("unavailable", "this service runs without the capture protocol")
        subject_s = None if subject is None else validate_name("subject", subject)
        mode_s = None if mode is None else validate_mode(mode)
        if subject_s is None and proto.tracker is None:
            raise ControlError("bad_request", "protocol: nothing recorded since the service started; name a subject")
        try:
            return proto.snapshot(subject_s, mode_s)
        except ValueError as exc:  # a damaged coverage file: name it
            raise ControlError("bad_coverage", str(exc)) from None

    # -- status -------------------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The full status snapshot (see status.py) with alerts."""
        st = self.pipeline.status()
        now_ns = time.time_ns()
        st["service"] = {
            # when the snapshot was taken: a script that logs `status --json` lines needs it
            "time_ns": now_ns,  # CLOCK_REALTIME, ns since the epoch
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(now_ns // 10**9))
            + f".{now_ns // 1000 % 10**6:06d}Z",
            "monotonic_ns": time.monotonic_ns(),  # the recordings' capture clock
            "state": self.state,
            "version": __version__,
            "pid": os.getpid(),
            "uptime_s": (time.monotonic_ns() - self.started_ns) / 1e9,
            "devices_mode": self.config.devices.mode,
            "config": str(self.config.source) if self.config.source else None,
            "socket": str(self.config.control.socket),
            "sync_mode": self.config.sync.mode,
            "bound_us": self.config.sync.bound_us,
        }
        st["alerts"] = assess(st, self.thresholds)
        return st

    # -- lifecycle ----------------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the pipeline and the control socket; READY=1 to systemd."""
        if self.warm_up is not None:
            self.warm_up()  # e.g. JIT-compile the depth codec: READY means a record start answers at once
        # The control socket first: its lock refuses a second service before any device is opened. Until
        # the pipeline runs, clients get answers with state "starting" (record start: not_ready).
        if self.control is not None:
            self.control.start()
        try:
            self.pipeline.start()
        except BaseException:
            if self.control is not None:
                self.control.stop()
            raise
        self.state = "running"
        self.notifier.ready("running, not recording")
        log.info("service running (devices: %s, socket: %s)", self.config.devices.mode, self.config.control.socket)

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask the main loop to stop (signal handlers, tests)."""
        self.stop_reason = self.stop_reason or reason
        self._stop.set()

    def request_reload(self) -> None:
        self._reload.set()

    def install_signal_handlers(self) -> None:
        """SIGTERM/SIGINT stop, SIGHUP reloads (main thread only)."""
        signal.signal(signal.SIGTERM, lambda s, f: self.request_stop("SIGTERM"))
        signal.signal(signal.SIGINT, lambda s, f: self.request_stop("SIGINT"))
        signal.signal(signal.SIGHUP, lambda s, f: self.request_reload())

    def run_loop(self, until: Callable[[], bool] | None = None) -> None:
        """The main-thread loop: ``tick`` about every 0.25 s until stopped (signal, request, ``until()``)."""
        while not self._stop.wait(0.25):
            self.tick()
            if until is not None and until():
                self.request_stop("session ended")

    def tick(self, log_alerts: bool = True) -> None:
        """One round of housekeeping: reload if asked, recorder health (disk, write errors), watchdog
        (only while the pipeline's threads are alive), and once per status interval the status snapshot
        (to the recording, to systemd's STATUS=, new alerts to the log)."""
        if self._reload.is_set():
            self._reload.clear()
            self.reload()
        self.pipeline.check_recorder()
        why = self.not_alive()
        if why is None:
            self.notifier.watchdog()
            self._watchdog_withheld = None
        elif why != self._watchdog_withheld:
            log.error("not feeding the systemd watchdog: %s", why)
            self._watchdog_withheld = why
        now = time.monotonic()
        if now >= self._next_status:
            self._next_status = now + self.config.service.status_interval_s
            try:
                self._status_tick(log_alerts)
            except Exception:  # a status bug must not stop a capture: log it loudly and go on
                log.exception("status snapshot failed")

    def not_alive(self, now_ns: int | None = None) -> str | None:
        """Why the watchdog must not be fed, or None when every service thread proved it still runs.

        Called from the main loop, so a hung main loop stops the pings by itself. The sync/IK thread must be
        alive without error and, when the pipeline exposes its loop heartbeat (``sync_beat_ns``), must have
        turned within ``stall_limit_s``; likewise the control thread (``ControlServer.beat_ns``). A thread that
        is alive but stuck (deadlock, blocking call) so gets the service restarted, not only a dead one.
        """
        now = time.monotonic_ns() if now_ns is None else now_ns
        limit_ns = int(self.stall_limit_s() * 1e9)
        if not self.pipeline.healthy():
            return f"the sync/IK thread stopped ({getattr(self.pipeline, 'sync_error', None) or 'not running'})"
        beat = getattr(self.pipeline, "sync_beat_ns", None)
        if isinstance(beat, int) and now - beat > limit_ns:
            return f"the sync/IK thread has not turned for {(now - beat) / 1e9:.1f} s"
        if self.control is not None:
            if not self.control.alive:
                return "the control thread stopped"
            if now - self.control.beat_ns > limit_ns:
                return f"the control thread has not turned for {(now - self.control.beat_ns) / 1e9:.1f} s"
        return None

    @staticmethod
    def stall_limit_s() -> float:
        """How long a thread may go without a heartbeat: half of systemd's WatchdogSec (ping interval), at
        least 5 s (well above the 0.1-1 s loop periods), 15 s when no watchdog is configured."""
        interval = SdNotifier.watchdog_interval_s()
        return max(5.0, interval) if interval is not None else 15.0

    def _status_tick(self, log_alerts: bool = True) -> None:
        st = self.status()
        rec = self.pipeline.recorder
        if rec is not None:
            rec.put_status(st)
        to_live = getattr(self.pipeline, "to_live", None)  # absent on the tests' stand-in pipelines
        if to_live is not None:
            to_live("put_status", st)
        proto = getattr(self.pipeline, "protocol", None)
        if proto is not None:
            proto.tick(rec, self.pipeline.clock_ns())
        keys = {a["key"] for a in st["alerts"]}
        for a in st["alerts"]:
            if log_alerts and a["key"] not in self._last_alert_keys:
                (log.error if a["level"] == "red" else log.warning)("%s", a["message"])
        self._last_alert_keys = keys
        r = st.get("recording", {})
        if r.get("active"):
            self.notifier.status(f"recording {r.get('subject')}/{r.get('session')} {r.get('duration_s', 0):.0f} s, "
                                 f"{len(st['alerts'])} alert(s)")
        else:
            self.notifier.status(f"running, not recording, {len(st['alerts'])} alert(s)")

    def reload(self) -> None:
        """SIGHUP: re-read the config; apply the log level; hand model/calibration via ``on_reload``."""
        self.notifier.reloading()
        src = self.config.source
        try:
            if src is not None:
                new = load_config(src)
                logging.getLogger().setLevel(new.service.log_level)
                for h in logging.getLogger().handlers:
                    if hasattr(h, "reopen"):
                        h.reopen()  # type: ignore[attr-defined]
                if self.on_reload is not None:
                    self.on_reload(new)
                # Only what a reload applies: the log level and the hand files. The rest (devices, sync,
                # recording directory, socket, ...) is what the running pipeline was built with.
                ignored = [name for name in ("devices", "tracker", "camera", "sync", "recording", "control",
                                             "queues") if getattr(new, name) != getattr(self.config, name)]
                ignored += [f"service.{k}" for k in vars(new.service)
                            if k != "log_level" and getattr(new.service, k) != getattr(self.config.service, k)]
                if ignored:
                    log.warning("reload: %s changed; these apply only after a restart "
                                "(systemctl restart bighand-capture)", ", ".join(ignored))
                self.config = replace(self.config, service=replace(self.config.service,
                                                                   log_level=new.service.log_level),
                                      hand=new.hand)
                log.info("reloaded %s (log level %s; hand model and calibration apply to the next recording)",
                         src, new.service.log_level)
        except Exception as exc:  # a bad edit must not kill a running capture
            log.error("reload failed, keeping the running configuration: %s", exc)
        self.notifier.ready("running")

    def shutdown(self) -> dict[str, Any] | None:
        """Stop everything; the open recording is finished. Returns its summary, if one was open."""
        self.state = "stopping"
        self.notifier.stopping(f"stopping ({self.stop_reason or 'requested'})")
        log.info("stopping (%s)", self.stop_reason or "requested")
        t0 = time.monotonic()
        if self.control is not None:
            self.control.stop()
        summary = self.pipeline.stop()
        self.state = "stopped"
        log.info("stopped in %.2f s", time.monotonic() - t0)
        self.notifier.close()
        return summary

    def run(self, until: Callable[[], bool] | None = None) -> dict[str, Any] | None:
        """start(); loop until a signal or ``until()``; shutdown(). Returns the last session summary."""
        self.start()
        try:
            self.run_loop(until)
        finally:
            summary = self.shutdown()
        return summary
