"""The measured network and the samples outside a budget (network_measure)."""

import math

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


# the per-row measure and budget count these vectorised ones replaced, kept to compare
def _per_row_edges(rows):
    edges = {}
    for q, i, seq, t_sent, t_applied in rows:
        if seq > 0:
            edges.setdefault((q, i), []).append((seq, t_applied - t_sent))
    return edges


def _per_row_gaps(rows):
    seqs = sorted({s for s, _ in rows})
    return [b - a - 1 for a, b in zip([0, *seqs], seqs)]


def _per_row(rows, budget):
    import bisect
    from ppcnet.network_measure import ROUNDING
    measured, delay_bad, loss_bad = {}, 0, 0
    for edge, rs in sorted(_per_row_edges(rows).items()):
        delays = [d for _, d in rs]
        gaps = _per_row_gaps(rs)
        measured[edge] = (len(rs), min(delays), max(delays), max(gaps, default=0), sum(gaps))
        e = budget.on(*edge)
        inside = [d for d in sorted(delays) if -ROUNDING <= d <= e.delay + ROUNDING]
        best = 0
        for k, lo in enumerate(inside):
            best = max(best, bisect.bisect_right(inside, lo + e.jitter + ROUNDING) - k)
        delay_bad += len(delays) - best
        loss_bad += sum(g for g in gaps if g > e.losses)
    return measured, {"delay": delay_bad, "losses": loss_bad}


def _columns(rows):
    import numpy as np
    return {k: np.array([r[j] for r in rows], dt) for j, (k, dt) in enumerate(
        (("sender", np.int64), ("node", np.int64), ("seq", np.uint64), ("t_sent", float),
         ("t", float)))}


any_receptions = st.lists(st.tuples(st.integers(0, 2), st.integers(1, 3), st.integers(0, 12),
                                    st.floats(-1, 30), st.floats(-0.01, 0.05)), max_size=60)


@settings(max_examples=300, deadline=None)
@given(any_receptions, st.floats(0, 0.05), st.floats(0, 0.05), st.integers(0, 3))
def test_the_columns_give_the_per_row_figures_bit_for_bit(rows, delay, jitter, losses):
    """Out of order, repeated, seq 0 and negative delays: tuples and columns
    (the monitor's reception_columns) both give the per-row figures exactly."""
    rows = [(q, i, seq, t, t + d) for q, i, seq, t, d in rows]
    budget = NetworkBudget(max(delay, jitter), min(delay, jitter), losses)
    want_measured, want_outside = _per_row(rows, budget)
    for given_rows in (rows, _columns(rows)):
        got = {e: (m.received, m.delay_min, m.delay_max, m.losses_max_consecutive, m.lost)
               for e, m in measure(given_rows).items()}
        assert list(got.items()) == list(want_measured.items())
        assert outside_budget(given_rows, budget) == want_outside


def test_a_forged_nan_delay_is_measured_as_python_s_min_and_max_do():
    rows = [(0, 1, 1, 1.0, 1.01), (0, 1, 2, 2.0, float("nan")), (0, 1, 3, 3.0, 3.02)]
    want, outside = _per_row(rows, NetworkBudget(0.02, 0.01, 0))
    for given_rows in (rows, _columns(rows)):
        m = measure(given_rows)[0, 1]
        assert [repr(x) for x in (m.delay_min, m.delay_max)] == [repr(x) for x in want[0, 1][1:3]]
        assert math.isfinite(m.delay_min) and math.isfinite(m.delay_max)    # (numpy: NaN)
        assert outside_budget(given_rows, NetworkBudget(0.02, 0.01, 0)) == outside
