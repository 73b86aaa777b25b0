"""The reference run of the paper's scenario, pinned to its figures.

test_paper.py checks them against the paper within the paper's precision;
here they are pinned to about 1e-6, as the CLI computes them (``ppcnet
simulate``: sample_reference, then metrics.summarize), so that a change in
the dynamics (flow.py) or in the audit (performance.rho, metrics.py) that
moves a figure fails a test.
"""

import pytest

from ppcnet.certificate import certify
from ppcnet.metrics import summarize
from ppcnet.trace import sample_reference


@pytest.fixture(scope="module")
def summary(paper, paper_trace):
    return summarize(paper, certify(paper), sample_reference(paper_trace), paper_trace.broadcasts,
                     paper_trace.updates, "reference", 0.0)


def test_max_sampled_normalized_error_is_pinned(summary):
    # max |ehat_i| / (rho_i + s_i) over the grid and both sides of every reception
    assert summary["max_normalized"]["sampled"] == pytest.approx(0.890412, abs=1e-6)


def test_max_continuous_normalized_error_is_pinned(summary):
    # max |e_i| / (rho_i + Delta_i + s_i): follower 4 at t = 0, 4 / (4.5 + 0.01)
    assert summary["max_normalized"]["continuous"] == pytest.approx(0.886918, abs=1e-6)


def test_transmissions_are_pinned(summary):
    tx = summary["transmissions"]
    assert tx["total"] == 6960
    assert tx["per_node"] == {"0": 934, "1": 951, "2": 1027, "3": 914, "4": 1112, "5": 952,
                              "6": 1070}


def test_min_inter_event_time_is_pinned(summary):
    gap = summary["min_inter_event"]
    assert gap["overall"] == pytest.approx(0.00660495, abs=1e-8)
    assert gap["per_node"]["4"] == gap["overall"]          # follower 4 is the fastest
