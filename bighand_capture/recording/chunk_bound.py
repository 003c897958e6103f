"""When the writer closes its open chunk: the kill -9 loss bound (issue 14 item 9).

A kill -9 loses what the writer holds (the open chunk and its tracker batches). ``ChunkBound`` keeps that
to ``max_duration_ms`` of data however the writer was scheduled:

- wall time: the chunk closes ``max_duration_ms`` after it began to hold anything (a batch being filled
  counts: it is closed with the chunk);
- capture span: data that would take the held device data's capture-time span past ``max_duration_ms``
  closes the chunk first, so a backlog the writer finds after being starved becomes chunks of that span,
  not one chunk of all of it;
- capture age (given the producers' clock): the chunk closes once its oldest device data was captured
  ``max_duration_ms`` less one writer poll ago, however late that data reached the writer.

``max_duration_ms`` infinite: no time rule at all, chunks close by size only (replay's output, whose
bytes must not depend on how fast it ran). Writer-thread only (no locking).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable


class ChunkBound:
    """The open chunk's deadlines; ``clock_ns`` is the clock device capture times are in (None: no age rule)."""

    def __init__(self, max_duration_ms: float, poll_ms: float, clock_ns: Callable[[], int] | None = None) -> None:
        if not max_duration_ms > 0:
            raise ValueError(f"chunk_max_duration_ms must be > 0, got {max_duration_ms!r}")
        if not poll_ms >= 0:
            raise ValueError(f"poll_ms must be >= 0, got {poll_ms!r}")
        self.timed = not math.isinf(max_duration_ms)
        self.max_duration_ns = int(max_duration_ms * 1e6) if self.timed else 0
        # the writer wakes up to one poll late: closing at duration - poll keeps data within the duration
        self.max_age_ns = int(max(max_duration_ms - poll_ms, max_duration_ms / 2) * 1e6) if self.timed else 0
        self._clock_ns = clock_ns if self.timed else None
        self.started_wall_s: float | None = None  # time.monotonic() when the chunk began to hold anything
        self._oldest_ns: int | None = None  # capture ns of the oldest / newest device data held
        self._newest_ns = 0

    @property
    def open(self) -> bool:
        """Whether the chunk (or a batch closed with it) holds anything."""
        return self.started_wall_s is not None

    def started(self) -> None:
        """Something was added to the chunk or a batch (starts the wall-time rule)."""
        if self.started_wall_s is None:
            self.started_wall_s = time.monotonic()

    def exceeds_span(self, capture_ns: int) -> bool:
        """Whether holding device data captured at ``capture_ns`` would take the span past the duration."""
        if self._oldest_ns is None or not self.timed:
            return False
        lo, hi = min(self._oldest_ns, capture_ns), max(self._newest_ns, capture_ns)
        return hi - lo > self.max_duration_ns

    def hold(self, capture_ns: int) -> None:
        """Device data captured at ``capture_ns`` is now held (check ``exceeds_span`` first)."""
        self.started()
        if self._oldest_ns is None:
            self._oldest_ns = self._newest_ns = capture_ns
        else:
            self._oldest_ns = min(self._oldest_ns, capture_ns)
            self._newest_ns = max(self._newest_ns, capture_ns)

    def due(self, now_s: float, by_age: bool = True) -> bool:
        """Whether the chunk must close now by wall time, or (``by_age``) by the age of its oldest data."""
        if self.started_wall_s is None or not self.timed:
            return False
        if (now_s - self.started_wall_s) * 1e9 >= self.max_duration_ns:
            return True
        age_left = self._age_left_ns() if by_age else None
        return age_left is not None and age_left <= 0

    def seconds_left(self, now_s: float) -> float:
        """Seconds until the chunk is due (0.25 when it holds nothing: the writer's idle wait)."""
        if self.started_wall_s is None or not self.timed:
            return 0.25
        left_ns = self.started_wall_s * 1e9 + self.max_duration_ns - now_s * 1e9
        age_left = self._age_left_ns()
        if age_left is not None:
            left_ns = min(left_ns, age_left)
        return max(left_ns / 1e9, 0.0)

    def reset(self) -> None:
        """The chunk was closed (or the file finished): nothing is held."""
        self.started_wall_s = None
        self._oldest_ns = None
        self._newest_ns = 0

    def _age_left_ns(self) -> int | None:
        if self._clock_ns is None or self._oldest_ns is None:
            return None
        return self._oldest_ns + self.max_age_ns - self._clock_ns()
