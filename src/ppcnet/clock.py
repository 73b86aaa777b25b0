"""Two time bases for one model, behind one interface.

Every driver asks its ``Clock`` for the simulated time, ``now()``, and never
reads a system clock itself; the protocol cores are handed that ``now``.

``VirtualClock``: simulated time only, an event heap with a sequence counter
to break ties, so equal instants run in scheduling order, deterministically.
``ScaledWallClock``: simulated seconds = time_scale x wall seconds since an
epoch, on a wall-time source (``wall()``: time.monotonic, CLOCK_MONOTONIC,
comparable across processes on one machine); ``time_scale`` 1 is real time,
20 is twenty times faster. A wall clock exists before its run's epoch is
known (a process waiting for the start barrier): it is then not
``started``, its ``now()`` is 0, and ``start(epoch, time_scale)`` fixes both.
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Simulated seconds since the run's start."""
        ...


class VirtualClock:
    def __init__(self) -> None:
        self._now = 0.0
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._counter = itertools.count()

    def now(self) -> float:
        return self._now

    def call_at(self, t: float, fn: Callable[[], None]) -> None:
        if t < self._now:
            raise ValueError(f"cannot schedule in the past: {t} < {self._now}")
        heapq.heappush(self._heap, (t, next(self._counter), fn))

    def next_time(self) -> float:
        return self._heap[0][0] if self._heap else float("inf")

    def run(self, until: float = float("inf")) -> None:
        """Run every scheduled callback up to ``until`` in (time, order)."""
        heap = self._heap
        while heap and heap[0][0] <= until:
            t, _, fn = heapq.heappop(heap)
            self._now = t
            fn()
        if until != float("inf"):
            self._now = max(self._now, until)


class ScaledWallClock:
    def __init__(self, time_scale: float = 1.0, epoch: float | None = None,
                 wall: Callable[[], float] = time.monotonic) -> None:
        """``epoch``: the wall time (of ``wall``) at simulated time 0; None:
        not started yet. ``wall`` must be the clock the transport stamps
        arrivals with (time.monotonic for ZenohTransport), since a driver
        turns those stamps into simulated time with to_sim."""
        if not time_scale > 0:
            raise ValueError("time_scale must be > 0")
        self.time_scale = time_scale
        self.epoch = epoch
        self.wall = wall

    @property
    def started(self) -> bool:
        return self.epoch is not None

    def start(self, epoch: float | None = None, time_scale: float | None = None) -> None:
        """Fix the epoch (default: now) and, if given, the time scale."""
        if time_scale is not None:
            if not time_scale > 0:
                raise ValueError("time_scale must be > 0")
            self.time_scale = time_scale
        self.epoch = self.wall() if epoch is None else epoch

    def now(self) -> float:
        """Simulated seconds since the epoch (0 before it is known)."""
        if self.epoch is None:
            return 0.0
        return (self.wall() - self.epoch) * self.time_scale

    def to_sim(self, wall: float) -> float:
        return (wall - self.epoch) * self.time_scale

    def to_wall(self, t_sim: float) -> float:
        """The wall time at which simulated time t_sim is reached."""
        return self.epoch + t_sim / self.time_scale
