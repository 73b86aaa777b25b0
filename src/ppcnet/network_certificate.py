"""The network-aware constants of thm:main (derived in docs/network.md).

The budget (NetworkBudget): every sample after t = 0 reaches each receiver
within a delay window [d_min, d_min + J] inside [0, D]; samples of one
sender are applied in order; at most L consecutive samples of a sender are
lost on an edge. The receiver resets s_i += m Delta_i at an adverse update,
m the largest number of sequence steps any in-neighbour advanced in it (the
sequence-aware eq:s_reset; m = 1 in the ideal network). D, J and L may differ
per edge (NetworkBudget.edges): each term below then takes its edge's values.

What changes (docs/network.md, steps 1-5):

- eq:interval_invariance, eq:ehat_bound, eq:d_condition, eq:beta_proof,
  eq:velocity_bound, eq:follower_dwell, eq:leader_dwell and eq:sampled_local
  do not depend on the network: the ideal constants stand.
- eq:mismatch_bound becomes |z_q - zhat_q^(i)| <= (L+1) c_q + vbar_q D, so
  eq:actual_local and eq:leader_result use
  Delta_i^net = Delta_i + sum_q a_iq (L c_q + vbar_q D).
- eq:geometric_bound: each term 1/(1 - exp(-theta_i tau_q)) of eq:sbar
  becomes L + N(theta_i, tau_q, J), with
  N = sum_{r>=0} min(1, exp(-theta_i (r tau_q - J))) <= exp(theta_i J) / (1 - exp(-theta_i tau_q)).
- the delay margin: the largest D (for the budget's J and L) for which the
  steady-state envelope rho_i^inf + Delta_i^net + sbar_i^net stays below
  the trivial bound h_i D_z that eq:interval_invariance gives every |e_i|.

Pure: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .certificate import Certificate, sbar_term
from .graph import LEADER
from .scenario import Scenario


@dataclass(frozen=True)
class EdgeBudget:
    """delay D >= jitter J >= 0 (simulated seconds), losses L: an integer >= 0."""
    delay: float
    jitter: float = 0.0
    losses: int = 0

    def __post_init__(self):
        for name in ("delay", "jitter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0 (got {v!r})")
        if self.jitter > self.delay:
            raise ValueError(f"jitter must be <= delay (got jitter {self.jitter!r} > delay "
                             f"{self.delay!r})")
        if isinstance(self.losses, bool) or not isinstance(self.losses, int) or self.losses < 0:
            raise ValueError(f"losses must be an integer >= 0 (got {self.losses!r})")

    @property
    def is_zero(self) -> bool:
        return self.delay == 0 and self.jitter == 0 and self.losses == 0

    def to_dict(self) -> dict:
        return {"delay_bound": self.delay, "jitter": self.jitter, "max_losses": self.losses}


@dataclass(frozen=True)
class NetworkBudget(EdgeBudget):
    """The budget of every edge (delay, jitter, losses), but for the edges
    (from, to) given in ``edges`` ({(q, i): EdgeBudget}, kept as sorted pairs)."""
    edges: tuple = ()

    def __post_init__(self):
        super().__post_init__()
        items = self.edges.items() if isinstance(self.edges, dict) else self.edges
        pairs = []
        for (q, i), e in items:
            if not isinstance(e, EdgeBudget):
                e = EdgeBudget(*e)
            pairs.append(((int(q), int(i)), EdgeBudget(e.delay, e.jitter, e.losses)))
        object.__setattr__(self, "edges", tuple(sorted(pairs)))

    def on(self, q: int, i: int) -> EdgeBudget:
        """The budget of edge q -> i."""
        for edge, e in self.edges:
            if edge == (q, i):
                return e
        return self

    @property
    def is_zero(self) -> bool:
        return super().is_zero and all(e.is_zero for _, e in self.edges)

    def to_dict(self) -> dict:
        out = super().to_dict()
        if self.edges:
            out["edges"] = {f"{q}-{i}": e.to_dict() for (q, i), e in self.edges}
        return out


def bunching_sum(theta: float, tau: float, jitter: float) -> float:
    """N = sum_{r>=0} min(1, exp(-theta (r tau - J))): the correction bound
    of one in-neighbour under jitter J (docs/network.md, step 3); J = 0 gives
    the term of eq:sbar exactly, and N <= exp(theta J) / (1 - exp(-theta tau))."""
    ideal = sbar_term(theta, tau)
    if jitter == 0 or math.isinf(tau):
        return ideal
    x = theta * tau
    if not x > 0:
        return math.inf
    # r = 0..n: r tau <= J, those terms are capped at 1. The sum
    #   (n + 1) + exp(theta J) exp(-(n + 1) x) / (1 - exp(-x))
    # is written as the ideal term plus what the jitter adds, n + (e^y - 1)/(e^x - 1),
    # y = theta (J - n tau) in [0, x): exact at J = 0, and monotone in J under rounding
    ratio = jitter / tau
    if not math.isfinite(ratio):
        return math.inf
    n = math.floor(ratio)
    y = theta * (jitter - n * tau)
    added = math.exp(y - x) if x > 700 else math.expm1(y) / math.expm1(x)
    return ideal + (n + added)


def correction_term(theta: float, tau: float, budget: EdgeBudget) -> float:
    """L + N(theta, tau, J); 1 for tau = inf (no broadcast after t = 0)."""
    if math.isinf(tau):
        return 1.0
    n = bunching_sum(theta, tau, budget.jitter)
    return budget.losses + n if budget.losses else n


@dataclass(frozen=True)
class NetworkFollower:
    id: int
    delta_net: float          # Delta_i^net: eq:actual_local, eq:leader_result
    sbar_net: float           # sbar_i^net: eq:s_result
    terms: tuple[float, ...]  # L + N per in-neighbour, in FollowerConstants.in_neighbours order
    envelope_inf: float       # rho_i^inf + Delta_i^net + sbar_i^net
    ebar: float               # h_i D_z (eq:ehat_bound), what every |e_i| obeys anyway
    delay_max: float          # the largest D keeping envelope_inf < ebar (J, L as given)
    paper_reset_suffices: bool = False   # L = 0 and J < tau_q for q in Q_i: m = 1 at i


@dataclass(frozen=True)
class NetworkConstants:
    budget: NetworkBudget
    followers: tuple[NetworkFollower, ...]
    leader_bound_0: float
    leader_bound_inf: float
    delay_margin: float | None   # min_i delay_max; None: no D >= J keeps the bounds informative
    paper_reset_suffices: bool   # L = 0 and J < tau_q for every transmitter: m = 1 always

    def leader_bound(self, rho: np.ndarray, sigma_min: float) -> np.ndarray:
        """eq:leader_result with Delta^net and sbar^net; rho is (N, T)."""
        extra = np.array([f.delta_net + f.sbar_net for f in self.followers])[:, None]
        with np.errstate(all="ignore"):
            return np.linalg.norm(rho + extra, axis=0) / sigma_min

    def to_dict(self) -> dict:
        num = lambda x: None if x is None or not math.isfinite(x) else x  # noqa: E731
        return {
            **self.budget.to_dict(),
            "followers": {str(f.id): {"Delta_net": num(f.delta_net), "sbar_net": num(f.sbar_net),
                                      "terms": [num(t) for t in f.terms],
                                      "envelope_inf": num(f.envelope_inf), "ebar": f.ebar,
                                      "delay_max": num(f.delay_max),
                                      "paper_reset_suffices": f.paper_reset_suffices}
                          for f in self.followers},
            "leader_bound": {"t0": num(self.leader_bound_0), "t_inf": num(self.leader_bound_inf)},
            "delay_margin": num(self.delay_margin),
            "delay_margin_unbounded": self.delay_margin is not None and math.isinf(self.delay_margin),
            "paper_reset_suffices": self.paper_reset_suffices,
        }


def network_constants(sc: Scenario, cert: Certificate, budget: NetworkBudget) -> NetworkConstants:
    """The network-aware constants for ``sc`` (whose ideal ones are ``cert``)
    under ``budget``. A zero budget gives back the ideal Delta_i, sbar_i and
    leader bound exactly (same operations in the same order)."""
    with np.errstate(all="ignore"):
        return _constants(sc, cert, budget)


def _constants(sc: Scenario, cert: Certificate, budget: NetworkBudget) -> NetworkConstants:
    by_id = {f.id: f for f in cert.followers}
    tau = {LEADER: cert.tau0, **{i: f.tau for i, f in by_id.items()}}
    vbar = {LEADER: cert.vbar0, **{i: f.vbar for i, f in by_id.items()}}
    c = sc.thresholds
    out = []
    for f in cert.followers:
        spec = sc.follower[f.id]
        w = sc.graph.in_weights(f.id)
        edge = {q: budget.on(q, f.id) for q in f.in_neighbours}
        lost = 0.0        # sum_q a_iq L c_q: step 2
        delayed = 0.0     # sum_q a_iq vbar_q D
        slope = 0.0       # sum_q a_iq vbar_q: d Delta_i^net / d D for one D on every in-edge
        for q in f.in_neighbours:
            e = edge[q]
            if e.losses:
                lost += w[q] * e.losses * c[q]
            if vbar[q] > 0:
                slope += w[q] * vbar[q]
                if e.delay > 0:
                    delayed += w[q] * vbar[q] * e.delay
        extra = 0.0
        if lost:
            extra += lost
        if delayed:
            extra += delayed
        delta_net = f.delta + extra
        terms = tuple(correction_term(spec.theta, tau[q], edge[q]) for q in f.in_neighbours)
        total = 0.0
        for t in terms:
            total += t
        sbar_net = f.delta * total
        envelope = spec.rho_inf + delta_net + sbar_net
        base = spec.rho_inf + f.delta + lost + sbar_net      # the envelope at D = 0
        if slope > 0:
            delay_max = (f.ebar - base) / slope
        else:
            delay_max = math.inf if base < f.ebar else -math.inf
        suffices = all(edge[q].losses == 0 and edge[q].jitter < tau[q] for q in f.in_neighbours)
        out.append(NetworkFollower(f.id, delta_net, sbar_net, terms, envelope, f.ebar, delay_max,
                                   suffices))

    extra = np.array([n.delta_net + n.sbar_net for n in out])
    rho0 = np.array([sc.follower[i].rho0 for i in sc.graph.ids])
    rinf = np.array([sc.follower[i].rho_inf for i in sc.graph.ids])
    margin = min(n.delay_max for n in out)
    jitter = max([budget.jitter, *(e.jitter for _, e in budget.edges)])
    suffices = all(n.paper_reset_suffices for n in out)
    return NetworkConstants(budget, tuple(out),
                            float(np.linalg.norm(rho0 + extra) / cert.sigma_min),
                            float(np.linalg.norm(rinf + extra) / cert.sigma_min),
                            None if not margin >= jitter else margin, suffices)
