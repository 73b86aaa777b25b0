"""The network-aware certificate (docs/network.md) against the exact
reference WITH a network (issue 9, part 1: ``reference.simulate(scenario,
latency=LatencyModel(...))``, built on another branch).

Skipped until ``simulate`` takes ``latency`` (but the checker's own test): then, over scenarios and link
models inside the budget (hypothesis), every reception keeps eq:sampled_local
and s_i <= sbar_i^net, every grid point keeps eq:actual_local with
Delta_i^net and the network-aware eq:leader_result. A link model (delay d,
jitter j, loss p) delivers within [d, d + j]: the budget is D = d + j, J = j,
and L the longest run of consecutive losses per edge, read from the trace
when it records receptions (loss-free links otherwise).
"""

import inspect
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcnet import reference
from ppcnet.certificate import certify
from ppcnet.metrics import signals
from ppcnet.network_certificate import NetworkBudget, network_constants
from ppcnet.performance import rho
from ppcnet.scenario import load
from ppcnet.trace import sample_reference
from ppcnet.transport.latency import LatencyModel, LinkModel
from tests.conftest import CONFIGS

needs_latency = pytest.mark.skipif(
    "latency" not in inspect.signature(reference.simulate).parameters,
    reason="reference.simulate(..., latency=...) is issue 9 part 1 (another branch)")

SCENARIOS = ["paper.yaml", "hetero.yaml", "constant_leader.yaml", "cycle.yaml"]
HORIZON = 3.0


def _scenario(name):
    return load(CONFIGS / name, [f"horizon={HORIZON}"])


def _max_consecutive_losses(trace) -> int | None:
    """The longest run of consecutive sequence numbers of one sender that a
    receiver never applied, from the trace's deliveries (None if it has none)."""
    deliveries = getattr(trace, "deliveries", None)
    if deliveries is None:
        return None
    from ppcnet.network_measure import measure
    measured = measure((d.sender, d.receiver, d.seq, d.t_sent, d.release)
                       for d in deliveries if d.release is not None)
    return max((m.losses_max_consecutive for m in measured.values()), default=0)


def _check(sc, trace, budget):
    cert = certify(sc)
    net = network_constants(sc, cert, budget)
    sbar = {f.id: f.sbar_net for f in net.followers}
    violations = {"sampled": 0, "s_bound": 0, "continuous": 0, "leader": 0}
    for u in trace.updates:                    # exact, at every reception
        spec = sc.follower[u.node]
        r = float(rho(u.t, spec.rho0, spec.rho_inf, spec.decay))
        violations["sampled"] += not abs(u.ehat_after) < r + u.s_after
        violations["s_bound"] += not u.s_after <= sbar[u.node] * (1 + 1e-9)
    smp = sample_reference(trace, 1e-3)
    sig = signals(sc, smp)
    delta_net = np.array([f.delta_net for f in net.followers])[:, None]
    violations["continuous"] = int(np.sum(~(np.abs(sig["e"]) < sig["rho"] + delta_net + smp.s)))
    bound = net.leader_bound(sig["rho"], cert.sigma_min)
    violations["leader"] = int(np.sum(~(sig["leader_error"] <= bound * (1 + 1e-9))))
    return violations


def test_the_checker_passes_the_ideal_run_and_counts_a_planted_violation():
    # runs today: the checker itself, on the ideal reference with a zero budget
    from dataclasses import replace
    sc = _scenario("paper.yaml")
    trace = reference.simulate(sc)
    assert _check(sc, trace, NetworkBudget(0.0)) == {"sampled": 0, "s_bound": 0,
                                                     "continuous": 0, "leader": 0}
    sbar = {f.id: f.sbar for f in certify(sc).followers}
    k = next(n for n, u in enumerate(trace.updates) if u.node == 1)
    u = trace.updates[k]
    trace.updates[k] = replace(u, s_after=2 * sbar[1], ehat_after=10.0)
    got = _check(sc, trace, NetworkBudget(0.0))
    assert (got["sampled"], got["s_bound"]) == (1, 1)


@needs_latency
@settings(max_examples=12, deadline=None)
@given(st.sampled_from(SCENARIOS), st.floats(0, 0.02), st.floats(0, 0.01), st.integers(0, 2**16))
def test_no_violation_of_the_network_aware_bounds_inside_the_budget(name, delay, jitter, seed):
    sc = _scenario(name)
    trace = reference.simulate(sc, latency=LatencyModel(LinkModel(delay, jitter, 0.0), seed=seed))
    budget = NetworkBudget(delay + jitter, jitter, 0)
    assert _check(sc, trace, budget) == {"sampled": 0, "s_bound": 0, "continuous": 0, "leader": 0}


@needs_latency
@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_violation_with_losses_inside_the_measured_budget(name, seed):
    sc = _scenario(name)
    link = LinkModel(0.005, 0.002, 0.2)
    trace = reference.simulate(sc, latency=LatencyModel(link, seed=seed))
    losses = _max_consecutive_losses(trace)
    if losses is None:
        pytest.skip("the trace records no receptions: L cannot be measured")
    budget = NetworkBudget(link.delay + link.jitter, link.jitter, losses)
    assert _check(sc, trace, budget) == {"sampled": 0, "s_bound": 0, "continuous": 0, "leader": 0}


@needs_latency
def test_a_zero_link_model_keeps_the_ideal_certificate():
    sc = _scenario("paper.yaml")
    trace = reference.simulate(sc, latency=LatencyModel(LinkModel(), seed=0))
    ideal = reference.simulate(sc)
    assert [(b.node, b.seq, b.t) for b in trace.broadcasts] == \
        [(b.node, b.seq, b.t) for b in ideal.broadcasts]
    assert _check(sc, trace, NetworkBudget(0.0)) == {"sampled": 0, "s_bound": 0,
                                                     "continuous": 0, "leader": 0}
    assert math.isfinite(certify(sc).leader_bound_inf)
