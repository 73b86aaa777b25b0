"""certify --delay-bound D --jitter J [--max-losses L]: a zero budget prints
what plain certify prints (text and JSON), a budget adds the network-aware
table and the delay margin, bad values are one line and exit 2."""

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ppcnet.certificate import certify
from ppcnet.cli import main
from ppcnet.network_certificate import NetworkBudget
from ppcnet.report import json_safe
from ppcnet.scenario import load
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("zero", [["--delay-bound", "0", "--jitter", "0"],
                                  ["--delay-bound", "0", "--jitter", "0", "--max-losses", "0"],
                                  ["--delay-bound", "-0", "--jitter", "0.0"], ["--max-losses", "0"]])
def test_a_zero_budget_prints_what_plain_certify_prints(capsys, tmp_path, zero):
    plain = run(capsys, "certify", PAPER)
    assert plain[0] == 0 and run(capsys, "certify", PAPER, *zero) == plain
    a, b = tmp_path / "plain.json", tmp_path / "zero.json"
    assert run(capsys, "certify", PAPER, "--json", str(a))[0] == 0
    assert run(capsys, "certify", PAPER, *zero, "--json", str(b))[0] == 0
    assert a.read_bytes() == b.read_bytes()
    assert run(capsys, "certify", PAPER, "--json", "-") == \
        run(capsys, "certify", PAPER, *zero, "--json", "-")


def test_a_budget_prints_the_network_aware_constants_and_the_delay_margin(capsys):
    code, out, err = run(capsys, "certify", PAPER, "--delay-bound", "0.005", "--jitter", "0.002")
    assert (code, err) == (0, "")
    plain = run(capsys, "certify", PAPER)[1]
    assert out.startswith(plain)                         # the ideal table first, unchanged
    extra = out[len(plain):].splitlines()
    assert extra[1].startswith("network-aware certificate (docs/network.md): delay <= D = 0.005 s, "
                               "jitter J = 0.002 s, at most L = 0")
    cert = certify(load(PAPER), network=NetworkBudget(0.005, 0.002, 0))
    rows = {int(line.split()[0]): line.split() for line in extra[3:9]}
    for f, n in zip(cert.followers, cert.network.followers):      # what is printed is what was computed
        row = rows[n.id]
        assert float(row[2]) == pytest.approx(n.delta_net, rel=1e-4)
        assert float(row[4]) == pytest.approx(n.sbar_net, rel=1e-4)
        assert float(row[3]) == pytest.approx(f.sbar, rel=1e-4)
    assert rows[1][-3:] == ["7.70784", "s", "paper"] and rows[3][-2:] == ["none", "seq"]
    assert any(line.startswith("  delay margin (for this J and L") and line.endswith(": none")
               for line in extra)
    assert any("eq:leader_result (network-aware)" in line for line in extra)


def test_the_json_carries_the_network_aware_constants(capsys):
    code, out, _ = run(capsys, "certify", PAPER, "--delay-bound", "0.005", "--jitter", "0.002",
                       "--max-losses", "1", "--json", "-")
    assert code == 0
    data = json.loads(out)
    cert = certify(load(PAPER), network=NetworkBudget(0.005, 0.002, 1))
    assert data == json.loads(json.dumps(json_safe(cert.to_dict())))
    net = data["network"]
    assert (net["delay_bound"], net["jitter"], net["max_losses"]) == (0.005, 0.002, 1)
    assert net["followers"]["1"]["Delta_net"] == pytest.approx(0.0225)
    assert net["delay_margin"] is None and net["paper_reset_suffices"] is False
    assert {k for k in data if k != "network"} == set(certify(load(PAPER)).to_dict())


@pytest.mark.parametrize("argv, line", [
    (["--delay-bound", "-1"], "ppcnet: --delay-bound must be >= 0 (got -1)"),
    (["--delay-bound", "nan"], "ppcnet: --delay-bound must be a finite number (got nan)"),
    (["--delay-bound", "inf"], "ppcnet: --delay-bound must be a finite number (got inf)"),
    (["--delay-bound", "x"], "ppcnet: --delay-bound must be a number (got 'x')"),
    (["--delay-bound", "0.1", "--jitter", "-0.01"], "ppcnet: --jitter must be >= 0 (got -0.01)"),
    (["--delay-bound", "0.1", "--jitter", "0.2"],
     "ppcnet: --jitter must be <= --delay-bound (got 0.2 > 0.1)"),
    (["--jitter", "0.002"], "ppcnet: --jitter must be <= --delay-bound (got 0.002 > 0)"),
    (["--delay-bound", "0.1", "--max-losses", "1.5"],
     "ppcnet: --max-losses must be an integer (got '1.5')"),
    (["--delay-bound", "0.1", "--max-losses", "-1"],
     "ppcnet: --max-losses must be an integer >= 0 (got -1)"),
    (["--max-losses", "nan"], "ppcnet: --max-losses must be an integer (got 'nan')"),
])
def test_bad_budget_values_are_one_line(capsys, argv, line):
    code, out, err = run(capsys, "certify", PAPER, *argv)
    assert (code, out, err) == (2, "", line + "\n")


value = st.one_of(st.sampled_from(["0", "-0", "1e-300", "1e308", "1e400", "nan", "inf", "-1", "x",
                                   "", "99999999999", "0.02", "0.019999"]),
                  st.floats(0, 10).map(repr), st.integers(-3, 10**12).map(str))


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])   # capsys: read each time
@given(st.lists(st.tuples(st.sampled_from(["--delay-bound", "--jitter", "--max-losses"]), value),
                max_size=3))
def test_any_budget_ends_in_a_table_or_one_line(capsys, flags):
    argv = [x for pair in flags for x in pair]
    code, out, err = run(capsys, "certify", PAPER, *argv, "--json", "-")
    if code == 0:
        assert err == "" and json.loads(out)["scenario"] == "paper"
    else:
        assert code == 2 and out == "" and err.count("\n") == 1 and err.startswith("ppcnet")


def test_per_edge_budgets_are_named_in_the_table(paper):
    from ppcnet.network_certificate import EdgeBudget
    from ppcnet.report import format_table
    cert = certify(paper, network=NetworkBudget(0.005, 0.002, 0,
                                                edges={(0, 1): EdgeBudget(0.02, 0.01, 1)}))
    head = [line for line in format_table(cert).splitlines()
            if line.startswith("network-aware certificate")]
    assert head == ["network-aware certificate (docs/network.md): delay <= D = 0.005 s, jitter "
                    "J = 0.002 s, at most L = 0 consecutive losses per edge; 0-1: D = 0.02 s, "
                    "J = 0.01 s, L = 1"]
