"""The theorem's constants (thm:main), computed as its proof constructs them.

z_low, z_high, D (eq:interval_invariance), ebar_i = h_i D (eq:ehat_bound),
d0_i, the largest admissible dbar_i of eq:d_condition, beta_i
(eq:beta_proof), vbar_i (eq:velocity_bound), tau_q (eq:follower_dwell,
eq:leader_dwell), sbar_i (eq:sbar), sigma_min(W) and the leader-following
bound eq:leader_result. ``certify(sc, network=NetworkBudget(...))`` adds the
network-aware constants of docs/network.md (network_certificate.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .graph import LEADER
from .scenario import Scenario

#: dbar_i is taken this fraction below the supremum of eq:d_condition, whose
#: inequalities are strict.
DBAR_MARGIN = 1e-6


def phi_t_one_minus(x: float) -> float:
    """phi_T(1 - x) for x in (0, 2), without cancellation near the barrier."""
    return 0.5 * math.log((2.0 - x) / x) / (x * (2.0 - x))


def d_condition_sides(d: float, h: float, k: float, ebar: float, rho0: float, rho_inf: float,
                      decay: float, theta: float) -> tuple[float, float]:
    """Left and right sides of eq:d_condition at dbar_i = d."""
    lhs = h * k / (ebar + d) * phi_t_one_minus(d / rho_inf)
    rhs = decay * (rho0 - rho_inf) + theta * max(ebar + d - rho_inf, 0.0)
    return lhs, rhs


@dataclass(frozen=True)
class FollowerConstants:
    id: int
    h: float
    delta: float
    e0: float
    ebar: float
    d0: float
    dbar_sup: float
    dbar: float
    beta: float
    vbar: float
    tau: float
    sbar: float
    in_neighbours: tuple[int, ...]


@dataclass(frozen=True)
class Certificate:
    scenario: str
    z_low: float
    z_high: float
    D: float
    vbar0: float
    tau0: float
    sigma_min: float
    followers: tuple[FollowerConstants, ...]
    leader_bound_0: float
    leader_bound_inf: float
    bounds_estimated: bool
    rate_estimated: bool
    #: the network-aware constants (network_certificate.NetworkConstants), or
    #: None: the ideal network, or a zero budget, whose constants are these
    network: object = None

    @cached_property
    def sbar(self) -> dict[int, float]:
        """{i: sbar_i} (eq:sbar), made once: shared by every caller, not to be changed."""
        return {f.id: f.sbar for f in self.followers}

    @cached_property
    def plausible_values(self) -> tuple[float, float]:
        """The values a broadcast may carry: [z_low - D - 1, z_high + D + 1].

        Every state stays in [z_low, z_high] (eq:interval_invariance, D = z_high
        - z_low); the margin of D + 1 on each side leaves room for what losses
        or a rejoin can do. A value beyond it can only be forged, and would be
        a barrier fault that no recovery makes tractable: with s_i raised to
        |ehat_i| / 0.9 and decaying at theta_i, z_i must chase the value at a
        speed of about theta_i |ehat_i|, so the flow grows stiff as |ehat_i|^2
        (52,000 steps for a forged 300 in the paper's scenario; 3000 does not
        finish). The agents drop such a broadcast (Agent.on_broadcast), and so
        does the monitor, neither taking its sequence number."""
        margin = self.D + 1.0
        return self.z_low - margin, self.z_high + margin

    def leader_bound(self, rho: np.ndarray) -> np.ndarray:
        """eq:leader_result: ||rho(t) + Delta + sbar||_2 / sigma_min(W); rho is (N, T)."""
        extra = np.array([f.delta + f.sbar for f in self.followers])[:, None]
        with np.errstate(all="ignore"):         # sigma_min = 0: no bound (inf)
            return np.linalg.norm(rho + extra, axis=0) / self.sigma_min

    def to_dict(self) -> dict:
        out = self._ideal_dict()
        if self.network is not None:
            out["network"] = self.network.to_dict()
        return out

    def _ideal_dict(self) -> dict:
        return {
            "scenario": self.scenario,
            "z_low": self.z_low, "z_high": self.z_high, "D": self.D,
            "leader": {"vbar0": self.vbar0, "tau0": _num(self.tau0),
                       "bounds_estimated": self.bounds_estimated,
                       "rate_estimated": self.rate_estimated},
            "sigma_min_W": self.sigma_min,
            "followers": {str(f.id): {
                "h": f.h, "Delta": f.delta, "e0": f.e0, "ebar": f.ebar, "d0": f.d0,
                "dbar_sup": f.dbar_sup, "dbar": f.dbar, "beta": f.beta, "vbar": f.vbar,
                "tau": _num(f.tau), "sbar": f.sbar, "Q": list(f.in_neighbours)}
                for f in self.followers},
            "leader_bound": {"t0": self.leader_bound_0, "t_inf": self.leader_bound_inf},
        }


def _num(x: float):
    return None if math.isinf(x) else x


def _dbar_sup(h, k, ebar, d0, rho0, rho_inf, decay, theta) -> float:
    """Supremum of the d in (0, min(d0, rho_inf)) satisfying eq:d_condition.

    The left side decreases and the right side does not decrease in d, so
    the admissible set is an interval (0, d*); d* is found by bisection on
    log d."""
    top = min(d0, rho_inf)
    hk, settle = h * k, decay * (rho0 - rho_inf)
    log = math.log

    def ok(d: float) -> bool:
        # d_condition_sides(d, ...) written out, operation for operation (the
        # same bits; the bisection calls it about 60 times a follower)
        x = d / rho_inf
        lhs = hk / (ebar + d) * (0.5 * log((2.0 - x) / x) / (x * (2.0 - x)))
        rest = ebar + d - rho_inf
        return lhs > settle + theta * (0.0 if 0.0 > rest else rest)   # max(rest, 0.0)

    if ok(top * (1.0 - 1e-15)):
        return top
    lo, hi = math.log(top) - 700.0, math.log(top)
    lo = max(lo, math.log(5e-324) + 1.0)
    if not lo < hi or not ok(math.exp(lo)):    # top is subnormal, or no d is admissible
        return 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid == lo or mid == hi:      # lo, hi adjacent floats: no step moves them again
            break
        if ok(math.exp(mid)):
            lo = mid
        else:
            hi = mid
    return min(math.exp(lo), top)


def sbar_term(theta: float, tau: float) -> float:
    """One term of eq:sbar, 1 / (1 - exp(-theta_i tau_q)); 1 for tau_q = inf
    (no further broadcast), inf for tau_q = 0 (vbar_q overflows)."""
    x = theta * tau
    return 1.0 if math.isinf(x) else 1.0 / -math.expm1(-x) if x > 0 else math.inf


def certify(sc: Scenario, network=None) -> Certificate:
    """The constants of thm:main for ``sc``; with ``network`` (a
    network_certificate.NetworkBudget) also the network-aware ones of
    docs/network.md, in ``.network`` (None for a zero budget: its constants
    are the ideal ones). Extreme but valid numbers may overflow some of them
    to inf (or leave nan): numpy's floating-point warnings are silenced, the
    table shows what resulted."""
    with np.errstate(all="ignore"):
        cert = _certify(sc)
        if network is None or network.is_zero:
            return cert
        from dataclasses import replace

        from .network_certificate import network_constants
        return replace(cert, network=network_constants(sc, cert, network))


def _certify(sc: Scenario) -> Certificate:
    z_init = sc.initial_state()
    follower_z = [z_init[i] for i in sc.graph.ids]
    z_low = min(sc.leader.z_min, *follower_z)
    z_high = max(sc.leader.z_max, *follower_z)
    D = z_high - z_low
    vbar0 = sc.leader.max_rate
    tau0 = sc.leader_threshold / vbar0 if vbar0 > 0 else math.inf
    e0 = sc.initial_errors()
    h = dict(zip(sc.graph.ids, sc.graph.h))

    partial = {}
    for fid in sc.graph.ids:
        f = sc.follower[fid]
        ebar = h[fid] * D
        d0 = f.rho0 - abs(e0[fid])
        sup = _dbar_sup(h[fid], f.gain, ebar, d0, f.rho0, f.rho_inf, f.decay, f.theta)
        dbar = sup * (1.0 - DBAR_MARGIN)
        # beta = ebar / (ebar + dbar); phi_T(beta) without cancellation
        beta = ebar / (ebar + dbar)
        one_minus = dbar / (ebar + dbar)
        phi = phi_t_one_minus(one_minus) if ebar > 0 else 0.0
        vbar = f.gain / f.rho_inf * phi
        tau = f.threshold / vbar if vbar > 0 else math.inf
        partial[fid] = (ebar, d0, sup, dbar, beta, vbar, tau)

    taus = {LEADER: tau0, **{fid: partial[fid][6] for fid in sc.graph.ids}}
    out = []
    for fid in sc.graph.ids:
        f = sc.follower[fid]
        q_in = tuple(sorted(sc.graph.in_weights(fid)))
        terms = 0.0
        for q in q_in:
            terms += sbar_term(f.theta, taus[q])   # tau_q = 0 bounds nothing: sbar_i = inf
        sbar = sc.delta[fid] * terms
        ebar, d0, sup, dbar, beta, vbar, tau = partial[fid]
        out.append(FollowerConstants(fid, float(h[fid]), sc.delta[fid], e0[fid], ebar, d0, sup,
                                     dbar, beta, vbar, tau, sbar, q_in))

    sigma = sc.graph.sigma_min
    extra = np.array([c.delta + c.sbar for c in out])
    rho0 = np.array([sc.follower[i].rho0 for i in sc.graph.ids])
    rinf = np.array([sc.follower[i].rho_inf for i in sc.graph.ids])
    return Certificate(sc.name, z_low, z_high, D, vbar0, tau0, sigma, tuple(out),
                       float(np.linalg.norm(rho0 + extra) / sigma),
                       float(np.linalg.norm(rinf + extra) / sigma),
                       sc.leader.bounds_estimated, sc.leader.rate_estimated)
