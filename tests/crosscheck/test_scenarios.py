"""Every scenario in configs/ validates, certifies and simulates with no violation."""

import pytest

from ppcnet.certificate import certify
from ppcnet.metrics import summarize
from ppcnet.reference import simulate
from ppcnet.scenario import load
from ppcnet.trace import sample_reference
from tests.conftest import CONFIGS

ALL = sorted(p.stem for p in CONFIGS.glob("*.yaml"))


def test_the_extra_scenarios_exist():
    assert {"paper", "cycle", "hetero", "silent", "constant_leader", "large"} <= set(ALL)


@pytest.fixture(scope="module", params=[n for n in ALL if n != "paper"])
def run(request):
    sc = load(CONFIGS / f"{request.param}.yaml")
    trace = simulate(sc)
    return sc, trace, summarize(sc, certify(sc), sample_reference(trace), trace.broadcasts,
                                trace.updates, "reference", 0.0)


def test_no_bound_is_violated(run):
    _, _, summary = run
    assert summary["violations"] == {"sampled": 0, "continuous": 0, "s_bound": 0,
                                     "leader_bound": 0}
    assert summary["max_normalized"]["sampled"] < 1
    assert summary["transmissions"]["total"] > 0


def test_graph_features(run):
    sc, trace, summary = run
    per = summary["transmissions"]["per_node"]
    if sc.name == "silent":                  # c_2 = 5 > D: no post-initial broadcast
        assert certify(sc).D < sc.follower[2].threshold
        assert per["2"] == 0
    if sc.name == "constant_leader":         # a constant leader never retransmits
        assert per["0"] == 0
    if sc.name == "cycle":                   # follower cycles and weights != 1
        assert sc.graph.unreachable() == []
        assert {w for *_, w in sc.graph.edges} - {1.0}
    if sc.name == "large":
        assert sc.graph.n >= 20
    if sc.name == "hetero":
        assert len({f.threshold for f in sc.followers}) == len(sc.followers)
