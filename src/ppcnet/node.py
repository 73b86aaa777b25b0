"""Sans-IO node cores: the protocol of one node, driven from outside.

A core never reads a clock, sleeps or does I/O. Its driver calls

* ``start()`` once: the t = 0 broadcast (all nodes transmit at t = 0);
* ``advance(now)``: fire every own trigger up to ``now`` (eq:trigger_rule),
  returning the broadcasts, each stamped with its exact crossing instant;
* ``receive(samples, now)`` (followers): integrate to ``now``, apply all the
  samples received at that instant together (eq:sample_reset), evaluate the
  adverse-reception rule and reset s_i (eq:s_reset), restart the flow;
* ``next_deadline()``: the exact instant of the next own trigger if nothing
  arrives before it (``inf`` if none before the horizon).

A sample that breaks the barrier (|ehat_i| >= rho_i + s_i after eq:s_reset:
a forged value, losses beyond any budget, a rejoin from a stale state) never
raises: the core records a ``BarrierFault`` and applies the one recovery of
performance.recovered_s (s_i raised until |xi_i| = 0.9), outside the paper.

The same core runs under the virtual clock, the scaled wall clock, in one
process or many.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .flow import (DEFAULT_ATOL, DEFAULT_RTOL, BarrierError, FollowerFlow, FollowerLaw, Step,
                   effective_threshold, first_crossing)
from .leader import LeaderTrajectory, next_crossing
from .performance import control, recovered_s, rho, s_reset
from .trace import Broadcast, Update


@dataclass(frozen=True, slots=True)
class Sample:
    """A received broadcast: ``sender``'s state ``value`` sent at ``t_sent``."""

    sender: int
    value: float
    seq: int = 0
    t_sent: float = 0.0


@dataclass(frozen=True, slots=True)
class BarrierFault:
    """Follower ``node`` found |xi| = |ehat| / (rho_i(t) + s) >= 1 at ``t``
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


class FollowerCore:
    """Follower i: held samples, barrier control, correction term, trigger."""

    def __init__(self, node: int, law: FollowerLaw, threshold: float, delta: float,
                 weights: dict[int, float], z0: float, initial_samples: dict[int, float],
                 horizon: float, rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
                 lookahead: float = math.inf, t0: float = 0.0, s0: float = 0.0, seq0: int = 0):
        """A core starting at t0 (0 for a run's start; later for a rejoin) in
        state z0 with correction term s0, holding ``initial_samples``; its
        first broadcast, at t0, carries sequence number seq0. If the barrier
        does not hold at t0 (a rejoin from a stale state), s0 is raised as
        after a reception that breaks it (a BarrierFault at "start")."""
        self.node = node
        self.lookahead = lookahead
        self.law = law
        self.c_eff = effective_threshold(threshold)
        self.delta = delta                    # Delta_i (eq:Delta)
        self.weights = dict(weights)          # a_ij, b_i over Q_i
        self.held = {q: initial_samples[q] for q in self.weights}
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

    def _r(self) -> float:
        return sum(w * self.held[q] for q, w in self.weights.items())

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
        while self.next_deadline() <= now:
            t = self._deadline
            self._deadline = None
            if not self._exact:
                continue
            step = self._steps[self._scan]
            self.seq += 1
            self.zhat = step.z_at(t)
            out.append(Broadcast(t, self.node, self.zhat, self.seq))
            self._search_from = t
        if now > self.t:
            self.t = now
            # forget look-ahead steps wholly before now and before the search point
            k = 0
            while k < min(len(self._steps) - 1, self._scan) and self._steps[k].t1 <= now:
                k += 1
            if k:
                del self._steps[:k]
                self._scan -= k
        return out

    def receive(self, samples, now: float) -> list[Broadcast]:
        """Apply every sample received at ``now`` as one aggregate update."""
        if isinstance(samples, Sample):
            samples = [samples]
        out = self.advance(now)
        z = self.state(now, exact=True)
        flow = self.flow
        ehat_before = self.law.h * z - flow.r
        s_before = flow.s_at(now)
        senders = []
        for sample in samples:
            if sample.sender in self.held:
                self.held[sample.sender] = sample.value
                senders.append(sample.sender)
        r = self._r()
        ehat_after = self.law.h * z - r
        s_after = self._restart(now, z, r, s_reset(s_before, ehat_before, ehat_after, self.delta),
                                "reception")
        self._steps = []
        self._scan = 0
        self._search_from = now
        self._deadline = None
        self.receptions.append(Update(now, self.node, tuple(senders), ehat_before, ehat_after,
                                      s_before, s_after))
        return out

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
            return flow.z
        step = self._step_at(now)
        return flow.land(step, now).z1 if exact else step.z_at(now)

    def telemetry(self, now: float) -> dict[str, float]:
        """z, zhat, ehat, s, rho, u at ``now`` (ehat and u on the held samples)."""
        z = self.state(now)
        law = self.law
        rho_i = rho(now, law.rho0, law.rho_inf, law.decay)
        s = self.flow.s_at(now)
        ehat = law.h * z - self.flow.r
        u = control(ehat, rho_i + s, law.gain) if abs(ehat) < rho_i + s else math.nan
        return {"z": z, "zhat": self.zhat, "ehat": ehat, "s": s, "rho": rho_i, "u": u}

    # -- internals -----------------------------------------------------------------------
    def _restart(self, now: float, z: float, r: float, s: float, at: str) -> float:
        """Start the flow at now with correction term s; if the barrier is
        broken there, record a BarrierFault and start it with s raised by
        performance.recovered_s instead. Returns the s the flow runs with.

        The barrier test is the flow's own (FollowerFlow.rate refuses to
        start outside (-1, 1)): nothing is computed on the normal path."""
        try:
            self.flow.reset(now, z, r, s)
            return s
        except BarrierError as exc:
            law = self.law
            ehat = law.h * z - r
            s_raised = recovered_s(ehat, rho(now, law.rho0, law.rho_inf, law.decay))
            self.faults.append(BarrierFault(now, self.node, float(exc.args[0]), ehat, s,
                                            s_raised, at))
            self.flow.reset(now, z, r, s_raised)
            return s_raised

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
        while flow.t < self.horizon:
            steps.append(flow.step(self.horizon))
            hit = first_crossing(steps[-1], self._search_from, self.zhat, self.c_eff)
            if hit is not None:
                self._scan = len(steps) - 1
                return hit, True
            self._scan = len(steps)
            if flow.t >= stop:
                return flow.t, False
        return math.inf, True


def build_cores(scenario, rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
                lookahead: float = math.inf):
    """One core per node of ``scenario``: {0: LeaderCore, i: FollowerCore}."""
    from .reference import law_of

    sc = scenario
    z_init = sc.initial_state()
    cores: dict[int, LeaderCore | FollowerCore] = {
        0: LeaderCore(sc.leader, sc.leader_threshold, sc.horizon)}
    for fid in sc.graph.ids:
        weights = sc.graph.in_weights(fid)
        cores[fid] = FollowerCore(fid, law_of(sc, fid), sc.follower[fid].threshold, sc.delta[fid],
                                  weights, z_init[fid], {q: z_init[q] for q in weights},
                                  sc.horizon, rtol, atol, lookahead)
    return cores
