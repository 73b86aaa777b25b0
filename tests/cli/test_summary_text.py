"""The printed summaries: injected loss apart from missing samples, no wall
latency on the virtual clock, the table's legend, certify's dbar_i."""

import json

from ppcnet.cli import main
from ppcnet.report import format_emulation
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")


def test_injected_loss_is_not_missing(tmp_path, capsys):
    assert main(["run", PAPER, "--clock", "virtual", "--set", "horizon=1", "--no-progress",
                 "--latency", "0.005,0.001,0.01", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    lost = summary["lost_injected"]
    assert lost > 0                                   # this seed loses a few
    assert sum(e["lost_injected"] for e in summary["edges"].values()) == lost
    for e in summary["edges"].values():
        assert e["sent"] == e["received"] + e["in_flight"] + e["lost_injected"]
    received = sum(e["received"] for e in summary["edges"].values())
    held = sum(e["in_flight"] for e in summary["edges"].values())
    assert "MISSING" not in out and "{" not in out
    assert (f"  delivery per edge: every broadcast received ({received}), held past the horizon "
            f"({held}) or lost by the injected loss ({lost})\n") in out
    assert (f"  injected per edge: delay 0.005 s, jitter 0.001 s, loss 0.01 (seed 0); {lost} "
            "samples lost by it\n") in out
    assert "dropped packets (malformed, forged or replayed, rejected on arrival): none" in out
    assert "latency (wall)" not in out and "lag behind" not in out      # virtual clock


def emulation(**edges):
    return {"run": "r", "complete": True, "t_reached": 1.0, "mode": "processes",
            "injected": {"delay": 0.0, "jitter": 0.0, "loss": 0.1, "seed": 0},
            "latency": {"p50": 0.001, "p99": 0.002, "max": 0.003}, "lag": {"p99": 0.0, "max": 0.0},
            "edges": edges, "lost_injected": 2, "dropped_packets": {"bad_size": 3, "replayed": 1}}


def test_genuinely_missing_samples_are_named_per_edge():
    text = format_emulation(emulation(
        **{"0->1": {"sent": 10, "received": 9, "in_flight": 0, "lost_injected": 1},
           "1->2": {"sent": 10, "received": 6, "in_flight": 1, "lost_injected": 1}}))
    assert ("  delivery per edge: 2 MISSING (sent, but neither received, held past the horizon "
            "nor lost by the injected loss): 1->2 2\n") in text
    assert text.endswith("  dropped packets (malformed, forged or replayed, rejected on arrival): "
                         "bad_size 3, replayed 1")
    assert "  network latency (wall): p50 1.000 ms, p99 2.000 ms, max 3.000 ms;" in text


def test_loss_counted_per_receiver_only_is_still_told_apart():
    # processes report their injected loss per receiver: when it accounts for every gap, say so
    text = format_emulation(emulation(**{"0->1": {"sent": 10, "received": 8, "in_flight": 0}}))
    assert ("  delivery per edge: every broadcast received (8) or held past the horizon (0), but "
            "for 2 lost by the injected loss (counted per receiver, not per edge)") in text
    text = format_emulation(emulation(**{"0->1": {"sent": 10, "received": 5, "in_flight": 0}}))
    assert ("5 MISSING (sent, but neither received, held past the horizon nor lost by the injected "
            "loss, 2 of them possibly lost by the injected loss): 0->1 5") in text


def test_the_summary_table_has_a_legend(capsys):
    assert main(["simulate", PAPER, "--set", "horizon=0.5"]) == 0
    lines = capsys.readouterr().out.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split()[:2] == ["node", "tx"])
    legend = [line for line in lines if line.startswith("  (tx: ")]
    assert legend == ["  (tx: broadcasts after t=0; tau_q: certified bound on the min gap; s/sbar: "
                      "max s_i over its bound eq:sbar; adverse: receptions that raised s_i, "
                      "eq:s_reset)"]
    assert lines.index(legend[0]) == header + 8       # under the leader's and 6 followers' rows


def test_certify_prints_dbar_once_and_says_how_it_differs_from_the_supremum(capsys):
    from ppcnet.certificate import DBAR_MARGIN, certify
    from ppcnet.scenario import load
    assert main(["certify", PAPER]) == 0
    out = capsys.readouterr().out
    assert "sup dbar_i" not in out and out.count("dbar_i") == 2
    assert ("  dbar_i is 1e-06 (relative) below the supremum of eq:d_condition (a strict "
            "inequality; the supremum is 'dbar_sup' in --json)") in out
    for f in certify(load(PAPER)).followers:          # what the line says is what was computed
        assert f.dbar == f.dbar_sup * (1 - DBAR_MARGIN)
        row = next(line for line in out.splitlines() if line.split()[:1] == [str(f.id)])
        assert f"{f.dbar:.4e}" in row.split()
