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

#: keys whose subscribers are remembered (a run has a few per node)
MAX_RESOLVED = 1 << 16


class MemoryBus:
    """Synchronous publish/subscribe; a subscription key may use ``*`` for
    exactly one chunk, as in Zenoh. Callbacks run in subscription order,
    exact keys before patterns; a key's callbacks are resolved once (until
    the next subscribe)."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._exact: dict[str, list[Callback]] = defaultdict(list)
        self._patterns: list[tuple[list[str], Callback]] = []
        self._resolved: dict[str, tuple[Callback, ...]] = {}

    def subscribe(self, key: str, callback: Callback) -> None:
        if "*" in key:
            self._patterns.append((key.split("/"), callback))
        else:
            self._exact[key].append(callback)
        self._resolved.clear()

    def _resolve(self, key: str) -> tuple[Callback, ...]:
        chunks = key.split("/")
        out = (*self._exact.get(key, ()),
               *(cb for pattern, cb in self._patterns
                 if len(pattern) == len(chunks) and all(p in ("*", c) for p, c in zip(pattern, chunks))))
        if len(self._resolved) < MAX_RESOLVED:     # a run's keys; not every stranger's
            self._resolved[key] = out
        return out

    def put(self, key: str, payload: bytes) -> None:
        now = self.clock.now()
        callbacks = self._resolved.get(key)
        if callbacks is None:
            callbacks = self._resolve(key)
        for cb in callbacks:
            cb(key, payload, now)
