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

From SPARSE_FROM followers on (sparse graphs), the audit sums the
neighbourhood products over the edges and makes BLAS's dense product only
for the blocks where a bound cannot prove that it changes nothing
(Audit._add_bounded; its passes compiled: audit_compiled): the same
figures, bit for bit, at a fraction of the N^2 cost per grid instant."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from . import audit_compiled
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
    ids = sc.graph.ids
    k, known = _rows_of(sc.graph, uc["node"][np.abs(uc["ehat_after"]) > np.abs(uc["ehat_before"])])
    adverse = dict(zip(ids, np.bincount(k[known], minlength=len(ids)).tolist()))
    return {
        "transmissions": {"total": int(sum(post.get(q, 0) for q in rows)),
                          "per_node": {str(q): int(post.get(q, 0)) for q in nodes}},
        "min_inter_event": {"overall": min(finite) if finite else None, "per_node": per_node_gap},
        "adverse_receptions": {str(i): int(adverse.get(i, 0)) for i in sc.graph.ids},
    }


#: From this many followers on the audit sums A zhat and W (z - z0) over the
#: graph's edges (Audit._add_bounded); below, BLAS's dense product is cheaper.
SPARSE_FROM = 64

def by_edges(g) -> bool:
    """Whether the audit sums the products over the edges (Audit._add_bounded):
    from SPARSE_FROM followers on, where A's rows are sparse."""
    return g.n >= SPARSE_FROM and g.in_degree <= g.n // 8


#: the unit roundoff of float64
_U = 2.0 ** -53
#: above what the underflows of a row's sums can add (at most 2^-1075 an operation)
_TINY = 2.0 ** -1000


def _slack(n: int) -> float:
    """A bound, relative to the sum of the magnitudes of the terms, on how
    far two evaluations of ``h z - (a sum of n products) - b zhat_0`` can be
    apart, whatever the order of the sums and with or without fused
    multiply-adds: each is within gamma_(2n+2) of the exact value (at most
    2n + 2 roundings on a path; Higham, Accuracy and Stability, 3.1), with
    room to spare for the roundings of the bound itself."""
    return 4.0 * (2 * n + 4) * _U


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
        g = sc.graph
        law = [sc.follower[i] for i in ids]
        self.law = tuple(np.array([getattr(f, k) for f in law])[:, None]
                         for k in ("rho0", "rho_inf", "decay"))
        self.delta = np.array([sc.delta[i] for i in ids])[:, None]
        self.bounded = by_edges(g)                # add() by _add_bounded
        self.slack = _slack(g.in_degree + 1)     # + 1: W's row has the diagonal too
        self._kernel = (audit_compiled.BlockKernel(self)        # its passes compiled
                        if self.bounded and audit_compiled.available() else None)

    def add(self, part: Samples) -> None:
        if self.bounded:
            return (audit_compiled.add_bounded(self, part, self._kernel)  # (which: its doc)
                    if audit_compiled.takes(self._kernel, part) else self._add_bounded(part))
        sc, cert, network, acc, counts = self.sc, self.cert, self.network, self.acc, self.counts
        sig = signals(sc, part, control=False)
        self._take("sampled", sig["sampled_norm"])
        self._take("continuous", sig["continuous_norm"])
        counts["s_bound"] += int((part.s > self.sbar).sum())
        counts["leader_bound"] += int((sig["leader_error"] > cert.leader_bound(sig["rho"])).sum())
        self.max_s = np.maximum(self.max_s, part.s.max(axis=1))
        acc.add("leader_error", sig["leader_error"])
        self.leader_final = sig["leader_error"][-1]
        self.columns += part.t.size
        if network is not None:
            self._take("continuous_net",
                       np.abs(sig["e"]) / (sig["rho"] + part.s + self.delta_net))
            self._network_counts(part, sig["rho"], sig["leader_error"])

    def _take(self, key: str, norm: np.ndarray) -> None:
        """A normalized signal's block: its maximum, and its samples not below 1 (NaN too)."""
        self.acc.add(key, norm)
        self.counts[key] += int((~(norm < 1.0)).sum())

    def _network_counts(self, part: Samples, rho_t: np.ndarray, leader: np.ndarray) -> None:
        self.counts["s_net"] += int(np.sum(part.s > self.sbar_net_col))
        net_bound = self.network.leader_bound(rho_t, self.cert.sigma_min)
        self.counts["leader_net"] += int((leader > net_bound).sum())

    def _add_bounded(self, part: Samples) -> None:
        """add() with the neighbourhood products A zhat and W (z - z0) summed
        over the graph's edges (Graph.a_sparse) instead of BLAS's dense N x N
        product, every figure still the dense product's, bit for bit: the
        sparse sum differs from any order of summing the same products by at
        most _slack(in_degree + 1) times the sum of their magnitudes (Higham's
        gamma_n bound, both ways), so each row's normalized signal has a bound
        (_settled) on what the dense product could give. A block is left out of
        a maximum and a count only when that bound proves it: below 1 (no
        violation) and not above the maximum so far. Otherwise (the first
        block, a block that may hold a new maximum or a violation, anything
        not finite, a zhat_j nobody hears included) the dense product is made
        and the block taken as add() takes it: add()'s result, whatever the order."""
        cert, g, counts = self.cert, self.sc.graph, self.counts
        rho0, rho_inf, decay = self.law
        # signals()' operations, in its order (the same bits)
        rho_t = (rho0 - rho_inf) * np.exp(-decay * part.t[None, :]) + rho_inf
        varrho = rho_t + part.s
        d = part.z - part.z0[None, :]
        if part.ehat is not None:
            self._take("sampled", np.abs(part.ehat) / varrho)
        else:
            hz, bz0 = g.h[:, None] * part.z, g.b[:, None] * part.zhat0[None, :]
            near = g.a_sparse(part.zhat)
            np.subtract(hz, near, out=near)
            near -= bz0
            np.abs(near, out=near)
            near /= varrho
            size = (g.h * _abs_top(part.z) + g.a_abs(zhat_top := _abs_top(part.zhat))
                    + g.b * np.abs(part.zhat0).max(initial=0.0))
            if not (np.isfinite(zhat_top).all() and self._settled("sampled", near, size, varrho)):
                self._take("sampled", np.abs(hz - g.A @ part.zhat - bz0) / varrho)
        wide = varrho + self.delta
        near = g.a_sparse(d)
        np.subtract(g.h[:, None] * d, near, out=near)
        np.abs(near, out=near)
        d_top = _abs_top(d)
        size = g.h * d_top + g.a_abs(d_top)          # |W| |d|, row by row
        exact = None
        finite = bool(np.isfinite(d_top).all())      # (0 * NaN: any non-finite makes all dense)
        if not (finite and self._settled("continuous", near / wide, size, wide)):
            exact = np.abs(g.W @ d)
            self._take("continuous", exact / wide)
        leader = np.linalg.norm(d, axis=0)
        counts["s_bound"] += int((part.s > self.sbar).sum())
        counts["leader_bound"] += int((leader > cert.leader_bound(rho_t)).sum())
        self.max_s = np.maximum(self.max_s, part.s.max(axis=1))
        self.acc.add("leader_error", leader)
        self.leader_final = leader[-1]
        self.columns += part.t.size
        if self.network is not None:
            wide = rho_t + part.s + self.delta_net
            if not (finite and self._settled("continuous_net", near / wide, size, wide)):
                exact = np.abs(g.W @ d) if exact is None else exact
                self._take("continuous_net", exact / wide)
            self._network_counts(part, rho_t, leader)

    def _settled(self, key: str, near: np.ndarray, size: np.ndarray, under: np.ndarray) -> bool:
        """Whether a block of the normalized signal ``key`` (its value with
        the sparse product ``near``, (N, T); each row's products' magnitudes
        at most ``size`` (N,); its denominators ``under``) is proven to add
        nothing: every dense value below 1 and none above the maximum so far."""
        return near.size == 0 or self._settled_rows(key, near.max(axis=1), size, under.min(axis=1))

    def _settled_rows(self, key: str, peak: np.ndarray, size: np.ndarray, low: np.ndarray) -> bool:
        """_settled from each row's largest value ``peak`` and smallest denominator ``low``."""
        old = self.acc._max.get(key)
        if old is None:
            return False
        with np.errstate(all="ignore"):
            bound = peak * (1.0 + 8 * _U) + (2.0 * self.slack * size + _TINY) / low
        top = bound.max()
        return bool(math.isfinite(top) and (low > 0.0).all() and top < 1.0
                    and (old != old or top <= old))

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
    k, known = _rows_of(sc.graph, c["node"])
    if not known.all():
        raise KeyError(int(c["node"][~known][0]))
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
    ids = sc.graph.ids
    k, known = _rows_of(sc.graph, c["node"])
    k, v = k[known], c["s_after"][known]
    top = np.full(len(ids), -np.inf)
    with np.errstate(invalid="ignore"):
        np.maximum.at(top, k, v)               # each follower's v.max() (NaN if one is)
    held = np.bincount(k, minlength=len(ids)) > 0
    bad = int(np.count_nonzero(v > np.array([bound[i] for i in ids])[k]))
    peak = {i: float(top[r]) if held[r] else None for r, i in enumerate(ids)}
    return peak, bad


def _rows_of(g, node: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each record's follower row (its place in graph.ids; 0 where it is
    none) and whether its node is a follower at all (Graph.rows_of)."""
    k = g.rows_of(node)
    known = k >= 0
    return np.where(known, k, 0), known


def _abs_top(x: np.ndarray) -> np.ndarray:
    """max |x| of each row (NaN where the row has one)."""
    return np.maximum(x.max(axis=1), -x.min(axis=1))
