"""WallScheduler, the wall-clock driver of a process's agents, without a network."""

import asyncio
import math
import time

from ppcnet.clock import ScaledWallClock
from ppcnet.reference import simulate
from ppcnet.scenario import load
from ppcnet.trace import Broadcast
from ppcnet.messages import encode_broadcast
from ppcnet.keys import Keys
from ppcnet.runtime.agent import build_agents
from ppcnet.runtime.scheduler import AgentTask, WallScheduler
from ppcnet.transport.latency import LatencyModel, LinkModel


def test_a_sample_that_arrives_before_the_start_is_timed_on_the_run_s_clock(paper):
    # Across processes a broadcast can reach an agent before that agent's own
    # start message (which carries the epoch): it must be timed against the
    # epoch once known, not at -inf (which applied it at t = 0 and made a lag of inf).
    async def main():
        agent = build_agents(paper, LatencyModel(LinkModel(), {}, seed=0), 0.01, lookahead=0.05,
                             nodes={1}, telemetry_wake_every=10)[1]
        clock = ScaledWallClock(1.0)           # not started: the epoch is not known yet
        task = AgentTask(agent, Keys("t"), lambda key, payload: None, clock)
        scheduler = WallScheduler({1: task}, clock)
        wall = time.monotonic()
        scheduler.hearing(0)("ppcnet/t/bcast/0",
                             encode_broadcast(Broadcast(0.02, 0, 0.0099, 1), wall), wall)
        assert agent.records == 0 and not agent.in_flight()
        clock.start(wall - 0.5)               # the run began 0.5 s before that arrival
        runner = asyncio.ensure_future(scheduler.run())
        await asyncio.sleep(0)                # the scheduler runs up to its first wait
        try:
            assert agent.records == 1
            rec = agent.core.receptions[-1]
            assert rec.senders == (0,) and abs(rec.t - 0.5) < 1e-9
            assert all(math.isfinite(lag) for lag in task.lags)
        finally:
            runner.cancel()

    asyncio.run(main())


def test_the_task_takes_every_time_from_its_clock(paper):
    # A wall source 10^6 s ahead of time.monotonic: a task that read the system
    # clock itself (or handed the clock's instants to loop.call_at) would wait
    # for days or fire everything at once; on its own clock it runs the leader
    # over 3 s at 10x and sends exactly the reference's broadcasts.
    sc = load(paper.source, ["horizon=3"])

    def wall():
        return time.monotonic() + 1e6

    async def main():
        agent = build_agents(sc, LatencyModel(LinkModel(), {}, seed=0), 0.01, lookahead=0.5,
                             nodes={0}, telemetry_wake_every=10)[0]
        clock = ScaledWallClock(10.0, wall=wall)
        clock.start()
        task = AgentTask(agent, Keys("t"), lambda key, payload: None, clock)
        await asyncio.wait_for(WallScheduler({0: task}, clock).run(), timeout=30)
        return agent, task

    agent, task = asyncio.run(main())
    ref = [b for b in simulate(sc).broadcasts if b.node == 0 and b.t > 0]
    assert agent.core.seq == len(ref) == ref[-1].seq
    assert task.lags and all(0 <= lag < 1 for lag in task.lags)    # wall seconds late


def test_samples_from_zenoh_threads_reach_the_loop_in_order_with_few_wakeups():
    import threading

    from ppcnet.runtime import wall

    async def main():
        loop = asyncio.get_running_loop()
        got: list[tuple[str, int]] = []
        all_in = asyncio.Event()
        n_threads, n_each = 3, 2000

        def fn(key, payload, t):
            got.append((key, payload))
            if len(got) == n_threads * n_each:
                all_in.set()
        callbacks = [wall.on_loop(loop, fn) for _ in range(n_threads)]   # one subscription each
        inbox = wall._inboxes[loop]
        drains = 0
        drain = inbox.drain

        def counting_drain():
            nonlocal drains
            drains += 1
            drain()
        inbox.drain = counting_drain
        threads = [threading.Thread(target=lambda k=k: [callbacks[k](f"k{k}", i, 0.0)
                                                         for i in range(n_each)])
                   for k in range(n_threads)]
        for t in threads:
            t.start()
        await asyncio.wait_for(all_in.wait(), timeout=30)
        for t in threads:
            t.join()
        return got, drains
    got, drains = asyncio.run(main())
    for k in range(3):            # each subscription's samples in their order, none lost
        assert [p for key, p in got if key == f"k{k}"] == list(range(2000))
    assert drains < len(got)      # bursts share a wake-up


def test_an_inbox_does_not_keep_its_loop_alive_and_drops_samples_after_it_closed():
    import gc

    from ppcnet.runtime import wall
    loop = asyncio.new_event_loop()
    got = []
    callback = wall.on_loop(loop, lambda key, payload, t: got.append(payload))
    inbox = wall._inboxes[loop]
    loop.close()
    for i in range(1000):                     # Zenoh threads still delivering after the end
        callback("k", i, 0.0)
    assert inbox.dead and len(inbox.queue) == 0 and got == []
    n = len(wall._inboxes)
    del loop
    gc.collect()
    assert len(wall._inboxes) == n - 1         # the closed loop is not kept for the inbox's sake


def test_the_agents_of_a_process_take_turns_for_their_telemetry_batches(paper):
    # on the wall clock an agent wakes for telemetry every 10 instants; the agents of
    # one process wake at different phases (position mod 10), so their batches do not all
    # fall on the same instant (a burst that made every trigger due then late)
    agents = build_agents(paper, LatencyModel(LinkModel(), {}, seed=0), 0.01, lookahead=0.05,
                          telemetry_wake_every=10)
    for q, a in agents.items():
        a.core.next_deadline = lambda: math.inf          # telemetry alone decides
        assert math.isclose(a.next_wake(), (q % 10) * 0.01)
        a._k_tel = q % 10 + 1                             # past this phase: the next turn
        assert math.isclose(a.next_wake(), (q % 10 + 10) * 0.01)


def test_a_sample_after_the_horizon_is_held_not_lost(paper):
    # in launch mode the process's one agent finishes first, then waits for its
    # in-neighbours' last samples (their sequence numbers): those must still be
    # taken (last_seq) and counted as in flight, not dropped by a finished scheduler
    sc = load(paper.source, ["horizon=0.2"])

    async def main():
        agent = build_agents(sc, LatencyModel(LinkModel(), {}, seed=0), 0.01, lookahead=0.05,
                             nodes={1}, telemetry_wake_every=10)[1]
        clock = ScaledWallClock(10.0)
        clock.start()
        task = AgentTask(agent, Keys("t"), lambda key, payload: None, clock)
        scheduler = WallScheduler({1: task}, clock)
        await asyncio.wait_for(scheduler.run(), timeout=30)
        wall = clock.wall()
        scheduler.hearing(0)("ppcnet/t/bcast/0",
                             encode_broadcast(Broadcast(0.15, 0, 0.01, 7), wall), wall)
        await asyncio.sleep(0)
        return agent
    agent = asyncio.run(main())
    assert agent.last_seq(0) == 7
    assert agent.in_flight() == {0: 1}


def test_one_scheduler_hands_its_own_agents_broadcasts_to_their_listeners(paper):
    # no network at all (the put drops everything): every broadcast of the process's
    # agents reaches each agent that hears it, through Outbox.local alone
    sc = load(paper.source, ["horizon=1"])
    puts = []

    async def main():
        agents = build_agents(sc, LatencyModel(LinkModel(), {}, seed=0), 0.01, lookahead=0.5,
                              telemetry_wake_every=10)
        clock = ScaledWallClock(10.0)
        clock.start()
        tasks = {q: AgentTask(a, Keys("t"), lambda key, payload: puts.append(key), clock)
                 for q, a in agents.items()}
        await asyncio.wait_for(WallScheduler(tasks, clock).run(), timeout=30)
        await asyncio.sleep(0)
        return agents
    agents = asyncio.run(main())
    edges = [(i, q) for i, a in agents.items() for q in a.in_neighbours]
    assert edges and all(agents[q].core.seq > 0 for _, q in edges)
    for i, q in edges:
        assert agents[i].last_seq(q) == agents[q].core.seq, (q, i)
    assert sum(a.records for a in agents.values()) > 0
    assert sum(1 for k in puts if "/bcast/" in k) == sum(a.sent for a in agents.values())


def test_a_large_process_batches_its_telemetry_over_more_instants(paper):
    """scheduler.telemetry_batch: 10 instants up to 20 agents a process, then
    half their number, at most 50; an AgentTask's outbox batches its records
    and telemetry as its agent wakes for telemetry."""
    from ppcnet.runtime.scheduler import telemetry_batch
    assert [telemetry_batch(n) for n in (1, 13, 20, 21, 60, 100, 101, 1000)] == \
        [10, 10, 10, 10, 30, 50, 50, 50]
    agents = build_agents(paper, LatencyModel(LinkModel(), {}, seed=0), 0.01, lookahead=0.05,
                          telemetry_wake_every=30)
    task = AgentTask(agents[1], Keys("t"), lambda key, payload: None, ScaledWallClock(1.0))
    assert task.outbox.batch == 30
    assert AgentTask(agents[1], Keys("t"), lambda key, payload: None, ScaledWallClock(1.0),
                     batch=7).outbox.batch == 7


def test_an_agent_that_fails_on_a_sample_ends_the_run_with_its_exception(paper):
    # (on the Zenoh path the sample comes through the inbox, which would only log it)
    async def main():
        agents = build_agents(paper, LatencyModel(LinkModel(), {}, seed=0), 0.01, lookahead=0.05,
                              nodes={1, 2}, telemetry_wake_every=10)
        clock = ScaledWallClock(1.0)
        clock.start()
        tasks = {q: AgentTask(a, Keys("t"), lambda key, payload: None, clock) for q, a in agents.items()}
        scheduler = WallScheduler(tasks, clock)
        listener = scheduler.heard[0][0].agent

        def broken(*args):
            raise ZeroDivisionError("a bug in an agent")
        listener.on_decoded = broken
        runner = asyncio.ensure_future(scheduler.run())
        await asyncio.sleep(0)
        wall = time.monotonic()
        scheduler.hearing(0)("ppcnet/t/bcast/0", encode_broadcast(Broadcast(0.02, 0, 0.0099, 1), wall), wall)
        try:
            await asyncio.wait_for(runner, timeout=30)
        except ZeroDivisionError as exc:
            return str(exc)
    assert asyncio.run(main()) == "a bug in an agent"


def test_a_scheduler_without_agents_returns_at_once():
    async def main():
        clock = ScaledWallClock(1.0)
        clock.start()
        await asyncio.wait_for(WallScheduler({}, clock).run(), timeout=5)
        return True
    assert asyncio.run(main())
