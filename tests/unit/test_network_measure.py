"""The measured network and the samples outside a budget (network_measure)."""

from hypothesis import given, settings
from hypothesis import strategies as st

from ppcnet.network_certificate import EdgeBudget, NetworkBudget
from ppcnet.network_measure import as_budget, measure, outside_budget, summary

# edge 0->1: seq 0 at t = 0 (not part of the budget), then 1, 2, 5, 6 (3 and 4 lost)
RECEPTIONS = [(0, 1, 0, 0.0, 0.0), (0, 1, 1, 1.0, 1.01), (0, 1, 2, 2.0, 2.012),
              (0, 1, 5, 5.0, 5.011), (0, 1, 6, 6.0, 6.02), (1, 2, 1, 1.5, 1.5)]


def test_delays_jitter_and_loss_runs_per_edge():
    m = measure(RECEPTIONS)
    assert sorted(m) == [(0, 1), (1, 2)]
    e = m[0, 1]
    assert e.received == 4 and e.losses_max_consecutive == 2 and e.lost == 2
    assert abs(e.delay_min - 0.01) < 1e-12 and abs(e.delay_max - 0.02) < 1e-12
    assert abs(e.jitter - 0.01) < 1e-12
    assert m[1, 2].delay_max == 0.0 and m[1, 2].jitter == 0.0
    s = summary(m)
    assert s["source"] == "measured" and s["losses_max_consecutive"] == 2
    assert abs(s["delay_max"] - 0.02) < 1e-12 and abs(s["jitter_max"] - 0.01) < 1e-12


def test_samples_outside_a_budget_are_counted_by_kind():
    tight = NetworkBudget(0.015, 0.002, 1)
    # delays .010 .012 .011 .020: .020 > D; the window [.010, .012] holds the rest
    assert outside_budget(RECEPTIONS, tight) == {"delay": 1, "losses": 2}
    assert outside_budget(RECEPTIONS, NetworkBudget(0.02, 0.01, 2)) == {"delay": 0, "losses": 0}
    # a budget on edge 0->1 alone; the other edge keeps the global zero budget
    per_edge = NetworkBudget(0.0, 0.0, 0, edges={(0, 1): EdgeBudget(0.02, 0.001, 2)})
    assert outside_budget(RECEPTIONS, per_edge) == {"delay": 2, "losses": 0}


def test_trailing_samples_not_received_are_not_losses():
    m = measure([(0, 1, 1, 1.0, 1.0), (0, 1, 2, 2.0, 2.0)])   # 3, 4 ... may be in flight
    assert m[0, 1].losses_max_consecutive == 0 and m[0, 1].lost == 0


receptions = st.lists(st.tuples(st.integers(0, 2), st.integers(1, 3), st.integers(1, 40),
                                st.floats(0, 30), st.floats(0, 0.05)), max_size=40)


@settings(max_examples=200, deadline=None)
@given(receptions)
def test_a_run_is_inside_the_budget_it_measured(rows):
    rows = [(q, i, seq, t, t + d) for q, i, seq, t, d in rows if q != i]
    measured = measure(rows)
    assert outside_budget(rows, as_budget(measured)) == {"delay": 0, "losses": 0}
    for e, m in measured.items():           # and just below it, outside (where it can be)
        if m.losses_max_consecutive:
            smaller = as_budget({**measured, e: type(m)(m.received, m.delay_min, m.delay_max,
                                                        m.losses_max_consecutive - 1, m.lost)})
            assert outside_budget(rows, smaller)["losses"] > 0
