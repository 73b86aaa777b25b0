"""The network-aware certificate against the protocol's own cores today:
``run --clock virtual --latency DELAY,JITTER`` (the agents apply the injected
delay on the receiving side) on the paper's scenario. Followers 1 and 2
listen to the leader only, and J < tau_0 = 0.02 s, so every update advances
the leader by one sample and the current reset (eq:s_reset) is the
sequence-aware one (docs/network.md, step 1): their correction terms must
stay below sbar_i^net, while they do exceed the ideal sbar_i."""

import itertools
import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ppcnet.certificate import certify
from ppcnet.cli import main
from ppcnet.network_certificate import NetworkBudget
from tests.conftest import CONFIGS


@pytest.mark.parametrize("latency, seed", [((0.005, 0.002), 1), ((0.005, 0.015), 2)])
def test_the_correction_stays_below_sbar_net_and_not_below_the_ideal_sbar(
        tmp_path, capsys, paper, latency, seed):
    delay, jitter = latency
    out = tmp_path / "run"
    assert main(["run", str(CONFIGS / "paper.yaml"), "--clock", "virtual", "--latency",
                 f"{delay},{jitter}", "--seed", str(seed), "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    summary = json.loads((out / "summary.json").read_text())
    # the budget the link model keeps on the leader's edges 0-1 and 0-2: delays in
    # [delay, delay + jitter] (checked below), no loss, and the samples applied in sequence
    # order (checked here; today's agents do not reorder, but only because jitter < tau_0:
    # with jitter 15 ms they do reorder a follower's samples, e.g. on edge 2-5)
    assert summary["lost_injected"] == 0
    last = {}
    for e in events:
        if e["type"] == "reception" and e["sender"] == 0:
            assert e["seq"] > last.get(e["node"], -1) or e["seq"] == 0
            last[e["node"]] = e["seq"]
    cert = certify(paper, network=NetworkBudget(delay + jitter, jitter, 0))
    ideal = {f.id: f.sbar for f in cert.followers}
    net = {f.id: f.sbar_net for f in cert.network.followers}
    s_max = {}
    for e in events:
        if e["type"] == "reception":
            s_max[e["node"]] = max(s_max.get(e["node"], 0.0), e["s_after"])
            assert delay - 1e-12 <= e["t"] - e["t_sent"] <= delay + jitter + 1e-12 or e["seq"] == 0
    for i in (1, 2):
        assert s_max[i] <= net[i]                  # the network-aware bound holds
    assert max(s_max[1] / ideal[1], s_max[2] / ideal[2]) > 1.0    # the ideal one does not
    assert summary["violations"]["sampled"] == 0


_RUNS = itertools.count()


@settings(max_examples=8, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])   # a folder per example
@given(st.floats(0, 0.02), st.floats(0, 0.0199), st.integers(0, 2**32))
def test_no_link_model_inside_the_budget_breaks_the_leader_listeners_sbar_net(
        tmp_path, capsys, paper, delay, jitter, seed):
    # hypothesis over link models with J < tau_0 (so m = 1 at followers 1 and 2), 8 s runs
    out = tmp_path / f"run{next(_RUNS)}"
    assert main(["run", str(CONFIGS / "paper.yaml"), "--set", "horizon=8", "--clock",
                 "virtual", "--latency", f"{delay!r},{jitter!r}", "--seed", str(seed),
                 "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    summary = json.loads((out / "summary.json").read_text())
    cert = certify(paper, network=NetworkBudget(delay + jitter, jitter, 0)) if delay + jitter \
        else certify(paper)
    net = {f.id: f.sbar_net for f in cert.network.followers} if cert.network else cert.sbar
    worst = {1: 0.0, 2: 0.0}
    for e in events:
        if e["type"] == "reception" and e["node"] in worst:
            assert e["sender"] == 0
            worst[e["node"]] = max(worst[e["node"]], e["s_after"])
    assert all(worst[i] <= net[i] for i in worst), (worst, net)
    assert summary["violations"]["sampled"] == 0
