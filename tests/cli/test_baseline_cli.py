"""simulate --baseline: the communication block in the summary and the text;
bad values one line, exit 2, nothing written."""

from __future__ import annotations

import json

import pytest

from ppcnet.cli import main
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")


def test_periodic_reports_the_transmissions_saved(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert main(["simulate", PAPER, "--set", "horizon=3", "--baseline", "periodic:0.05",
                 "--json", str(out)]) == 0
    text = capsys.readouterr().out
    summary = json.loads(out.read_text())
    c = summary["communication"]
    et = summary["transmissions"]["total"]
    assert c["event_triggered"]["transmissions"] == et
    assert c["periodic"]["transmissions"] == 7 * 60
    assert c["transmissions_saved"] == 7 * 60 - et
    assert f"event-triggered {et} transmissions; periodic every 0.05 s: 420 (saved {420 - et}" \
        in text
    assert "performance, event-triggered vs periodic" in text


def test_the_default_period_is_per_node(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert main(["simulate", PAPER, "--set", "horizon=2", "--baseline", "periodic",
                 "--json", str(out)]) == 0
    text = capsys.readouterr().out
    summary = json.loads(out.read_text())
    c, tx = summary["communication"], summary["transmissions"]
    assert c["period"] == {q: pytest.approx(2 / n) for q, n in tx["per_node"].items()}
    assert abs(c["periodic"]["transmissions"] - tx["total"]) <= len(tx["per_node"])
    lo, hi = 2 / max(tx["per_node"].values()), 2 / min(tx["per_node"].values())
    assert (f"event-triggered {tx['total']} transmissions; periodic node q every horizon / tx_q "
            f"({lo:.6g} to {hi:.6g} s): {c['periodic']['transmissions']} "
            f"(saved {c['transmissions_saved']}") in text


def test_continuous_in_the_summary(tmp_path, capsys):
    assert main(["simulate", PAPER, "--set", "horizon=1", "--baseline", "continuous",
                 "--json", "-"]) == 0
    summary = json.loads(capsys.readouterr().out)
    c = summary["communication"]
    assert c["baseline"] == "continuous" and c["continuous"]["transmissions"] is None
    assert c["continuous"]["rms_error_over_rho"] > 0


@pytest.mark.parametrize("argv, message", [
    (["--baseline", "sometimes"], "ppcnet: --baseline must be continuous, periodic or "
     "periodic:PERIOD with PERIOD > 0 simulated seconds (got 'sometimes')"),
    (["--baseline", "periodic:0"], "(got 'periodic:0')"),
    (["--baseline", "periodic:nan"], "(got 'periodic:nan')"),
    (["--baseline", "periodic", "--latency", "0.01"], "ppcnet: --baseline compares over the "
     "ideal network, not with --latency or --edge-latency (got --baseline periodic)"),
])
def test_bad_baseline_is_one_line_exit_2(tmp_path, capsys, argv, message):
    out = tmp_path / "s.json"
    assert main(["simulate", PAPER, "--set", "horizon=1", *argv, "--json", str(out)]) == 2
    cap = capsys.readouterr()
    assert message in cap.err and cap.err.count("\n") == 1 and cap.out == ""
    assert not out.exists()
