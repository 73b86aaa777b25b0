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


def oracle(sc, horizon):
    ids = list(sc.graph.ids)
    n = len(ids)
    k_of = {i: k for k, i in enumerate(ids)}
    fol = [sc.follower[i] for i in ids]
    inw = [sc.graph.in_weights(i) for i in ids]
    h = np.array([sum(w.values()) for w in inw])
    delta = [sum(w * sc.thresholds[q] for q, w in inw[k].items()) for k in range(n)]
    z0 = sc.leader
    zhat = {0: z0(0.0), **{i: sc.follower[i].z0 for i in ids}}
    y = np.array([f.z0 for f in fol] + [0.0] * n)   # z_1..z_N, s_1..s_N
    t = 0.0
    events = []

    def rhs(tt, yy):
        out = np.empty(2 * n)
        for k, f in enumerate(fol):
            r = sum(w * zhat[q] for q, w in inw[k].items())
            rho = (f.rho0 - f.rho_inf) * math.exp(-f.decay * tt) + f.rho_inf
            vr = rho + yy[n + k]
            xi = (h[k] * yy[k] - r) / vr
            out[k] = -(f.gain / vr) * math.atanh(xi) / (1 - xi * xi)
            out[n + k] = -f.theta * yy[n + k]
        return out

    def trigger(q):
        c = sc.thresholds[q]
        if q == 0:
            fn = lambda tt, yy: abs(z0(tt) - zhat[0]) - c * (1 - 1e-9)  # noqa: E731
        else:
            fn = lambda tt, yy: abs(yy[k_of[q]] - zhat[q]) - c * (1 - 1e-9)  # noqa: E731
        fn.terminal, fn.direction = True, 1
        return fn

    nodes = [0, *ids]
    fns = [trigger(q) for q in nodes]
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
