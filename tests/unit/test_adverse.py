""""Adverse" has one meaning: the verdict of eq:s_reset, |ehat^+| > |ehat^-|
(performance.is_adverse), for trace.Update (hence the summaries' counts and
the reception records) as for s_reset itself."""

import pytest

from ppcnet.performance import is_adverse, s_reset
from ppcnet.trace import Update


@pytest.mark.parametrize("before, after, verdict", [
    (-0.5, -0.6, True), (-0.5, 0.51, True), (-0.5, -0.4, False), (0.5, -0.5, False)])
def test_update_adverse_is_the_s_reset_verdict(before, after, verdict):
    s = s_reset(0.02, before, after, 0.01)
    u = Update(1.0, 3, (1,), before, after, 0.02, s)
    assert u.adverse is verdict is is_adverse(before, after)
    assert s == (0.03 if verdict else 0.02)


def test_s_raised_by_a_barrier_recovery_alone_is_not_adverse():
    # a record whose s_i went up although |ehat| shrank (as a recovery could
    # write it): the verdict is eq:s_reset's, not "s went up"
    assert not Update(1.0, 3, (1,), -0.5, -0.4, 0.02, 0.9).adverse


def test_an_adverse_update_whose_delta_is_lost_in_round_off_is_adverse():
    # s^- + Delta == s^- in floating point: s did not move, the update is adverse
    s_before = 1e20
    s_after = s_reset(s_before, -0.5, -0.6, 0.01)
    assert s_after == s_before
    assert Update(1.0, 3, (1,), -0.5, -0.6, s_before, s_after).adverse
