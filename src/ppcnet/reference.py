"""The exact reference simulator: the hybrid solution of the whole network,
under the paper's idealised network (instantaneous, lossless delivery) or,
with a LatencyModel, over that network.

Between communication events each follower flows independently on its held
inputs (eq:sample_hold), so the network is advanced as a conservative
discrete-event simulation: every follower whose next trigger is unknown
takes adaptive steps (flow.py) until it finds one or passes the earliest
known event (a trigger, or a pending delivery), so that the earliest event
of the network, t_l, is certain. At t_l the set S_l of nodes triggering
there (within ``SIMULTANEOUS`` seconds) broadcasts, each against its own
last broadcast; every sample goes to each out-neighbour, to be applied at
its release instant (transport.latency: the injected delay, a pure draw of
(seed, sender, receiver, seq), in order per edge) or lost. Every delivery
due at t_l is applied there: a receiver aggregates all of them in one
update (eq:sample_reset), computing ehat_i before and after on the samples
it holds, resets s_i (eq:s_reset, sequence-aware: by m Delta_i when a
sender advanced m sequence numbers) and restarts its flow exactly at t_l.
With no network (or a zero link model) every delivery is due at once and
this is the paper's network exactly. The t = 0 broadcast of every node
initialises the samples of all nodes and is not counted as a transmission.

The event scheduler is this module's own (the fast path, written for whole
networks at once): it does not use the node cores of node.py, whose drivers
schedule one node at a time. The protocol steps it takes are node.py's, the
same functions FollowerCore calls: the held input r_i (held_input), one
adaptive step with its trigger search (search_step, repeated in one call:
FollowerFlow.advance, the compiled kernel's loop), the sample at a trigger
(trigger_sample), the sequence steps m (sequence_steps) and the aggregate
update with eq:s_reset and the restart of the flow (apply_samples); with the
single-follower integrator (flow.py) they are the whole protocol, so the
cores and this scheduler check each other's scheduling (they agree to the
last bit: tests/crosscheck/test_virtual_events.py, test_network_reference.py).
A broken barrier, which thm:main excludes here, raises flow.BarrierError
instead of being recovered as in the cores.

Without keep_steps the loop below runs compiled (reference_compiled.py,
_netc.c: this loop transcribed operation for operation, checked bit for bit
against it by tests/crosscheck/test_reference_compiled.py, over the ideal
network and link models); simulate(compiled=False), keep_steps or a
missing compiler run it as written here.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time

import numpy as np

from . import reference_compiled
from .flow import DEFAULT_ATOL, DEFAULT_RTOL, FollowerFlow, Step, effective_threshold, first_crossing
from .graph import LEADER
from .leader import next_crossing
from .node import apply_samples, held_input, law_of, sequence_steps, trigger_sample
from .records import Broadcasts, Deliveries, Updates
from .scenario import Scenario
from .stream import GridWindow
from .trace import DEFAULT_GRID, GridStates, Trace, grid_filler, uniform_grid
from .transport.latency import LatencyModel, release

__all__ = ["SIMULTANEOUS", "simulate"]

#: Trigger instants closer than this to the earliest one form one event (S_l).
SIMULTANEOUS = 1e-12


class _Follower:
    __slots__ = ("id", "flow", "buf", "last", "g", "row", "zhat", "c_eff", "search_from",
                 "trigger", "version", "weights", "delta", "seq", "held", "held_seq", "kept")

    def __init__(self, fid, row, flow, zhat, c_eff, weights, delta, held, kept):
        self.id = fid
        self.row = row                                # its row in the grid arrays
        self.flow = flow
        self.buf: list[Step] = []                     # steps not yet final (not sampled)
        self.last: Step | None = None                 # the last final step
        self.g = 0                                    # the first grid index not yet sampled
        self.zhat = zhat
        self.c_eff = c_eff
        self.search_from = 0.0
        self.trigger = math.inf
        self.version = 0                              # heap entries of older versions are stale
        self.weights = weights
        self.delta = delta
        self.seq = 0
        self.held = held                              # zhat_q as received here (eq:sample_hold)
        self.held_seq = {q: 0 for q in held}          # ... and its sequence number
        self.kept = kept                              # every final step (keep_steps), or None


#: How far (a fraction of the horizon) a follower is advanced at a time at
#: most: the followers behind the earliest known event take turns, the least
#: advanced first, so that one with no trigger for long is not integrated far
#: past a reception that restarts it. In the ideal network a follower is
#: advanced (within this) on to where an in-neighbour may broadcast next (its
#: known trigger, or how far it is integrated), when that is past the
#: earliest event: fewer calls, few steps past receptions. Steps and events
#: are the same for any reach: only the work wasted past receptions (the
#: integrator's step count) depends on it.
REACH = 1e-3


#: A follower's unsampled steps are checked for finality when it holds this many.
_BUFFER = 64


def simulate(scenario: Scenario, rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
             latency: LatencyModel | None = None, grid: float = DEFAULT_GRID,
             keep_steps: bool = False, on_block=None, block: int = 0,
             compiled: bool = True) -> Trace:
    """The exact hybrid solution of ``scenario``; with ``latency`` (a
    LatencyModel), over that network (see the module docstring): every
    sample after t = 0 reaches each out-neighbour at its release instant,
    or is lost; ``trace.network`` is then the model and ``trace.deliveries``
    lists every sample on every edge (trace.Delivery, release None: lost;
    a release past the horizon: still in flight at the end).

    Every follower's state is sampled on the uniform grid of spacing
    ``grid`` (trace.uniform_grid) from each integrator step's dense output
    once the step is final (no later reception can cut it): ``trace.grid``
    (trace.GridStates), what trace.dense_states would give on the final
    steps, bit for bit. The steps themselves are kept only with
    ``keep_steps`` (``trace.steps``, as before; for tests and ad-hoc
    resampling).

    With ``on_block`` the grid is streamed instead of kept (``trace.grid``
    None): on_block(trace, t, z) is called for the grid columns a:b,
    blocks of ``block`` columns from a = 0 on, in order, each as soon as
    every follower's steps are final past it, with t their instants and z
    the (N, b - a) states there (views, valid during the call) and every
    event up to t[-1] in the trace's records; the window of columns held
    meanwhile (stream.GridWindow) is bounded by a few blocks and the gap
    between events, not by the horizon (``trace.grid_held``: the most
    columns held at once). ``trace.wall_time`` leaves out the time
    spent in on_block."""
    wall0 = time.perf_counter()
    sc = scenario
    horizon = sc.horizon
    trace = Trace(sc, "reference", Broadcasts(), Updates(), deliveries=Deliveries())
    broadcast, update, delivery = trace.broadcasts.add, trace.updates.add, trace.deliveries.add
    network = latency is not None and not latency.is_zero
    z_init = sc.initial_state()
    for q in [LEADER, *sc.graph.ids]:
        broadcast(0.0, q, z_init[q], 0)

    gt = uniform_grid(horizon, grid)
    if on_block is None:
        gz = np.empty((sc.graph.n, gt.size))
        fill = grid_filler(gt, gz)
    else:
        if block < 1:
            raise ValueError(f"block must be a positive number of grid columns (got {block!r})")
        window = GridWindow(gt, sc.graph.n, block, on_block, trace)
        fill = window.fill
    # graph.in_weights and out_neighbours, for every node in one pass over the edges
    ins: dict[int, dict[int, float]] = {fid: {} for fid in sc.graph.ids}
    outs: dict[int, list[int]] = {q: [] for q in [LEADER, *sc.graph.ids]}
    for src, dst, w in sc.graph.edges:
        ins[dst][src] = w
        outs[src].append(dst)
    out = {q: tuple(sorted(v)) for q, v in outs.items()}
    fol: dict[int, _Follower] = {}
    for row, fid in enumerate(sc.graph.ids):
        weights = ins[fid]
        held = {q: z_init[q] for q in weights}       # the t = 0 samples, known to all
        flow = FollowerFlow(law_of(sc, fid, weights), rtol, atol)
        flow.reset(0.0, z_init[fid], held_input(weights, held), 0.0)
        fol[fid] = _Follower(fid, row, flow, z_init[fid],
                             effective_threshold(sc.follower[fid].threshold),
                             weights, sc.delta[fid], held, [] if keep_steps else None)
    order = list(fol.values())
    if on_block is not None:
        window.followers = order
    position = {f.id: k for k, f in enumerate(order)}

    def final(f: _Follower, k: int, end: float) -> None:
        """f.buf[:k] are final, the last of them followed by a step from ``end``."""
        buf = f.buf
        f.g = fill(f.row, f.g, buf, k, end)
        f.last = buf[k - 1]
        if f.kept is not None:
            f.kept.extend(buf[:k])
        del buf[:k]

    def settle(cut: float) -> None:
        """Every follower's steps followed by one from ``cut`` or earlier made
        final (the buffer's rule below, for all at once): a streamed window
        waits on no follower that has received nothing for a while."""
        for f in order:
            steps = f.buf
            n = 0
            while n + 1 < len(steps) and steps[n + 1].t0 <= cut:
                n += 1
            if n:
                final(f, n, steps[n].t0)

    c0_eff = effective_threshold(sc.leader_threshold)
    leader_seq = 0
    leader_value = z_init[LEADER]
    leader_next = next_crossing(sc.leader, 0.0, leader_value, c0_eff, horizon)
    if leader_next is None:
        leader_next = math.inf

    # deliveries in flight: (t_release, n, receiver, sender, seq, value); in
    # order per edge (transport.latency.release); zero delay: released at once
    pending: list = []
    counter = itertools.count()
    last_release: dict[tuple[int, int], float] = {}
    # the followers whose next trigger is unknown, by how far they are
    # integrated (flow.t), and the known triggers; (key, position, version):
    # an entry whose version is not the follower's is stale
    behind: list = [(0.0, k, 0) for k in range(len(order))]
    triggers: list = []
    t_done = 0.0                                  # every event up to here is processed
    heappush, heappop = heapq.heappush, heapq.heappop
    reach = horizon * REACH
    ideal = not network

    if compiled and not keep_steps and reference_compiled.available():
        trace.stats = dict(zip(("steps", "rejected"), reference_compiled.run(
            sc, order, out, leader_next, c0_eff, reach, rtol, atol, gt,
            gz if on_block is None else None, None if on_block is None else window, trace,
            latency if network else None)))
    else:
        while True:
            # advance every follower whose next trigger is unknown and which is
            # behind the earliest known event until it has one or has passed it;
            # then that event is certain. Each follower's flow depends on its own
            # receptions only, and its steps do not depend on how far it is
            # advanced, so neither the order nor the reach changes any step.
            t_ev = leader_next
            if pending and pending[0][0] < t_ev:
                t_ev = pending[0][0]
            while triggers:
                t_tr, k, v = triggers[0]
                if order[k].version != v:
                    heappop(triggers)
                    continue
                if t_tr < t_ev:
                    t_ev = t_tr
                break
            while behind and behind[0][0] < t_ev:
                key, k, v = heappop(behind)
                f = order[k]
                if f.version != v:
                    continue
                flow, steps, zhat, c_eff, t_from = f.flow, f.buf, f.zhat, f.c_eff, f.search_from
                t_stop = t_ev
                if ideal:      # on to where an in-neighbour may broadcast next, if later
                    bound = math.inf
                    for q in f.weights:
                        if q == LEADER:
                            e = leader_next
                        else:
                            g = fol[q]
                            e = g.trigger if g.trigger != math.inf else g.flow.t
                        if e < bound:
                            bound = e
                    if bound > t_stop:
                        t_stop = bound
                if t_stop > key + reach:
                    t_stop = key + reach
                hit = flow.advance(steps, t_stop, horizon, t_from, zhat, c_eff)
                if hit is not None:
                    f.trigger = hit
                    heappush(triggers, (hit, k, v))
                    if hit < t_ev:
                        t_ev = hit
                elif flow.t < horizon:
                    heappush(behind, (flow.t, k, v))
                if len(steps) >= _BUFFER:                 # bound the unsampled steps
                    n = 0
                    while n + 1 < len(steps) and steps[n + 1].t0 <= t_done:
                        n += 1
                    if n:
                        final(f, n, steps[n].t0)
            if t_ev > horizon:
                break

            # S_l: every node triggering at t_ev; eq:sample_reset
            fired: list[tuple[int, int, float]] = []
            cutoff = t_ev + SIMULTANEOUS
            if leader_next <= cutoff:
                leader_seq += 1
                leader_value = sc.leader(leader_next)
                broadcast(t_ev, LEADER, leader_value, leader_seq)
                fired.append((LEADER, leader_seq, leader_value))
            firing = []
            while triggers and triggers[0][0] <= cutoff:
                _, k, v = heappop(triggers)
                if order[k].version == v:
                    firing.append(k)
            for k in sorted(firing):
                f = order[k]
                value = trigger_sample(f.buf[-1], f.trigger)  # the trigger lies in the last step
                f.seq += 1
                f.zhat = value
                broadcast(t_ev, f.id, value, f.seq)
                fired.append((f.id, f.seq, value))
                f.trigger = math.inf
                f.search_from = t_ev

            # each sample to each out-neighbour: at its release, or lost
            for q, seq, value in fired:
                for i in out[q]:
                    d = latency.draw(q, i, seq) if network else 0.0
                    if d is None:
                        delivery(q, i, seq, t_ev, None)
                        continue
                    t_rel = release(t_ev, d, last_release.get((q, i), -math.inf))
                    last_release[q, i] = t_rel
                    if network:
                        delivery(q, i, seq, t_ev, t_rel)
                    heappush(pending, (t_rel, next(counter), i, q, seq, value))

            # receptions: every delivery due now, aggregated per receiver; eq:s_reset
            due: dict[int, dict[int, tuple[int, float]]] = {}
            while pending and pending[0][0] <= cutoff:
                t_rel, _, i, q, seq, value = heappop(pending)
                due.setdefault(i, {})[q] = (seq, value)     # in order per edge: the newest is held
            for i in sorted(due):
                f = fol[i]
                flow = f.flow
                steps = f.buf
                while steps and steps[-1].t0 >= t_ev:
                    steps.pop()
                if steps:
                    steps[-1] = flow.land(steps[-1], t_ev)
                    final(f, len(steps), t_ev)          # the landed step and those before: final
                f.trigger = math.inf
                f.version += 1                          # its heap entries are stale now
                f.search_from = t_ev
                newest = {q: seq for q, (seq, _) in due[i].items()}
                m = sequence_steps(f.held_seq, newest)
                for q, (seq, value) in due[i].items():
                    f.held[q] = value
                    f.held_seq[q] = seq
                r = held_input(f.weights, f.held)
                update(apply_samples(flow, i, t_ev, flow.z, r, newest, f.delta, None,
                                     tuple(newest.values()), m), r)
                if flow.t < horizon:
                    heappush(behind, (flow.t, position[i], f.version))

            # the new samples move every broadcaster's own trigger reference
            for q, _, _ in fired:
                if q == LEADER:
                    nxt = next_crossing(sc.leader, t_ev, leader_value, c0_eff, horizon)
                    leader_next = math.inf if nxt is None else nxt
                else:
                    f = fol[q]
                    if f.trigger != math.inf:
                        continue
                    k = position[q]
                    hit = None
                    if f.buf and f.buf[-1].t1 > t_ev:
                        hit = first_crossing(f.buf[-1], t_ev, f.zhat, f.c_eff)
                    if hit is not None:
                        f.trigger = hit
                        heappush(triggers, (hit, k, f.version))
                    elif f.flow.t < horizon and q not in due:
                        heappush(behind, (f.flow.t, k, f.version))
            t_done = t_ev
            if on_block is not None and window.wants_settle:
                window.wants_settle = False
                settle(t_done)

        if on_block is not None:                        # the tails, a block of columns at a time
            for b in range(window.done + block, gt.size, block):
                settle(gt[b])
        for f in order:                                 # the rest of every trajectory is final
            if f.buf:
                final(f, len(f.buf), math.inf)
            elif f.last is not None:
                f.g = fill(f.row, f.g, [f.last], 1, math.inf)
        trace.stats = {"steps": sum(f.flow.n_steps for f in order),
                       "rejected": sum(f.flow.n_rejected for f in order)}
    if on_block is None:
        trace.grid = GridStates(grid, gt, gz)
        trace.grid_held = gt.size
    else:
        window.flush(gt.size)
        trace.grid_held = window.peak
    if keep_steps:
        trace.steps = {f.id: f.kept for f in order}
    if network:
        trace.network = latency
    # the simulation's own time: without what on_block spent (the streamed audit)
    trace.wall_time = time.perf_counter() - wall0 - (0.0 if on_block is None else window.spent)
    return trace
