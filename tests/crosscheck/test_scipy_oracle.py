"""An independent oracle: the whole network as one ODE system in scipy's
solve_ivp with its own event location, restarted at every broadcast. It
shares nothing with ppcnet but the scenario file; over the first seconds of
the paper scenario both must produce the same broadcasts."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ppcnet.reference import simulate

HORIZON = 2.0


def network(sc):
    """ids, their index, specs, in-weights, h_i and Delta_i of sc's followers."""
    ids = list(sc.graph.ids)
    inw = [sc.graph.in_weights(i) for i in ids]
    delta = [sum(w * sc.thresholds[q] for q, w in inw[k].items()) for k in range(len(ids))]
    return (ids, len(ids), {i: k for k, i in enumerate(ids)}, [sc.follower[i] for i in ids], inw,
            np.array([sum(w.values()) for w in inw]), delta)


def right_hand_side(fol, inw, h, held_by):
    """The network's flow, y = (z_1..z_N, s_1..s_N): each follower's barrier
    law on the samples ``held_by(k)`` it holds, and s_i's decay."""
    n = len(fol)

    def rhs(tt, yy):
        out = np.empty(2 * n)
        for k, f in enumerate(fol):
            held = held_by(k)
            r = sum(w * held[q] for q, w in inw[k].items())
            rho = (f.rho0 - f.rho_inf) * math.exp(-f.decay * tt) + f.rho_inf
            vr = rho + yy[n + k]
            xi = (h[k] * yy[k] - r) / vr
            out[k] = -(f.gain / vr) * math.atanh(xi) / (1 - xi * xi)
            out[n + k] = -f.theta * yy[n + k]
        return out
    return rhs


def trigger_events(sc, k_of, last):
    """One solve_ivp event per node: |z_q - last[q]| reaches c_q."""
    z0 = sc.leader

    def trigger(q):
        c = sc.thresholds[q]
        if q == 0:
            fn = lambda tt, yy: abs(z0(tt) - last[0]) - c * (1 - 1e-9)  # noqa: E731
        else:
            fn = lambda tt, yy: abs(yy[k_of[q]] - last[q]) - c * (1 - 1e-9)  # noqa: E731
        fn.terminal, fn.direction = True, 1
        return fn
    return [trigger(q) for q in [0, *sc.graph.ids]]


def oracle(sc, horizon):
    ids, n, k_of, fol, inw, h, delta = network(sc)
    z0 = sc.leader
    zhat = {0: z0(0.0), **{i: sc.follower[i].z0 for i in ids}}
    y = np.array([f.z0 for f in fol] + [0.0] * n)   # z_1..z_N, s_1..s_N
    t = 0.0
    events = []
    rhs = right_hand_side(fol, inw, h, lambda k: zhat)
    nodes = [0, *ids]
    fns = trigger_events(sc, k_of, zhat)
    while t < horizon:
        sol = solve_ivp(rhs, (t, horizon), y, method="DOP853", rtol=1e-12, atol=1e-14,
                        events=fns)
        if sol.status != 1:
            break
        te = min(ts[0] for ts in sol.t_events if len(ts))
        y = sol.y_events[[len(ts) > 0 and ts[0] == te for ts in sol.t_events].index(True)][0].copy()
        fired = [q for q, ts in zip(nodes, sol.t_events) if len(ts) and ts[0] <= te + 1e-12]
        ehat_before = [h[k] * y[k] - sum(w * zhat[q] for q, w in inw[k].items()) for k in range(n)]
        for q in fired:
            zhat[q] = z0(te) if q == 0 else y[k_of[q]]
            events.append((te, q))
        for k in range(n):
            if any(q in inw[k] for q in fired):
                after = h[k] * y[k] - sum(w * zhat[q] for q, w in inw[k].items())
                if abs(after) > abs(ehat_before[k]):
                    y[n + k] += delta[k]
        t = te
    return events


@pytest.fixture(scope="module")
def both(paper):
    from dataclasses import replace
    short = replace(paper, horizon=HORIZON)
    ref = [(b.t, b.node) for b in simulate(short).broadcasts if b.t > 0]
    return ref, oracle(short, HORIZON)


def test_same_broadcasts_as_an_independent_scipy_oracle(both):
    ref, orc = both
    assert len(ref) > 300
    assert abs(len(ref) - len(orc)) <= 2
    n = min(len(ref), len(orc)) - 5
    for (ta, qa), (tb, qb) in zip(ref[:n], orc[:n]):
        assert qa == qb
        assert abs(ta - tb) < 1e-6


def oracle_delayed(sc, horizon, delay):
    """The same oracle with a fixed delay per edge ({(q, i): d}, 0 if absent):
    a broadcast of q at t reaches follower i at t + d, where i's own copy of
    zhat_q changes; q triggers against its own last broadcast. Every
    delivery due at one instant is one aggregate update at its receiver
    (eq:sample_reset, eq:s_reset); solve_ivp is restarted at every
    broadcast and every delivery."""
    ids, n, k_of, fol, inw, h, delta = network(sc)
    z0 = sc.leader
    own = {0: z0(0.0), **{i: sc.follower[i].z0 for i in ids}}       # each sender's last broadcast
    held = [{q: own[q] for q in inw[k]} for k in range(n)]           # what each receiver holds
    out = {q: [i for i in ids if q in sc.graph.in_weights(i)] for q in [0, *ids]}
    y = np.array([f.z0 for f in fol] + [0.0] * n)
    t = 0.0
    events = []
    pending = []                                                     # (t, receiver k, sender, value)

    rhs = right_hand_side(fol, inw, h, lambda k: held[k])

    def deliver(te):
        due = [p for p in pending if p[0] <= te + 1e-12]
        for p in due:
            pending.remove(p)
        for k in sorted({p[1] for p in due}):
            before = h[k] * y[k] - sum(w * held[k][q] for q, w in inw[k].items())
            for _, kk, q, v in due:
                if kk == k:
                    held[k][q] = v
            after = h[k] * y[k] - sum(w * held[k][q] for q, w in inw[k].items())
            if abs(after) > abs(before):
                y[n + k] += delta[k]

    nodes = [0, *ids]
    fns = trigger_events(sc, k_of, own)
    while t < horizon:
        t_next = min([p[0] for p in pending] + [horizon])
        if t_next > t:
            sol = solve_ivp(rhs, (t, t_next), y, method="DOP853", rtol=1e-12, atol=1e-14,
                            events=fns)
        if t_next > t and sol.status == 1:
            te = min(ts[0] for ts in sol.t_events if len(ts))
            y = sol.y_events[[len(ts) > 0 and ts[0] == te for ts in sol.t_events].index(True)][0].copy()
            fired = [q for q, ts in zip(nodes, sol.t_events) if len(ts) and ts[0] <= te + 1e-12]
            for q in fired:
                own[q] = z0(te) if q == 0 else y[k_of[q]]
                events.append((te, q))
                for i in out[q]:
                    pending.append((te + delay.get((q, i), 0.0), k_of[i], q, own[q]))
        else:
            te = t_next
            if t_next > t:
                y = sol.y[:, -1].copy()
            if te >= horizon:
                break
        deliver(te)
        t = te
    return events


@pytest.mark.parametrize("case", ["3 ms on every edge", "20 ms on two edges"])
def test_same_broadcasts_as_the_scipy_oracle_with_per_edge_delays(paper, case):
    from dataclasses import replace

    from ppcnet.transport.latency import LatencyModel, LinkModel
    short = replace(paper, horizon=HORIZON)
    if case == "3 ms on every edge":
        lm, delay = LatencyModel(LinkModel(0.003)), {(q, i): 0.003 for q, i, _ in paper.graph.edges}
    else:
        two = {(0, 1): 0.02, (1, 3): 0.02}
        lm, delay = LatencyModel(LinkModel(), {e: LinkModel(d) for e, d in two.items()}), two
    ref = [(b.t, b.node) for b in simulate(short, latency=lm).broadcasts if b.t > 0]
    orc = oracle_delayed(short, HORIZON, delay)
    # every broadcast of the first 2 s, in the same order, within 1e-7 s (5.6e-9 measured)
    assert len(ref) == len(orc) > 900
    assert [q for _, q in ref] == [q for _, q in orc]
    assert max(abs(ta - tb) for (ta, _), (tb, _) in zip(ref, orc)) < 1e-7
    # and the delays matter: the ideal network gives another sequence
    ideal = [(b.t, b.node) for b in simulate(short).broadcasts if b.t > 0]
    assert [q for _, q in ideal] != [q for _, q in ref]
