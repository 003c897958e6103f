"""Extremal-pose transitions: the hand holds pose a, moves through intermediate poses, and holds pose b.

A pose counts as *held* once the frames at that extremal code have lasted ``min_hold_ns`` (a pass
through another extremal code on the way, shorter than that, is an intermediate pose). A transition
(a, b), a != b, is reported when b becomes held and the hand left a no more than ``max_transition_ns``
before it reached b; its frame range is [the last frame at a, the first frame at b]. Returning to a
(a -> intermediate -> a) is no transition; a move that takes longer than the limit is counted as
``too_slow`` and not reported (the paper asks for natural motion between the two poses).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Transition:
    """One captured transition: pose codes and the frame range (frame indices and capture ns)."""

    a: int
    b: int
    start_frame: int  # last frame at a
    end_frame: int  # first frame at b
    start_ns: int
    end_ns: int

    def to_dict(self) -> dict[str, int]:
        return {"a": self.a, "b": self.b, "start_frame": self.start_frame, "end_frame": self.end_frame,
                "start_ns": self.start_ns, "end_ns": self.end_ns}


@dataclass
class TransitionDetector:
    """Stateful detector fed one frame at a time (``update``)."""

    min_hold_ns: int = 100_000_000  # 0.1 s
    max_transition_ns: int = 3_000_000_000  # 3 s
    held: int | None = None  # the pose currently (last) held
    too_slow: int = 0
    _held_last_frame: int = -1
    _held_last_ns: int = 0
    _run_code: int | None = None
    _run_first_frame: int = -1
    _run_first_ns: int = 0
    _run_reported: bool = False

    def __post_init__(self) -> None:
        if self.min_hold_ns < 0 or self.max_transition_ns <= 0:
            raise ValueError("TransitionDetector: min_hold_ns must be >= 0 and max_transition_ns > 0")

    def reset(self) -> None:
        """Forget the held pose (a new recording: a transition never spans two files)."""
        self.held = None
        self._run_code = None

    def update(self, frame: int, t_ns: int, extremal: int | None) -> Transition | None:
        """Feed frame ``frame`` (index) at ``t_ns`` with its extremal code (None: not extremal, or no
        annotation); returns the transition completed at this frame, if any."""
        if extremal != self._run_code:
            self._run_code = extremal
            self._run_first_frame, self._run_first_ns = frame, t_ns
            self._run_reported = False
        if extremal is None:
            return None
        if extremal == self.held:
            self._held_last_frame, self._held_last_ns = frame, t_ns
            return None
        if self._run_reported or t_ns - self._run_first_ns < self.min_hold_ns:
            return None
        # extremal has now been held long enough: it is the new held pose
        self._run_reported = True
        out = None
        if self.held is not None:
            if self._run_first_ns - self._held_last_ns <= self.max_transition_ns:
                out = Transition(self.held, extremal, self._held_last_frame, self._run_first_frame,
                                 self._held_last_ns, self._run_first_ns)
            else:
                self.too_slow += 1
        self.held = extremal
        self._held_last_frame, self._held_last_ns = frame, t_ns
        return out
