"""An agent's reception queue: replays are dropped, held samples are applied
at their release time.

Both sit in runtime/agent.py (Agent.on_payload, Agent.wake), between the
transport and the core; the core never sees a replayed or a reordered sample.
"""

import json
from collections import defaultdict

import pytest

from ppcnet.trace import Broadcast
from ppcnet.messages import ReceptionRecord, encode_broadcast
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
    records = [m for m in agent3.wake(0.2) if isinstance(m, ReceptionRecord)]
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


def test_held_samples_are_applied_at_their_release_time(tmp_path):
    """A virtual run with 10 ms injected delay and up to 50 ms jitter: the
    jitter exceeds the inter-event times (6.6 ms at the least), so samples are
    released in another order than they arrived. Every reception record says
    its sample was applied at t_sent + its injected delay, within 1e-9.

    The agent's rule "a sample applied late takes the present" (t_apply =
    max(t_release, core.t) in Agent.wake) does not act here: under the
    virtual clock an agent is woken at Agent.next_wake, which is never later
    than its earliest pending release (the queue is a heap on release time),
    and the memory bus delivers at the sender's broadcast instant, so the
    core has never been advanced past a pending sample's release. The rule is
    for the wall clock, where a wake can come late; a queue kept in arrival
    order would apply a sample released earlier behind one released later,
    late, and this test would see it.
    """
    sc = load(CONFIGS / "paper.yaml", ["horizon=10"])
    summary = execute(RunOptions(scenario=sc, clock="virtual",
                                 injected=Injected.of(LinkModel(0.01, 0.05), seed=1),
                                 outputs=OutputOptions(tmp_path / "run"), progress=False))
    with open(summary["_paths"]["events"]) as f:
        lines = [json.loads(line) for line in f]
    sent = {(b["node"], b["seq"]): b["t"] for b in lines if b["type"] == "broadcast"}
    recs = [r for r in lines if r["type"] == "reception"]
    assert len(recs) > 1500
    by_node = defaultdict(list)
    for r in recs:
        assert r["t_sent"] == sent[r["sender"], r["seq"]]        # the sender's broadcast instant
        assert 0.01 <= r["latency_injected"] <= 0.06
        by_node[r["node"]].append(r)
    # the jitter reorders: at some receiver a sample sent later is released earlier
    reordered = 0
    for rows in by_node.values():
        release = [r["t_sent"] + r["latency_injected"] for r in sorted(rows, key=lambda r: r["t_sent"])]
        reordered += sum(1 for a, b in zip(release, release[1:]) if b < a)
    assert reordered > 100
    late = [(r["node"], r["sender"], r["seq"], r["t"] - r["t_sent"] - r["latency_injected"])
            for r in recs if abs(r["t"] - (r["t_sent"] + r["latency_injected"])) > 1e-9]
    assert late == [], f"{len(late)} of {len(recs)} samples not applied at their release: {late[:5]}"
