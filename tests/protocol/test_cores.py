"""Node cores driven by hand, with explicit now, against the reference."""

import math

import pytest

from ppcnet.node import FollowerCore, LeaderCore, Sample, build_cores, law_of


def drive(sc, lookahead=0.0, keep_receptions=True):
    """Zero-latency delivery: wake the earliest core, deliver its broadcasts
    to its out-neighbours at once (simultaneous triggers together)."""
    cores = build_cores(sc, lookahead=lookahead, keep_receptions=keep_receptions)
    out = {q: sc.graph.out_neighbours(q) for q in cores}
    log = []
    for core in cores.values():
        core.start()
    while True:
        t = min(c.next_deadline() for c in cores.values())
        if t > sc.horizon:
            return log, cores
        due = [q for q, c in sorted(cores.items()) if c.next_deadline() <= t + 1e-12]
        inbox = {}
        for q in due:
            for b in cores[q].advance(cores[q].next_deadline()):
                log.append(b)
                for i in out[q]:
                    inbox.setdefault(i, []).append(Sample(q, b.value, b.seq, b.t))
        for i, samples in sorted(inbox.items()):
            cores[i].receive(samples, t)


@pytest.fixture(scope="module")
def driven(paper):
    return drive(paper)


def test_cores_reproduce_every_reference_broadcast_in_order(paper_trace, driven):
    """All of them (6960 on the paper), in the same order, to the last bit:
    instant, value, node and sequence number. The cores integrate further
    past an instant than the reference's scheduler does; that changes no
    step, since a segment's first step is proposed from the step holding
    the reception (FollowerFlow.land; tests/crosscheck/test_virtual_events.py)."""
    log, _ = driven
    ref = [b for b in paper_trace.broadcasts if b.t > 0]
    assert len(log) == len(ref) > 6000
    assert log == ref
    assert all(a.t <= b.t for a, b in zip(log, log[1:]))


def test_each_node_broadcasts_as_often_as_in_the_reference(paper, paper_trace, driven):
    log, _ = driven
    for q in [0, *paper.graph.ids]:
        mine = [b.seq for b in log if b.node == q]
        ref = [b.seq for b in paper_trace.broadcasts if b.node == q and b.t > 0]
        assert mine == ref == list(range(1, len(ref) + 1)), q


def test_cores_apply_every_reference_update_alike(paper, paper_trace, driven):
    """Every aggregate update, at every follower, in order, equal to the
    reference's in every field: senders, instant, ehat_i and s_i before and
    after (so the eq:s_reset verdict too)."""
    _, cores = driven
    for i in paper.graph.ids:
        ref = [u for u in paper_trace.updates if u.node == i]
        mine = cores[i].receptions
        assert len(mine) == len(ref) > 900, i
        assert mine == ref, i


def test_a_broadcast_is_exactly_a_threshold_drift(driven, paper):
    log, _ = driven
    last = paper.initial_state()
    for b in log:
        drift = abs(b.value - last[b.node])
        assert math.isclose(drift, paper.thresholds[b.node], rel_tol=1e-6)
        last[b.node] = b.value


def test_no_trigger_while_the_drift_stays_below_threshold(paper):
    core = build_cores(paper)[1]
    core.start()
    t = core.next_deadline()
    z_prev = core.zhat
    # every state before the trigger is within c of the last broadcast
    for k in range(1, 50):
        tk = t * k / 50
        assert abs(core.state(tk) - z_prev) < paper.follower[1].threshold
        assert core.advance(tk) == []
    [b] = core.advance(t)
    assert b.t == t and b.seq == 1


def test_adverse_reception_raises_s_by_delta(paper):
    sc = paper
    core = FollowerCore(3, law_of(sc, 3), 0.01, 0.01, {1: 1.0}, z0=1.5,
                        initial_samples={1: 2.0}, horizon=30.0)
    core.start()
    # ehat_3 = z_3 - zhat_1 = -0.5; a sample moving zhat_1 up makes it worse
    core.receive(Sample(1, 2.01), 1e-3)
    rec = core.receptions[-1]
    assert abs(rec.ehat_after) > abs(rec.ehat_before) and rec.adverse
    assert rec.s_after == pytest.approx(rec.s_before + 0.01)
    core.receive(Sample(1, 2.0), 2e-3)
    assert not core.receptions[-1].adverse


def test_samples_from_non_neighbours_are_ignored(paper):
    core = build_cores(paper)[3]
    core.start()
    core.receive(Sample(5, 100.0), 0.01)
    assert core.held == {1: 2.0}


def test_the_leader_core_fires_on_the_lattice(paper):
    leader = LeaderCore(paper.leader, 0.01, paper.horizon)
    [b0] = leader.start()
    assert (b0.t, b0.value) == (0.0, 0.0)
    rising = leader.advance(3.0)            # sin(0.5 t) passes 0.01, ..., 0.99 before t = 3
    assert [round(b.value, 6) for b in rising] == [round(0.01 * k, 6) for k in range(1, 100)]
    for b in rising:
        assert b.t == pytest.approx(2 * math.asin(b.value))
    [touch] = leader.advance(3.2)           # the tangential contact with 1.0 at t = pi fires
    assert touch.t == pytest.approx(math.pi, abs=1e-4)
    assert leader.next_deadline() == pytest.approx(2 * math.pi - 2 * math.asin(0.99), abs=1e-6)



def test_a_core_that_keeps_only_its_last_update_runs_the_same(paper):
    """keep_receptions=False (an agent's core: the monitor records every
    reception) holds one Update, the last, and changes nothing else."""
    log_all, kept = drive(paper)
    log_last, last = drive(paper, keep_receptions=False)
    assert log_all == log_last and len(log_all) > 1000
    for i in paper.graph.ids:
        assert len(kept[i].receptions) > 100 and last[i].receptions == [kept[i].receptions[-1]]
