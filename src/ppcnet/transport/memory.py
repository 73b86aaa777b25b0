"""The memory transport: publish/subscribe inside one process, for the
virtual clock (runtime/virtual.py).

The same interface as the Zenoh transport (``put(key, payload)``,
``subscribe(key, callback)``) and the same callback signature,
``callback(key, payload, t_received)``; here delivery is synchronous and
instant, and ``t_received`` is the bus's clock's ``now()``: simulated time,
where Zenoh's is the monotonic wall time of arrival (each driver knows which
clock its transport stamps with).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable

from ..clock import Clock

Callback = Callable[[str, bytes, float], None]


class MemoryBus:
    """Synchronous publish/subscribe; a subscription key may use ``*`` for
    exactly one chunk, as in Zenoh."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._exact: dict[str, list[Callback]] = defaultdict(list)
        self._patterns: list[tuple[list[str], Callback]] = []

    def subscribe(self, key: str, callback: Callback) -> None:
        if "*" in key:
            self._patterns.append((key.split("/"), callback))
        else:
            self._exact[key].append(callback)

    def put(self, key: str, payload: bytes) -> None:
        now = self.clock.now()
        for cb in self._exact.get(key, ()):
            cb(key, payload, now)
        if self._patterns:
            chunks = key.split("/")
            for pattern, cb in self._patterns:
                if len(pattern) == len(chunks) and all(p in ("*", c) for p, c in zip(pattern, chunks)):
                    cb(key, payload, now)
