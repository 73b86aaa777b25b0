"""The sequence-aware eq:s_reset (issue 9, section 2, point 1), on a core
driven by hand with explicit now: an adverse update that advances a sender
by m sequence numbers raises s_i by m Delta_i; m = 1 is the paper's."""

import pytest

import ppcnet.node as node
from ppcnet.node import FollowerCore, Sample, law_of, sequence_steps


def core_3(paper):
    """Follower 3 of the paper: one in-neighbour (1), holding zhat_1 = 2.0 (seq 0)."""
    core = FollowerCore(3, law_of(paper, 3), 0.01, paper.delta[3], {1: 1.0}, z0=1.5,
                        initial_samples={1: 2.0}, horizon=paper.horizon)
    core.start()
    return core


def test_a_three_step_jump_two_losses_raises_s_by_three_delta(paper):
    core = core_3(paper)
    delta = paper.delta[3]
    # ehat_3 = z_3 - zhat_1 < 0; zhat_1 rising is adverse. Samples 1 and 2 lost:
    core.receive(Sample(1, 2.03, 3, 0.01), 0.01)
    u = core.receptions[-1]
    assert u.adverse and u.m == 3 and u.seqs == (3,) and u.senders == (1,)
    assert u.s_after == u.s_before + 3 * delta
    assert core.held_seq == {1: 3}
    # the next sample, consecutive: m = 1, the paper's eq:s_reset
    core.receive(Sample(1, 2.04, 4, 0.02), 0.02)
    u = core.receptions[-1]
    assert u.adverse and u.m == 1 and u.s_after == u.s_before + delta
    # a favourable update after a gap: s_i is not raised, whatever m
    core.receive(Sample(1, 1.5, 9, 0.03), 0.03)
    u = core.receptions[-1]
    assert not u.adverse and u.m == 5 and u.s_after == u.s_before


def test_bunched_samples_count_their_steps_and_the_newest_is_held(paper):
    core = core_3(paper)
    core.receive([Sample(1, 2.01, 1, 0.01), Sample(1, 2.02, 2, 0.011)], 0.02)
    u = core.receptions[-1]
    assert u.senders == (1,) and u.seqs == (2,) and u.m == 2
    assert core.held == {1: 2.02}
    assert u.s_after == pytest.approx(u.s_before + 2 * paper.delta[3], rel=0, abs=1e-15)


def test_m_is_the_largest_advance_of_any_sender_at_least_one_and_capped():
    assert sequence_steps({1: 4, 2: 7}, {1: 5, 2: 10}) == 3
    assert sequence_steps({1: 4}, {1: 5}) == 1
    assert sequence_steps({1: None}, {1: 500}) == 1          # not known (a rejoin): one step
    assert sequence_steps({1: 0}, {1: 0}) == 1               # no sequence numbers given
    assert sequence_steps({1: 0}, {1: 10**9}) == node.MAX_SEQUENCE_STEPS


def test_a_gap_beyond_the_cap_is_left_to_the_barrier_recovery(paper):
    """A forged sequence number far ahead raises s_i by at most
    MAX_SEQUENCE_STEPS Delta_i: a forged far value still breaks the barrier
    and is recorded as a fault."""
    core = core_3(paper)
    core.receive(Sample(1, 5.0, 10**9, 1.0), 1.0)
    u = core.receptions[-1]
    assert u.m == node.MAX_SEQUENCE_STEPS
    [fault] = core.faults
    assert fault.s == pytest.approx(u.s_before + node.MAX_SEQUENCE_STEPS * paper.delta[3])


def test_a_rejoined_core_counts_one_step_for_its_first_sample_of_each_sender(paper):
    core = FollowerCore.resume(paper, 3, 1.9, 0.0, 5.0, {1: 2.0}, 300, 5.0)
    core.start()
    core.receive(Sample(1, 2.01, 800, 5.01), 5.01)
    assert core.receptions[-1].m == 1
    core.receive(Sample(1, 2.03, 802, 5.02), 5.02)
    assert core.receptions[-1].m == 2
