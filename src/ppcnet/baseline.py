"""Baselines: what event-triggered broadcasting saves, and what it costs
(issue 11, section 4).

The same controller, eq:consensus_dynamics with rho_i (eq:rho), s_i
(eq:s_flow, eq:s_reset) and the same certificate, under two other ways of
communicating:

* ``continuous``: every neighbour's state is always known, so ehat_i = e_i
  at every instant, no sample is ever replaced and s_i stays at s_i(0) = 0
  (eq:s_flow; eq:s_reset never fires): the coupled ODE of all followers

      dz_i/dt = -(k_i / rho_i) phi_T(e_i / rho_i),  e = W (z - 1 z_0),

  integrated here by an adaptive Dormand-Prince 5(4) pair on the whole
  vector (the tableau of flow.py), every component's local error within
  atol + rtol |z_i| (max norm; rtol 1e-9, atol 1e-11 by default, as
  flow.py), a trial stage with |e_i| >= rho_i rejected and the step shrunk,
  and every step ending on the metric grid. Its transmissions are not a
  number: a continuous channel (``None`` in the summary).
* ``periodic[:PERIOD]``: every node broadcasts its state at k PERIOD, k = 1,
  2, ... (all at once: a synchronous sampled-data loop), and every receiver
  applies the samples of an instant as one aggregate update through node.py's
  steps (held_input, apply_samples: eq:sample_reset and eq:s_reset with the
  scenario's Delta_i, a broken barrier recovered and counted as a fault, as
  in the emulator's cores). An explicit PERIOD is one period for every node;
  by default node q samples every horizon / tx_q, tx_q its event-triggered
  transmissions after t = 0 (its mean inter-event time), so that every node
  sends as many samples as it did event-triggered (tx_q of them, at k
  horizon / tx_q, k = 1 .. tx_q) and the comparison is of performance at
  equal communication, node by node (one pooled period would match only the
  total: on the paper over 2 s node 4 sends 207 and node 3 80). A node that
  never transmits after t = 0 event-triggered never samples periodically
  either (period None in the summary). Unlike eq:trigger_rule, a period does not keep
  |z_q - zhat_q| <= c_q, so a jump |ehat_i^+ - ehat_i^-| may exceed Delta_i
  and break the barrier: the faults are what such a schedule costs.

``run(sc, spec)`` returns the baseline's summary (metrics.summarize's keys)
with a ``communication`` block comparing it with the event-triggered
reference (``compare``): transmissions of both and the saving, the max
normalized errors of both and the cost (event-triggered minus baseline), on
the audit's own normalization and on a common yardstick, |e_i(t)| / rho_i(t)
(RMS, and max over the second half of the horizon). The block also counts
the transmissions of the periodic schedule the same certificate covers: each
node q at its dwell bound tau_q = c_q / vbar_q (eq:follower_dwell,
eq:leader_dwell) has |z_q - zhat_q| <= vbar_q tau_q = c_q between samples
and gaps >= tau_q, the only two facts about the trigger that the proof of
thm:main uses (eq:error_jump_bound, eq:sbar), so the theorem holds for it as
it stands.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass

import numpy as np

from .certificate import certify
from .flow import (_A21, _A31, _A32, _A41, _A42, _A43, _A51, _A52, _A53, _A54, _A61, _A62, _A63,
                   _A64, _A65, _B1, _B3, _B4, _B5, _B6, _C2, _C3, _C4, _C5, _E1, _E3, _E4, _E5,
                   _E6, _E7, DEFAULT_ATOL, DEFAULT_RTOL, FollowerFlow, StepError)
from .graph import LEADER
from .metrics import signals, summarize
from .node import apply_samples, held_input, law_of, sequence_steps
from .scenario import Scenario
from .trace import Broadcast, Samples, Trace, sample_reference, uniform_grid

__all__ = ["Spec", "parse", "run", "compare", "continuous", "periodic", "figures"]

#: Broadcast instants of several nodes closer than this form one instant
#: (as reference.SIMULTANEOUS).
SIMULTANEOUS = 1e-12


@dataclass(frozen=True)
class Spec:
    """``kind`` "continuous" or "periodic"; ``period`` in simulated seconds,
    one for every node (periodic; None: node q every horizon / tx_q, its
    event-triggered run's mean inter-event time)."""

    kind: str
    period: float | None = None

    def __str__(self) -> str:
        return self.kind if self.period is None else f"{self.kind}:{self.period!r}"


RULE = "continuous, periodic or periodic:PERIOD with PERIOD > 0 simulated seconds"


def parse(text: str) -> Spec:
    """``continuous``, ``periodic`` or ``periodic:PERIOD``; ValueError otherwise."""
    m = re.fullmatch(r"(continuous|periodic)(?::(.*))?", text.strip())
    if not m or (m.group(1) == "continuous" and m.group(2) is not None):
        raise ValueError(RULE)
    if m.group(2) is None:
        return Spec(m.group(1))
    try:
        period = float(m.group(2))
    except ValueError:
        raise ValueError(RULE) from None
    if not (math.isfinite(period) and period > 0):
        raise ValueError(RULE)
    return Spec("periodic", period)


# -- continuous: the coupled ODE of all followers -----------------------------------------

class _Barrier(ArithmeticError):
    """A trial stage with |e_i| >= rho_i."""


def continuous(sc: Scenario, grid: float = 1e-3, rtol: float = DEFAULT_RTOL,
               atol: float = DEFAULT_ATOL) -> tuple[Samples, dict]:
    """The continuous-communication closed loop on the metric grid, and
    integrator statistics (steps, rejected)."""
    g = sc.graph
    fs = [sc.follower[i] for i in g.ids]
    h, b = g.h, g.b
    # A z over the follower-to-follower edges, O(edges) (a dense A is N^2)
    ff = [(g.index[q], g.index[i], w) for q, i, w in g.edges if q != LEADER]
    src = np.array([e[0] for e in ff], dtype=int)
    dst = np.array([e[1] for e in ff], dtype=int)
    w = np.array([e[2] for e in ff], dtype=float)
    n = g.n
    gain = np.array([f.gain for f in fs])
    rho0 = np.array([f.rho0 for f in fs])
    rinf = np.array([f.rho_inf for f in fs])
    decay = np.array([f.decay for f in fs])
    leader = sc.leader

    def rate(t: float, z: np.ndarray) -> np.ndarray:
        e = h * z - np.bincount(dst, w * z[src], n) - b * leader(t)
        r = (rho0 - rinf) * np.exp(-decay * t) + rinf
        xi = e / r
        if not np.all(np.abs(xi) < 1.0):
            raise _Barrier
        return -(gain / r) * (np.arctanh(xi) / (1.0 - xi * xi))

    t_grid = uniform_grid(sc.horizon, grid)
    z = np.array([f.z0 for f in fs], dtype=float)
    out = np.empty((g.n, t_grid.size))
    out[:, 0] = z
    t, f0 = 0.0, rate(0.0, z)
    h_next = min(grid, 1e-4)
    steps = rejected = 0
    for k in range(1, t_grid.size):
        t_end = float(t_grid[k])
        while t < t_end:
            hh = min(h_next, t_end - t)
            if hh <= 1e-15 * max(1.0, t):
                raise StepError(t, t_end)
            try:
                k2 = rate(t + _C2 * hh, z + hh * (_A21 * f0))
                k3 = rate(t + _C3 * hh, z + hh * (_A31 * f0 + _A32 * k2))
                k4 = rate(t + _C4 * hh, z + hh * (_A41 * f0 + _A42 * k2 + _A43 * k3))
                k5 = rate(t + _C5 * hh, z + hh * (_A51 * f0 + _A52 * k2 + _A53 * k3 + _A54 * k4))
                k6 = rate(t + hh, z + hh * (_A61 * f0 + _A62 * k2 + _A63 * k3 + _A64 * k4
                                            + _A65 * k5))
                z1 = z + hh * (_B1 * f0 + _B3 * k3 + _B4 * k4 + _B5 * k5 + _B6 * k6)
                k7 = rate(t + hh, z1)
            except _Barrier:
                rejected += 1
                h_next = hh * 0.25
                continue
            err = hh * np.abs(_E1 * f0 + _E3 * k3 + _E4 * k4 + _E5 * k5 + _E6 * k6 + _E7 * k7)
            errn = float(np.max(err / (atol + rtol * np.maximum(np.abs(z), np.abs(z1)))))
            if errn > 1.0:
                rejected += 1
                h_next = hh * max(0.2, 0.9 * errn ** -0.2)
                continue
            h_next = hh * (10.0 if errn == 0.0 else min(10.0, 0.9 * errn ** -0.2))
            t = t_end if t_end - (t + hh) <= 1e-12 * max(1.0, t_end) else t + hh
            z, f0 = z1, k7
            steps += 1
        out[:, k] = z
    z0 = leader.values(t_grid)
    smp = Samples(t_grid, z0, z0, out, out, np.zeros_like(out))
    return smp, {"steps": steps, "rejected": rejected}


# -- periodic: every node samples at k PERIOD ---------------------------------------------

def periodic(sc: Scenario, periods: dict[int, float], rtol: float = DEFAULT_RTOL,
             atol: float = DEFAULT_ATOL) -> tuple[Trace, list]:
    """The closed loop with node q broadcasting at k periods[q] (k >= 1, up
    to the horizon; inf: never after t = 0): a Trace (broadcasts, updates,
    steps) and the barrier faults (node.BarrierFault) of its receptions. An
    instant within a relative 1e-12 past the horizon (k horizon / k, rounded
    up) is taken at the horizon."""
    horizon = sc.horizon
    trace = Trace(sc, "periodic")
    z_init = sc.initial_state()
    nodes = [LEADER, *sc.graph.ids]
    for q in nodes:
        trace.broadcasts.append(Broadcast(0.0, q, z_init[q], 0))
    flows, held, held_seq, weights = {}, {}, {}, {}
    for i in sc.graph.ids:
        weights[i] = sc.graph.in_weights(i)
        held[i] = {q: z_init[q] for q in weights[i]}
        held_seq[i] = {q: 0 for q in weights[i]}
        flows[i] = FollowerFlow(law_of(sc, i), rtol, atol)
        flows[i].reset(0.0, z_init[i], held_input(weights[i], held[i]), 0.0)
        trace.steps[i] = []
    out = {q: sc.graph.out_neighbours(q) for q in nodes}
    seq = dict.fromkeys(nodes, 0)
    faults: list = []

    def to(i: int, t: float) -> None:
        flow = flows[i]
        while flow.t < t:
            trace.steps[i].append(flow.step(t))

    # every instant of every node, in time order (k P computed, not accumulated)
    instants: dict[float, list[int]] = {}
    for q in nodes:
        p = periods[q]
        if math.isfinite(p):
            for k in range(1, int(horizon / p * (1 + 1e-12)) + 1):
                instants.setdefault(min(k * p, horizon), []).append(q)
    times = sorted(instants)
    j = 0
    while j < len(times):
        t = times[j]
        fired = list(instants[t])
        j += 1
        while j < len(times) and times[j] <= t + SIMULTANEOUS:
            fired += instants[times[j]]
            j += 1
        if t > horizon:
            break
        samples = []
        for q in sorted(set(fired)):
            if q == LEADER:
                value = sc.leader(t)
            else:
                to(q, t)
                value = flows[q].z
            seq[q] += 1
            trace.broadcasts.append(Broadcast(t, q, value, seq[q]))
            samples.append((q, seq[q], value))
        due: dict[int, dict[int, tuple[int, float]]] = {}
        for q, s, value in samples:
            for i in out[q]:
                due.setdefault(i, {})[q] = (s, value)
        for i in sorted(due):
            to(i, t)
            newest = {q: s for q, (s, _) in due[i].items()}
            m = sequence_steps(held_seq[i], newest)
            for q, (s, value) in due[i].items():
                held[i][q] = value
                held_seq[i][q] = s
            flow = flows[i]
            trace.updates.append(apply_samples(
                flow, i, t, flow.z, held_input(weights[i], held[i]), newest, sc.delta[i], faults,
                tuple(newest.values()), m))
    for i in sc.graph.ids:
        to(i, horizon)
    trace.stats = {"steps": sum(f.n_steps for f in flows.values()),
                   "rejected": sum(f.n_rejected for f in flows.values())}
    return trace, faults


# -- the comparison ------------------------------------------------------------------------

def figures(sc: Scenario, smp: Samples, summary: dict) -> dict:
    """The figures a comparison reads from one run: transmissions, the
    audit's max normalized errors and violations, the leader error, and a
    common yardstick, |e_i| / rho_i: its RMS over followers and the grid,
    and its max over the second half of the horizon (the max over the
    whole run is |e_i(0)| / rho_i^0 in every mode: the initial condition)."""
    sig = signals(sc, smp)
    ratio = np.abs(sig["e"]) / sig["rho"]
    late = smp.t >= 0.5 * sc.horizon
    return {
        "transmissions": summary["transmissions"]["total"],
        "max_normalized": summary["max_normalized"],
        "rms_error_over_rho": float(np.sqrt(np.mean(ratio * ratio))),
        "late_max_error_over_rho": float(ratio[:, late].max()),
        "leader_error": summary["leader_error"],
        "violations": summary["violations"],
        "barrier_faults": summary.get("barrier_faults", {}).get("total", 0),
    }


def certified_periodic(sc: Scenario, cert=None) -> int:
    """Transmissions over the horizon of the periodic schedule the certificate
    covers: node q at its dwell bound tau_q, floor(horizon / tau_q) each
    (0 for tau_q = inf; None if some tau_q is 0)."""
    cert = cert or certify(sc)
    taus = [cert.tau0, *(f.tau for f in cert.followers)]
    if any(not tau > 0 for tau in taus):
        return None
    return int(sum(0 if math.isinf(tau) else math.floor(sc.horizon / tau) for tau in taus))


#: period_source of the default periodic baseline.
PER_NODE = ("per node: node q every horizon / tx_q, tx_q its event-triggered transmissions "
            "after t = 0 (its mean inter-event time); None: a node that never transmits after "
            "t = 0 event-triggered never samples periodically either")


def compare(sc: Scenario, spec: Spec, period, event: dict, base: dict, cert=None) -> dict:
    """The ``communication`` block: ``event`` and ``base`` are figures();
    ``period`` None (continuous), one float (given) or {str(q): seconds or
    None} (the default, per node)."""
    if isinstance(period, dict):
        period = {q: None if math.isinf(p) else p for q, p in period.items()}
    out = {"baseline": spec.kind, "period": period,
           "period_source": None if spec.kind == "continuous" else
           ("given" if spec.period is not None else PER_NODE),
           "event_triggered": event, spec.kind: base}
    et, bt = event["transmissions"], base["transmissions"]
    out["transmissions_saved"] = None if bt is None else bt - et
    out["saved_fraction"] = None if not bt else (bt - et) / bt
    out["cost"] = {k: event[k] - base[k] for k in ("rms_error_over_rho",
                                                   "late_max_error_over_rho")}
    out["cost"]["max_normalized_sampled"] = (event["max_normalized"]["sampled"]
                                             - base["max_normalized"]["sampled"])
    certified = certified_periodic(sc, cert)
    out["certified_periodic"] = {
        "transmissions": certified,
        "saved": None if certified is None else certified - et,
        "note": "every node q at its dwell bound tau_q (eq:follower_dwell, eq:leader_dwell): "
                "the periodic schedule thm:main covers with the same certificate"}
    return out


def mean_periods(sc: Scenario, per_node: dict) -> dict[int, float]:
    """Node q's mean inter-event time, horizon / tx_q, tx_q = per_node[str(q)]
    (the summary's transmissions after t = 0); inf for tx_q = 0: never."""
    return {q: math.inf if not per_node[str(q)] else sc.horizon / per_node[str(q)]
            for q in [LEADER, *sc.graph.ids]}


def run(sc: Scenario, spec: Spec | str, event: tuple[Samples, dict] | None = None,
        grid: float = 1e-3, rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
        cert=None) -> dict:
    """The baseline ``spec`` of ``sc``: its summary (metrics.summarize's keys,
    mode "baseline-<kind>"; a continuous one has transmissions None) with a
    ``communication`` block against the event-triggered reference ``event``
    (its grid samples and summary; simulated here when None). ``cert``:
    certify(sc), if the caller has it."""
    if isinstance(spec, str):
        spec = parse(spec)
    cert = cert or certify(sc)
    if event is None:
        from .reference import simulate
        trace = simulate(sc, rtol, atol, grid=grid)
        smp = sample_reference(trace, grid)
        event = (smp, summarize(sc, cert, smp, trace.broadcasts, trace.updates, "reference", 0.0))
    ev_smp, ev_summary = event
    wall0 = time.perf_counter()
    period = None
    if spec.kind == "continuous":
        smp, stats = continuous(sc, grid, rtol, atol)
        initial = [Broadcast(0.0, q, v, 0) for q, v in sc.initial_state().items()]
        summary = summarize(sc, cert, smp, initial, [], "baseline-continuous",
                            time.perf_counter() - wall0)
        summary["transmissions"] = {"total": None, "per_node": None}
        summary["min_inter_event"] = {"overall": None, "per_node": None}
        faults = []
    else:
        if spec.period is not None:
            periods = dict.fromkeys([LEADER, *sc.graph.ids], spec.period)
            period = spec.period
        else:
            periods = mean_periods(sc, ev_summary["transmissions"]["per_node"])
            period = {str(q): p for q, p in periods.items()}
        trace, faults = periodic(sc, periods, rtol, atol)
        smp = sample_reference(trace, grid)
        stats = trace.stats
        summary = summarize(sc, cert, smp, trace.broadcasts, trace.updates, "baseline-periodic",
                            time.perf_counter() - wall0)
        summary["barrier_faults"] = {"total": len(faults), "per_node": {
            str(i): sum(f.node == i for f in faults) for i in sc.graph.ids}}
        summary["faults"] = [f.to_dict() for f in faults[:100]]
    summary["integrator"] = stats
    summary["communication"] = compare(sc, spec, period, figures(sc, ev_smp, ev_summary),
                                       figures(sc, smp, summary), cert)
    return summary
