"""Every agent of one process on one asyncio loop, over real Zenoh, on the
scaled wall clock: the Zenoh side of it.

The agents themselves are driven by one WallScheduler per process
(runtime/scheduler.py: a heap of wake instants and one loop timer). Here:
Zenoh callbacks, on Zenoh's threads, stamp the arrival with the monotonic
clock and hand the payload to the loop (``on_loop``: one wake-up per
burst); ``subscribe_broadcasts`` gives the scheduler the broadcasts of
other sessions; ``run_precise`` is the loop; ``run_inprocess`` runs a whole
fleet (and the monitor) in one process; lag statistics.
"""

from __future__ import annotations

import asyncio
import collections
import gc
import selectors
import signal
import time
import weakref
from collections.abc import Callable

import numpy as np

from ..clock import ScaledWallClock
from ..keys import Keys
from .agent import Agent
from .scheduler import AgentTask, WallScheduler

#: the interpreter's GIL switch interval during a wall-clock run (default 5 ms):
#: Zenoh callbacks need the GIL promptly, so a busy loop is asked to yield it sooner
SWITCH_INTERVAL = 5e-4


class _Inbox:
    """Samples from Zenoh's threads to one loop, in arrival order: each is
    queued, and the loop is woken (call_soon_threadsafe, a write to its
    self-pipe) only when the queue was not already waiting to be drained, so a
    burst of samples costs one wake-up instead of one each. (The flag is
    cleared before the queue is drained: a sample queued while the loop
    drains is either drained now or wakes it again; never left behind.) Once
    the loop has closed, the inbox is dead: what is queued is dropped, and so
    is every later sample. It holds its loop weakly (it is kept per loop in a
    WeakKeyDictionary, which it must not keep alive)."""

    def __init__(self, loop: asyncio.AbstractEventLoop):
        self._loop = weakref.ref(loop)
        self.queue: collections.deque = collections.deque()
        self.scheduled = False
        self.dead = False

    def post(self, fn, key, payload, wall) -> None:
        if self.dead:
            return
        self.queue.append((fn, key, payload, wall))
        if not self.scheduled:
            self.scheduled = True
            loop = self._loop()
            try:
                if loop is None:
                    raise RuntimeError("the loop is gone")
                loop.call_soon_threadsafe(self.drain)
            except RuntimeError:           # the loop has closed: the run is over
                self.dead = True
                self.queue.clear()

    def drain(self) -> None:
        self.scheduled = False
        queue = self.queue
        while queue:
            fn, key, payload, wall = queue.popleft()
            try:
                fn(key, payload, wall)
            except Exception as exc:  # noqa: BLE001 - as the loop reports a callback's
                loop = self._loop()
                if loop is not None:
                    loop.call_exception_handler({"message": f"exception in {fn!r}",
                                                 "exception": exc})


_inboxes: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def on_loop(loop: asyncio.AbstractEventLoop, fn):
    """A Zenoh callback(key, payload, wall) that runs fn with the same
    arguments on ``loop``'s thread (through the loop's one _Inbox, in arrival
    order across all its subscriptions); after the loop has closed it does
    nothing."""
    inbox = _inboxes.get(loop)
    if inbox is None:
        inbox = _inboxes[loop] = _Inbox(loop)
    post = inbox.post

    def callback(key, payload, wall):
        post(fn, key, payload, wall)
    return callback


def subscribe_broadcasts(transport, keys: Keys, loop, scheduler: WallScheduler) -> None:
    """One subscription per broadcasting node the scheduler's agents hear
    (not one per edge), its samples handed to the loop (on_loop: in arrival
    order, one wake-up per burst) and there to WallScheduler.hearing. Only
    other sessions' samples: the scheduler delivers its own agents'
    broadcasts itself (Outbox.local), without a Zenoh thread's round trip."""
    for q in scheduler.heard:
        transport.subscribe(keys.bcast(q), on_loop(loop, scheduler.hearing(q)), remote_only=True)


def freeze_heap() -> None:
    """Collect, then move every live object to the collector's permanent
    generation: the imports (numpy, zenoh, rerun, pyarrow) leave hundreds of
    thousands of long-lived objects, and so do a fleet's agents once built;
    frozen, they are not rescanned in the middle of a run (a full collection
    paused the loop 44 ms; a young one that still held the agents being
    built, 9 ms in a 100-agent worker)."""
    gc.collect()
    gc.freeze()


def run_precise(coro):
    """asyncio.run on a select()-based loop: select() takes its timeout in
    microseconds, where epoll rounds it up to whole milliseconds, so timers
    (trigger instants) fire within tens of microseconds instead of up to 1 ms
    late. A run has a handful of file descriptors, where select() is cheap."""
    loop = asyncio.SelectorEventLoop(selectors.SelectSelector())
    freeze_heap()
    try:
        asyncio.set_event_loop(loop)
        return loop.run_until_complete(coro)
    finally:
        try:
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            asyncio.set_event_loop(None)
            loop.close()


def install_stop(loop, stop: asyncio.Event) -> None:
    """SIGINT and SIGTERM set ``stop`` (where the loop can take signals)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):  # pragma: no cover
            pass


async def run_inprocess(agents: dict[int, Agent], keys: Keys, transport, clock_scale: float,
                        monitor=None, progress: Callable[[float], None] | None = None,
                        stop: asyncio.Event | None = None, drain_timeout: float = 5.0) -> dict:
    """Run every agent on one WallScheduler over ``transport``
    (put/subscribe); returns run statistics. ``stop`` ends the run early
    (complete=False)."""
    loop = asyncio.get_running_loop()
    # the epoch is set once everything is subscribed
    clock = ScaledWallClock(clock_scale)
    tasks = {q: AgentTask(a, keys, transport.put, clock) for q, a in agents.items()}
    scheduler = WallScheduler(tasks, clock)

    subscribe_broadcasts(transport, keys, loop, scheduler)
    if monitor is not None:
        transport.subscribe(keys.everything(), on_loop(loop, monitor.on_payload))

    wall0 = time.perf_counter()
    clock.start()
    if monitor is not None:
        monitor.clock = clock
    runner = asyncio.ensure_future(scheduler.run())
    stopper = asyncio.ensure_future(stop.wait()) if stop is not None else None
    horizon = next(iter(agents.values())).horizon
    complete = True
    try:
        while not runner.done():
            waits = {runner} | ({stopper} if stopper else set())
            done, _ = await asyncio.wait(waits, timeout=0.2, return_when=asyncio.FIRST_COMPLETED)
            if stopper in done:
                complete = False
                break
            if runner in done:
                runner.result()          # raise an agent's exception here
            if progress:
                progress(min(clock.now(), horizon))
    finally:
        runner.cancel()
        await asyncio.gather(runner, return_exceptions=True)
        if stopper:
            stopper.cancel()
    run_wall = time.perf_counter() - wall0

    # wait (with a deadline) until every broadcast has reached each of its
    # receivers (held past the horizon, if it came after the receiver's end:
    # the sequence numbers say so, lost injected samples included) and the
    # monitor has every record the agents published
    if complete:
        edges = [(i, q) for i, a in agents.items() for q in a.in_neighbours if q in agents]

        def drained() -> bool:
            if not all(agents[i].last_seq(q) >= agents[q].core.seq for i, q in edges):
                return False
            if monitor is None:
                return True
            return (monitor.grid.total() >= sum(a.telemetry_rows for a in agents.values())
                    and len(monitor.broadcasts) >= sum(a.sent for a in agents.values())
                    and monitor.n_receptions >= sum(a.records for a in agents.values()))
        deadline = clock.wall() + drain_timeout
        while not drained() and clock.wall() < deadline:
            await asyncio.sleep(0.01)
    return {
        "wall_time": run_wall,
        "t_reached": min(clock.now(), horizon) if not complete else horizon,
        "complete": complete,
        "lag": lag_summary({q: lag_stats(np.array(t.lags)) for q, t in tasks.items()}),
    }


def lag_stats(a: np.ndarray) -> dict:
    """p99 and max of one agent's lags (wall seconds)."""
    if a.size == 0:
        return {"p99": None, "max": None}
    return {"p99": float(np.percentile(a, 99)), "max": float(a.max())}


def lag_summary(per_node: dict[int, dict]) -> dict:
    """The run's lag: each agent's p99 and max, and at the top the worst
    agent's (the same in one process and across processes)."""
    known = [v for v in per_node.values() if v.get("p99") is not None and v.get("max") is not None]
    return {"p99": max((v["p99"] for v in known), default=None),
            "max": max((v["max"] for v in known), default=None),
            "per_node": {str(q): per_node[q] for q in sorted(per_node)}}
