"""Deterministic runs under the virtual clock over the memory transport.

The same Agents as the Zenoh runtime; a ``MemoryBus`` carries the same
encoded payloads on the same key names, instantly, to the same subscribers
(a receiver's out-neighbour keys, the monitor's everything). The agents
hearing one sender share one subscription, which decodes each payload once
and hands it to each of them in turn (Agent.on_decoded: every agent still
checks sender, in-neighbour, replay and range, and counts what it drops,
as Agent.on_payload does over Zenoh). The injected latency model is
applied by the receiving agent, as over Zenoh. Runs with the same seed
produce identical event logs.

The driver is the VirtualClock's discipline (a heap of (t, order) with
equal instants in scheduling order) written out inline: one entry per
scheduled wake (an agent's next_wake; a later schedule for the same agent
supersedes the entry, which is skipped when it comes up) or injection, and
no closure per entry, since at fleet size the scheduling is per-event work.
A wake scheduled at the present instant (a zero-delay delivery's receiver)
goes to a FIFO instead of the heap: it sorts after every heap entry of that
instant (those were scheduled earlier) and before any later one, as its
(t, order) would.
Nobody watches telemetry in between, so an agent's telemetry goes out in
large columnar batches (Outbox ``telemetry_batch``); reception records keep
the wall-clock cadence, so the event log is the same as ever. The monitor
flushes its viewer sink every so many items it handed it (telemetry rows,
broadcasts and reception records: VIRTUAL_SINK_FLUSH_ITEMS, or
VIRTUAL_SINK_FLUSH_PER_NODE per node in a fleet, where a flush costs a
chunk per entity), so the sink holds a bounded amount whatever
the horizon (on the wall clock the sink's own thread flushes).
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections import deque
from collections.abc import Callable

from ..keys import Keys
from ..messages import DecodeError, decode_broadcast
from ..transport.memory import MemoryBus
from .agent import Agent, Outbox

#: telemetry rows per columnar batch under the virtual clock (messages.MAX_BATCH at most)
VIRTUAL_TELEMETRY_BATCH = 1024
#: the monitor flushes its viewer sink after this many items handed to it (telemetry
#: rows, broadcasts, reception records; about 4 MB held: with no thread of its own to
#: flush, the sink would hold the whole run). The paper's 30 s make 34,000, so it
#: flushes at close only, as before (a flush costs it ~29 M instructions); smaller
#: bounds (2^15, 2^13) grew the paper's RSS no less over a horizon of 1000) ...
VIRTUAL_SINK_FLUSH_ITEMS = 40_000
#: ... or this many per node, if more (a flush sends a chunk per entity,
#: 7 per follower: a fleet's flushes stay as few as before, about one per 2^18 rows)
VIRTUAL_SINK_FLUSH_PER_NODE = 512


class _SimTime:
    """The bus's clock: the simulated instant the driver is at."""

    __slots__ = ("t",)

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


def run_virtual(agents: dict[int, Agent], keys: Keys, monitor=None,
                injections: list[tuple[float, str, bytes]] = (),
                progress: Callable[[float], None] | None = None) -> dict:
    """Run every agent to the horizon on simulated time; ``injections`` are
    (t, key, payload) puts made by an outsider at simulated time t."""
    wall0 = time.perf_counter()
    clock = _SimTime()
    bus = MemoryBus(clock)
    heap: list[tuple[float, int, int, object]] = []   # (t, order, node or -1, version or (key, payload))
    order = itertools.count()
    push, pop = heapq.heappush, heapq.heappop
    # the wakes scheduled at the present instant (a delivery's receivers, mostly), in
    # scheduling order: they come after the heap's entries for that instant (scheduled
    # before it was the present) and before any later one, as (t, order) would sort them
    present: deque[tuple[int, int]] = deque()
    ready, next_present = present.append, present.popleft
    scheduled: dict[int, float] = {}
    version: dict[int, int] = {q: 0 for q in agents}
    inf = math.inf

    next_wake = {q: a.next_wake for q, a in agents.items()}

    def reschedule(q: int) -> None:
        t = next_wake[q]()
        if t == inf or scheduled.get(q) == t:
            return
        v = version[q] = version[q] + 1
        scheduled[q] = t
        if t > clock.t:
            push(heap, (t, next(order), q, v))
        else:
            ready((q, v))

    def deliver(q: int, receivers: list[tuple[int, Callable, Callable]]):
        """The subscription of q's in-process receivers, in the order they
        subscribed: the payload decoded once (decode_broadcast), then handed
        to each receiver as Agent.on_payload would (Agent.on_decoded), and
        the receiver rescheduled (reschedule(), inline: per-delivery work)."""
        def cb(key: str, payload: bytes, now: float) -> None:
            try:                                   # key is keys.bcast(q): its node is q
                decoded = decode_broadcast(payload)
            except DecodeError as exc:
                decoded = exc
            for i, on_decoded, wake_at in receivers:
                on_decoded(q, decoded, now)
                t = wake_at()
                if t == inf or scheduled.get(i) == t:
                    continue
                v = version[i] = version[i] + 1
                scheduled[i] = t
                if t > now:
                    push(heap, (t, next(order), i, v))
                else:
                    ready((i, v))
        return cb

    outbox = {q: Outbox(bus.put, keys, q, telemetry_batch=VIRTUAL_TELEMETRY_BATCH)
              for q in agents}
    receivers: dict[int, list[tuple[int, Callable, Callable]]] = {}
    for i, agent in agents.items():
        for q in agent.in_neighbours:
            if q not in receivers:
                receivers[q] = []
                bus.subscribe(keys.bcast(q), deliver(q, receivers[q]))
            receivers[q].append((i, agent.on_decoded, next_wake[i]))
    if monitor is not None:
        bus.subscribe(keys.everything(), monitor.on_payload)
        if hasattr(monitor, "sink_flush_rows"):
            monitor.sink_flush_rows = max(VIRTUAL_SINK_FLUSH_ITEMS,
                                          VIRTUAL_SINK_FLUSH_PER_NODE * len(agents))
    for t, key, payload in injections:
        if t < 0:
            raise ValueError(f"cannot schedule in the past: {t} < 0")
        push(heap, (t, next(order), -1, (key, payload)))
    for q, agent in agents.items():
        outbox[q].send(agent.start())
    for q in agents:
        reschedule(q)
    horizon = max((a.horizon for a in agents.values()), default=0.0)
    tick = horizon / 1000                        # progress at most every 0.1 % of the horizon
    next_tick = 0.0 if progress else inf
    wake = {q: a.wake for q, a in agents.items()}
    send = {q: box.send for q, box in outbox.items()}
    t = 0.0                                        # the present instant (clock.t)
    while True:
        if present and (not heap or heap[0][0] > t):
            q, v = next_present()                  # a wake at the present instant
        elif heap:
            t, _, q, v = pop(heap)
            clock.t = t
            if q < 0:                              # an outsider's put
                bus.put(*v)
                continue
        else:
            break
        if v != version[q]:
            continue                               # superseded
        del scheduled[q]
        send[q](wake[q](t))
        tq = next_wake[q]()                        # reschedule(q), inline: per-wake work
        if tq != inf and scheduled.get(q) != tq:
            v = version[q] = version[q] + 1
            scheduled[q] = tq
            if tq > t:
                push(heap, (tq, next(order), q, v))
            else:
                ready((q, v))
        if t >= next_tick:
            next_tick = t + tick
            progress(t)
    for box in outbox.values():
        box.flush()
    return {"wall_time": time.perf_counter() - wall0, "t_reached": clock.t}
