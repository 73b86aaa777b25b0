"""A constructed case just outside what the paper's reset tolerates, on the
protocol's own follower core (node.py), fed by hand: 59 consecutive samples
of an in-neighbour lost, so one update advances it by m = 60 sequence steps
(60 c_1 = 0.6). Under the paper's eq:s_reset (s_i += Delta_i) the barrier
breaks; the sequence-aware reset s_i += m Delta_i (docs/network.md, step 1)
keeps it. Whichever reset the core has, the test checks the matching claim."""

import pytest

from ppcnet.node import FollowerCore, Sample, law_of
from ppcnet.performance import rho


def test_a_sixty_step_update_breaks_the_paper_reset_and_not_the_sequence_aware_one(paper):
    c1, delta = 0.01, paper.delta[3]                       # follower 3 listens to 1 only
    assert delta == pytest.approx(c1)
    core = FollowerCore(3, law_of(paper, 3), 0.01, delta, {1: 1.0}, z0=1.5,
                        initial_samples={1: 2.0}, horizon=paper.horizon, lookahead=0.05)
    core.start()
    now, m = 0.05, 60
    core.advance(now)
    law = core.law
    core.receive(Sample(1, 2.0 + m * c1, m, now - 0.001), now)   # samples 1..59 lost
    rec = core.receptions[-1]
    r = rho(now, law.rho0, law.rho_inf, law.decay)
    assert rec.adverse and abs(rec.ehat_after) - abs(rec.ehat_before) == pytest.approx(m * c1)
    # the sequence-aware reset keeps the barrier (and the margin, eq:margin_jump) ...
    assert abs(rec.ehat_after) < r + rec.s_before + m * delta
    if core.faults:                                       # the paper's reset: s_i += Delta_i
        [fault] = core.faults
        assert fault.s == pytest.approx(rec.s_before + delta)
        assert abs(rec.ehat_after) >= r + rec.s_before + delta     # ... the paper's does not
    else:                                                 # a sequence-aware core
        assert rec.s_after == pytest.approx(rec.s_before + m * delta)
