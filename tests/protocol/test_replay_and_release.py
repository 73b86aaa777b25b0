"""An agent's reception queue: replays are dropped, held samples are applied
at their release time.

Both sit in runtime/agent.py (Agent.on_payload, Agent.wake), between the
transport and the core; the core never sees a replayed or a reordered sample.
"""

import json
from collections import defaultdict

import pytest

from ppcnet.trace import Broadcast
from ppcnet.messages import ReceptionRows, encode_broadcast
from ppcnet.runtime.agent import build_agents
from ppcnet.options import Injected, OutputOptions, RunOptions
from ppcnet.runtime.run import execute
from ppcnet.scenario import load
from ppcnet.transport.latency import LatencyModel, LinkModel
from tests.conftest import CONFIGS


@pytest.fixture
def agent3(paper):
    """Follower 3 of the paper (it hears follower 1 only), zero injected latency."""
    agent = build_agents(paper, LatencyModel(), 0.01, lookahead=0.02, telemetry_wake_every=0)[3]
    agent.start()
    return agent


def payload(seq, t, value):
    return encode_broadcast(Broadcast(t, 1, value, seq), 0.0)


def test_the_same_sequence_number_twice_is_one_sample_and_one_replay(agent3):
    agent3.on_payload(1, payload(5, 0.1, 2.001), 0.1)
    assert agent3.dropped == {} and agent3.in_flight() == {1: 1}
    assert agent3.last_seq(1) == 5
    # the same (sender, seq) again, even with another value: a replay
    agent3.on_payload(1, payload(5, 0.1, 2.001), 0.1)
    agent3.on_payload(1, payload(5, 0.1, 1.999), 0.11)
    assert agent3.dropped == {"replayed": 2}
    assert agent3.in_flight() == {1: 1}
    records = [r for m in agent3.wake(0.2) if isinstance(m, ReceptionRows) for r in m.records()]
    assert [(r.sender, r.seq, r.t) for r in records] == [(1, 5, 0.1)]
    assert agent3.core.held[1] == 2.001
    # once applied, the latest sequence number is still a replay; an older one too
    agent3.on_payload(1, payload(5, 0.1, 2.001), 0.3)
    agent3.on_payload(1, payload(4, 0.09, 2.0), 0.3)
    assert agent3.dropped == {"replayed": 4}
    assert agent3.in_flight() == {}
    # and the next one is accepted
    agent3.on_payload(1, payload(6, 0.35, 2.002), 0.35)
    assert agent3.dropped == {"replayed": 4} and agent3.in_flight() == {1: 1}


def test_held_samples_are_applied_in_order_per_edge(tmp_path):
    """A virtual run with 10 ms injected delay and up to 50 ms jitter: the
    jitter exceeds the inter-event times (6.6 ms at the least), so t_sent +
    delay is out of order for many samples. A reliable ordered transport
    delivers in order: every reception record says its sample was applied
    at max(t_sent + its injected delay, the previous sample's application
    from the same sender) within 1e-9, and the samples of each edge are
    applied in the order they were sent.

    (This replaces "applied at t_sent + delay": the agent's heap on release
    time applied a later sample before an earlier one, which then
    overwrote the newer held value with the older.)

    The agent's rule "a sample applied late takes the present" (t_apply =
    max(t_release, core.t) in Agent.wake) does not act here: under the
    virtual clock an agent is woken at Agent.next_wake, never later than its
    earliest pending release, and the memory bus delivers at the sender's
    broadcast instant. The rule is for the wall clock, where a wake can come
    late.
    """
    sc = load(CONFIGS / "paper.yaml", ["horizon=10"])
    summary = execute(RunOptions(scenario=sc, clock="virtual",
                                 injected=Injected.of(LinkModel(0.01, 0.05), seed=1),
                                 outputs=OutputOptions(tmp_path / "run"), progress=False))
    with open(summary["_paths"]["events"]) as f:
        lines = [json.loads(line) for line in f]
    sent = {(b["node"], b["seq"]): b["t"] for b in lines if b["type"] == "broadcast"}
    recs = [r for r in lines if r["type"] == "reception" and r["seq"] > 0]
    assert len(recs) > 1500
    by_edge = defaultdict(list)
    for r in recs:
        assert r["t_sent"] == sent[r["sender"], r["seq"]]        # the sender's broadcast instant
        assert 0.01 <= r["latency_injected"] <= 0.06
        by_edge[r["sender"], r["node"]].append(r)
    held_back = late = 0
    for rows in by_edge.values():
        assert [r["seq"] for r in rows] == sorted(r["seq"] for r in rows)   # applied in order
        previous = -1.0
        for r in sorted(rows, key=lambda r: r["seq"]):
            due = max(r["t_sent"] + r["latency_injected"], previous)
            held_back += due > r["t_sent"] + r["latency_injected"]
            late += abs(r["t"] - due) > 1e-9
            previous = r["t"]
    assert late == 0
    assert held_back > 100            # the jitter reorders: the rule acts on many samples


def test_the_t0_samples_are_known_at_t0_whatever_the_link(agent3):
    """The t = 0 broadcasts initialise the samples (as in the paper): never
    delayed nor lost, whatever the link model."""
    from ppcnet.transport.latency import LatencyModel as LM
    lm = LM(LinkModel(0.5, 0.5, 0.99), seed=7)
    assert lm.draw(1, 3, 0) == 0.0
    assert [lm.draw(1, 3, k) for k in range(1, 200)].count(None) > 150
