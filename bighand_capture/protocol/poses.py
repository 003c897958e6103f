"""Per-finger bent / extended classification and the paper's 32 extremal poses (5-bit codes).

A finger's *curl* is the sum of its three flexion angles (MCP flexion + PIP + DIP, deg, from the IK's
31 dof), normalised to the subject's own range: 0 = the finger's extended extreme, 1 = its bent extreme
(``FingerRanges``: anatomical defaults until a range-of-motion capture sets them). Bent / extended has
hysteresis (bent from ``bent_above``, extended again below ``extended_below``), and so has "near its
extreme" (entered within ``near_enter`` of 0 or 1, left beyond ``near_exit``), so tracker noise does not
flicker either. A frame is at extremal pose c when every finger is near an extreme; bit f of c is set
when finger f (thumb = bit 0 .. little = bit 4) is bent.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from bighand_capture.hand.names import FINGER_LETTERS, FINGERS, N_DOF, dof_index

N_POSES = 32
N_PAIRS = 496  # C(32, 2)

#: the three flexion dof of each finger in the 31-vector (MCP flexion, PIP, DIP)
CURL_DOF: tuple[tuple[int, int, int], ...] = tuple((dof_index(f, 1), dof_index(f, 3), dof_index(f, 4)) for f in range(5))

#: anatomical default curl extremes (deg, sum of MCP + PIP + DIP flexion): typical adult hands, fully
#: extended (slight natural flexion) and a full fist; a range-of-motion capture replaces them per subject
DEFAULT_CURL_DEG: dict[str, tuple[float, float]] = {
    "thumb": (20.0, 120.0),
    "index": (15.0, 230.0),
    "middle": (15.0, 230.0),
    "ring": (15.0, 230.0),
    "little": (15.0, 230.0),
}


def curl_deg(angles_deg: Sequence[float] | np.ndarray) -> list[float]:
    """The five finger curls (deg) of one 31-dof vector (names.DOF_NAMES). Plain Python: per-frame cost."""
    a = angles_deg.tolist() if isinstance(angles_deg, np.ndarray) else list(angles_deg)
    if len(a) != N_DOF:
        raise ValueError(f"angles_deg: expected {N_DOF} values (names.DOF_NAMES), got {len(a)}")
    return [a[i] + a[j] + a[k] for i, j, k in CURL_DOF]


@dataclass(frozen=True)
class FingerRanges:
    """Each finger's curl extremes (deg): ``extended[f]`` and ``bent[f]``, thumb first."""

    extended: tuple[float, ...] = tuple(DEFAULT_CURL_DEG[f][0] for f in FINGERS)
    bent: tuple[float, ...] = tuple(DEFAULT_CURL_DEG[f][1] for f in FINGERS)
    source: str = "anatomical defaults"

    def __post_init__(self) -> None:
        if len(self.extended) != 5 or len(self.bent) != 5:
            raise ValueError(f"FingerRanges: expected 5 extended and 5 bent curls, got {len(self.extended)} and {len(self.bent)}")
        for f, (e, b) in enumerate(zip(self.extended, self.bent, strict=True)):
            if not (math.isfinite(e) and math.isfinite(b)) or b - e < 20.0:
                raise ValueError(f"FingerRanges: {FINGERS[f]} bent curl ({b} deg) must exceed its extended curl "
                                 f"({e} deg) by at least 20 deg")

    @classmethod
    def from_range_of_motion(cls, angles_deg: np.ndarray, *, percentile: float = 10.0, source: str = "range-of-motion capture") -> FingerRanges:
        """Extremes from a range-of-motion capture (N, 31): the subject holds the open hand and the fist a few
        times; each finger's curl at the ``percentile`` and ``100 - percentile`` percentiles is its
        extended / bent extreme (the held poses dominate those percentiles, so a finger's typical extreme,
        not its one-off furthest reach nor a bad frame, sets the range). NaN frames are ignored."""
        a = np.asarray(angles_deg, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != N_DOF:
            raise ValueError(f"angles_deg: expected shape (N, {N_DOF}), got {a.shape}")
        curls = np.stack([a[:, i] + a[:, j] + a[:, k] for i, j, k in CURL_DOF], axis=1)
        curls = curls[np.all(np.isfinite(curls), axis=1)]
        if len(curls) < 10:
            raise ValueError(f"range of motion: needs at least 10 frames with finite angles, got {len(curls)}")
        lo = np.percentile(curls, percentile, axis=0)
        hi = np.percentile(curls, 100.0 - percentile, axis=0)
        return cls(tuple(float(v) for v in lo), tuple(float(v) for v in hi), source)

    def to_dict(self) -> dict[str, object]:
        return {"extended_deg": list(self.extended), "bent_deg": list(self.bent), "source": self.source}

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> FingerRanges:
        try:
            return cls(tuple(float(v) for v in d["extended_deg"]), tuple(float(v) for v in d["bent_deg"]),  # type: ignore[attr-defined]
                       str(d.get("source", "")))
        except (KeyError, TypeError) as e:
            raise ValueError(f"finger ranges: expected extended_deg and bent_deg (5 numbers each): {e}") from e


@dataclass(frozen=True)
class PoseThresholds:
    """Hysteresis thresholds on the normalised curl (0 extended .. 1 bent)."""

    bent_above: float = 0.6
    extended_below: float = 0.4
    near_enter: float = 0.2  # within this of an extreme: enters "near"
    near_exit: float = 0.3  # beyond this: leaves "near"

    def __post_init__(self) -> None:
        if not 0.0 < self.extended_below <= self.bent_above < 1.0:
            raise ValueError("PoseThresholds: need 0 < extended_below <= bent_above < 1")
        if not 0.0 < self.near_enter <= self.near_exit < 0.5:
            raise ValueError("PoseThresholds: need 0 < near_enter <= near_exit < 0.5")


@dataclass
class PoseState:
    """The classifier's output for one frame."""

    bent: tuple[bool, ...]  # per finger
    near: tuple[bool, ...]  # per finger: near its extreme
    curl: tuple[float, ...]  # normalised 0..1 (may leave [0, 1])

    @property
    def code(self) -> int:
        """Bent fingers as 5 bits (thumb = bit 0)."""
        return sum(1 << f for f in range(5) if self.bent[f])

    @property
    def extremal(self) -> int | None:
        """The extremal pose code when every finger is near its extreme, else None."""
        return self.code if all(self.near) else None


@dataclass
class PoseClassifier:
    """Stateful per-frame classifier (hysteresis needs the previous frame). One per subject stream."""

    ranges: FingerRanges = field(default_factory=FingerRanges)
    thresholds: PoseThresholds = field(default_factory=PoseThresholds)
    _bent: list[bool] = field(default_factory=lambda: [False] * 5)
    _near: list[bool] = field(default_factory=lambda: [False] * 5)

    def reset(self) -> None:
        """Forget the previous frame (a new recording, or a gap in the annotations)."""
        self._bent = [False] * 5
        self._near = [False] * 5

    def update(self, angles_deg: Sequence[float] | np.ndarray) -> PoseState | None:
        """Classify one frame's 31 dof; None (and a reset) when a flexion angle is not finite."""
        c = curl_deg(angles_deg)
        th = self.thresholds
        norm = []
        for f in range(5):
            e, b = self.ranges.extended[f], self.ranges.bent[f]
            s = (c[f] - e) / (b - e)
            if not math.isfinite(s):
                self.reset()
                return None
            norm.append(s)
            if s >= th.bent_above:
                self._bent[f] = True
            elif s <= th.extended_below:
                self._bent[f] = False
            dist = min(abs(s), abs(1.0 - s)) if 0.0 <= s <= 1.0 else 0.0
            if dist <= th.near_enter:
                self._near[f] = True
            elif dist > th.near_exit:
                self._near[f] = False
        return PoseState(tuple(self._bent), tuple(self._near), tuple(norm))


def pose_name(code: int) -> str:
    """Human name of an extremal pose: bent fingers' letters (T I M R P), e.g. 0b00011 -> 'T+I bent'."""
    if not 0 <= code < N_POSES:
        raise ValueError(f"pose code: expected 0..31, got {code}")
    if code == 0:
        return "open hand"
    if code == N_POSES - 1:
        return "fist"
    return "+".join(FINGER_LETTERS[f] for f in range(5) if code >> f & 1) + " bent"


def pose_instruction(code: int) -> str:
    """What the subject does to hold pose ``code`` (read out by the operator)."""
    if code == 0:
        return "all fingers straight"
    if code == N_POSES - 1:
        return "a fist"
    bent = [FINGERS[f] for f in range(5) if code >> f & 1]
    straight = [FINGERS[f] for f in range(5) if not code >> f & 1]
    return f"{', '.join(bent)} bent; {', '.join(straight)} straight"


#: the 496 unordered pairs (a < b) in a fixed order; PAIR_INDEX[a][b] == PAIR_INDEX[b][a] its index
PAIRS: tuple[tuple[int, int], ...] = tuple(itertools.combinations(range(N_POSES), 2))
PAIR_INDEX: list[list[int]] = [[-1] * N_POSES for _ in range(N_POSES)]
for _i, (_a, _b) in enumerate(PAIRS):
    PAIR_INDEX[_a][_b] = PAIR_INDEX[_b][_a] = _i
