"""The reference simulator against the figures the paper reports."""

import pytest

from ppcnet.certificate import certify
from ppcnet.metrics import summarize
from ppcnet.reference import simulate
from ppcnet.trace import sample_reference


@pytest.fixture(scope="module")
def summary(paper, paper_trace):
    smp = sample_reference(paper_trace)
    return summarize(paper, certify(paper), smp, paper_trace.broadcasts, paper_trace.updates,
                     "reference", 0.0)


def test_transmissions_match_the_paper(summary):
    # Simulations section: 6934 post-initial transmissions over 30 s
    assert abs(summary["transmissions"]["total"] - 6934) <= 0.015 * 6934


def test_smallest_inter_event_time_matches_the_paper(summary):
    assert abs(summary["min_inter_event"]["overall"] - 0.00660) <= 0.01 * 0.00660


def test_normalized_errors_stay_below_one_and_nothing_is_violated(summary):
    assert summary["max_normalized"]["sampled"] < 1
    assert summary["max_normalized"]["continuous"] < 1
    assert summary["violations"] == {"sampled": 0, "continuous": 0, "s_bound": 0,
                                     "leader_bound": 0}


def test_the_count_has_converged_in_the_tolerance(paper, paper_trace):
    tighter = simulate(paper, rtol=1e-10, atol=1e-12)
    n = sum(1 for b in paper_trace.broadcasts if b.t > 0)
    m = sum(1 for b in tighter.broadcasts if b.t > 0)
    assert abs(n - m) <= 0.002 * n
    for a, b in zip(paper_trace.broadcasts[:500], tighter.broadcasts[:500]):
        assert a.node == b.node and abs(a.t - b.t) < 1e-7


def test_the_t0_broadcasts_initialise_every_node(paper, paper_trace):
    first = [b for b in paper_trace.broadcasts if b.t == 0.0]
    assert sorted(b.node for b in first) == [0, 1, 2, 3, 4, 5, 6]
    assert all(b.seq == 0 for b in first)
