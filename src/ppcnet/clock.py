"""Two time bases for one model.

``VirtualClock``: simulated time only, an event heap with a sequence counter
to break ties, so equal instants run in scheduling order, deterministically.
``ScaledWallClock``: simulated seconds = time_scale x wall seconds since an
epoch (time.monotonic, CLOCK_MONOTONIC, comparable across processes on one
machine); ``time_scale`` 1 is real time, 20 is twenty times faster.
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable


class VirtualClock:
    def __init__(self) -> None:
        self.now = 0.0
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._counter = itertools.count()

    def call_at(self, t: float, fn: Callable[[], None]) -> None:
        if t < self.now:
            raise ValueError(f"cannot schedule in the past: {t} < {self.now}")
        heapq.heappush(self._heap, (t, next(self._counter), fn))

    def next_time(self) -> float:
        return self._heap[0][0] if self._heap else float("inf")

    def run(self, until: float = float("inf")) -> None:
        """Run every scheduled callback up to ``until`` in (time, order)."""
        heap = self._heap
        while heap and heap[0][0] <= until:
            t, _, fn = heapq.heappop(heap)
            self.now = t
            fn()
        if until != float("inf"):
            self.now = max(self.now, until)


class ScaledWallClock:
    def __init__(self, time_scale: float = 1.0, epoch: float | None = None) -> None:
        if not time_scale > 0:
            raise ValueError("time_scale must be > 0")
        self.time_scale = time_scale
        self.epoch = time.monotonic() if epoch is None else epoch

    def now(self) -> float:
        """Simulated seconds since the epoch."""
        return (time.monotonic() - self.epoch) * self.time_scale

    def to_sim(self, wall: float) -> float:
        return (wall - self.epoch) * self.time_scale

    def to_wall(self, t_sim: float) -> float:
        """The monotonic wall time at which simulated time t_sim is reached."""
        return self.epoch + t_sim / self.time_scale
