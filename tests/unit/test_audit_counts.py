"""The theory audit (metrics.summarize) against independent recounts.

The paper's run violates nothing, so a count of 0 would let a wrong envelope
pass. These tests pin the audit's figure and compare its normalized errors
value by value with a recount written here from the definitions
(eq:actual_local |e_i| < rho_i + Delta_i + s_i with Delta_i = sum_j a_ij c_j
(eq:Delta), eq:sampled_local |ehat_i| < rho_i + s_i), and its violation counts
on crafted samples that put values on both sides of the bounds, on the bound
itself and at NaN (which counts as a violation).
"""

import math

import numpy as np
import pytest

from ppcnet.certificate import certify
from ppcnet.graph import LEADER
from ppcnet.metrics import signals, summarize
from ppcnet.trace import Samples, sample_reference


def envelope(sc, t):
    """rho_i(t) (eq:rho) and Delta_i (eq:Delta), (N, T) and (N, 1), from the scenario's numbers."""
    ids = sc.graph.ids
    rho = np.array([(sc.follower[i].rho0 - sc.follower[i].rho_inf)
                    * np.exp(-sc.follower[i].decay * t) + sc.follower[i].rho_inf for i in ids])
    delta = np.array([[sum(w * sc.thresholds[q] for q, w in sc.graph.in_weights(i).items())]
                      for i in ids])
    return rho, delta


def errors(sc, z, zj, z0):
    """sum_j a_ij (z_i - zj_j) + b_i (z_i - z0), node by node: e_i with zj = z
    (eq:actual_error), ehat_i with zj, z0 the held samples (eq:sampled_error)."""
    ids = sc.graph.ids
    row = {i: k for k, i in enumerate(ids)}
    e = np.zeros_like(z)
    for k, i in enumerate(ids):
        for q, w in sc.graph.in_weights(i).items():
            e[k] += w * (z[k] - (z0 if q == LEADER else zj[row[q]]))
    return e


@pytest.fixture(scope="module")
def paper_audit(paper, paper_trace):
    smp = sample_reference(paper_trace)
    summary = summarize(paper, certify(paper), smp, paper_trace.broadcasts, paper_trace.updates,
                        "reference", 0.0)
    return smp, summary


def test_continuous_figure_is_follower_4_at_t0(paper, paper_audit):
    """e_4(0) = z_4 - z_1 = -2 - 2 = -4 and rho_4(0) + Delta_4 + s_4 = 4.5 + 0.01 + 0."""
    _, summary = paper_audit
    assert summary["max_normalized"]["continuous"] == pytest.approx(4 / 4.51, abs=1e-9)
    assert summary["max_normalized"]["continuous"] == pytest.approx(0.886918, abs=1e-6)


def test_continuous_audit_equals_a_recount_from_the_trace_arrays(paper, paper_audit):
    smp, summary = paper_audit
    rho, delta = envelope(paper, smp.t)
    e = errors(paper, smp.z, smp.z, smp.z0)
    mine = np.abs(e) / (rho + delta + smp.s)
    np.testing.assert_allclose(signals(paper, smp)["continuous_norm"], mine, rtol=1e-10, atol=1e-15)
    k, j = np.unravel_index(np.argmax(mine), mine.shape)
    assert (paper.graph.ids[k], smp.t[j]) == (4, 0.0)
    assert summary["max_normalized"]["continuous"] == pytest.approx(mine.max(), rel=1e-12)
    assert summary["violations"]["continuous"] == int(np.sum(~(mine < 1))) == 0


def test_sampled_audit_equals_a_recount_from_the_trace_arrays(paper, paper_trace, paper_audit):
    smp, summary = paper_audit
    rho, _ = envelope(paper, smp.t)
    ehat = errors(paper, smp.z, smp.zhat, smp.zhat0)
    grid = np.abs(ehat) / (rho + smp.s)
    np.testing.assert_allclose(signals(paper, smp)["sampled_norm"], grid, rtol=1e-10, atol=1e-15)
    f = paper.follower
    jumps = [abs(eh) / ((f[u.node].rho0 - f[u.node].rho_inf) * math.exp(-f[u.node].decay * u.t)
                        + f[u.node].rho_inf + s)
             for u in paper_trace.updates
             for eh, s in ((u.ehat_before, u.s_before), (u.ehat_after, u.s_after))]
    mine = max(grid.max(), max(jumps))
    assert summary["max_normalized"]["sampled"] == pytest.approx(mine, rel=1e-9)
    assert summary["violations"]["sampled"] == int(np.sum(~(grid < 1))) + sum(
        1 for x in jumps if not x < 1) == 0


def crafted(sc, t, sampled_ratio, continuous_ratio, nan_at=None):
    """Samples whose |ehat_i| / (rho_i + s_i) and |e_i| / (rho_i + Delta_i + s_i)
    are the given (N, T) ratios (s_i = 0, a leader at rest at 0); z is NaN at
    nan_at (row, column)."""
    n = sc.graph.n
    rho, delta = envelope(sc, t)
    z0 = np.zeros(t.size)
    # e = W (z - 1 z0): solve for the states that give the wanted e
    z = np.linalg.solve(sc.graph.W, continuous_ratio * (rho + delta))
    if nan_at is not None:
        z[nan_at] = math.nan
    return Samples(t=t, z0=z0, zhat0=z0, z=z, zhat=z.copy(), s=np.zeros((n, t.size)),
                   ehat=sampled_ratio * rho)


def audit(sc, smp):
    return summarize(sc, certify(sc), smp, [], [], "crafted", 0.0)


def test_nan_and_the_bound_itself_are_sampled_violations(paper):
    """eq:sampled_local is strict: |ehat_i| = rho_i + s_i is a violation, and so
    is a NaN (an undefined error is not a bound held)."""
    t = np.array([0.0, 0.5, 1.0])
    ratio = np.full((paper.graph.n, t.size), 0.5)
    ratio[0, 1] = math.nan
    ratio[2, 2] = 1.0
    ratio[3, 0] = 0.999999
    smp = crafted(paper, t, ratio, np.full_like(ratio, 0.5))
    np.testing.assert_array_equal(signals(paper, smp)["sampled_norm"][2, 2], 1.0)  # exactly on it
    summary = audit(paper, smp)
    assert summary["violations"]["sampled"] == 2
    assert math.isnan(summary["max_normalized"]["sampled"])
    assert summary["violations"]["continuous"] == 0


def test_continuous_violations_counted_against_rho_plus_delta_plus_s(paper):
    """Errors just inside and just outside rho_i + Delta_i + s_i: the audit
    counts exactly the ones outside (a wider envelope, rho_i + 2 Delta_i + s_i,
    would count none of the 1.001 ones). A NaN state makes every e_i of its
    instant NaN (e = W (z - 1 z_0) mixes the states), each a violation."""
    t = np.array([0.0, 1.0, 2.0, 3.0])
    ratio = np.full((paper.graph.n, t.size), 0.5)
    ratio[0, 0] = 1.001
    ratio[1, 2] = -1.001
    ratio[4, 3] = 1.5
    ratio[5, 2] = 0.999
    smp = crafted(paper, t, np.full_like(ratio, 0.5), ratio, nan_at=(3, 1))
    ratio[:, 1] = math.nan
    summary = audit(paper, smp)
    assert summary["violations"]["continuous"] == int(np.sum(~(np.abs(ratio) < 1))) == 3 + 6
    assert summary["violations"]["sampled"] == 0
    np.testing.assert_allclose(signals(paper, smp)["continuous_norm"], np.abs(ratio), rtol=1e-9)


@pytest.mark.parametrize("name", ["paper.yaml", "hetero.yaml", "large.yaml"])
def test_signals_rho_is_performance_rho_of_each_follower(name):
    """metrics.signals computes rho_i for every follower at once; it is
    performance.rho row by row, to the bit, on whole and partial grids; and
    control=False (the audit's) changes nothing but u."""
    from ppcnet.performance import rho
    from ppcnet.reference import simulate
    from ppcnet.scenario import load
    from tests.conftest import CONFIGS
    sc = load(CONFIGS / name, ["horizon=3"])
    smp = sample_reference(simulate(sc))
    for cols in ((0, smp.t.size), (17, 300), (5, 6)):
        part = smp.columns(*cols)
        sig = signals(sc, part)
        rows = np.vstack([rho(part.t, sc.follower[i].rho0, sc.follower[i].rho_inf,
                              sc.follower[i].decay) for i in sc.graph.ids])
        assert sig["rho"].tobytes() == rows.tobytes()
        lean = signals(sc, part, control=False)
        assert lean["u"] is None and sig["u"] is not None
        for k in sig:
            if k != "u":
                assert lean[k].tobytes() == sig[k].tobytes(), k
