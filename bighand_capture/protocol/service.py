"""The protocol inside the capture service: one ProtocolTracker per recording, fed on the sync thread.

Hooks (a few lines each in service/pipeline.py and service/daemon.py):

- ``session_started(session)`` at record start: loads the subject's coverage
  (``<recording.directory>/coverage/<subject>.json``) and counts the recording into its own session entry;
- ``observe(results, recorder)`` on the sync thread with every batch of results the recording gets: each
  completed transition is written to the recording as a ``/session/markers`` message of kind
  ``transition`` (docs/FORMAT.md); cost: a few microseconds per frame (bench/protocol.py);
- ``tick(recorder)`` from the service's status loop (once a second): the coverage snapshot is written to
  ``/protocol/coverage``, and the subject's JSON is saved every ``save_interval_s``;
- ``session_stopped()`` at record stop: saved, and the tracker kept for the panel until the next start;
- ``snapshot()`` for the status and the control socket's ``protocol`` command (``subject``/``mode`` ask
  about a subject's saved coverage when it is not the one recording).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bighand_capture.protocol.coverage import MODES, SubjectCoverage, coverage_path, load_or_new, save_document
from bighand_capture.protocol.live import ProtocolTracker
from bighand_capture.protocol.prompts import next_steps

log = logging.getLogger(__name__)


class ProtocolService:
    """The service's protocol state (thread-safe: control, sync and main threads call in)."""

    def __init__(self, recordings_dir: Path, mirror: Callable[[], float] = lambda: 1.0, *,
                 save_interval_s: float = 10.0) -> None:
        self.recordings_dir = Path(recordings_dir)
        self.mirror = mirror
        self.save_interval_s = save_interval_s
        self.tracker: ProtocolTracker | None = None
        self.active = False
        self.subject: str | None = None
        self.transitions_written = 0
        self.marker_drops = 0
        self.save_error: str | None = None
        self._last_save = 0.0
        self._lock = threading.Lock()

    # -- recording lifecycle ----------------------------------------------------------------------------
    def session_started(self, session: Any) -> None:
        """A recording of ``session`` (service.sessions.SessionInfo: subject, session, mode) started."""
        try:
            cov = load_or_new(self.recordings_dir, session.subject)
        except ValueError as exc:  # a damaged coverage file must not stop a capture: start a new one
            log.error("coverage of %s not loaded (%s); counting from empty, the file is kept as .bad", session.subject, exc)
            p = coverage_path(self.recordings_dir, session.subject)
            try:
                p.replace(p.with_name(p.name + ".bad"))
            except OSError as err:
                log.error("could not set %s aside: %s", p, err)
            cov = SubjectCoverage(session.subject)
        with self._lock:
            self.tracker = ProtocolTracker(cov, session.session, session.mode, mirror=self.mirror())
            self.subject = session.subject
            self.active = True
        self.save()

    def session_stopped(self) -> None:
        """The recording stopped: its coverage is saved; counting stops until the next start."""
        with self._lock:
            self.active = False
        self.save()

    # -- per frame (sync thread) ------------------------------------------------------------------------
    def observe(self, results: list[Any], recorder: Any) -> None:
        """Count the recording's frame results; transitions become markers in the recording."""
        tr = self.tracker
        if tr is None or not self.active:
            return
        for r in results:
            ann = getattr(r, "annotation", None)
            if ann is None:
                continue
            t = tr.observe(ann)
            if t is not None:
                ok = recorder.put_protocol_marker(t.end_ns, "transition", json.dumps(t.to_dict(), separators=(",", ":")))
                self.transitions_written += 1
                self.marker_drops += 0 if ok else 1

    # -- housekeeping (main thread) ---------------------------------------------------------------------
    def tick(self, recorder: Any, capture_ns: int) -> None:
        """Once a second: the coverage snapshot into the recording; the JSON saved now and then."""
        if self.tracker is None or not self.active:
            return
        if recorder is not None:
            recorder.put_protocol_coverage(capture_ns, self.snapshot())
        if time.monotonic() - self._last_save >= self.save_interval_s:
            self.save()

    def save(self) -> None:
        """Write the subject's coverage JSON (atomic); an I/O error is reported in the status."""
        tr = self.tracker
        if tr is None:
            return
        doc = tr.coverage_document()
        with self._lock:
            path = coverage_path(self.recordings_dir, tr.coverage.subject)
            try:
                save_document(doc, path)
                self.save_error = None
            except OSError as exc:
                self.save_error = f"{path}: {exc}"
                log.error("coverage not saved: %s", self.save_error)
            self._last_save = time.monotonic()

    # -- queries (control thread) -----------------------------------------------------------------------
    def snapshot(self, subject: str | None = None, mode: str | None = None) -> dict[str, Any]:
        """The protocol section of the status: the recording subject's live state, or ``subject``'s saved
        coverage with the next steps for ``mode`` (default schemed)."""
        if mode is not None and mode not in MODES:
            raise ValueError(f"mode {mode!r} is not one of {MODES}")
        tr = self.tracker
        if subject is None or (tr is not None and subject == self.subject):
            if tr is None:
                return {"active": False, "subject": None}
            out = tr.snapshot()
            if mode is not None and mode != out["mode"]:
                out["next"] = next_steps(tr.coverage, mode, tr.detector.held)
            out["active"] = self.active
            out["transitions_written"] = self.transitions_written
            out["marker_drops"] = self.marker_drops
            out["save_error"] = self.save_error
            return out
        cov = load_or_new(self.recordings_dir, subject)
        out = cov.summary() | {"active": False, "mode": mode or "schemed", "current": None, "last_transition": None}
        out["next"] = next_steps(cov, mode or "schemed", None)
        return out
