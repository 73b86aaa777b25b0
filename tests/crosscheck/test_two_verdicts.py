"""Two verdicts (issue 9, section 3): the ideal-network theorem and the
network-aware certificate (docs/network.md), under the network the run
measured or a declared budget; --strict exits 3 when the latter fails."""

import json

import pytest

from ppcnet.cli import main
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")


def run_cli(tmp_path, capsys, *argv):
    out = tmp_path / "summary.json"
    code = main([*argv, "--json", str(out)])
    text = capsys.readouterr().out
    return code, json.loads(out.read_text()), text


def test_jitter_breaks_the_ideal_theorem_not_the_network_aware_certificate(tmp_path, capsys):
    code, s, text = run_cli(tmp_path, capsys, "simulate", PAPER, "--latency", "0.005,0.002",
                            "--seed", "1", "--strict")
    assert code == 0
    assert s["violations"]["s_bound"] > 0                   # sbar_i assumes zero delay
    assert s["violations_network"] == {"sampled": 0, "continuous": 0, "s_bound": 0,
                                       "leader_bound": 0}
    net = s["network"]
    assert net["source"] == "measured" and net["losses_max_consecutive"] == 0
    assert 0.005 <= net["delay_max"] <= 0.007 and 0 < net["jitter_max"] <= 0.002
    assert "ideal-network theorem (it assumes zero delay)" in text and "BOUNDS VIOLATED" in text
    assert "network-aware certificate (measured D" in text and "-> all bounds held" in text


def test_a_declared_budget_the_network_broke_fails_the_strict_verdict(tmp_path, capsys):
    code, s, text = run_cli(tmp_path, capsys, "simulate", PAPER, "--latency", "0.005,0.002",
                            "--seed", "1", "--budget", "0.006,0.001", "--strict")
    assert code == 3
    net = s["network"]
    assert net["source"] == "budget" and net["budget"] == {"delay_bound": 0.006, "jitter": 0.001,
                                                           "max_losses": 0}
    assert net["outside_budget"]["delay"] > 0 and net["outside_budget"]["losses"] == 0
    assert "samples outside the budget" in text
    # the same budget without --strict: reported, exit 0
    code, _, _ = run_cli(tmp_path, capsys, "simulate", PAPER, "--latency", "0.005,0.002",
                         "--seed", "1", "--budget", "0.006,0.001")
    assert code == 0


def test_the_ideal_reference_has_one_verdict_as_before(tmp_path, capsys):
    code, s, text = run_cli(tmp_path, capsys, "simulate", PAPER, "--strict")
    assert code == 0 and "network" not in s and "violations_network" not in s
    assert "  audit: eq:sampled_local 0" in text and "network-aware" not in text


def test_an_emulation_reports_both_and_a_lossless_instant_network_gives_the_ideal_bounds(
        tmp_path, capsys):
    code, s, text = run_cli(tmp_path, capsys, "run", PAPER, "--clock", "virtual", "--out",
                            str(tmp_path / "run"), "--no-progress", "--set", "horizon=10")
    assert code == 0
    assert s["network"]["delay_max"] == 0.0 and s["network"]["source"] == "measured"
    assert s["violations_network"] == s["violations"]
    assert s["max_normalized_network"] == s["max_normalized"]


@pytest.mark.parametrize("budget, message", [
    ("0.006,0.007", "--budget J must be <= D"),
    ("0.01,0.001,-1", "--budget L must be an integer >= 0"),
    ("nan,0", "--budget D and J must be finite numbers >= 0"),
    ("1,2,3,4", "--budget must be D,J[,L]"),
])
def test_a_bad_budget_is_one_line(capsys, budget, message):
    assert main(["simulate", PAPER, "--budget", budget]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"ppcnet: {message}") and err.count("\n") == 1


def test_the_recording_gets_the_certificate_the_run_was_audited_against(tmp_path, capsys,
                                                                        monkeypatch):
    from ppcnet import viewer
    calls = []
    original = viewer.RerunSink.network

    def spy(self, net, source):
        calls.append((source, [f.delta_net for f in net.followers]))
        return original(self, net, source)
    monkeypatch.setattr(viewer.RerunSink, "network", spy)
    code, s, _ = run_cli(tmp_path, capsys, "run", PAPER, "--clock", "virtual", "--out",
                         str(tmp_path / "run"), "--no-progress", "--set", "horizon=3",
                         "--latency", "0.01", "--budget", "0.02,0.01")
    assert code == 0 and len(calls) == 1 and calls[0][0] == "budget"
    assert all(d > 0.01 for d in calls[0][1])             # Delta_i^net > Delta_i = 0.01
    code, s, _ = run_cli(tmp_path, capsys, "simulate", PAPER, "--set", "horizon=3", "--latency",
                         "0.01", "--rrd", str(tmp_path / "sim.rrd"))
    assert code == 0 and [c[0] for c in calls] == ["budget", "measured"]
