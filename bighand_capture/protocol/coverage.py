"""Per-subject coverage of the protocol's targets, per session, persisted as JSON beside the recordings.

A subject's coverage is the sum of its sessions' (``SessionCoverage``: one per recording, keyed by the
recording's session name), so a session counted live and recounted from its recording (``rebuild``)
replaces itself instead of counting twice. What is counted, per session:

- ``transitions`` (32 x 32, directed a -> b): extremal-pose transitions; a pair (a, b) is done when
  ``transitions[a][b] + transitions[b][a] >= targets.pair_transitions``;
- ``pose_frames`` (32): frames at each extremal pose; ``held_frames``: of those, frames while the pose
  was already held (near-duplicates of a still hand: counted, a dataset build can subsample them);
- ``regions`` (16) and ``regions_outside``: frames per viewpoint region, binned as the session's mode
  says (third person for schemed / random, egocentric for egocentric);
- ``angle_hist`` (25 finger dof x ``ANGLE_BINS`` bins over the anatomical limits of hand.checks) and
  ``angle_outside`` (25): the random mode's target;
- ``frames`` (annotated), ``unannotated`` (rejected or without joints), ``too_slow`` (transitions slower
  than the detector's limit).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bighand_capture.hand.checks import limits_arrays
from bighand_capture.protocol.poses import N_POSES, PAIRS, FingerRanges
from bighand_capture.protocol.viewpoint import N_REGIONS

FORMAT = "bighand-coverage"
FORMAT_VERSION = 1
MODES = ("schemed", "random", "egocentric")
ANGLE_BINS = 12
N_FINGER_DOF = 25
_LO, _HI = limits_arrays()
ANGLE_LO_DEG = _LO[6:].copy()  # (25,) anatomical lower limits of the finger dof
ANGLE_HI_DEG = _HI[6:].copy()


def angle_bin_edges(k: int) -> np.ndarray:
    """The ANGLE_BINS + 1 bin edges (deg) of finger dof k (0..24, the 31-vector index k + 6)."""
    return np.linspace(ANGLE_LO_DEG[k], ANGLE_HI_DEG[k], ANGLE_BINS + 1)


@dataclass(frozen=True)
class Targets:
    """What 'covered' means: transitions per pair, frames per viewpoint region, frames per angle bin."""

    pair_transitions: int = 1
    region_frames: int = 600  # 10 s at 60 fps
    angle_bin_frames: int = 60

    def to_dict(self) -> dict[str, int]:
        return {"pair_transitions": self.pair_transitions, "region_frames": self.region_frames,
                "angle_bin_frames": self.angle_bin_frames}


def _zeros(*shape: int) -> np.ndarray:
    return np.zeros(shape, dtype=np.int64)


@dataclass
class SessionCoverage:
    """What one recording (session) contributed."""

    session: str
    mode: str = "schemed"
    frames: int = 0
    unannotated: int = 0
    too_slow: int = 0
    held_frames: int = 0
    regions_outside: int = 0
    transitions: np.ndarray = field(default_factory=lambda: _zeros(N_POSES, N_POSES))
    pose_frames: np.ndarray = field(default_factory=lambda: _zeros(N_POSES))
    regions: np.ndarray = field(default_factory=lambda: _zeros(N_REGIONS))
    angle_hist: np.ndarray = field(default_factory=lambda: _zeros(N_FINGER_DOF, ANGLE_BINS))
    angle_outside: np.ndarray = field(default_factory=lambda: _zeros(N_FINGER_DOF))

    _ARRAYS = {"transitions": (N_POSES, N_POSES), "pose_frames": (N_POSES,), "regions": (N_REGIONS,),
               "angle_hist": (N_FINGER_DOF, ANGLE_BINS), "angle_outside": (N_FINGER_DOF,)}
    _INTS = ("frames", "unannotated", "too_slow", "held_frames", "regions_outside")

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"session {self.session!r}: mode {self.mode!r} is not one of {MODES}")

    def add_angles(self, finger_dof_deg: np.ndarray) -> None:
        """Histogram a block of frames' 25 finger dof (N, 25) deg; NaN rows are skipped."""
        a = np.asarray(finger_dof_deg, dtype=np.float64)
        a = a[np.all(np.isfinite(a), axis=1)]
        if not len(a):
            return
        rel = (a - ANGLE_LO_DEG) / (ANGLE_HI_DEG - ANGLE_LO_DEG) * ANGLE_BINS
        idx = np.floor(rel).astype(np.int64)
        idx[rel == ANGLE_BINS] = ANGLE_BINS - 1  # the upper limit belongs to the last bin
        inside = (idx >= 0) & (idx < ANGLE_BINS)
        self.angle_outside += (~inside).sum(axis=0)
        k = np.broadcast_to(np.arange(N_FINGER_DOF), idx.shape)
        np.add.at(self.angle_hist, (k[inside], idx[inside]), 1)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"session": self.session, "mode": self.mode}
        d |= {k: int(getattr(self, k)) for k in self._INTS}
        d |= {k: getattr(self, k).tolist() for k in self._ARRAYS}
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SessionCoverage:
        name = d.get("session")
        if not isinstance(name, str):
            raise ValueError(f"coverage session entry: 'session' must be a string, got {name!r}")
        out = cls(name, str(d.get("mode", "schemed")))
        for k in cls._INTS:
            v = d.get(k, 0)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"coverage session {name!r}: {k} must be a count >= 0, got {v!r}")
            setattr(out, k, v)
        for k, shape in cls._ARRAYS.items():
            a = np.asarray(d.get(k, np.zeros(shape)), dtype=np.float64)
            if a.shape != shape or not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(a != np.round(a)):
                raise ValueError(f"coverage session {name!r}: {k} must be counts of shape {shape}, got shape {a.shape}")
            setattr(out, k, a.astype(np.int64))
        return out


@dataclass
class SubjectCoverage:
    """A subject's coverage: the sum of its sessions, the subject's finger ranges and the targets."""

    subject: str
    sessions: dict[str, SessionCoverage] = field(default_factory=dict)
    ranges: FingerRanges = field(default_factory=FingerRanges)
    targets: Targets = field(default_factory=Targets)

    def session(self, name: str, mode: str) -> SessionCoverage:
        """The entry of session ``name`` (created empty when new)."""
        s = self.sessions.get(name)
        if s is None:
            s = self.sessions[name] = SessionCoverage(name, mode)
        return s

    # -- totals ---------------------------------------------------------------------------------------
    def _sum(self, attr: str, modes: tuple[str, ...] = MODES) -> np.ndarray:
        parts = [getattr(s, attr) for s in self.sessions.values() if s.mode in modes]
        return np.sum(parts, axis=0) if parts else getattr(SessionCoverage("", "schemed"), attr)

    def transition_matrix(self) -> np.ndarray:
        """(32, 32) directed transition counts over every session."""
        return self._sum("transitions")

    def pair_counts(self) -> np.ndarray:
        """(496,) transitions per unordered pair (PAIRS order)."""
        m = self.transition_matrix()
        return np.array([m[a, b] + m[b, a] for a, b in PAIRS], dtype=np.int64)

    def region_frames(self, egocentric: bool = False) -> np.ndarray:
        """(16,) frames per viewpoint region: third person (schemed + random sessions) or egocentric."""
        return self._sum("regions", ("egocentric",) if egocentric else ("schemed", "random"))

    def angle_hist(self) -> np.ndarray:
        """(25, ANGLE_BINS) frames per finger-dof bin, every session."""
        return self._sum("angle_hist")

    def summary(self) -> dict[str, Any]:
        """Counts against the targets (what the panel, `protocol next` and the report show)."""
        t = self.targets
        pairs = self.pair_counts()
        reg = self.region_frames()
        ego = self.region_frames(True)
        hist = self.angle_hist()
        return {
            "subject": self.subject,
            "sessions": sorted(self.sessions),
            "frames": int(sum(s.frames for s in self.sessions.values())),
            "unannotated_frames": int(sum(s.unannotated for s in self.sessions.values())),
            "held_frames": int(sum(s.held_frames for s in self.sessions.values())),
            "transitions": int(pairs.sum()),
            "too_slow": int(sum(s.too_slow for s in self.sessions.values())),
            "pairs_done": int(np.sum(pairs >= t.pair_transitions)),
            "pairs_total": len(PAIRS),
            "regions_filled": int(np.sum(reg >= t.region_frames)),
            "egocentric_regions_filled": int(np.sum(ego >= t.region_frames)),
            "regions_total": N_REGIONS,
            "angle_bins_filled": int(np.sum(hist >= t.angle_bin_frames)),
            "angle_bins_total": int(hist.size),
            "ranges": self.ranges.to_dict(),
            "targets": t.to_dict(),
        }

    # -- persistence ----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "subject": self.subject,
                "ranges": self.ranges.to_dict(), "targets": self.targets.to_dict(),
                "sessions": [self.sessions[k].to_dict() for k in sorted(self.sessions)]}

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "coverage") -> SubjectCoverage:
        if d.get("format") != FORMAT or d.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{source}: not a {FORMAT} v{FORMAT_VERSION} file (format {d.get('format')!r}, "
                             f"version {d.get('format_version')!r})")
        subject = d.get("subject")
        if not isinstance(subject, str):
            raise ValueError(f"{source}: 'subject' must be a string")
        try:
            targets = Targets(**d.get("targets", {}))
        except TypeError as e:
            raise ValueError(f"{source}: targets: {e}") from e
        out = cls(subject, ranges=FingerRanges.from_dict(d["ranges"]) if "ranges" in d else FingerRanges(),
                  targets=targets)
        for s in d.get("sessions", []):
            sc = SessionCoverage.from_dict(s)
            out.sessions[sc.session] = sc
        return out

    def save(self, path: Path) -> None:
        """Write atomically (see ``save_document``)."""
        save_document(self.to_dict(), path)

    @classmethod
    def load(cls, path: Path) -> SubjectCoverage:
        try:
            doc = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not JSON: {e}") from e
        return cls.from_dict(doc, str(path))


def save_document(doc: dict[str, Any], path: Path) -> None:
    """Write a coverage document atomically (a temporary file renamed over the old one: a crash leaves one
    or the other, never half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, separators=(",", ":")))
    os.replace(tmp, path)


_SAFE = re.compile(r"[^A-Za-z0-9._-]")


def coverage_path(recordings_dir: Path, subject: str) -> Path:
    """Where a subject's coverage lives: ``<recordings dir>/coverage/<subject>.json``."""
    if not subject:
        raise ValueError("coverage: the subject id is empty")
    return Path(recordings_dir) / "coverage" / f"{_SAFE.sub('_', subject)}.json"


def load_or_new(recordings_dir: Path, subject: str) -> SubjectCoverage:
    """The subject's saved coverage, or an empty one when none was saved yet."""
    p = coverage_path(recordings_dir, subject)
    return SubjectCoverage.load(p) if p.exists() else SubjectCoverage(subject)
