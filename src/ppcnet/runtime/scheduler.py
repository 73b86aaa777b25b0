"""One process's agents on the scaled wall clock: ``WallScheduler``.

The virtual driver's discipline (runtime/virtual.py) on the wall clock: a
heap of wake instants (an agent's next_wake: a trigger crossing, a held
sample's release or a telemetry instant; a later schedule for the same
agent supersedes its entry) and one loop timer, for the earliest of them;
there is no polling tick, and no task, future or timer per agent. A
broadcast (from Zenoh, runtime/wall.py, or from an agent of this process as
it goes out, Outbox.local) is decoded once, handed to every agent of the
process that hears its sender (Agent.on_decoded: each still checks what it
holds) and those agents are woken at once, in one pass after the burst.
Lag (how late an agent ran for the instant it woke for) is kept per agent.
Sans-IO but for the loop's timer: every time comes from the clock.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math
from collections.abc import Callable

from ..clock import ScaledWallClock
from ..keys import Keys
from ..messages import DecodeError, decode_broadcast
from .agent import Agent, Outbox


def telemetry_batch(agents_in_process: int) -> int:
    """Telemetry instants per batch, and per telemetry wake, of each agent of
    a wall-clock process of ``agents_in_process`` agents: 10 (0.1 simulated s
    at 100 Hz) up to 20 agents, then half their number, at most 50. From 20
    to 100 agents a process then puts about 200 telemetry batches a second
    (at 100 Hz), and fewer record batches, instead of a number growing with
    its agents, and its agents wake as much less often for telemetry alone:
    in a 100-agent worker of ``run --workers 2`` (200 followers), telemetry
    and records had been 16.5 k of its 45 k puts over 10 s."""
    return min(50, max(10, agents_in_process // 2))


class AgentTask:
    """One agent on the scaled wall clock, as a WallScheduler drives it: its
    outbox (broadcasts stamped with the wall time they leave; records and
    telemetry in batches of ``batch`` instants, by default the agent's
    telemetry_wake_every, or 10) and its lags."""

    def __init__(self, agent: Agent, keys: Keys, put, clock: ScaledWallClock,
                 batch: int | None = None):
        self.agent = agent
        self.outbox = Outbox(put, keys, agent.node, batch or agent.telemetry_wake_every or 10)
        self.clock = clock
        self.lags: list[float] = []

    def publish(self, messages: list) -> None:
        self.outbox.send(messages, self.clock.wall())


class WallScheduler:
    """The agents of one process (``tasks``) on one loop and one clock (see
    the module's docstring). ``hearing(q)`` is the loop-side callback of the
    subscription to q's broadcasts; ``run()`` starts every agent and returns
    once each has reached its horizon (flushing its outbox as it does), or
    raises an agent's exception (from a wake or from taking a sample). A
    sample that arrives before run() (this process has not heard the run's
    epoch yet: another agent's first broadcast may overtake the start
    message) is kept and timed once it has."""

    def __init__(self, tasks: dict[int, AgentTask], clock: ScaledWallClock):
        self.tasks = tasks
        self.clock = clock
        self._next_wake = {q: t.agent.next_wake for q, t in tasks.items()}
        self._heap: list[tuple[float, int, int, int]] = []     # (t, order, node, version)
        self._order = itertools.count()
        self._version = dict.fromkeys(tasks, 0)
        self._scheduled: dict[int, float] = {}
        self._live = set(tasks)                  # agents not at their horizon yet
        self._touched: dict[int, None] = {}      # given samples since the last pass, in order
        self._early: list = []                   # (q, payload, wall) before run()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._done: asyncio.Future | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = math.inf
        self._pass_pending = False
        hearing: dict[int, list[AgentTask]] = {}
        for task in tasks.values():
            for q in task.agent.in_neighbours:
                hearing.setdefault(q, []).append(task)
        self.heard = hearing                     # sender -> the tasks that hear it
        # a broadcast of this process is handed to its listeners here as it goes out
        # (subscribe_broadcasts takes only other sessions' samples from Zenoh)
        for q, task in tasks.items():
            if q in hearing:
                task.outbox.local = self._local(q)

    def hearing(self, q: int) -> Callable[[str, bytes, float], None]:
        """The callback(key, payload, wall) of q's broadcasts, on the loop:
        decoded once (a malformed payload is counted by every agent that
        hears q, as Agent.on_payload does), then held by each listener; an
        agent at its horizon is not woken again, and what it is given then
        stays held (Agent.in_flight), as the run's end expects."""
        listeners = self.heard[q]

        def on_sample(key: str, payload: bytes, wall: float) -> None:
            if self._done is None:                 # before run()
                self._early.append((q, payload, wall))
                return
            try:                                   # the key is keys.bcast(q): its node is q
                decoded = decode_broadcast(payload)
            except DecodeError as exc:
                decoded = exc
            t_recv = self.clock.to_sim(wall)
            touched = self._touched
            if not self._pass_pending:
                self._pass_pending = True
                self._loop.call_soon(self._pass)
            try:
                for task in listeners:
                    agent = task.agent
                    agent.on_decoded(q, decoded, t_recv, wall)
                    touched[agent.node] = None
            except BaseException as exc:  # noqa: BLE001 - an agent's exception ends run()
                if not self._done.done():
                    self._done.set_exception(exc)
        return on_sample

    def _local(self, q: int) -> Callable[[bytes], None]:
        hear, wall = self.hearing(q), self.clock.wall
        key = f"bcast/{q}"

        def local(payload: bytes) -> None:
            hear(key, payload, wall())
        return local

    async def run(self) -> None:
        self._loop = loop = asyncio.get_running_loop()
        self._done = done = loop.create_future()
        for task in self.tasks.values():
            task.publish(task.agent.start())
        early, self._early = self._early, []
        for q, payload, wall in early:             # the epoch is known now
            self.hearing(q)("", payload, wall)
        for q in self.tasks:
            self._reschedule(q)
        if not self._live and not done.done():      # no agents at all
            done.set_result(None)
        self._pass()
        try:
            await done
        finally:
            if not done.done():
                done.cancel()
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None

    # -- the loop's work -------------------------------------------------------------
    def _pass(self) -> None:
        self._pass_pending = False
        if self._done.done():
            return
        try:
            self._run_due()
        except BaseException as exc:  # noqa: BLE001 - an agent's exception ends run()
            if not self._done.done():
                self._done.set_exception(exc)

    def _run_due(self) -> None:
        """Wake the agents given samples (lag 0: woken by a sample, unless its
        instant has come as well), then every agent whose instant has come
        (lag: how late), each at the present; reschedule each; arm the timer
        for the next."""
        clock, tasks = self.clock, self.tasks
        if self._touched:
            touched, self._touched = self._touched, {}
            for q in touched:
                if q in self._live:
                    wall = clock.wall()             # each at its own present (the earlier
                    now = clock.to_sim(wall)        # ones in this pass took time)
                    task = tasks[q]
                    agent = task.agent
                    t = self._scheduled.get(q, math.inf)
                    if t <= now:                    # its instant has come too: this is that wake
                        lag = wall - clock.to_wall(t)
                        task.lags.append(lag)
                    else:
                        lag = 0.0
                    task.publish(agent.wake(now if now <= agent.horizon else agent.horizon, lag))
                    self._reschedule(q)
        heap, version = self._heap, self._version
        pop = heapq.heappop
        wall = clock.wall()
        now = clock.to_sim(wall)
        while heap:
            t = heap[0][0]
            if t > now:
                wall = clock.wall()                 # time moved on while the agents worked
                now = clock.to_sim(wall)
                if t > now:
                    break
            _, _, q, v = pop(heap)
            if v != version[q]:
                continue                            # superseded
            del self._scheduled[q]
            wall = clock.wall()                     # this agent's present: how late it runs
            now = clock.to_sim(wall)
            task = tasks[q]
            agent = task.agent
            lag = wall - clock.to_wall(t)
            task.lags.append(lag)
            task.publish(agent.wake(now if now <= agent.horizon else agent.horizon, lag))
            self._reschedule(q)
        self._arm()

    def _reschedule(self, q: int) -> None:
        t = self._next_wake[q]()
        if t == math.inf:                           # at its horizon: this agent is done
            self._version[q] += 1
            self._scheduled.pop(q, None)
            if q in self._live:
                self._live.discard(q)
                self.tasks[q].outbox.flush()
                if not self._live and not self._done.done():
                    self._done.set_result(None)
            return
        if self._scheduled.get(q) == t:
            return
        v = self._version[q] = self._version[q] + 1
        self._scheduled[q] = t
        heapq.heappush(self._heap, (t, next(self._order), q, v))

    def _arm(self) -> None:
        heap, version = self._heap, self._version
        while heap and heap[0][3] != version[heap[0][2]]:
            heapq.heappop(heap)                     # superseded entries on top
        t = heap[0][0] if heap and not self._done.done() else math.inf
        if t == self._timer_at:
            return
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._timer_at = t
        if t < math.inf:
            # the loop keeps its own time: the clock says how long to wait, not when
            wait = self.clock.to_wall(t) - self.clock.wall()
            self._timer = self._loop.call_later(wait if wait > 0 else 0.0, self._on_timer)

    def _on_timer(self) -> None:
        self._timer = None
        self._timer_at = math.inf
        self._pass()
