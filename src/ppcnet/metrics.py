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
from .trace import Broadcast, Samples, Update, event_columns, group_rows


def signals(sc: Scenario, smp: Samples, control: bool = True) -> dict[str, np.ndarray]:
    """Derived signals: ehat, e, rho, u, normalized errors, leader error
    (without u where ``control`` is False: the audit does not use it)."""
    g = sc.graph
    law = [sc.follower[i] for i in g.ids]
    # eq:rho for every follower at once: performance.rho's operations, elementwise
    rho0, rho_inf, decay = (np.array([getattr(f, k) for f in law])[:, None]
                            for k in ("rho0", "rho_inf", "decay"))
    rho_t = (rho0 - rho_inf) * np.exp(-decay * smp.t[None, :]) + rho_inf
    if smp.ehat is not None:
        ehat = smp.ehat
    else:  # eq:sampled_error_stacked: ehat = H z - A zhat - b zhat_0
        ehat = g.h[:, None] * smp.z - g.A @ smp.zhat - g.b[:, None] * smp.zhat0[None, :]
    e = g.e(smp.z, smp.z0[None, :])                      # eq:actual_error_stacked
    delta = np.array([sc.delta[i] for i in g.ids])[:, None]
    varrho = rho_t + smp.s
    gain = np.array([sc.follower[i].gain for i in g.ids])[:, None]
    u = None
    if control:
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
    """Transmissions after t = 0 and the shortest inter-event time, per
    node, and the adverse receptions per follower (Update.adverse), from
    the records' columns (records.event_columns)."""
    nodes = [LEADER, *sc.graph.ids]
    bc = event_columns(broadcasts, "broadcast", ("t", "node"))
    uc = event_columns(updates, "update", ("node", "ehat_before", "ehat_after"))
    rows = group_rows(bc["node"])
    post = {q: int(np.count_nonzero(bc["t"][k] > 0.0)) for q, k in rows.items()}
    per_node_gap = {}
    for q in nodes:
        times = np.sort(bc["t"][rows[q]]) if q in rows else np.zeros(0)
        gaps = np.diff(times) if times.size > 1 else np.array([])
        per_node_gap[str(q)] = float(gaps.min()) if gaps.size else None
    finite = [v for v in per_node_gap.values() if v is not None]
    # Update.adverse (performance.is_adverse), on the columns
    adverse = Counter(uc["node"][np.abs(uc["ehat_after"]) > np.abs(uc["ehat_before"])].tolist())
    return {
        "transmissions": {"total": int(sum(post.get(q, 0) for q in rows)),
                          "per_node": {str(q): int(post.get(q, 0)) for q in nodes}},
        "min_inter_event": {"overall": min(finite) if finite else None, "per_node": per_node_gap},
        "adverse_receptions": {str(i): int(adverse.get(i, 0)) for i in sc.graph.ids},
    }


#: The audit takes the grid this many values (followers x instants) at a time.
CHUNK = 1 << 18


def chunk_width(n: int) -> int:
    """The grid columns the audit takes at a time (CHUNK values over n
    followers); blocks start at 0, width, 2 width, ..."""
    return max(1, CHUNK // max(n, 1))


def summarize(sc: Scenario, cert: Certificate, smp, broadcasts: list[Broadcast],
              updates: list[Update], mode: str, wall_time: float, network=None) -> dict:
    """The summary (the keys of ``ppcnet simulate --json``). With ``network``
    (network_certificate.NetworkConstants) the same audit is made a second
    time against the network-aware bounds (docs/network.md): eq:sampled_local
    as it is, eq:actual_local and eq:leader_result with Delta_i^net, eq:s_result
    with sbar_i^net: ``violations_network``.

    ``smp`` is a Samples or anything with the grid ``t`` and ``columns(a,
    b)`` giving the Samples of columns a:b (trace.ReferenceSamples): the
    grid is audited chunk_width columns at a time (Audit), every figure
    combined exactly (maxima, counts), so memory does not grow with the
    grid."""
    audit = Audit(sc, cert, network)
    size = smp.t.size
    width = chunk_width(sc.graph.n)
    for a in range(0, size, width):
        audit.add(smp.columns(a, min(size, a + width)))
    return audit.result(broadcasts, updates, mode, wall_time)


class Audit:
    """summarize() taken a block of grid columns at a time: add() each
    block's Samples in grid order (the reference streams them as they
    become final: reference.simulate(on_block=...)), then result() with the
    event records. Only maxima, counts and the last column are kept, so the
    figures do not depend on how the grid is cut; summarize's own cut
    (chunk_width) makes the very same arrays, so the same bits."""

    def __init__(self, sc: Scenario, cert: Certificate, network=None):
        ids = sc.graph.ids
        self.sc, self.cert, self.network = sc, cert, network
        self.sbar = np.array([cert.sbar[i] for i in ids])[:, None]
        if network is not None:
            by_id = {f.id: f for f in network.followers}
            self.delta_net = np.array([by_id[i].delta_net for i in ids])[:, None]
            self.sbar_net = {i: by_id[i].sbar_net for i in ids}
            self.sbar_net_col = np.array([self.sbar_net[i] for i in ids])[:, None]
        self.acc = _Maxima()
        self.counts = Counter()
        self.max_s = np.full(len(ids), -np.inf)
        self.leader_final = math.nan
        self.columns = 0                     # grid columns audited

    def add(self, part: Samples) -> None:
        sc, cert, network, acc, counts = self.sc, self.cert, self.network, self.acc, self.counts
        sig = signals(sc, part, control=False)
        sampled = sig["sampled_norm"]
        continuous = sig["continuous_norm"]
        acc.add("sampled", sampled)
        acc.add("continuous", continuous)
        counts["sampled"] += int((~(sampled < 1.0)).sum())     # NaN counts as a violation
        counts["continuous"] += int((~(continuous < 1.0)).sum())
        counts["s_bound"] += int((part.s > self.sbar).sum())
        counts["leader_bound"] += int((sig["leader_error"] > cert.leader_bound(sig["rho"])).sum())
        self.max_s = np.maximum(self.max_s, part.s.max(axis=1))
        acc.add("leader_error", sig["leader_error"])
        self.leader_final = sig["leader_error"][-1]
        self.columns += part.t.size
        if network is not None:
            continuous_net = np.abs(sig["e"]) / (sig["rho"] + part.s + self.delta_net)
            acc.add("continuous_net", continuous_net)
            counts["continuous_net"] += int((~(continuous_net < 1.0)).sum())
            counts["s_net"] += int(np.sum(part.s > self.sbar_net_col))
            net_bound = network.leader_bound(sig["rho"], cert.sigma_min)
            counts["leader_net"] += int((sig["leader_error"] > net_bound).sum())

    def result(self, broadcasts, updates, mode: str, wall_time: float) -> dict:
        sc, cert, network, acc = self.sc, self.cert, self.network, self.acc
        counts = Counter(self.counts)
        ids = sc.graph.ids
        # the sampled error jumps at receptions: audit both sides of every jump
        jumps = jump_samples(sc, updates)
        acc.add("sampled", jumps)
        counts["sampled"] += int((~(jumps < 1.0)).sum())
        # s_i peaks right after its jumps: audit those instants too
        s_peak, s_jump_bad = s_jumps(sc, updates, cert.sbar)
        out = {
            "scenario": sc.name,
            "mode": mode,
            "horizon": sc.horizon,
            "wall_time": wall_time,
            **event_stats(sc, broadcasts, updates),
            "max_normalized": {"sampled": acc.max("sampled"),
                               "continuous": acc.max("continuous")},
            "max_s": {str(i): float(max(self.max_s[k],
                                        0.0 if s_peak[i] is None else s_peak[i]))
                      for k, i in enumerate(ids)},
            "violations": {"sampled": counts["sampled"], "continuous": counts["continuous"],
                           "s_bound": counts["s_bound"] + s_jump_bad,
                           "leader_bound": counts["leader_bound"]},
            "leader_error": {"max": acc.plain_max("leader_error"),
                             "final": float(self.leader_final)},
        }
        keys = ["scenario", "mode", "horizon", "wall_time", "transmissions", "min_inter_event",
                "max_normalized", "max_s", "adverse_receptions", "violations", "leader_error"]
        if network is not None:
            s_net_bad = counts["s_net"] + s_jumps(sc, updates, self.sbar_net)[1]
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
    if not len(updates):
        return np.zeros(0)
    c = event_columns(updates, "update", ("t", "node", "ehat_before", "ehat_after", "s_before",
                                          "s_after"))
    ids = sc.graph.ids
    row = {i: k for k, i in enumerate(ids)}
    k = np.array([row[q] for q in c["node"].tolist()], np.intp)
    t = c["t"]
    rho0 = np.array([sc.follower[i].rho0 for i in ids])[k]
    rinf = np.array([sc.follower[i].rho_inf for i in ids])[k]
    decay = np.array([sc.follower[i].decay for i in ids])[k]
    r = rho(t, rho0, rinf, decay)
    before = np.abs(c["ehat_before"]) / (r + c["s_before"])
    after = np.abs(c["ehat_after"]) / (r + c["s_after"])
    return np.concatenate([before, after])


def s_jumps(sc: Scenario, updates, bound: dict[int, float]) -> tuple[dict[int, float | None], int]:
    """Per follower the largest s_i right after its updates (None: none),
    and how many of those exceed ``bound[i]`` (s_i peaks right after its
    jumps: the audit takes those instants too)."""
    c = event_columns(updates, "update", ("node", "s_after"))
    rows = group_rows(c["node"])
    peak, bad = {}, 0
    for i in sc.graph.ids:
        v = c["s_after"][rows[i]] if i in rows else np.zeros(0)
        peak[i] = float(v.max()) if v.size else None
        bad += int(np.sum(v > bound[i]))
    return peak, bad


def _max(a: np.ndarray) -> float:
    return math.nan if np.isnan(a).any() else float(a.max())
