"""The virtual clock with zero latency against the reference, event by event.

runtime.virtual.run_virtual drives the same cores as a deployment (through
the Agents, the encoded payloads and the monitor) with instantaneous
delivery, the paper's idealised network. It reproduces every broadcast of
the reference to the last bit: the same nodes, sequence numbers, instants
and values, in the same order, whatever the cores' look-ahead.

That rests on one rule of flow.py: the first step of the segment that a
reception starts is proposed from the step holding the reception instant
(FollowerFlow.land sets h_next to that step's size; reset may shrink it),
not from the controller's proposal after the last step taken. The step
sequence of a segment depends only on its start, so by induction over the
segments both drivers take the same steps, although they integrate past a
reception by different amounts (a core steps on past each own trigger and
up to its look-ahead; the reference's scheduler steps a follower up to the
earliest event known when its turn comes). Before this rule the two agreed
within 5.7e-7 s only; forgetting the proposal at every reset also made them
agree, at 5 times the rejected steps (1054 instead of 213 on the paper;
161 with this rule).
"""

import math

import pytest

from ppcnet.flow import FollowerFlow, FollowerLaw
from tests.conftest import CONFIGS
from tests.runtime.conftest import virtual_run


def by_node(broadcasts):
    out = {}
    for b in broadcasts:
        if b.t > 0:
            out.setdefault(b.node, []).append(b)
    return out


def assert_same_broadcasts(reference, broadcasts):
    ref, mine = by_node(reference.broadcasts), by_node(broadcasts)
    assert sorted(ref) == sorted(mine)
    for q, bs in ref.items():
        assert [(b.t, b.seq, b.value) for b in mine[q]] == [(b.t, b.seq, b.value) for b in bs], q


@pytest.mark.parametrize("lookahead", [0.0, 0.02, math.inf])
def test_zero_latency_reproduces_every_reference_broadcast_bit_for_bit(
        paper, paper_trace, monkeypatch, lookahead):
    import ppcnet.runtime.agent as agent

    build = agent.build_cores
    monkeypatch.setattr(agent, "build_cores",
                        lambda sc, **kw: build(sc, **{**kw, "lookahead": lookahead}))
    _, monitor, _ = virtual_run(paper)
    assert_same_broadcasts(paper_trace, monitor.broadcasts)
    order = sorted((b for b in monitor.broadcasts if b.t > 0), key=lambda b: b.t)
    assert [(b.node, b.seq) for b in order] == [(b.node, b.seq) for b in paper_trace.broadcasts
                                                 if b.t > 0]


def test_the_step_after_a_reception_is_proposed_from_the_step_holding_it():
    """However far a flow was integrated past t, landing on the step that
    holds t leaves the same proposal for the next segment: that step's size."""
    law = FollowerLaw(gain=1.0, h=2.0, rho0=3.0, rho_inf=0.1, decay=1.0, theta=1.0)
    a, b = FollowerFlow(law), FollowerFlow(law)
    for f in (a, b):
        f.reset(0.0, 0.3, 0.0, 0.0)
    steps = [a.step(5.0) for _ in range(3)]
    for _ in range(3):
        b.step(5.0)
    for _ in range(20):                    # b integrates much further
        b.step(5.0)
    assert b.h_next != a.h_next
    t = 0.5 * (steps[1].t0 + steps[1].t1)
    a.land(steps[1], t)
    b.land(steps[1], t)
    assert a.h_next == b.h_next == steps[1].h
    assert (a.t, a.z, a.f) == (b.t, b.z, b.f)
    a.reset(t, a.z, 0.5, 0.01)
    b.reset(t, b.z, 0.5, 0.01)
    assert [a.step(5.0) for _ in range(10)] == [b.step(5.0) for _ in range(10)]


@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIGS.glob("*.yaml") if p.stem != "fleet200"))
def test_every_bundled_scenario_gives_the_references_broadcasts_on_the_virtual_clock(name):
    # fleet200 is left to tools/bench_scale (its '= simulate' column): 16 s of virtual clock
    from ppcnet.reference import simulate
    from ppcnet.scenario import load
    sc = load(CONFIGS / f"{name}.yaml")
    _, monitor, _ = virtual_run(sc)
    ref = simulate(sc)
    assert_same_broadcasts(ref, monitor.broadcasts)
    assert len(monitor.broadcasts) == len(ref.broadcasts)
