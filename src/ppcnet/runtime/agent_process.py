"""``ppcnet agent``: one node (or a group of nodes) as its own OS process.

The agent subscribes to its in-neighbours' broadcasts and to the run's
control keys, declares its liveliness token, waits for the start barrier
(runtime/session.py) and then runs its Agents on one WallScheduler on the
scaled wall clock (runtime/wall.py). At the horizon it announces its last sequence
number (``ctl/end/<node>``), waits until every in-neighbour's last sample is
here, and publishes its final report (``ctl/done/<node>``, checked by the
monitor's parse_done).

``--rejoin``: a follower that was lost asks the monitor (queryable
``ppcnet/<run>/state/<node>``) for its last telemetry and the run's epoch,
and resumes from it (``_rejoining_agent``).
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time

import numpy as np
import zenoh

from ..clock import ScaledWallClock
from ..keys import Keys
from ..monitor import MAX_LISTED_FAULTS
from ..node import FollowerCore
from ..node_compiled import compile_core
from ..options import AgentOptions
from ..report import json_safe
from ..scenario import Scenario
from ..transport.zenoh import ZenohTransport
from .agent import Agent, build_agents
from .session import ACK, DRAIN_TIMEOUT, ProcessError, control, epoch_to_monotonic, open_transport, session_config
from .scheduler import AgentTask, WallScheduler, telemetry_batch
from .wall import SWITCH_INTERVAL, freeze_heap, lag_stats, on_loop, run_precise, subscribe_broadcasts


def agent_main(opts: AgentOptions) -> int:
    sc = opts.scenario
    for node in opts.nodes:
        if node != 0 and node not in sc.follower:
            raise ProcessError(f"--node {node}: no such node in {sc.source} "
                               f"(nodes: 0, {', '.join(map(str, sc.graph.ids))})")
    if opts.rejoin and 0 in opts.nodes:
        raise ProcessError("--rejoin: only a follower can rejoin (the leader's state is z_0(t))")
    if opts.rejoin and len(opts.nodes) != 1:
        raise ProcessError("--rejoin: one follower per process")
    z = opts.zenoh
    transport = open_transport(session_config(z.connect, z.listen, z.config))
    # Zenoh callbacks need the GIL promptly: ask a busy loop to yield it sooner
    sys.setswitchinterval(SWITCH_INTERVAL)
    try:
        return run_precise(_agents(opts, transport))
    finally:
        transport.close()


async def _agents(opts: AgentOptions, transport: ZenohTransport) -> int:
    """The process's nodes (``--node``: one, or a group with
    ``launch --agents-per-process`` / ``run --workers``), on one
    WallScheduler: one loop, one Zenoh session and one clock."""
    sc, nodes = opts.scenario, opts.nodes
    keys = Keys(opts.run)
    loop = asyncio.get_running_loop()
    stop, start = control(loop, transport, keys)
    period = 1.0 / opts.telemetry_rate
    latency = opts.injected.latency_model()
    rejoined = None
    if opts.rejoin:
        node = nodes[0]
        state = _query_state(transport, keys, node, opts.start_timeout)
        try:
            epoch, scale = float(state["epoch_unix"]), float(state["time_scale"])
            if not (math.isfinite(epoch) and math.isfinite(scale) and scale > 0):
                raise ValueError("epoch or time scale")
            agent, rejoined = _rejoining_agent(
                sc, node, latency, period, state, ScaledWallClock(scale, epoch_to_monotonic(epoch)).now())
        except (KeyError, ValueError, TypeError, ArithmeticError) as exc:
            raise ProcessError(f"--rejoin: the state the monitor of run '{keys.run}' gave for node "
                               f"{node} is malformed ({type(exc).__name__}: {exc})") from None
        agents = {node: agent}
    else:
        agents = build_agents(sc, latency, period, lookahead=0.05, nodes=set(nodes),
                              telemetry_wake_every=telemetry_batch(len(nodes)))
    clock = ScaledWallClock()              # started once the run's epoch is known
    tasks = {q: AgentTask(a, keys, transport.put, clock) for q, a in agents.items()}
    scheduler = WallScheduler(tasks, clock)

    subscribe_broadcasts(transport, keys, loop, scheduler)
    freeze_heap()                          # the agents just built, out of the collector's way
    # in-neighbours announce the end of their broadcasts with their last sequence
    # number (ctl/end/<q>); once each one's last sample is here, nothing is in
    # flight. (The marker may overtake the sample: another subscriber, another thread.)
    last_seq_of: dict[int, int] = {}

    def on_end(key, payload, wall):
        try:
            last_seq_of[keys.node_of(key)] = int(json.loads(payload)["seq"])
        except (ValueError, KeyError, TypeError):
            pass
    transport.subscribe(keys.ctl("end/*"), on_loop(loop, on_end))

    def all_in() -> bool:
        return all(j in last_seq_of and agent.last_seq(j) >= last_seq_of[j]
                   for agent in agents.values() for j in agent.in_neighbours)
    tokens = [transport.session.liveliness().declare_token(keys.alive(q)) for q in agents]
    who = nodes[0] if len(nodes) == 1 else ",".join(map(str, nodes))
    try:
        if opts.rejoin:
            clock.start(epoch_to_monotonic(epoch), scale)
        else:
            start.fetch(transport.session, keys.ctl("start"), nodes[0])
            waiter = asyncio.ensure_future(stop.wait())
            done, _ = await asyncio.wait({start.future, waiter}, timeout=opts.start_timeout,
                                         return_when=asyncio.FIRST_COMPLETED)
            waiter.cancel()
            if stop.is_set():
                return 130
            if start.future not in done:
                print(f"ppcnet agent {who}: no start from the launcher within "
                      f"{opts.start_timeout:g} s (run '{opts.run}'); is everyone connected?",
                      file=sys.stderr)
                return 2
            epoch, scale = start.future.result()
            clock.start(epoch_to_monotonic(epoch), scale)
        for agent in agents.values():
            agent.core.set_lookahead(0.05 * clock.time_scale)
        runner = asyncio.ensure_future(scheduler.run())
        stopper = asyncio.ensure_future(stop.wait())
        await asyncio.wait({runner, stopper}, return_when=asyncio.FIRST_COMPLETED)
        if runner.done() and not runner.cancelled() and runner.exception():
            raise runner.exception()
        complete = not stop.is_set() and runner.done()
        runner.cancel()
        stopper.cancel()
        for q, agent in agents.items():
            transport.put(keys.ctl(f"end/{q}"), json.dumps({"seq": agent.core.seq}).encode())
        if complete:
            # samples still arriving from in-neighbours are counted as held past the horizon
            # (a condition; the deadline only bounds a wait for a crashed in-neighbour)
            deadline = clock.wall() + DRAIN_TIMEOUT
            while not all_in() and clock.wall() < deadline:
                await asyncio.sleep(0.005)
        for q, agent in agents.items():
            task = tasks[q]
            task.outbox.flush()
            done_msg = {"node": q, "complete": complete, "sent": agent.sent,
                        "telemetry": agent.telemetry_rows, "records": agent.records,
                        "dropped": dict(agent.dropped),
                        "lost_injected": agent.lost_injected,
                        "in_flight": {str(j): n for j, n in agent.in_flight().items()},
                        "lag": lag_stats(np.array(task.lags)), "rejoined": rejoined,
                        "faults": agent.faults()[:MAX_LISTED_FAULTS],
                        "barrier_faults": len(agent.faults())}
            transport.put(keys.ctl(f"done/{q}"), json.dumps(json_safe(done_msg)).encode())
        # only once the done messages are at the monitor may the tokens go: their DELETE
        # travels ahead of queued data, and closing the session drops what is still queued
        # (the monitor then counted the last nodes of a group lost, the run incomplete);
        # a stopped run does not wait long: its monitor may be stopping too
        reached_monitor(transport, keys, nodes[0],
                        DONE_CONFIRM_TIMEOUT if complete else STOPPED_CONFIRM_TIMEOUT)
        return 0 if complete else 130
    finally:
        start.close()
        for token in tokens:
            token.undeclare()


#: the longest wait (wall s) for the monitor to confirm that the done messages reached it
#: (a stopped run: the shorter)
DONE_CONFIRM_TIMEOUT = 2.0
STOPPED_CONFIRM_TIMEOUT = 0.2


def reached_monitor(transport: ZenohTransport, keys: Keys, node: int, timeout: float) -> bool:
    """Whether what this session has put so far at priority DATA has reached
    the monitor: a query to its state queryable, sent after those puts at the
    same priority (so behind them on every link, in order), is answered only
    once they are there; the monitor answers ``?ack`` at once (an error
    reply, without computing the node's state). False when no monitor
    answered within ``timeout`` wall seconds (Zenoh then gives its own
    "Timeout" error reply) or there is no monitor to ask."""
    try:
        replies = transport.session.get(f"{keys.state(node)}?{ACK}", timeout=timeout,
                                        priority=zenoh.Priority.DATA,
                                        congestion_control=zenoh.CongestionControl.BLOCK,
                                        express=True)
        for reply in replies:
            if reply.ok is not None or reply.err.payload.to_bytes() != b"Timeout":
                return True
    except Exception:  # noqa: BLE001 - a closed session: nothing to confirm
        pass
    return False


def _query_state(transport: ZenohTransport, keys: Keys, node: int, timeout: float) -> dict:
    """Ask the monitor for ``node``'s last telemetry until it answers or
    ``timeout`` wall seconds pass. Each get waits 0.25 s at first, then twice
    as long each time up to 2 s: a query that goes unanswered (a session just
    opened) costs a quarter of a second, not the whole 2 s, while a monitor
    slow to answer is still given time."""
    deadline = time.monotonic() + timeout
    wait = 0.25
    while time.monotonic() < deadline:
        for reply in transport.session.get(keys.state(node), timeout=wait):
            try:
                return json.loads(reply.ok.payload.to_bytes())
            except Exception:  # noqa: BLE001 - an error reply; ask again
                continue
        wait = min(2.0, 2 * wait)
        time.sleep(0.1)
    raise ProcessError(f"--rejoin: no monitor of run '{keys.run}' answered for node {node} "
                       f"within {timeout:g} s")


def _rejoining_agent(sc: Scenario, node: int, latency, period, state: dict, now: float):
    """A follower resuming at simulated time ``now`` from the state the
    monitor gave (its last telemetry, every node's last broadcast and
    sequence number): FollowerCore.resume does the protocol's part (s
    decayed by eq:s_flow, a barrier broken meanwhile recovered and
    recorded); here the JSON is read (KeyError, ValueError, TypeError when
    malformed) and the Agent made around the core."""
    weights = sc.graph.in_weights(node)
    held = {q: float(state["held"][str(q)]) for q in weights}
    z, t_last = float(state["z"]), float(state["t"])
    core = FollowerCore.resume(sc, node, z, float(state["s"]), t_last, held, int(state["seq"]),
                               now, lookahead=0.05, keep_receptions=False)
    resumed = {"t": now, "from_t": t_last, "z": z, "s": core.flow.s_seg,
               "s_raised_for_barrier": bool(core.faults)}
    agent = Agent(sc, node, compile_core(core), latency, period, telemetry_wake_every=10)
    agent.resume(now, {int(q): int(v) for q, v in state.get("last_seq", {}).items()})
    return agent, resumed
