"""ppcnet generate: valid scenarios of every topology, deterministic, and
through validate, certify and simulate; bad arguments are one line, exit 2."""

from __future__ import annotations

import json
import shlex

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcnet.cli import main
from ppcnet.generate import TOPOLOGIES, scenario, text
from ppcnet.scenario import from_dict, loads
from tests.conftest import CONFIGS


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 12), topology=st.sampled_from(TOPOLOGIES), seed=st.integers(0, 2**32),
       extra=st.one_of(st.none(), st.integers(0, 4)))
def test_every_generated_scenario_is_valid_and_deterministic(n, topology, seed, extra):
    raw = scenario(n, topology, seed, extra)
    sc = from_dict(raw)                       # ass:graph and eq:initial_condition are checked here
    assert sc.graph.n == n and sc.graph.unreachable() == []
    e0 = sc.initial_errors()
    assert all(abs(e0[f.id]) < f.rho0 for f in sc.followers)
    body = text(n, topology, seed, extra)
    assert body == text(n, topology, seed, extra)
    assert loads(body, "x") == sc              # the file says what the mapping says
    edges = {(q, i) for q, i, _ in sc.graph.edges}
    k = (2 if topology == "random" else 0) if extra is None else extra
    base = {"tree": n, "random": n, "ring": n + (n > 1), "complete": n * n}.get(topology)
    if base is not None:
        assert base <= len(edges) <= base + k * n
    if topology == "complete":
        assert edges == {(q, i) for i in range(1, n + 1) for q in range(n + 1) if q != i}
    if topology == "ring" and k == 0:
        assert edges == {(i - 1, i) for i in range(1, n + 1)} | ({(n, 1)} if n > 1 else set())


def test_seeds_differ_and_values_are_generic():
    a, b = scenario(20, "random", 1), scenario(20, "random", 2)
    assert a["edges"] != b["edges"] and a["followers"] != b["followers"]
    sc = from_dict(a)
    # no lattice: every threshold differs, and the leader's amplitude is no
    # multiple of its threshold (the paper's sin(0.5 t), c_0 = 0.01 is)
    assert len({f.threshold for f in sc.followers}) == 20
    amp = sc.leader.z_max
    assert abs(amp / sc.leader_threshold - round(amp / sc.leader_threshold)) > 1e-3


@pytest.mark.parametrize("topology", TOPOLOGIES)
@pytest.mark.parametrize("seed", [0, 7])
def test_generated_scenarios_pass_validate_certify_and_simulate(tmp_path, capsys, topology, seed):
    path = tmp_path / "g.yaml"
    assert main(["generate", "--followers", "6", "--topology", topology, "--seed", str(seed),
                 "--out", str(path)]) == 0
    assert main(["validate", str(path)]) == 0
    assert main(["certify", str(path), "--json", str(tmp_path / "c.json")]) == 0
    cert = json.loads((tmp_path / "c.json").read_text())
    assert len(cert["followers"]) == 6 and cert["sigma_min_W"] > 0
    assert main(["simulate", str(path), "--set", "horizon=1.5", "--json",
                 str(tmp_path / "s.json")]) == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["transmissions"]["total"] > 0
    assert summary["violations"] == {"sampled": 0, "continuous": 0, "s_bound": 0,
                                     "leader_bound": 0}


def test_stdout_without_out(capsys):
    assert main(["generate", "--followers", "3", "--topology", "grid", "--seed", "4"]) == 0
    out = capsys.readouterr().out
    assert out == text(3, "grid", 4)
    assert loads(out, "x").name == "gen-grid-3-s4"


def test_the_bundled_fleet_is_what_its_header_command_writes(tmp_path, capsys):
    body = (CONFIGS / "fleet200.yaml").read_text()
    line = next(x for x in body.splitlines() if x.startswith("# Written by: "))
    argv = shlex.split(line.removeprefix("# Written by: "))
    assert argv[:2] == ["ppcnet", "generate"]
    assert main([*argv[1:], "--out", str(tmp_path / "f.yaml")]) == 0
    assert (tmp_path / "f.yaml").read_text() == body
    sc = loads(body, "fleet200.yaml")
    assert sc.graph.n == 200 and sc.name == "fleet200"


@pytest.mark.parametrize("argv, message", [
    (["--followers", "0", "--topology", "tree"], "ppcnet: --followers must be an integer 1-100000 (got 0)"),
    (["--followers", "x", "--topology", "tree"], "ppcnet: --followers must be an integer (got 'x')"),
    (["--followers", "3", "--topology", "star"], "invalid choice: 'star'"),
    (["--followers", "3", "--topology", "tree", "--seed", "-1"], "ppcnet: --seed must be an integer >= 0"),
    (["--followers", "3", "--topology", "tree", "--extra-edges", "1.5"], "--extra-edges must be an integer"),
    (["--followers", "3", "--topology", "tree", "--horizon", "inf"], "--horizon must be a finite number"),
    (["--followers", "3", "--topology", "tree", "--name", "Big"], "--name must match [a-z0-9_-]+"),
    (["--followers", "1001", "--topology", "complete"], "--followers must be at most 1000 (got 1001)"),
    (["--topology", "tree"], "required: --followers"),
])
def test_bad_arguments_are_one_line_exit_2(capsys, argv, message):
    assert main(["generate", *argv]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    assert message in cap.err and cap.err.count("\n") == 1


def test_an_existing_file_is_refused_and_kept(tmp_path, capsys):
    path = tmp_path / "g.yaml"
    path.write_text("mine\n")
    assert main(["generate", "--followers", "3", "--topology", "tree", "--out", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == f"ppcnet generate: {path}: already exists; not overwritten (remove it or " \
                  "choose another --out)\n"
    assert path.read_text() == "mine\n"


def _sequence(sc):
    from ppcnet.reference import simulate
    return [(b.node, b.seq) for b in simulate(sc).broadcasts]   # the instants move by ~1e-9


def test_no_threshold_contact_is_tangential(monkeypatch):
    """Generic values: the broadcasts do not change when threshold contacts
    up to round-off stop counting (flow.TRIGGER_RTOL = 0), where the paper's
    lattice (sin(0.5 t) touches 1 with zhat_0 = 0.99) does."""
    import ppcnet.flow as flow
    from ppcnet.scenario import load
    scenarios = [loads(text(8, top, seed, horizon=4.0), "g") for top, seed in
                 (("random", 3), ("grid", 5), ("ring", 1))]
    paper = load(CONFIGS / "paper.yaml", ["horizon=4"])
    before = [_sequence(sc) for sc in [paper, *scenarios]]
    monkeypatch.setattr(flow, "TRIGGER_RTOL", 0.0)
    after = [_sequence(sc) for sc in [paper, *scenarios]]
    assert before[0] != after[0]                 # the control: the paper's lattice
    assert before[1:] == after[1:]


@pytest.mark.parametrize("topology, n", [("tree", 300), ("random", 300), ("ring", 300),
                                         ("grid", 300), ("complete", 40)])
def test_large_scenarios_validate(topology, n):
    sc = from_dict(scenario(n, topology, 11))
    assert sc.graph.n == n and sc.graph.unreachable() == []
