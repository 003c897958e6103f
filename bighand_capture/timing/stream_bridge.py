"""Bridging a tracker clock across a stream restart that left the unit measuring (a health probe).

A health probe stops the unit's stream, reads its error code and streams again (~30 ms). The unit's
report counter restarts at 0, but the unit never stopped measuring: if its measurement cycle ran on
through the stop, the new stream's reports lie on the old segment's line, k reports later, and the
clock keeps its lock instead of warming up a new segment for 10 s. Which k is not in the data (a record
carries no timestamp); it is read off the arrivals: a report arrives no earlier than the line's floor,
so every arrival bounds k from above, and over a window the lowest bound is k itself. The bridge is
trusted only when the window's smallest arrival excess under that k sits on the old floor (between
``-early_ns`` and ``tolerance_ns``); a cycle that restarted with the stream lands at a random phase and is refused (a new
segment, as after a reset). No public source says whether a trakSTAR's cycle runs on through a stream
stop: the emulator has both (``DeviceBehaviour.cycle_on_stream``) and the tests run both ways.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

__all__ = ["BRIDGE_EARLY_NS", "BRIDGE_MIN_TOLERANCE_NS", "BRIDGE_TOLERANCE_NS", "BRIDGE_WINDOW_NS", "StreamBridge",
           "bridge_tolerance_ns"]

#: device time the new stream is watched before the bridge is decided: longer than the simulator's
#: longest latency episode (late bursts of up to 200 ms), as the loss watch's window is
BRIDGE_WINDOW_NS = 1_000_000_000
#: how far above the old floor the window's smallest arrival excess may lie, at most and at least: within
#: these, twice the largest of the unit's last smallest excesses over 1 s before the stop (its own jitter:
#: bench/results/stream_bridge.json has them per jitter model, 1 us to 50 us). A cycle that restarted at
#: a phase within the tolerance is accepted and maps records up to the tolerance off, while the clock says
#: locked: so the tolerance is at most the 20 us that "locked" promises (a jittery unit's bridge is refused
#: instead, and its clock warms up a new segment: frames unlocked, not wrong)
BRIDGE_TOLERANCE_NS = 20_000
BRIDGE_MIN_TOLERANCE_NS = 5_000
#: how far below the old floor an arrival may lie (the line is a lower bound: arrivals below it are noise)
BRIDGE_EARLY_NS = 10_000


def bridge_tolerance_ns(window_minima_ns: Iterable[float]) -> float:
    """The late tolerance for a unit whose last smallest excesses over 1 s were ``window_minima_ns``."""
    seen = [m for m in window_minima_ns if math.isfinite(m)]
    if not seen:
        return BRIDGE_TOLERANCE_NS
    return min(BRIDGE_TOLERANCE_NS, max(BRIDGE_MIN_TOLERANCE_NS, 2.0 * max(seen)))


@dataclass(slots=True)
class StreamBridge:
    """The state of one bridge: the old segment's last counter, the bound on k, the new stream's records.

    ``floor_host_ns(u)`` is the old line's floor arrival (host ns, before latency) of unwrapped counter
    ``u``; ``period_ns`` the report period. ``j`` counts reports of the new stream from its first (0).
    """

    u_last: int  # unwrapped counter of the old stream's newest report
    first_counter: int  # the new stream's first raw counter
    period_ns: float
    floor_host_ns: Callable[[float], float]
    window_ns: float = BRIDGE_WINDOW_NS
    tolerance_ns: float = BRIDGE_TOLERANCE_NS
    early_ns: float = BRIDGE_EARLY_NS
    k: int = 0  # reports from the old newest to the new first (>= 1), the lowest upper bound so far
    held: list[tuple[int, int]] = field(default_factory=list)  # (j, host ns) of the new stream's records

    def bound(self, j: int, host_ns: int) -> int:
        """The largest k this arrival allows: it came no earlier than the floor (less ``early_ns``)."""
        excess = host_ns - self.floor_host_ns(self.u_last + j)
        return max(1, math.floor((excess + self.early_ns) / self.period_ns))

    def add(self, j: int, host_ns: int) -> int:
        """Take one record of the new stream; returns its provisional unwrapped counter."""
        b = self.bound(j, host_ns)
        self.k = b if not self.held else min(self.k, b)
        self.held.append((j, host_ns))
        return self.u_last + self.k + j

    @property
    def span_ns(self) -> float:
        """Device time the held records span."""
        return (self.held[-1][0] - self.held[0][0]) * self.period_ns if self.held else 0.0

    @property
    def decidable(self) -> bool:
        return self.span_ns >= self.window_ns

    def smallest_excess_ns(self) -> float:
        """The held records' smallest arrival excess over the old floor under the chosen k."""
        u0 = self.u_last + self.k
        return min(h - self.floor_host_ns(u0 + j) for j, h in self.held)

    def holds(self) -> bool:
        """The new stream sits on the old floor: the same measurement cycle, k reports on."""
        return -self.early_ns <= self.smallest_excess_ns() <= self.tolerance_ns
