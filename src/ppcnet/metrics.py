"""Metrics and the theory audit, shared by every mode.

Everything is computed from ``Samples`` (signals on a grid) and the event
lists, so a reference trace and an emulated run are measured identically.
Violations are counted over samples (follower, instant) of the grid and,
for the sampled error and s_i, also just before and after every reception:
eq:sampled_local |ehat_i| < rho_i + s_i, eq:actual_local
|e_i| < rho_i + Delta_i + s_i, eq:s_result s_i <= sbar_i, and over instants
for eq:leader_result.

A reception that broke the barrier (an emulation's barrier fault, node.py)
restarts the flow with s_i raised until |xi_i| = 0.9; its record carries that
s_i, so the audit sees the jump after the recovery. The fault itself is in
the summary's ``faults`` and ``barrier_faults`` (counted by the monitor), and
``report.format_summary`` counts it as a violation.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from .certificate import Certificate
from .graph import LEADER
from .performance import phi_t, rho
from .scenario import Scenario
from .trace import Broadcast, Samples, Update


def signals(sc: Scenario, smp: Samples) -> dict[str, np.ndarray]:
    """Derived signals: ehat, e, rho, u, normalized errors, leader error."""
    g = sc.graph
    rho_t = np.vstack([rho(smp.t, sc.follower[i].rho0, sc.follower[i].rho_inf,
                           sc.follower[i].decay) for i in g.ids])
    if smp.ehat is not None:
        ehat = smp.ehat
    else:  # eq:sampled_error_stacked: ehat = H z - A zhat - b zhat_0
        ehat = g.h[:, None] * smp.z - g.A @ smp.zhat - g.b[:, None] * smp.zhat0[None, :]
    e = g.e(smp.z, smp.z0[None, :])                      # eq:actual_error_stacked
    delta = np.array([sc.delta[i] for i in g.ids])[:, None]
    varrho = rho_t + smp.s
    gain = np.array([sc.follower[i].gain for i in g.ids])[:, None]
    xi_hat = ehat / varrho
    inside = np.abs(xi_hat) < 1.0
    u = np.where(inside, -(gain / varrho) * phi_t(np.where(inside, xi_hat, 0.0)), np.nan)
    return {
        "rho": rho_t, "ehat": ehat, "e": e, "u": u,
        "sampled_norm": np.abs(ehat) / varrho,
        "continuous_norm": np.abs(e) / (varrho + delta),
        "leader_error": np.linalg.norm(smp.z - smp.z0[None, :], axis=0),
    }


def event_stats(sc: Scenario, broadcasts: list[Broadcast], updates: list[Update]) -> dict:
    nodes = [LEADER, *sc.graph.ids]
    post = Counter(b.node for b in broadcasts if b.t > 0.0)
    times: dict[int, list[float]] = {q: [] for q in nodes}
    for b in broadcasts:          # each node's instants, sorted below (no copy of the list)
        times.setdefault(b.node, []).append(b.t)
    per_node_gap = {}
    for q in nodes:
        times[q].sort()
        gaps = np.diff(times[q]) if len(times[q]) > 1 else np.array([])
        per_node_gap[str(q)] = float(gaps.min()) if gaps.size else None
    finite = [v for v in per_node_gap.values() if v is not None]
    adverse = Counter(u.node for u in updates if u.adverse)
    return {
        "transmissions": {"total": int(sum(post.values())),
                          "per_node": {str(q): int(post.get(q, 0)) for q in nodes}},
        "min_inter_event": {"overall": min(finite) if finite else None, "per_node": per_node_gap},
        "adverse_receptions": {str(i): int(adverse.get(i, 0)) for i in sc.graph.ids},
    }


#: The audit takes the grid this many values (followers x instants) at a time.
CHUNK = 1 << 18


def summarize(sc: Scenario, cert: Certificate, smp, broadcasts: list[Broadcast],
              updates: list[Update], mode: str, wall_time: float, network=None) -> dict:
    """The summary (the keys of ``ppcnet simulate --json``). With ``network``
    (network_certificate.NetworkConstants) the same audit is made a second
    time against the network-aware bounds (docs/network.md): eq:sampled_local
    as it is, eq:actual_local and eq:leader_result with Delta_i^net, eq:s_result
    with sbar_i^net: ``violations_network``.

    ``smp`` is a Samples or anything with the grid ``t`` and ``columns(a,
    b)`` giving the Samples of columns a:b (trace.ReferenceSamples): the
    grid is audited CHUNK values at a time, every figure combined exactly
    (maxima, counts), so memory does not grow with the grid."""
    ids = sc.graph.ids
    n = len(ids)
    size = smp.t.size
    width = max(1, CHUNK // max(n, 1))
    sbar = np.array([cert.sbar[i] for i in ids])[:, None]
    # the sampled error jumps at receptions: audit both sides of every jump
    jumps = jump_samples(sc, updates)
    s_after: dict[int, list[float]] = {i: [] for i in ids}
    for u in updates:
        s_after[u.node].append(u.s_after)
    if network is not None:
        by_id = {f.id: f for f in network.followers}
        delta_net = np.array([by_id[i].delta_net for i in ids])[:, None]
        sbar_net = {i: by_id[i].sbar_net for i in ids}
        sbar_net_col = np.array([sbar_net[i] for i in ids])[:, None]
    acc = _Maxima()
    counts = Counter()
    max_s = np.full(n, -np.inf)
    leader_final = math.nan
    for a in range(0, size, width):
        part = smp.columns(a, min(size, a + width))
        sig = signals(sc, part)
        sampled = sig["sampled_norm"]
        continuous = sig["continuous_norm"]
        acc.add("sampled", sampled)
        acc.add("continuous", continuous)
        counts["sampled"] += int((~(sampled < 1.0)).sum())     # NaN counts as a violation
        counts["continuous"] += int((~(continuous < 1.0)).sum())
        counts["s_bound"] += int((part.s > sbar).sum())
        counts["leader_bound"] += int((sig["leader_error"] > cert.leader_bound(sig["rho"])).sum())
        max_s = np.maximum(max_s, part.s.max(axis=1))
        acc.add("leader_error", sig["leader_error"])
        leader_final = sig["leader_error"][-1]
        if network is not None:
            continuous_net = np.abs(sig["e"]) / (sig["rho"] + part.s + delta_net)
            acc.add("continuous_net", continuous_net)
            counts["continuous_net"] += int((~(continuous_net < 1.0)).sum())
            counts["s_net"] += int(np.sum(part.s > sbar_net_col))
            net_bound = network.leader_bound(sig["rho"], cert.sigma_min)
            counts["leader_net"] += int((sig["leader_error"] > net_bound).sum())
    acc.add("sampled", jumps)
    counts["sampled"] += int((~(jumps < 1.0)).sum())
    # s_i peaks right after its jumps: audit those instants too
    s_jump_bad = sum(int(np.sum(np.array(v) > cert.sbar[i])) for i, v in s_after.items())
    out = {
        "scenario": sc.name,
        "mode": mode,
        "horizon": sc.horizon,
        "wall_time": wall_time,
        **event_stats(sc, broadcasts, updates),
        "max_normalized": {"sampled": acc.max("sampled"), "continuous": acc.max("continuous")},
        "max_s": {str(i): float(max(max_s[k], max(s_after[i], default=0.0)))
                  for k, i in enumerate(ids)},
        "violations": {"sampled": counts["sampled"], "continuous": counts["continuous"],
                       "s_bound": counts["s_bound"] + s_jump_bad,
                       "leader_bound": counts["leader_bound"]},
        "leader_error": {"max": acc.plain_max("leader_error"), "final": float(leader_final)},
    }
    keys = ["scenario", "mode", "horizon", "wall_time", "transmissions", "min_inter_event",
            "max_normalized", "max_s", "adverse_receptions", "violations", "leader_error"]
    if network is not None:
        s_net_bad = counts["s_net"]
        s_net_bad += sum(int(np.sum(np.array(v) > sbar_net[i])) for i, v in s_after.items())
        out["max_normalized_network"] = {"sampled": acc.max("sampled"),
                                         "continuous": acc.max("continuous_net")}
        out["violations_network"] = {
            "sampled": counts["sampled"], "continuous": counts["continuous_net"],
            "s_bound": s_net_bad, "leader_bound": counts["leader_net"]}
        keys[10:10] = ["max_normalized_network", "violations_network"]
    return {k: out[k] for k in keys}


class _Maxima:
    """Running maxima of arrays given in parts: max() is _max of them all
    joined (NaN if any part holds one), plain_max() float(max) of them all."""

    def __init__(self):
        self._max: dict[str, float] = {}
        self._nan: set[str] = set()

    def add(self, key: str, a: np.ndarray) -> None:
        if a.size == 0:
            return
        if np.isnan(a).any():
            self._nan.add(key)
        m = a.max()
        old = self._max.get(key)
        self._max[key] = m if old is None or m > old or (m != m) else old

    def max(self, key: str) -> float:
        return math.nan if key in self._nan else float(self._max[key])

    def plain_max(self, key: str) -> float:
        return float(self._max[key])


def jump_samples(sc: Scenario, updates: list[Update]) -> np.ndarray:
    """|ehat_i| / (rho_i + s_i) just before and just after every aggregate
    reception (eq:sampled_local on both sides of the jump)."""
    if not updates:
        return np.zeros(0)
    n = len(updates)
    column = lambda key: np.fromiter(map(key, updates), float, n)  # noqa: E731 (no lists)
    ids = sc.graph.ids
    row = {i: k for k, i in enumerate(ids)}
    k = np.fromiter((row[u.node] for u in updates), np.intp, n)
    t = column(lambda u: u.t)
    rho0 = np.array([sc.follower[i].rho0 for i in ids])[k]
    rinf = np.array([sc.follower[i].rho_inf for i in ids])[k]
    decay = np.array([sc.follower[i].decay for i in ids])[k]
    r = rho(t, rho0, rinf, decay)
    before = np.abs(column(lambda u: u.ehat_before)) / (r + column(lambda u: u.s_before))
    after = np.abs(column(lambda u: u.ehat_after)) / (r + column(lambda u: u.s_after))
    return np.concatenate([before, after])


def _max(a: np.ndarray) -> float:
    return math.nan if np.isnan(a).any() else float(a.max())
