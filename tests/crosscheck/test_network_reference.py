"""The exact reference with a network (issue 9, section 1) against the
virtual clock, and what the reference does with the network it is given.

reference.simulate(sc, latency=model) and runtime.virtual.run_virtual with
the same LatencyModel draw the same delays and losses (a pure function of
seed, sender, receiver and seq, transport/latency.py), deliver in order per
edge, and take the same integrator steps (FollowerFlow.land), so they give
the same broadcasts: equal counts per node, instants within 1e-9 s (equal
to the last bit, measured, on every bundled config for four link models and
three seeds), and the same aggregate updates.
"""

import json
import math
from collections import defaultdict

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcnet.certificate import certify
from ppcnet.cli import main
from ppcnet.keys import Keys
from ppcnet.monitor import Monitor
from ppcnet.runtime.agent import build_agents
from ppcnet.runtime.virtual import run_virtual
from ppcnet.reference import SIMULTANEOUS, simulate
from ppcnet.scenario import load
from ppcnet.trace import _held_ehat, dense_states, sample_reference
from ppcnet.transport.latency import LatencyModel, LinkModel
from tests.conftest import CONFIGS
from tests.crosscheck.test_virtual_events import by_node
from tests.runtime.conftest import virtual_run

SCENARIOS = {"paper": ["horizon=10"], "cycle": [], "hetero": []}
LINKS = {"delay": LinkModel(0.01), "jitter": LinkModel(0.01, 0.005),
         "jitter+loss": LinkModel(0.005, 0.02, 0.05)}


@pytest.fixture(scope="module")
def scenarios():
    return {name: load(CONFIGS / f"{name}.yaml", ov) for name, ov in SCENARIOS.items()}


def virtual_with(sc, lm):
    """A virtual run of ``sc`` over the LatencyModel ``lm`` (per-edge models
    too): (agents, monitor)."""
    agents = build_agents(sc, lm, 0.01, lookahead=0.02, telemetry_wake_every=0,
                          keep_receptions=True)
    monitor = Monitor(sc, certify(sc), 0.01)
    run_virtual(agents, Keys("test"), monitor)
    return agents, monitor


def compare(sc, ref, agents, monitor):
    """Equal counts per node, the same sequence numbers, instants within
    1e-9 s and values within 1e-12; and every aggregate update alike."""
    r, m = by_node(ref.broadcasts), by_node(monitor.broadcasts)
    assert {q: len(bs) for q, bs in r.items()} == {q: len(bs) for q, bs in m.items()}
    dt = 0.0
    for q, bs in r.items():
        assert [b.seq for b in m[q]] == [b.seq for b in bs]
        dt = max([dt] + [abs(a.t - b.t) for a, b in zip(m[q], bs)])
        assert max(abs(a.value - b.value) for a, b in zip(m[q], bs)) <= 1e-12
    assert dt <= 1e-9
    for i in sc.graph.ids:                       # the agents' t = 0 update applies the t = 0 samples
        mine = [u for u in agents[i].core.receptions if u.t > 0]
        theirs = [u for u in ref.updates if u.node == i]
        assert [(u.senders, u.seqs, u.m, u.adverse) for u in mine] == [
            (u.senders, u.seqs, u.m, u.adverse) for u in theirs], i
        assert max((abs(a.t - b.t) for a, b in zip(mine, theirs)), default=0.0) <= 1e-9
    lost = sum(d.release is None for d in ref.deliveries)
    assert sum(a.lost_injected for a in agents.values()) == lost
    return dt


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("link", sorted(LINKS))
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_simulate_and_the_virtual_clock_give_the_same_broadcasts(scenarios, name, link, seed):
    sc, model = scenarios[name], LINKS[link]
    ref = simulate(sc, latency=LatencyModel(model, seed=seed))
    agents, monitor, _ = virtual_run(sc, model, seed)
    compare(sc, ref, agents, monitor)
    if model.loss:
        assert any(d.release is None for d in ref.deliveries)
    if model.jitter >= 0.02:      # beyond the inter-event gaps: in-order delivery holds some back
        lm = LatencyModel(model, seed=seed)
        assert any(d.release > d.t_sent + lm.draw(d.sender, d.receiver, d.seq)
                   for d in ref.deliveries if d.release is not None)


def test_per_edge_delays_too(scenarios):
    """Two edges at 20 ms (one with loss), the rest at 0, as --edge-latency gives."""
    sc = scenarios["paper"]
    lm = LatencyModel(LinkModel(), {(0, 1): LinkModel(0.02), (1, 3): LinkModel(0.02, 0.0, 0.1)},
                      seed=4)
    ref = simulate(sc, latency=lm)
    compare(sc, ref, *virtual_with(sc, lm))
    delays = {(d.sender, d.receiver) for d in ref.deliveries if d.release is not None
              and d.release > d.t_sent}
    assert delays == {(0, 1), (1, 3)}


def test_the_reference_delivers_in_order_at_the_drawn_instants(scenarios):
    sc = scenarios["paper"]
    lm = LatencyModel(LinkModel(0.01, 0.05, 0.1), seed=3)
    ref = simulate(sc, latency=lm)
    previous = defaultdict(lambda: -math.inf)
    held_back = 0
    for d in sorted(ref.deliveries, key=lambda d: (d.sender, d.receiver, d.seq)):
        drawn = lm.draw(d.sender, d.receiver, d.seq)
        if drawn is None:
            assert d.release is None
            continue
        want = max(d.t_sent + drawn, previous[d.sender, d.receiver])
        assert d.release == want
        held_back += want > d.t_sent + drawn
        previous[d.sender, d.receiver] = want
    assert held_back > 100
    # every update applies exactly the deliveries due at its instant, the newest per sender
    due = defaultdict(dict)
    for d in ref.deliveries:
        if d.release is not None and d.release <= sc.horizon:
            due[d.receiver].setdefault(d.release, {})[d.sender] = max(
                d.seq, due[d.receiver].get(d.release, {}).get(d.sender, 0))
    for i in sc.graph.ids:
        ups = [u for u in ref.updates if u.node == i]
        instants = sorted(due[i])
        assert len(ups) == len(instants)              # no two releases within SIMULTANEOUS here
        for u, t in zip(ups, instants):
            assert 0 <= u.t - t <= SIMULTANEOUS or u.t == t
            assert dict(zip(u.senders, u.seqs)) == due[i][t]
    # losses show as sequence gaps: m > 1 somewhere, and s_i rose by m Delta_i there
    jumps = [u for u in ref.updates if u.m > 1 and u.adverse]
    assert jumps
    for u in jumps:
        assert u.s_after == pytest.approx(u.s_before + u.m * sc.delta[u.node], rel=1e-15, abs=0)


def test_a_zero_link_model_is_the_ideal_reference(paper, paper_trace):
    ref = simulate(paper, latency=LatencyModel(LinkModel(), seed=5))
    assert ref.broadcasts == paper_trace.broadcasts
    assert ref.updates == paper_trace.updates
    assert ref.network is None and ref.deliveries == []


def summary_of(path):
    d = json.loads(path.read_text())
    return {k: v for k, v in d.items() if k != "wall_time"}


def test_a_zero_link_model_gives_back_the_ideal_run_byte_identical(tmp_path, capsys):
    """simulate and run --clock virtual with --latency 0,0,0 (any seed for
    simulate): the same summary, apart from wall time, and the same event log."""
    sc = str(CONFIGS / "paper.yaml")
    ov = ["--set", "horizon=5"]
    assert main(["simulate", sc, *ov, "--json", str(tmp_path / "a.json")]) == 0
    assert main(["simulate", sc, *ov, "--latency", "0,0,0", "--seed", "7",
                 "--json", str(tmp_path / "b.json")]) == 0
    a, b = summary_of(tmp_path / "a.json"), summary_of(tmp_path / "b.json")
    # the provenance names each run's own command line, link model and seed
    pa, pb = a.pop("provenance"), b.pop("provenance")
    assert (pa["seed"], pb["seed"]) == (0, 7) and pa.pop("command") != pb.pop("command")
    assert pa.pop("link") != pb.pop("link") and pa.pop("seed") != pb.pop("seed") and pa == pb
    assert a == b
    for name, extra in (("c", []), ("d", ["--latency", "0,0,0", "--edge-latency", "0-1=0"])):
        assert main(["run", sc, *ov, "--clock", "virtual", *extra, "--out", str(tmp_path / name),
                     "--run-name", "v", "--no-progress"]) == 0
    c, d = (summary_of(tmp_path / n / "summary.json") for n in "cd")
    for s in (c, d):
        for k in [k for k in s if "wall" in k or k in ("run", "lag", "latency", "_paths",
                                                       "provenance")]:
            s.pop(k)
        s.get("injected", {}).pop("edges", None)
    assert c == d
    # the same events; the header (ppcnet replay's) names each run's own link model and seed
    log_c, log_d = ((tmp_path / n / "events.jsonl").read_text().splitlines(True) for n in "cd")
    assert log_c[1:] == log_d[1:]
    head_c, head_d = json.loads(log_c[0]), json.loads(log_d[0])
    assert head_c.pop("injected") != head_d.pop("injected") and head_c == head_d
    capsys.readouterr()


def test_simulate_says_which_network_it_simulated(tmp_path, capsys):
    assert main(["simulate", str(CONFIGS / "paper.yaml"), "--set", "horizon=5", "--latency",
                 "0.01,0.005,0.1", "--edge-latency", "0-1=0.02", "--seed", "3",
                 "--json", str(tmp_path / "s.json")]) == 0
    out = capsys.readouterr().out
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["injected"] == {"delay": 0.01, "jitter": 0.005, "loss": 0.1, "seed": 3,
                             "edges": {"0->1": [0.02, 0.0, 0.0]}}
    graph = load(CONFIGS / "paper.yaml").graph
    sent = sum(n * len(graph.out_neighbours(int(q)))
               for q, n in s["transmissions"]["per_node"].items())
    assert s["delivered"] + s["in_flight"] + s["lost_injected"] == sent
    assert 0.05 * sent < s["lost_injected"] < 0.15 * sent      # 10 % loss on all but 0->1
    assert (f"injected per edge: delay 0.01 s, jitter 0.005 s, loss 0.1; 0->1: delay 0.02 s, "
            f"jitter 0 s, loss 0 (seed 3); samples after t = 0: {s['delivered']} applied, "
            f"{s['in_flight']} held past the horizon, {s['lost_injected']} lost by it") in out


def test_sample_reference_takes_ehat_from_the_samples_each_receiver_held(paper, paper_trace):
    """With a network, ehat_i is h_i z_i - r_i on the samples follower i held:
    at each update it is the record's ehat_after (z from the dense output,
    within 1e-8); without one it is eq:sampled_error_stacked on the
    senders' own last broadcasts (Samples.ehat None), which the same
    function reproduces on the ideal trace."""
    sc = load(CONFIGS / "paper.yaml", ["horizon=10"])
    ref = simulate(sc, latency=LatencyModel(LinkModel(0.01, 0.02, 0.05), seed=1), keep_steps=True)
    smp = sample_reference(ref)
    assert smp.ehat is not None and smp.ehat.shape == smp.z.shape
    for k, i in enumerate(sc.graph.ids):
        ups = [u for u in ref.updates if u.node == i and u.t > 0.5]
        t = np.array([u.t for u in ups]) + 1e-13
        z = dense_states(ref.steps[i], t)[None, :].repeat(sc.graph.n, 0)
        got = _held_ehat(ref, t, z)[k]
        assert np.max(np.abs(got - [u.ehat_after for u in ups])) < 1e-8
    # the senders' broadcasts would give another ehat: the network shows
    g = sc.graph
    naive = g.h[:, None] * smp.z - g.A @ smp.zhat - g.b[:, None] * smp.zhat0[None, :]
    assert np.max(np.abs(naive - smp.ehat)) > 1e-3
    # ideal: the same function gives eq:sampled_error_stacked
    ideal = sample_reference(paper_trace)
    assert ideal.ehat is None
    g = paper.graph
    naive = g.h[:, None] * ideal.z - g.A @ ideal.zhat - g.b[:, None] * ideal.zhat0[None, :]
    held = _held_ehat(paper_trace, ideal.t, ideal.z)
    assert np.max(np.abs(naive - held)) < 1e-12


@settings(max_examples=12, deadline=None, derandomize=True)
@given(delay=st.floats(0.0, 0.03), jitter=st.floats(0.0, 0.03), loss=st.floats(0.0, 0.3),
       seed=st.integers(0, 2**40), edge=st.sampled_from([None, (0, 2), (2, 6)]))
def test_any_link_model_gives_the_same_broadcasts_in_both(delay, jitter, loss, seed, edge):
    sc = load(CONFIGS / "paper.yaml", ["horizon=3"])
    edges = {} if edge is None else {edge: LinkModel(0.04, 0.01)}
    lm = LatencyModel(LinkModel(delay, jitter, loss), edges, seed=seed)
    ref = simulate(sc, latency=lm)
    compare(sc, ref, *virtual_with(sc, lm))
