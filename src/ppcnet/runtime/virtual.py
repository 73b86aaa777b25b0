"""Deterministic runs under the virtual clock over the memory transport.

The same Agents as the Zenoh runtime; a ``MemoryBus`` carries the same
encoded payloads on the same key names, instantly, to the same subscribers
(a receiver's out-neighbour keys, the monitor's everything). The injected
latency model is applied by the receiving agent, as over Zenoh. Runs with
the same seed produce identical event logs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from ..clock import VirtualClock
from ..keys import Keys
from ..transport.memory import MemoryBus
from .agent import Agent, Outbox


def run_virtual(agents: dict[int, Agent], keys: Keys, monitor=None,
                injections: list[tuple[float, str, bytes]] = (),
                progress: Callable[[float], None] | None = None) -> dict:
    """Run every agent to the horizon on simulated time; ``injections`` are
    (t, key, payload) puts made by an outsider at simulated time t."""
    wall0 = time.perf_counter()
    clock = VirtualClock()
    bus = MemoryBus(clock)
    scheduled: dict[int, float] = {}
    version: dict[int, int] = {q: 0 for q in agents}

    def reschedule(q: int) -> None:
        t = agents[q].next_wake()
        if t == math.inf or scheduled.get(q) == t:
            return
        version[q] += 1
        v = version[q]
        scheduled[q] = t
        clock.call_at(max(t, clock.now()), lambda: wake(q, v))

    def wake(q: int, v: int) -> None:
        if v != version[q]:
            return                   # superseded
        scheduled.pop(q, None)
        outbox[q].send(agents[q].wake(clock.now()))
        reschedule(q)
        if progress:
            progress(clock.now())

    def deliver(q: int):
        def cb(key: str, payload: bytes, now: float) -> None:
            agents[q].on_payload(keys.node_of(key), payload, now)
            reschedule(q)
        return cb

    outbox = {q: Outbox(bus.put, keys, q) for q in agents}
    for i, agent in agents.items():
        for q in agent.in_neighbours:
            bus.subscribe(keys.bcast(q), deliver(i))
    if monitor is not None:
        bus.subscribe(keys.everything(), monitor.on_payload)
    for t, key, payload in injections:
        clock.call_at(t, lambda key=key, payload=payload: bus.put(key, payload))
    for q, agent in agents.items():
        outbox[q].send(agent.start())
    for q in agents:
        reschedule(q)
    clock.run()
    for box in outbox.values():
        box.flush()
    return {"wall_time": time.perf_counter() - wall0, "t_reached": clock.now()}
