"""Simultaneous triggers: one aggregate update for every sample of S_l (eq:sample_reset).

No scenario of configs/ ever has two nodes trigger at one instant, so the
reference's handling of a set S_l of several nodes would go untested there.
Here followers 1 and 2 are twins (same z0, same parameters, and both hear
only the leader), so their flows are identical to the last bit and they
trigger at the same instants; both feed follower 3, which must apply their two
samples as one update, evaluate eq:s_reset once for the pair, and so raise
s_3 by Delta_3 at most once per instant. Handling the twins one at a time
would apply two updates, each judged adverse on its own.
"""

from collections import Counter

import pytest

from ppcnet.certificate import certify
from ppcnet.metrics import summarize
from ppcnet.reference import simulate
from ppcnet.scenario import from_dict
from ppcnet.trace import sample_reference
from tests.protocol.test_cores import drive
from tests.runtime.conftest import virtual_run

TWINS = {
    "name": "twins",
    "horizon": 30.0,
    "leader": {"trajectory": "sin(0.5*t)", "threshold": 0.01, "bounds": [-1.0, 1.0],
               "max_rate": 0.5},
    "defaults": {"rho_inf": 0.08, "decay": 0.6, "gain": 1.0, "theta": 10.0, "threshold": 0.01},
    "followers": [{"id": 1, "z0": 2.0, "rho0": 2.5},
                  {"id": 2, "z0": 2.0, "rho0": 2.5},
                  {"id": 3, "z0": 1.5, "rho0": 2.0}],       # e_3(0) = 2 z_3 - z_1 - z_2 = -1
    "edges": [{"from": 0, "to": 1}, {"from": 0, "to": 2},
              {"from": 1, "to": 3}, {"from": 2, "to": 3}],
}


@pytest.fixture(scope="module")
def twins():
    return from_dict(TWINS, "twins (tests/crosscheck/test_simultaneous_triggers.py)")


@pytest.fixture(scope="module")
def reference(twins):
    return simulate(twins)


def adverse(updates) -> dict[int, int]:
    return dict(Counter(u.node for u in updates if u.adverse))


def test_the_twins_trigger_at_the_same_instants(reference):
    t1 = [b.t for b in reference.broadcasts if b.node == 1]
    t2 = [b.t for b in reference.broadcasts if b.node == 2]
    assert len(t1) > 900 and t1 == t2


def test_follower_3_applies_the_twins_samples_together(reference):
    senders = Counter(u.senders for u in reference.updates if u.node == 3)
    assert senders[(1, 2)] > 900
    assert set(senders) == {(1, 2)}          # never one twin alone


def test_reference_adverse_counts_equal_the_cores_driven_by_hand(twins, reference):
    _, cores = drive(twins)
    by_hand = adverse(u for i in twins.graph.ids for u in cores[i].receptions)
    assert adverse(reference.updates) == by_hand
    assert Counter(u.senders for u in cores[3].receptions) == Counter(
        u.senders for u in reference.updates if u.node == 3)


def test_reference_adverse_counts_equal_the_virtual_clock(twins, reference):
    _, _, virtual = virtual_run(twins)
    ref = summarize(twins, certify(twins), sample_reference(reference), reference.broadcasts,
                    reference.updates, "reference", 0.0)
    assert ref["adverse_receptions"] == virtual["adverse_receptions"]
    assert ref["max_s"]["3"] == pytest.approx(virtual["max_s"]["3"], rel=1e-6)
    assert ref["violations"] == {"sampled": 0, "continuous": 0, "s_bound": 0, "leader_bound": 0}


def test_adverse_counts_are_pinned(reference):
    assert adverse(reference.updates) == {1: 846, 2: 846, 3: 907}
