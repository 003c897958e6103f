"""ProtocolTracker: the protocol run over a stream of annotations (live in the service, or over a file).

Per annotated frame: the pose classifier, the transition detector and the viewpoint region update the
session's coverage; the 25 finger dof are buffered and histogrammed every ``ANGLE_BLOCK`` frames (one
numpy pass per block instead of per frame: the per-frame cost stays a few microseconds, see
bench/protocol.py). ``observe`` returns the transition completed at that frame, if any (the service
writes it as a marker).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from bighand_capture.protocol.coverage import N_FINGER_DOF, SubjectCoverage
from bighand_capture.protocol.poses import PoseClassifier, PoseState, pose_name
from bighand_capture.protocol.transitions import Transition, TransitionDetector
from bighand_capture.protocol.viewpoint import egocentric_region, third_person_region, view_angles
from bighand_capture.recording.annotation import FrameAnnotation

ANGLE_BLOCK = 64


@dataclass
class CurrentView:
    """What the hand does now (the panel's 'current pose' line)."""

    pose: int | None = None  # extremal code, None between extremal poses
    bent: tuple[bool, ...] = ()
    region: int | None = None
    yaw_deg: float | None = None
    pitch_deg: float | None = None


class ProtocolTracker:
    """One subject's protocol state for the current session (thread-safe snapshot; one feeding thread)."""

    def __init__(self, coverage: SubjectCoverage, session: str, mode: str = "schemed", *, mirror: float = 1.0,
                 detector: TransitionDetector | None = None) -> None:
        self.coverage = coverage
        self.mirror = mirror
        self.classifier = PoseClassifier(coverage.ranges)
        self.detector = detector or TransitionDetector()
        self.current = CurrentView()
        self.last_transition: Transition | None = None
        self.last_held = False  # the last observed frame was at an already-held pose (a near-duplicate)
        self._lock = threading.Lock()
        self._angles = np.empty((ANGLE_BLOCK, N_FINGER_DOF))
        self._n_angles = 0
        self.start_session(session, mode)

    def start_session(self, session: str, mode: str) -> None:
        """Count into session ``session`` from now on (a new recording); the pose history restarts."""
        with self._lock:
            self._flush_angles()
            self.session = self.coverage.session(session, mode)
            self.egocentric = mode == "egocentric"
            self.classifier.reset()
            self.detector.reset()

    def observe(self, ann: FrameAnnotation) -> Transition | None:
        """Count one frame's annotation; returns the transition completed at this frame, if any."""
        s = self.session
        if ann.angles_deg is None or ann.joints_camera_mm is None:
            # a frame without joints (rejected by sync) says nothing about the pose: the detector does not see
            # it, so a hold or a move bridges it (the hold and transition times are capture times)
            s.unannotated += 1
            self.last_held = False
            return None
        a = ann.angles_deg
        st: PoseState | None = self.classifier.update(a)
        extremal = None if st is None else st.extremal
        held_before = self.detector.held
        tr = None if st is None else self.detector.update(ann.depth_sequence, ann.frame_capture_ns, extremal)
        view = view_angles(ann.joints_camera_mm, self.mirror)
        region = None
        with self._lock:
            s.frames += 1
            self.last_held = extremal is not None and extremal == held_before
            if extremal is not None:
                s.pose_frames[extremal] += 1
                if self.last_held:
                    s.held_frames += 1
            if tr is not None:
                s.transitions[tr.a, tr.b] += 1
                self.last_transition = tr
            s.too_slow = self.detector.too_slow
            if view is not None:
                region = egocentric_region(*view) if self.egocentric else third_person_region(*view)
                if region >= 0:
                    s.regions[region] += 1
                else:
                    s.regions_outside += 1
            row = self._angles[self._n_angles]
            row[:] = a[6:]
            self._n_angles += 1
            if self._n_angles == ANGLE_BLOCK:
                self._flush_angles()
            self.current = CurrentView(extremal, () if st is None else st.bent, region,
                                       None if view is None else view[0], None if view is None else view[1])
        return tr

    def _flush_angles(self) -> None:
        if self._n_angles:
            self.session.add_angles(self._angles[: self._n_angles])
            self._n_angles = 0

    def flush(self) -> None:
        """Histogram the buffered angles (before saving or a snapshot that must be exact)."""
        with self._lock:
            self._flush_angles()

    def coverage_document(self) -> dict[str, Any]:
        """The subject's coverage as its JSON document, taken consistently (the sync thread counts on)."""
        with self._lock:
            self._flush_angles()
            return self.coverage.to_dict()

    def snapshot(self) -> dict[str, Any]:
        """Coverage summary + the current pose (the status snapshot's ``protocol`` section)."""
        from bighand_capture.protocol.prompts import next_steps

        with self._lock:
            self._flush_angles()
            out = self.coverage.summary()
            cur = self.current
            out["session"] = self.session.session
            out["mode"] = self.session.mode
            out["current"] = {
                "pose": cur.pose, "pose_name": None if cur.pose is None else pose_name(cur.pose),
                "held": self.detector.held, "bent": list(cur.bent), "region": cur.region,
                "yaw_deg": None if cur.yaw_deg is None or not math.isfinite(cur.yaw_deg) else round(cur.yaw_deg, 1),
                "pitch_deg": None if cur.pitch_deg is None else round(cur.pitch_deg, 1),
            }
            lt = self.last_transition
            out["last_transition"] = None if lt is None else lt.to_dict()
            out["next"] = next_steps(self.coverage, self.session.mode, self.detector.held)
        return out
