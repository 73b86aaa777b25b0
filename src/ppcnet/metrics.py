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
``format_summary`` counts it as a violation.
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
    for b in sorted(broadcasts, key=lambda b: (b.t, b.node)):
        times.setdefault(b.node, []).append(b.t)
    per_node_gap = {}
    for q in nodes:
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


def summarize(sc: Scenario, cert: Certificate, smp: Samples, broadcasts: list[Broadcast],
              updates: list[Update], mode: str, wall_time: float) -> dict:
    """The summary (the keys of ``ppcnet simulate --json``)."""
    sig = signals(sc, smp)
    sbar = np.array([cert.sbar[i] for i in sc.graph.ids])[:, None]
    bound = cert.leader_bound(sig["rho"])
    # the sampled error jumps at receptions: audit both sides of every jump
    sampled = np.concatenate([sig["sampled_norm"].ravel(), jump_samples(sc, updates)])
    continuous = sig["continuous_norm"]
    sampled_bad = ~(sampled < 1.0)          # NaN counts as a violation
    continuous_bad = ~(continuous < 1.0)
    s_bad = smp.s > sbar
    # s_i peaks right after its jumps: audit those instants too
    s_after: dict[int, list[float]] = {i: [] for i in sc.graph.ids}
    for u in updates:
        s_after[u.node].append(u.s_after)
    s_jump_bad = sum(int(np.sum(np.array(v) > cert.sbar[i])) for i, v in s_after.items())
    leader_bad = sig["leader_error"] > bound
    out = {
        "scenario": sc.name,
        "mode": mode,
        "horizon": sc.horizon,
        "wall_time": wall_time,
        **event_stats(sc, broadcasts, updates),
        "max_normalized": {"sampled": _max(sampled), "continuous": _max(continuous)},
        "max_s": {str(i): float(max(smp.s[k].max(), max(s_after[i], default=0.0)))
                  for k, i in enumerate(sc.graph.ids)},
        "violations": {"sampled": int(sampled_bad.sum()), "continuous": int(continuous_bad.sum()),
                       "s_bound": int(s_bad.sum()) + s_jump_bad,
                       "leader_bound": int(leader_bad.sum())},
        "leader_error": {"max": float(sig["leader_error"].max()),
                         "final": float(sig["leader_error"][-1])},
    }
    ordered = {k: out[k] for k in ("scenario", "mode", "horizon", "wall_time", "transmissions",
                                   "min_inter_event", "max_normalized", "max_s",
                                   "adverse_receptions", "violations", "leader_error")}
    return ordered


def jump_samples(sc: Scenario, updates: list[Update]) -> np.ndarray:
    """|ehat_i| / (rho_i + s_i) just before and just after every aggregate
    reception (eq:sampled_local on both sides of the jump)."""
    if not updates:
        return np.zeros(0)
    node = np.array([u.node for u in updates])
    t = np.array([u.t for u in updates])
    f = {i: sc.follower[i] for i in sc.graph.ids}
    rho0 = np.array([f[i].rho0 for i in node])
    rinf = np.array([f[i].rho_inf for i in node])
    decay = np.array([f[i].decay for i in node])
    r = rho(t, rho0, rinf, decay)
    before = np.abs([u.ehat_before for u in updates]) / (r + [u.s_before for u in updates])
    after = np.abs([u.ehat_after for u in updates]) / (r + [u.s_after for u in updates])
    return np.concatenate([before, after])


def _max(a: np.ndarray) -> float:
    return math.nan if np.isnan(a).any() else float(a.max())


def format_summary(summary: dict, cert: Certificate | None = None) -> str:
    tx = summary["transmissions"]
    gap = summary["min_inter_event"]
    v = summary["violations"]
    barrier = summary.get("barrier_faults", {}).get("total", 0)   # emulations only
    held = all(n == 0 for n in v.values()) and not barrier
    lines = [
        f"scenario '{summary['scenario']}'  mode {summary['mode']}  horizon {summary['horizon']:g} s"
        f"  wall {summary['wall_time']:.3f} s",
        f"  transmissions after t=0: {tx['total']}   min inter-event time: "
        f"{_fmt(gap['overall'])} s",
        "",
        f"  {'node':>4} {'tx':>6} {'min gap [s]':>12} {'tau_q [s]':>10} {'max s_i':>10} "
        f"{'sbar_i':>10} {'s/sbar':>9} {'adverse':>8}",
    ]
    taus = {}
    if cert:
        taus = {"0": cert.tau0, **{str(f.id): f.tau for f in cert.followers}}
    for node, count in tx["per_node"].items():
        s = summary["max_s"].get(node)
        sbar = cert.sbar.get(int(node)) if cert and node != "0" else None
        adv = summary["adverse_receptions"].get(node)
        tau = taus.get(node)
        lines.append(f"  {node:>4} {count:>6} {_fmt(gap['per_node'][node]):>12} "
                     f"{_fmt(None if tau is None or math.isinf(tau) else tau):>10} "
                     f"{_fmt(s):>10} {_fmt(sbar):>10} "
                     f"{'-' if s is None or not sbar else f'{s / sbar:.4g}':>9} "
                     f"{'' if adv is None else adv:>8}")
    lines.append("  (tx: broadcasts after t=0; tau_q: certified bound on the min gap; s/sbar: max s_i "
                 "over its bound eq:sbar; adverse: receptions that raised s_i, eq:s_reset)")
    mn = summary["max_normalized"]
    le = summary["leader_error"]
    if cert:
        short = [q for q, g in gap["per_node"].items()
                 if g is not None and taus.get(q) is not None and g < taus[q]]
        lines.append("  certified dwell times tau_q (eq:follower_dwell, eq:leader_dwell): "
                     + ("every gap >= tau_q" if not short else f"gaps below tau_q at nodes {short}"))
    lines += [
        "",
        f"  max |ehat_i|/(rho_i+s_i) = {mn['sampled']:.6f}   "
        f"max |e_i|/(rho_i+Delta_i+s_i) = {mn['continuous']:.6f}",
        f"  ||z - 1 z_0||: max {le['max']:.6g}, final {le['final']:.6g}",
        f"  audit: eq:sampled_local {v['sampled']}, eq:actual_local {v['continuous']}, "
        f"s_i <= sbar_i {v['s_bound']}, eq:leader_result {v['leader_bound']} violations"
        + (f", {barrier} broken barriers" if barrier else "") + " -> "
        + ("all bounds held" if held else "BOUNDS VIOLATED"),
    ]
    broken = [f for f in summary.get("faults", []) if f["kind"] == "barrier"]
    for f in broken[:10]:
        lines.append(f"  barrier broken: node {f['node']} at t = {f['t_sim']:.6g} s, xi = "
                     f"{f['xi']:.6g} ({f['at']}); s_i raised to {f['s_raised']:.6g} (|xi| = 0.9)")
    if barrier > 10:
        lines.append(f"  ... and {barrier - 10} more broken barriers (summary: faults)")
    return "\n".join(lines)


def _fmt(x) -> str:
    if x is None:
        return "-"
    return f"{x:.6g}"
