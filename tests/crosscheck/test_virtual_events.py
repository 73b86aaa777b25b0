"""The virtual clock with zero latency against the reference, event by event.

runtime.virtual.run_virtual drives the same cores as a deployment (through
the Agents, the encoded payloads and the monitor) with instantaneous
delivery, the paper's idealised network. It reproduces every broadcast of
the reference: the same nodes and sequence numbers in the same order, each
within 1e-6 s (5.7e-7 s measured on the paper with the default look-ahead of
0.02 s, 2.9e-7 s with none) and 1e-12 in value (3e-14 measured).

Not bit for bit, and the cause is one: FollowerFlow.reset starts the step
after a reception with min(the controller's last proposal, 0.1 / stiffness),
and the last proposal depends on how far past that instant the flow was
integrated, which differs between drivers (a core steps on past each own
trigger and up to its look-ahead; the reference's scheduler steps a follower
up to the earliest event known when its turn comes). With the proposal
forgotten at every reset the two agree to the last bit, whatever the
look-ahead (0 and 0.02 s in the last test; an infinite one too, measured).
Making that the behaviour would change every trace and the low digits of
every summary JSON (and reject 5 to 7 times as many steps: 1054 instead of
213 on the paper), so it is left as it is: the figures of configs/ must
not move in a refactor.
"""

import pytest

from ppcnet.flow import FollowerFlow
from ppcnet.reference import simulate
from tests.runtime.conftest import virtual_run


def by_node(broadcasts):
    out = {}
    for b in broadcasts:
        if b.t > 0:
            out.setdefault(b.node, []).append(b)
    return out


def compare(reference, monitor):
    ref, mine = by_node(reference.broadcasts), by_node(monitor.broadcasts)
    assert sorted(ref) == sorted(mine)
    dt = dv = 0.0
    for q, bs in ref.items():
        assert [b.seq for b in mine[q]] == [b.seq for b in bs], q
        dt = max([dt] + [abs(a.t - b.t) for a, b in zip(mine[q], bs)])
        dv = max([dv] + [abs(a.value - b.value) for a, b in zip(mine[q], bs)])
    order = sorted((b for bs in mine.values() for b in bs), key=lambda b: b.t)
    ref_order = [b for b in reference.broadcasts if b.t > 0]
    assert [(b.node, b.seq) for b in order] == [(b.node, b.seq) for b in ref_order]
    return dt, dv


def test_zero_latency_reproduces_every_reference_broadcast(paper, paper_trace):
    _, monitor, _ = virtual_run(paper)               # look-ahead 0.02 s, as ppcnet run --clock virtual
    dt, dv = compare(paper_trace, monitor)
    assert dt < 1e-6 and dv < 1e-12


def test_without_look_ahead_too(paper, paper_trace, monkeypatch):
    import ppcnet.runtime.agent as agent

    build = agent.build_cores
    monkeypatch.setattr(agent, "build_cores", lambda sc, **kw: build(sc, **{**kw, "lookahead": 0.0}))
    _, monitor, _ = virtual_run(paper)
    dt, dv = compare(paper_trace, monitor)
    assert dt < 1e-6 and dv < 1e-12


@pytest.mark.parametrize("lookahead", [0.0, 0.02])
def test_the_only_difference_is_the_step_size_carried_across_a_reception(
        paper, monkeypatch, lookahead):
    """With every segment's first step sized afresh (the controller's last
    proposal forgotten at each reset), reference and virtual clock give the
    same broadcasts to the last bit, however far the cores look ahead."""
    reset = FollowerFlow.reset

    def fresh(self, t, z, r, s):
        self.h_next = 0.0
        reset(self, t, z, r, s)
    monkeypatch.setattr(FollowerFlow, "reset", fresh)
    import ppcnet.runtime.agent as agent

    build = agent.build_cores
    monkeypatch.setattr(agent, "build_cores",
                        lambda sc, **kw: build(sc, **{**kw, "lookahead": lookahead}))
    reference = simulate(paper)
    _, monitor, _ = virtual_run(paper)
    ref, mine = by_node(reference.broadcasts), by_node(monitor.broadcasts)
    assert sorted(ref) == sorted(mine)
    for q, bs in ref.items():
        assert [(b.t, b.seq, b.value) for b in mine[q]] == [(b.t, b.seq, b.value) for b in bs], q
