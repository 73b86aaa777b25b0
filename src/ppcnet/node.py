"""Sans-IO node cores: the protocol of one node, driven from outside.

A core never reads a clock, sleeps or does I/O. Its driver calls

* ``start()`` once: the t = 0 broadcast (all nodes transmit at t = 0);
* ``advance(now)``: fire every own trigger up to ``now`` (eq:trigger_rule),
  returning the broadcasts, each stamped with its exact crossing instant;
* ``receive(samples, now)`` (followers): integrate to ``now``, apply all the
  samples received at that instant together (eq:sample_reset), evaluate the
  adverse-reception rule and reset s_i (eq:s_reset, sequence-aware: by m
  Delta_i when some sender advanced m sequence numbers, m = 1 in the ideal
  network), restart the flow;
* ``next_deadline()``: when to advance the core next if nothing arrives
  before: the exact instant of its next own trigger, or, when none lies
  within its look-ahead, the end of the integrated look-ahead (advanced
  there, it only integrates further); ``inf`` if none before the horizon.

``FollowerCore.resume`` builds a follower continuing a run from a reported
state (a rejoin): its correction term decayed by eq:s_flow up to ``now``.

The protocol steps that the reference simulator (reference.py) also takes,
with its own event scheduler, are the functions at the end of this module
(``held_input``, ``search_step``, ``trigger_sample``, ``apply_samples``,
``restart``): one implementation of eq:sample_hold, eq:trigger_rule,
eq:sample_reset and eq:s_reset, called by both.

A sample that breaks the barrier (|ehat_i| >= rho_i + s_i after eq:s_reset:
a forged value, losses beyond any budget, a rejoin from a stale state) never
raises: the core records a ``BarrierFault`` and applies the one recovery of
performance.recovered_s (s_i raised until |xi_i| = 0.9), outside the paper.

The same core runs under the virtual clock, the scaled wall clock, in one
process or many.

This module is longer than 400 lines: the two cores and the protocol steps
they share with the reference (eq:sample_hold to the sequence-aware
eq:s_reset) are kept in one place, so each equation has one implementation.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass
from typing import NamedTuple

from .flow import (DEFAULT_ATOL, DEFAULT_RTOL, BarrierError, FollowerFlow, FollowerLaw, Step,
                   _c_telemetry, effective_threshold, first_crossing)
from .leader import LeaderTrajectory, next_crossing
from .performance import control, recovered_s, rho, s_decay, s_reset
from .trace import Broadcast, Update


def law_of(scenario, fid: int, weights: dict[int, float] | None = None) -> FollowerLaw:
    """The constants of follower ``fid``'s closed loop in ``scenario``
    (h_i = sum_j a_ij + b_i over its in-neighbours; ``weights``: its
    graph.in_weights, where the caller has them)."""
    f = scenario.follower[fid]
    h = sum((scenario.graph.in_weights(fid) if weights is None else weights).values())
    return FollowerLaw(gain=f.gain, h=h, rho0=f.rho0, rho_inf=f.rho_inf, decay=f.decay,
                       theta=f.theta)


class Sample(NamedTuple):
    """A received broadcast: ``sender``'s state ``value`` sent at ``t_sent``
    (immutable; a named tuple, built once per reception)."""

    sender: int
    value: float
    seq: int = 0
    t_sent: float = 0.0


@dataclass(frozen=True, slots=True)
class BarrierFault:
    """Follower ``node`` found |xi| = |ehat| / (rho_i(t) + s) >= 1 at ``t``
    (or so close to 1 that its flow could not take a step: restart())
    (``at``: "reception", after eq:s_reset, or "start", a core started
    there, as a rejoin can be) and went on with s_i = ``s_raised``
    (performance.recovered_s)."""

    t: float
    node: int
    xi: float
    ehat: float
    s: float
    s_raised: float
    at: str

    def to_dict(self) -> dict:
        return {"kind": "barrier", "node": self.node, "t_sim": self.t, "xi": self.xi,
                "ehat": self.ehat, "s": self.s, "s_raised": self.s_raised, "at": self.at}


class LeaderCore:
    """Node 0: broadcasts z_0(t) whenever it drifts by c_0 from its last sample."""

    node = 0

    def __init__(self, trajectory: LeaderTrajectory, threshold: float, horizon: float):
        self.trajectory = trajectory
        self.c_eff = effective_threshold(threshold)
        self.horizon = horizon
        self.zhat = trajectory(0.0)
        self.seq = 0
        self._deadline = math.inf
        self.t = 0.0

    def start(self) -> list[Broadcast]:
        self.zhat = self.trajectory(0.0)
        self._plan(0.0)
        return [Broadcast(0.0, 0, self.zhat, 0)]

    def _plan(self, t: float) -> None:
        nxt = next_crossing(self.trajectory, t, self.zhat, self.c_eff, self.horizon)
        self._deadline = math.inf if nxt is None else nxt

    def next_deadline(self) -> float:
        return self._deadline

    def set_lookahead(self, lookahead: float) -> None:
        """Nothing: the leader's triggers are found on its closed-form
        trajectory, without integrating (FollowerCore.set_lookahead)."""

    def advance(self, now: float) -> list[Broadcast]:
        out = []
        while self._deadline <= now:
            t = self._deadline
            self.seq += 1
            self.zhat = self.trajectory(t)
            out.append(Broadcast(t, 0, self.zhat, self.seq))
            self._plan(t)
        self.t = max(self.t, now)
        return out

    def state(self, now: float) -> float:
        return self.trajectory(now)

    def telemetry_rows(self, ts, lag: float, add) -> list[Broadcast]:
        """advance(t) and then add(row) for each instant t of ``ts`` (in
        increasing order), row = (t, z_0(t), zhat, nan, 0, nan, nan, lag):
        the leader's telemetry of many instants in one call (``add`` an
        array('d'): the rows' values appended to it). Returns the broadcasts
        the advances made."""
        out: list[Broadcast] = []
        nan = math.nan
        trajectory = self.trajectory
        if type(add) is array:                   # (FollowerCore.telemetry_rows)
            add = add.extend
        for t in ts:
            if self._deadline <= t:
                out += self.advance(t)
            elif t > self.t:
                self.t = t
            add((t, trajectory(t), self.zhat, nan, 0.0, nan, nan, lag))
        return out


class FollowerCore:
    """Follower i: held samples, barrier control, correction term, trigger."""

    def __init__(self, node: int, law: FollowerLaw, threshold: float, delta: float,
                 weights: dict[int, float], z0: float, initial_samples: dict[int, float],
                 horizon: float, rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
                 lookahead: float = math.inf, t0: float = 0.0, s0: float = 0.0, seq0: int = 0,
                 held_seq: dict[int, int | None] | None = None, keep_receptions: bool = True):
        """A core starting at t0 (0 for a run's start; later for a rejoin) in
        state z0 with correction term s0, holding ``initial_samples`` with
        sequence numbers ``held_seq`` (default: 0 for each, the t = 0
        samples; None for one: not known, so its next sample counts as one
        sequence step); its first broadcast, at t0, carries sequence number
        seq0. If the barrier does not hold at t0 (a rejoin from a stale
        state), s0 is raised as after a reception that breaks it (a
        BarrierFault at "start"). ``receptions`` lists every aggregate
        update (Update) or, with ``keep_receptions`` False, only the last
        one (an agent's core: the monitor records every reception, and a
        long run's cores keep no growing list)."""
        self.node = node
        self.lookahead = lookahead
        self.law = law
        self.c_eff = effective_threshold(threshold)
        self.delta = delta                    # Delta_i (eq:Delta)
        self.weights = dict(weights)          # a_ij, b_i over Q_i
        self.held = {q: initial_samples[q] for q in self.weights}
        self.held_seq = {q: 0 if held_seq is None else held_seq.get(q) for q in self.weights}
        self.horizon = horizon
        self.flow = FollowerFlow(law, rtol, atol)
        self.faults: list[BarrierFault] = []
        self._restart(t0, z0, self._r(), s0, "start")
        self.zhat = z0
        self.seq = seq0
        self.t = t0                           # the core has been advanced to here
        self._steps: list[Step] = []          # look-ahead steps from about self.t on
        self._search_from = t0                # own trigger search starts here ...
        self._scan = 0                        # ... in this look-ahead step
        self._deadline: float | None = None
        self._exact = False                   # _deadline is a trigger, not a look-ahead end
        self.receptions: list[Update] = []
        self._keep = keep_receptions
        self._tel_law: FollowerLaw | None = None  # telemetry_rows' constants were taken from
        self._tel_k: tuple = ()

    @classmethod
    def resume(cls, scenario, node: int, z: float, s_reported: float, t_reported: float,
               held: dict[int, float], seq_reported: int, now: float,
               lookahead: float = math.inf, rtol: float = DEFAULT_RTOL,
               atol: float = DEFAULT_ATOL, keep_receptions: bool = True) -> FollowerCore:
        """Follower ``node`` of ``scenario`` continuing a run at simulated time
        ``now`` (a rejoin) from the state it last reported at ``t_reported``:
        state ``z``, correction term ``s_reported`` decayed by eq:s_flow over
        max(0, now - t_reported) (performance.s_decay), ``held`` the samples
        it holds ({in-neighbour: value}, one for each), and ``seq_reported``
        its last sequence number, so that its first broadcast, at ``now``,
        carries seq_reported + 1. The held samples' sequence numbers are not
        reported: the next sample of each in-neighbour counts as one
        sequence step (eq:s_reset as in the paper). If the barrier does not hold at ``now`` (the
        network moved on during the outage), the core starts with s raised
        (performance.recovered_s) and records one BarrierFault at "start"."""
        f = scenario.follower[node]
        s0 = s_decay(s_reported, max(0.0, now - t_reported), f.theta)
        return cls(node, law_of(scenario, node), f.threshold, scenario.delta[node],
                   scenario.graph.in_weights(node), z, held, scenario.horizon, rtol, atol,
                   lookahead, t0=now, s0=s0, seq0=seq_reported + 1,
                   held_seq={q: None for q in held}, keep_receptions=keep_receptions)

    def set_lookahead(self, lookahead: float) -> None:
        """Integrate at most ``lookahead`` simulated seconds past the last step
        when searching for the next trigger (next_deadline); from the next
        search on (a deadline already found stands)."""
        self.lookahead = lookahead

    def _r(self) -> float:
        return held_input(self.weights, self.held)

    # -- the driver's interface ------------------------------------------------------
    def start(self) -> list[Broadcast]:
        return [Broadcast(self.t, self.node, self.zhat, self.seq)]

    def next_deadline(self) -> float:
        """The exact instant of the next own trigger if nothing arrives before,
        or, when none lies within ``lookahead`` simulated seconds, the end of
        the integrated look-ahead (the core then just integrates further when
        advanced there; a small look-ahead bounds the integration wasted by
        receptions arriving first)."""
        if self._deadline is None:
            self._deadline, self._exact = self._find_trigger()
        return self._deadline

    def advance(self, now: float) -> list[Broadcast]:
        out = []
        d = self._deadline
        if d is None or d <= now:            # (a known deadline after now: nothing fires)
            while self.next_deadline() <= now:
                t = self._deadline
                self._deadline = None
                if not self._exact:
                    continue
                self.seq += 1
                self.zhat = trigger_sample(self._steps[self._scan], t)
                out.append(Broadcast(t, self.node, self.zhat, self.seq))
                self._search_from = t
        if now > self.t:
            self.t = now
            self._forget(now)
        return out

    def _forget(self, now: float) -> None:
        """Forget the look-ahead steps wholly before ``now`` and before the
        search point (never the last step)."""
        steps = self._steps
        n = min(len(steps) - 1, self._scan)
        if n > 0:
            step = steps[0]
            if step.t0 + step.h <= now:             # Step.t1
                k = 1
                while k < n:
                    step = steps[k]
                    if step.t0 + step.h > now:
                        break
                    k += 1
                del steps[:k]
                self._scan -= k

    def receive(self, samples, now: float) -> list[Broadcast]:
        """Apply every sample received at ``now`` as one aggregate update
        (eq:sample_reset, eq:s_reset: apply_samples); samples from nodes that
        are not in-neighbours are ignored. Samples come in the order they
        were sent (several of one sender: the last is held). The update is
        sequence-aware: m (sequence_steps) is the largest advance of any
        sender's sequence number over the sample held before."""
        if isinstance(samples, Sample):
            samples = [samples]
        out = self.advance(now)
        z = self.state(now, exact=True)
        newest: dict[int, int] = {}
        for sample in samples:
            if sample.sender in self.held:
                self.held[sample.sender] = sample.value
                newest[sample.sender] = sample.seq
        m = sequence_steps(self.held_seq, newest)
        self.held_seq.update(newest)
        u = apply_samples(self.flow, self.node, now, z, self._r(), newest, self.delta, self.faults,
                          tuple(newest.values()), m)
        if self._keep or not self.receptions:
            self.receptions.append(u)
        else:
            self.receptions[0] = u
        self._steps = []
        self._scan = 0
        self._search_from = now
        self._deadline = None
        return out

    def last_reception(self) -> tuple | None:
        """(adverse, ehat_before, ehat_after, s_before, s_after) of the last
        aggregate update (eq:s_reset), or None before the first."""
        if not self.receptions:
            return None
        u = self.receptions[-1]
        return (u.adverse, u.ehat_before, u.ehat_after, u.s_before, u.s_after)

    # -- state for telemetry -----------------------------------------------------------
    def state(self, now: float, exact: bool = False) -> float:
        """z_i(now), for now at or after the last reception. ``exact`` lands the
        flow on now with one exact sub-step (where a new segment starts)."""
        flow = self.flow
        if not self._steps and now <= flow.t:
            return flow.z
        while flow.t < now and flow.t < self.horizon:
            self._steps.append(flow.step(self.horizon))
        if now >= flow.t:
            if exact and self._steps:
                flow.land(self._steps[-1], now)     # the step holding now (flow.land)
            return flow.z
        step = self._step_at(now)
        return flow.land(step, now).z1 if exact else step.z_at(now)

    def telemetry(self, now: float) -> dict[str, float]:
        """z, zhat, ehat, s, rho, u at ``now`` (ehat and u on the held samples)."""
        z = self.state(now)
        return telemetry_values(self.law, now, z, self.zhat, self.flow.r, self.flow.s_at(now))

    def telemetry_rows(self, ts, lag: float, add) -> list[Broadcast]:
        """advance(t) and then add(row) for each instant t of ``ts`` (in
        increasing order), row = (t, z, zhat, ehat, s, rho, u, lag) with the
        values of telemetry(t): the telemetry of many instants in one loop,
        bitwise equal to calling advance(t) and telemetry(t) per instant (the
        same operations in the same order, eq:rho, eq:s_flow and
        eq:consensus_dynamics inlined). ``add`` may also be an array('d'):
        the rows' values are appended to it, and runs of instants where
        nothing fires are computed by the compiled loop (_flowc.telemetry,
        the same operations again) where it is built and ``ts`` is a list.
        Returns the broadcasts the advances made."""
        out: list[Broadcast] = []
        flow, steps = self.flow, self._steps
        law = self.law
        if self._tel_law is not law:          # the law's constants, as the loops take them
            self._tel_law = law
            self._tel_k = (law.rho0 - law.rho_inf, law.rho_inf, law.decay, law.theta, law.gain,
                           law.h)
        k = self._tel_k
        kernel = None
        if type(add) is array:
            # the compiled loop (_flowc.telemetry) takes the instants where nothing fires
            # and the state is in the stored steps; the Python loop the others (and all,
            # where it is not built)
            if type(ts) is list and flow._adv is not None and add.typecode == "d":
                kernel, buf = _c_telemetry, add       # (its rows are doubles, as bytes)
            add = add.extend
        i, n = 0, len(ts)
        while i < n:
            t = ts[i]
            d = self._deadline
            if kernel is not None and d is not None and d > t and steps and t < flow.t:
                scan = self._scan
                j, lo, self.t, rows = kernel(steps, 0, min(len(steps) - 1, scan), ts, i, self.t,
                                             flow.t, d, self.zhat, lag, *k, flow.r, flow.s_seg,
                                             flow.t_seg)
                if lo:                                   # what _forget forgot on the way
                    del steps[:lo]
                    self._scan = scan - lo
                buf.frombytes(rows)
                if j > i:
                    i = j
                    continue
            i += 1
            if d is None or d <= t:
                bs = self.advance(t)
                if bs:
                    out += bs
                steps = self._steps                  # (a reception or a trigger may renew it)
            elif t > self.t:                         # advance(t) when nothing fires there
                self.t = t
                if len(steps) > 1 and self._scan > 0 and steps[0].t0 + steps[0].h <= t:
                    self._forget(t)                  # (else it has nothing to forget)
            add(self._telemetry_row(t, lag, steps, k))
        return out

    def _telemetry_row(self, t: float, lag: float, steps: list[Step], k: tuple) -> tuple:
        """telemetry_rows' row of instant t, the core advanced to t."""
        flow = self.flow
        if steps and t < flow.t:                 # state(t): the first step holding t
            for step in steps:
                if step.t0 <= t <= step.t0 + step.h:
                    break
            else:                                # pragma: no cover
                raise AssertionError(f"node {self.node}: no step holds t={t}")
            th = (t - step.t0) / step.h          # Step.z_at
            z = step.z0 + step.h * th * (step.q0 + th * (step.q1 + th * (step.q2 + th * step.q3)))
        else:
            z = self.state(t)
        a, rinf, decay, theta, gain, hh = k
        rho_i = a * math.exp(-decay * t) + rinf                        # performance.rho
        s = flow.s_seg * math.exp(-theta * (t - flow.t_seg))           # performance.s_decay
        ehat = hh * z - flow.r
        vr = rho_i + s
        if abs(ehat) < vr:                                              # performance.control
            xi = ehat / vr
            u = -(gain / vr) * (math.atanh(xi) / (1.0 - xi * xi))
        else:
            u = math.nan
        return (t, z, self.zhat, ehat, s, rho_i, u, lag)

    # -- internals -----------------------------------------------------------------------
    def _restart(self, now: float, z: float, r: float, s: float, at: str) -> float:
        """restart() of this core's flow, recording faults in self.faults."""
        return restart(self.flow, self.node, now, z, r, s, at, self.faults)

    def _step_at(self, t: float) -> Step:
        for step in self._steps:
            if step.t0 <= t <= step.t1:
                return step
        raise AssertionError(f"node {self.node}: no step holds t={t}")  # pragma: no cover

    def _find_trigger(self) -> tuple[float, bool]:
        """(instant, exact): the first crossing after _search_from, searching
        the stored steps from _scan on, then integrating at most ``lookahead``
        further; (end of look-ahead, False) if there is none."""
        steps = self._steps
        while self._scan < len(steps):
            hit = first_crossing(steps[self._scan], self._search_from, self.zhat, self.c_eff)
            if hit is not None:
                return hit, True
            self._scan += 1
        flow = self.flow
        stop = flow.t + self.lookahead
        if flow.t < self.horizon:
            # search_step in a loop (FollowerFlow.advance: one call of the compiled kernel
            # where it is built), one step at least: a zero look-ahead too
            hit = flow.advance(steps, stop if stop > flow.t else math.nextafter(flow.t, math.inf),
                               self.horizon, self._search_from, self.zhat, self.c_eff)
            if hit is not None:
                self._scan = len(steps) - 1
                return hit, True
            self._scan = len(steps)
            if flow.t >= stop:
                return flow.t, False
        return math.inf, True


def telemetry_values(law: FollowerLaw, now: float, z: float, zhat: float, r: float,
                     s: float) -> dict[str, float]:
    """A follower's telemetry at ``now`` from its state z, sample zhat, held
    input r and correction term s: z, zhat, ehat, s, rho, u (eq:rho,
    eq:consensus_dynamics; u NaN outside the barrier)."""
    rho_i = rho(now, law.rho0, law.rho_inf, law.decay)
    ehat = law.h * z - r
    u = control(ehat, rho_i + s, law.gain) if abs(ehat) < rho_i + s else math.nan
    return {"z": z, "zhat": zhat, "ehat": ehat, "s": s, "rho": rho_i, "u": u}


def build_cores(scenario, rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
                lookahead: float = math.inf, nodes=None, keep_receptions: bool = True):
    """One core per node of ``scenario`` (of ``nodes``, default all):
    {0: LeaderCore, i: FollowerCore} (FollowerCore's ``keep_receptions``)."""
    sc = scenario
    z_init = sc.initial_state()
    cores: dict[int, LeaderCore | FollowerCore] = {}
    if nodes is None or 0 in nodes:
        cores[0] = LeaderCore(sc.leader, sc.leader_threshold, sc.horizon)
    for fid in sc.graph.ids:
        if nodes is not None and fid not in nodes:
            continue
        weights = sc.graph.in_weights(fid)
        cores[fid] = FollowerCore(fid, law_of(sc, fid), sc.follower[fid].threshold, sc.delta[fid],
                                  weights, z_init[fid], {q: z_init[q] for q in weights},
                                  sc.horizon, rtol, atol, lookahead,
                                  keep_receptions=keep_receptions)
    return cores


# -- the protocol steps shared with the reference simulator (reference.py) --------------

def held_input(weights: dict[int, float], held: dict[int, float]) -> float:
    """r_i = sum_j a_ij zhat_j + b_i zhat_0 over the held samples (eq:sample_hold),
    in the order of ``weights``."""
    return sum(w * held[q] for q, w in weights.items())


def search_step(flow: FollowerFlow, steps: list[Step], t_from: float, zhat: float,
                c_eff: float, horizon: float) -> float | None:
    """One adaptive step of ``flow`` (appended to ``steps``) and the first
    instant in it, from ``t_from`` on, where |z_i - zhat_i| reaches the
    threshold (eq:trigger_rule, flow.first_crossing), or None."""
    step = flow.step(horizon)
    steps.append(step)
    return first_crossing(step, t_from, zhat, c_eff)


def trigger_sample(step: Step, t: float) -> float:
    """The state broadcast at a trigger at ``t`` inside ``step``: its dense
    output at t, the sample zhat_i from then on (eq:sample_reset)."""
    return step.z_at(t)


def restart(flow: FollowerFlow, node: int, t: float, z: float, r: float, s: float, at: str,
            faults: list[BarrierFault] | None) -> float:
    """Start ``flow`` at t in state z with held input r and correction term s;
    returns the s it runs with.

    If the barrier is broken there (|ehat_i| >= rho_i + s), with ``faults`` a
    list: record a BarrierFault (``at``: "reception" or "start") in it and
    start with s raised by performance.recovered_s instead (the one
    recovery, outside the paper). With ``faults`` None (the reference, where
    thm:main excludes it) the BarrierError propagates. The barrier test is
    the flow's own (FollowerFlow.rate refuses to start outside (-1, 1)):
    nothing is computed on the normal path. With ``faults`` a list, a barrier
    that holds only within round-off counts as broken too: |xi| so close to
    1 that the first step (0.1 / stiffness) cannot move t (a forged sample
    can put it there; the flow would end the run with StepError)."""
    h_next = flow.h_next
    try:
        flow.reset(t, z, r, s)
        if faults is None or t + flow.h_next != t:
            return s
        xi = flow.ehat(z) / flow.varrho(t)
        flow.h_next = h_next             # (the first step is sized anew for s_raised)
    except BarrierError as exc:
        if faults is None:
            raise
        xi = float(exc.args[0])
    s_raised = barrier_recovery(flow.law, node, t, z, r, s, xi, at, faults)
    flow.reset(t, z, r, s_raised)
    return s_raised


def barrier_recovery(law: FollowerLaw, node: int, t: float, z: float, r: float, s: float,
                     xi: float, at: str, faults: list[BarrierFault]) -> float:
    """restart()'s fault path: the barrier is broken at t (|xi| >= 1 with s, or
    within round-off of 1):
    a BarrierFault recorded in ``faults``, and the s_i to restart with
    (performance.recovered_s). Also called by the compiled core."""
    ehat = law.h * z - r
    s_raised = recovered_s(ehat, rho(t, law.rho0, law.rho_inf, law.decay))
    faults.append(BarrierFault(t, node, xi, ehat, s, s_raised, at))
    return s_raised


#: The largest m of the sequence-aware eq:s_reset. A longer gap in a sender's
#: sequence numbers is no run of losses a budget covers (99 consecutive
#: losses) but a broken stream or a forged sequence number: trusting it
#: would raise s_i by up to m Delta_i unseen (a forged seq of 10^6 by 10^6
#: Delta_i), where the barrier recovery records a fault instead.
MAX_SEQUENCE_STEPS = 100


def sequence_steps(held_seq: dict[int, int | None], newest: dict[int, int]) -> int:
    """m of the sequence-aware eq:s_reset: the largest number of sequence
    numbers any sender advanced, newest[q] - held_seq[q], at least 1 (a
    sender whose held sequence number is not known counts 1) and at most
    MAX_SEQUENCE_STEPS. Consecutive samples of one sender differ by its
    threshold c_q (eq:trigger_rule), so k steps of q move zhat_q by at most
    k c_q and ehat_i by at most m Delta_i (eq:Delta): on an adverse update
    |ehat_i^+| <= |ehat_i^-| + m Delta_i < rho_i + s_i^- + m Delta_i, so
    s_i^+ = s_i^- + m Delta_i keeps eq:sampled_local. In the ideal network every sample arrives, one at a
    time per sender: m = 1, the paper's eq:s_reset."""
    m = 1
    for q, seq in newest.items():
        prev = held_seq.get(q)
        if prev is not None and seq - prev > m:
            m = seq - prev
    return min(m, MAX_SEQUENCE_STEPS)


def apply_samples(flow: FollowerFlow, node: int, t: float, z: float, r: float, senders,
                  delta: float, faults: list[BarrierFault] | None, seqs: tuple[int, ...] = (),
                  m: int = 1) -> Update:
    """The aggregate update of follower ``node`` at t (eq:sample_reset).

    ``flow`` has been landed at t, in state ``z``, and still holds r_i from
    before the samples of ``senders`` (with sequence numbers ``seqs``, for
    the record); ``r`` is r_i with all of them applied. ehat_i before and
    after on the held samples, s_i^- = s_i(t) by eq:s_flow, s_i^+ by
    eq:s_reset, sequence-aware: s_i^- + m Delta_i on an adverse update,
    where ``m`` (sequence_steps) is the largest number of sequence steps any
    sender advanced (m = 1: the paper's eq:s_reset exactly, 1 * Delta_i ==
    Delta_i in floating point), and the flow restarted at t with it
    (restart(): ``faults`` None raises on a broken barrier, a list records
    the fault and raises s_i further). Returns the Update record."""
    h = flow.law.h
    ehat_before = h * z - flow.r
    ehat_after = h * z - r
    s_before = flow.s_at(t)
    s_after = restart(flow, node, t, z, r, s_reset(s_before, ehat_before, ehat_after, m * delta),
                      "reception", faults)
    return Update(t, node, tuple(senders), ehat_before, ehat_after, s_before, s_after,
                  tuple(seqs), m)
