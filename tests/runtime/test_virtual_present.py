"""run_virtual keeps the wakes scheduled at the present instant in a FIFO
beside its heap: the run is the one a plain heap of (t, order) entries
gives (the driver before that change, written out here as the oracle),
event for event, also where outsiders' puts and delayed deliveries fall on
the same instants as the agents' own wakes."""

import heapq
import itertools
import math

import pytest

from ppcnet import generate
from ppcnet.certificate import certify
from ppcnet.keys import Keys
from ppcnet.messages import DecodeError, decode_broadcast, encode_broadcast
from ppcnet.monitor import Monitor
from ppcnet.runtime.agent import Outbox, build_agents
from ppcnet.runtime.virtual import VIRTUAL_TELEMETRY_BATCH, _SimTime, run_virtual
from ppcnet.scenario import from_dict
from ppcnet.trace import Broadcast
from ppcnet.transport.latency import LatencyModel, LinkModel
from ppcnet.transport.memory import MemoryBus


def plain_heap_run(agents, keys, monitor, injections):
    """The virtual driver with every wake on the heap (ppcnet 7ec7298)."""
    clock = _SimTime()
    bus = MemoryBus(clock)
    heap, order = [], itertools.count()
    scheduled, version = {}, {q: 0 for q in agents}

    def reschedule(q):
        t = agents[q].next_wake()
        if t == math.inf or scheduled.get(q) == t:
            return
        v = version[q] = version[q] + 1
        scheduled[q] = t
        heapq.heappush(heap, (t if t > clock.t else clock.t, next(order), q, v))

    def deliver(q, receivers):
        def cb(key, payload, now):
            try:
                decoded = decode_broadcast(payload)
            except DecodeError as exc:
                decoded = exc
            for i, agent in receivers:
                agent.on_decoded(q, decoded, now)
                reschedule(i)
        return cb

    outbox = {q: Outbox(bus.put, keys, q, telemetry_batch=VIRTUAL_TELEMETRY_BATCH) for q in agents}
    receivers = {}
    for i, agent in agents.items():
        for q in agent.in_neighbours:
            if q not in receivers:
                receivers[q] = []
                bus.subscribe(keys.bcast(q), deliver(q, receivers[q]))
            receivers[q].append((i, agent))
    bus.subscribe(keys.everything(), monitor.on_payload)
    monitor.sink_flush_rows = 1 << 18
    for t, key, payload in injections:
        heapq.heappush(heap, (t, next(order), -1, (key, payload)))
    for q, agent in agents.items():
        outbox[q].send(agent.start())
    for q in agents:
        reschedule(q)
    while heap:
        t, _, q, v = heapq.heappop(heap)
        clock.t = t
        if q < 0:
            bus.put(*v)
            continue
        if v != version[q]:
            continue
        del scheduled[q]
        outbox[q].send(agents[q].wake(t))
        reschedule(q)
    for box in outbox.values():
        box.flush()
    return clock.t


def run_both(sc, link, injections):
    out = []
    for driver in (plain_heap_run, run_virtual):
        agents = build_agents(sc, LatencyModel(link, seed=4), 0.01, lookahead=0.02,
                              telemetry_wake_every=0, keep_receptions=True)
        monitor = Monitor(sc, certify(sc), 0.01)
        t = driver(agents, Keys("present"), monitor, injections)
        t = t if isinstance(t, float) else t["t_reached"]
        out.append((t, repr(list(monitor.broadcasts)), repr(monitor.receptions),
                    monitor.grid.data.tobytes(), {q: (repr(a.core.receptions), dict(a.dropped))
                                                  for q, a in agents.items() if q}))
    return out


def forged_at_instants(sc, keys, sender):
    """Plausible broadcasts of ``sender`` put by an outsider at the very instants
    the clean run's broadcasts (any node's) and telemetry instants fall on."""
    agents, monitor = build_agents(sc, LatencyModel(LinkModel()), 0.01, lookahead=0.02,
                                   telemetry_wake_every=0), Monitor(sc, certify(sc), 0.01)
    run_virtual(agents, keys, monitor)
    ts = sorted({b.t for b in monitor.broadcasts})[5:400:7] + [0.0, 0.5, 1.0, 2.0]
    z = sc.initial_state()[sender]
    return [(t, keys.bcast(sender), encode_broadcast(Broadcast(t, sender, z + 0.01 * k, 10**6 + k)))
            for k, t in enumerate(sorted(ts))]


@pytest.mark.parametrize("link", [LinkModel(), LinkModel(0.004, 0.002, 0.05)],
                         ids=["ideal", "delayed"])
def test_the_present_fifo_runs_as_the_plain_heap(paper, link):
    inj = forged_at_instants(paper, Keys("present"), 1)
    plain, fifo = run_both(paper, link, inj)
    assert fifo == plain
    assert sum(len(r) for r, _ in plain[4].values()) > 1000     # the runs did receive


def test_a_generated_fleet_runs_as_the_plain_heap():
    sc = from_dict(generate.scenario(40, "random", seed=5, horizon=2.0), "gen-present")
    plain, fifo = run_both(sc, LinkModel(), forged_at_instants(sc, Keys("present"), 3))
    assert fifo == plain
