"""Baselines (baseline.py): the continuous closed loop against an independent
integrator and as the limit of small thresholds; the periodic schedule's
instants, resets and its cost; the comparison block."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ppcnet import baseline
from ppcnet.certificate import certify
from ppcnet.graph import LEADER
from ppcnet.metrics import summarize
from ppcnet.reference import simulate
from ppcnet.scenario import load
from ppcnet.trace import sample_reference
from tests.conftest import CONFIGS


def _scenario(*overrides):
    return load(CONFIGS / "paper.yaml", list(overrides))


def test_continuous_matches_scipy_dop853():
    from scipy.integrate import solve_ivp
    sc = _scenario("horizon=3")
    smp, stats = baseline.continuous(sc)
    g = sc.graph
    fs = [sc.follower[i] for i in g.ids]
    k, r0, ri, dec = (np.array([getattr(f, a) for f in fs])
                      for a in ("gain", "rho0", "rho_inf", "decay"))

    def rhs(t, z):      # eq:consensus_dynamics with e = W (z - 1 z_0), s = 0
        e = g.h * z - g.A @ z - g.b * math.sin(0.5 * t)
        r = (r0 - ri) * np.exp(-dec * t) + ri
        xi = e / r
        return -(k / r) * np.arctanh(xi) / (1 - xi * xi)

    sol = solve_ivp(rhs, (0.0, 3.0), [f.z0 for f in fs], method="DOP853", rtol=1e-12,
                    atol=1e-14, t_eval=smp.t)
    assert sol.success
    assert np.abs(sol.y - smp.z).max() < 1e-8
    assert np.all(smp.s == 0) and np.array_equal(smp.zhat, smp.z)
    assert stats["steps"] >= smp.t.size - 1


def test_continuous_is_the_limit_of_small_thresholds():
    """With c_q -> 0 (and s_i kept small by a fast decay: s_i stays of order
    |dz/dt| h_i / theta_i whatever c_q is) the event-triggered states approach
    the continuous ones."""
    diffs = []
    cont = None
    for c in (1e-3, 1e-4):
        sc = _scenario("horizon=0.5", f"leader.threshold={c}", f"defaults.threshold={c}",
                       "defaults.theta=10000")
        if cont is None:
            cont, _ = baseline.continuous(sc)
        smp = sample_reference(simulate(sc))
        diffs.append(np.abs(smp.z - cont.z).max())
    assert diffs[1] < diffs[0] / 3
    assert diffs[1] < 5e-4


def test_periodic_instants_and_resets():
    sc = _scenario("horizon=2")
    period = 0.1
    trace, faults = baseline.periodic(sc, dict.fromkeys([LEADER, *sc.graph.ids], period))
    assert faults == []
    nodes = [LEADER, *sc.graph.ids]
    for q in nodes:
        times = [b.t for b in trace.broadcasts if b.node == q]
        assert times == [k * period for k in range(21)]      # t = 0 and k P up to the horizon
    # every sample of an instant reaches its receivers at once: one update per follower
    assert len(trace.updates) == 20 * sc.graph.n
    for u in trace.updates:
        assert u.m == 1
        if u.adverse:                                          # eq:s_reset with Delta_i
            assert u.s_after == u.s_before + sc.delta[u.node]
        else:
            assert u.s_after == u.s_before
    # the broadcast value is the sender's state there (the leader's trajectory)
    for b in trace.broadcasts:
        if b.node == LEADER:
            assert b.value == sc.leader(b.t)
    smp = sample_reference(trace)
    assert smp.t[-1] == 2.0


@pytest.fixture(scope="module")
def paper5():
    sc = _scenario("horizon=5")
    trace = simulate(sc)
    smp = sample_reference(trace)
    return sc, (smp, summarize(sc, certify(sc), smp, trace.broadcasts, trace.updates,
                               "reference", 0.0))


def test_default_period_is_each_nodes_mean_inter_event_time(paper5):
    sc, event = paper5
    out = baseline.run(sc, "periodic", event)
    c = out["communication"]
    tx = event[1]["transmissions"]["per_node"]
    assert len(set(tx.values())) > 1            # the nodes send unlike amounts event-triggered
    assert all(n > 0 for n in tx.values())
    assert c["period"] == {q: pytest.approx(sc.horizon / n) for q, n in tx.items()}
    assert c["period_source"].startswith("per node: node q every horizon / tx_q")
    per = out["transmissions"]["per_node"]
    assert set(per) == set(tx)
    assert all(abs(per[q] - tx[q]) <= 1 for q in tx)
    et = event[1]["transmissions"]["total"]
    assert c["transmissions_saved"] == out["transmissions"]["total"] - et
    assert abs(c["transmissions_saved"]) <= sc.graph.n + 1
    assert c["event_triggered"]["transmissions"] == et
    assert out["mode"] == "baseline-periodic"


def test_a_node_silent_after_t0_never_samples(paper5):
    """A node with tx_q = 0 gets period None and no periodic sample either:
    an event summary whose node 3 sent nothing after t = 0."""
    sc, (smp, summary) = paper5
    per_node = dict(summary["transmissions"]["per_node"], **{"3": 0})
    fake = dict(summary, transmissions={"total": sum(per_node.values()), "per_node": per_node})
    out = baseline.run(sc, "periodic", (smp, fake))
    c = out["communication"]
    assert c["period"]["3"] is None
    assert out["transmissions"]["per_node"]["3"] == 0
    assert out["transmissions"]["per_node"]["4"] == per_node["4"]
    assert "never samples periodically" in c["period_source"]
    from ppcnet.report import format_communication
    assert "never after t = 0: node 3" in format_communication(c)


def test_an_explicit_period_is_one_for_every_node(paper5):
    sc, event = paper5
    out = baseline.run(sc, "periodic:0.25", event)
    c = out["communication"]
    assert c["period"] == 0.25 and c["period_source"] == "given"
    assert set(out["transmissions"]["per_node"].values()) == {20}


def test_a_slow_period_sends_less_and_costs_performance(paper5):
    sc, event = paper5
    c = baseline.run(sc, "periodic:0.5", event)["communication"]
    et, per = c["event_triggered"], c["periodic"]
    assert per["transmissions"] == 7 * 10 < et["transmissions"]
    assert c["transmissions_saved"] < 0
    assert per["rms_error_over_rho"] > et["rms_error_over_rho"]
    assert per["late_max_error_over_rho"] > 2 * et["late_max_error_over_rho"]
    assert c["cost"]["late_max_error_over_rho"] < 0


def test_continuous_performs_at_least_as_well(paper5):
    sc, event = paper5
    out = baseline.run(sc, baseline.Spec("continuous"), event)
    c = out["communication"]
    assert out["transmissions"]["total"] is None and c["transmissions_saved"] is None
    assert c["continuous"]["rms_error_over_rho"] < c["event_triggered"]["rms_error_over_rho"]
    assert out["violations"] == {"sampled": 0, "continuous": 0, "s_bound": 0, "leader_bound": 0}
    cert = certify(sc)
    taus = [cert.tau0, *(f.tau for f in cert.followers)]
    assert c["certified_periodic"]["transmissions"] == sum(math.floor(5 / t) for t in taus)


def test_run_alone_simulates_the_event_triggered_run():
    sc = _scenario("horizon=1")
    out = baseline.run(sc, "periodic:2")            # longer than the horizon: t = 0 only
    c = out["communication"]
    assert out["transmissions"]["total"] == 0 and c["saved_fraction"] is None
    assert c["event_triggered"]["transmissions"] == len(simulate(sc).broadcasts) - 7


@pytest.mark.parametrize("text, spec", [
    ("continuous", baseline.Spec("continuous")), ("periodic", baseline.Spec("periodic")),
    ("periodic:0.02", baseline.Spec("periodic", 0.02)), (" periodic:1e-3", baseline.Spec("periodic", 1e-3))])
def test_parse(text, spec):
    assert baseline.parse(text) == spec


@pytest.mark.parametrize("text", ["", "periodic:", "periodic:0", "periodic:-1", "periodic:nan",
                                  "periodic:inf", "periodic:x", "continuous:1", "event"])
def test_parse_refuses(text):
    with pytest.raises(ValueError, match="continuous, periodic or periodic:PERIOD"):
        baseline.parse(text)
