"""The Python API: the README's example as written, in memory by default,
no global state left, the command line's errors, and one code path with the
commands (the same summary from `ppcnet simulate` and ppcnet.simulate)."""

from __future__ import annotations

import ast
import asyncio
import gc
import json
import re
import signal
import sys

import numpy as np
import pytest

import ppcnet
from ppcnet.cli import main
from ppcnet.scenario import from_dict
from ppcnet.provenance import resolved_scenario
from tests.conftest import CONFIGS, ROOT

PAPER = str(CONFIGS / "paper.yaml")


def readme_example() -> str:
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## Python API"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readme_example_runs_as_written(monkeypatch, tmp_path, capsys):
    # from the checkout (its configs/ path), with top-level await as in a notebook cell
    monkeypatch.chdir(ROOT)
    runs_before = set(ROOT.joinpath("runs").glob("*")) if ROOT.joinpath("runs").exists() else set()
    code = compile(readme_example(), "README.md", "exec", flags=ast.PyCF_ALLOW_TOP_LEVEL_AWAIT)
    scope: dict = {}
    asyncio.run(eval(code, scope))
    ref, emu, res, sc = scope["ref"], scope["emu"], scope["res"], scope["sc"]
    assert sc.horizon == 10
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"{ref.summary['transmissions']['total']} {emu.summary['transmissions']['total']}"
    assert ref.summary["mode"] == "reference" and emu.summary["mode"] == "virtual"
    assert res.summary["mode"] == "inprocess" and res.summary["complete"] is True
    n = sc.graph.n
    for r, size in ((ref, 10001), (emu, 1001), (res, None)):
        assert isinstance(r.trace.t, np.ndarray) and isinstance(r.trace.z, np.ndarray)
        assert r.trace.z.shape == (n, r.trace.t.size)
        if size:
            assert r.trace.t.size == size
    # the injected network reached the reference: its network verdict is there
    assert ref.summary["injected"]["delay"] == 0.005 and ref.summary["provenance"]["seed"] == 1
    # in memory: no run folder made in the working folder
    runs_after = set(ROOT.joinpath("runs").glob("*")) if ROOT.joinpath("runs").exists() else set()
    assert runs_after == runs_before


def test_the_emulated_trace_is_the_monitor_grid(paper):
    sc = ppcnet.load(PAPER, overrides={"horizon": 2})
    emu = ppcnet.emulate(sc, clock="virtual", telemetry_rate=50)
    assert np.allclose(emu.trace.t, np.arange(101) * 0.02)
    ref = ppcnet.simulate(sc, grid=0.02)
    # the same run: the same events; the states agree to the integrator's tolerance (the
    # reference's grid is read from its dense output, the telemetry from the agents' steps)
    assert float(np.max(np.abs(emu.trace.z - ref.trace.z))) < 1e-7
    assert emu.summary["transmissions"] == ref.summary["transmissions"]
    assert emu.ids == sc.graph.ids


def test_in_memory_by_default_files_only_with_out(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sc = ppcnet.load(PAPER, overrides=["horizon=0.5"])
    ppcnet.simulate(sc)
    r = ppcnet.emulate(sc)
    assert list(tmp_path.iterdir()) == [] and r.paths == {}
    r = ppcnet.emulate(sc, out=tmp_path / "e")
    assert sorted(p.name for p in (tmp_path / "e").iterdir()) == [
        "events.jsonl", "recording.rrd", "scenario.yaml", "summary.json"]
    assert json.loads((tmp_path / "e" / "summary.json").read_text()) == json.loads(
        json.dumps(r.summary))
    s = ppcnet.simulate(sc, out=tmp_path / "s")
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == [
        "recording.rrd", "scenario.yaml", "summary.json", "trace.npz"]
    assert set(s.paths) == {"summary", "trace", "rrd", "scenario"}
    with pytest.raises(ppcnet.RunError, match="already holds a run's outputs"):
        ppcnet.simulate(sc, out=tmp_path / "s")          # never an earlier run's overwritten


def test_a_wall_clock_call_leaves_no_global_state():
    sc = ppcnet.load(PAPER, overrides={"horizon": 1})
    before = (gc.get_freeze_count(), sys.getswitchinterval(), signal.getsignal(signal.SIGINT),
              signal.getsignal(signal.SIGTERM))
    r = ppcnet.emulate(sc, clock="wall", time_scale=5)
    assert r.summary["complete"] is True and r.summary["mode"] == "inprocess"
    after = (gc.get_freeze_count(), sys.getswitchinterval(), signal.getsignal(signal.SIGINT),
             signal.getsignal(signal.SIGTERM))
    assert after == before and before[0] == 0


def test_a_wall_clock_call_puts_back_an_ignored_sigint():
    # a background job starts with SIGINT ignored; asyncio's remove_signal_handler would
    # leave default_int_handler there instead
    sc = ppcnet.load(PAPER, overrides={"horizon": 1})
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        ppcnet.emulate(sc, clock="wall", time_scale=5)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, old)


def test_the_wall_clock_inside_a_running_loop():
    # what raised RuntimeError in Jupyter: the sync call (a worker thread) and the async one
    sc = ppcnet.load(PAPER, overrides={"horizon": 1})

    async def cell():
        a = ppcnet.emulate(sc, clock="wall", time_scale=5)
        b = await ppcnet.emulate_async(sc, clock="wall", time_scale=5)
        c = await ppcnet.emulate_async(sc, clock="virtual")
        return a, b, c
    a, b, c = asyncio.run(cell())
    assert a.summary["complete"] and b.summary["complete"] and c.summary["mode"] == "virtual"
    assert gc.get_freeze_count() == 0


def cli_error(capsys, argv) -> str:
    assert main(argv) == 2
    return capsys.readouterr().err.strip()


@pytest.mark.parametrize("call, argv", [
    (lambda: ppcnet.load(PAPER, overrides={"followers[0].gain": -1}),
     ["validate", PAPER, "--set", "followers[0].gain=-1"]),
    (lambda: ppcnet.load(str(CONFIGS / "nope.yaml")), ["validate", str(CONFIGS / "nope.yaml")]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), latency="0.01,x"),
     ["simulate", PAPER, "--latency", "0.01,x"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), seed=-1), ["simulate", PAPER, "--seed", "-1"]),
    (lambda: ppcnet.emulate(ppcnet.load(PAPER), clock="virtual", time_scale=2),
     ["run", PAPER, "--clock", "virtual", "--time-scale", "2"]),
    (lambda: ppcnet.emulate(ppcnet.load(PAPER), clock="wall", time_scale=0),
     ["run", PAPER, "--time-scale", "0"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), edge_latency={"3-1": "0.01"}),
     ["simulate", PAPER, "--edge-latency", "3-1=0.01"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), edge_latency={"a-b": "0.01"}),
     ["simulate", PAPER, "--edge-latency", "a-b=0.01"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), edge_latency={"1-2-3": "0.01"}),
     ["simulate", PAPER, "--edge-latency", "1-2-3=0.01"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), edge_latency={"0-1": "0.01,x"}),
     ["simulate", PAPER, "--edge-latency", "0-1=0.01,x"]),
    (lambda: ppcnet.emulate(ppcnet.load(PAPER), edge_latency={"a-b": 0.01}),
     ["run", PAPER, "--clock", "virtual", "--edge-latency", "a-b=0.01"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), grid="0.01x"), ["simulate", PAPER, "--grid", "0.01x"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), grid=-1.0), ["simulate", PAPER, "--grid", "-1.0"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), atol="x"), ["simulate", PAPER, "--atol", "x"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), atol=0.0), ["simulate", PAPER, "--atol", "0.0"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), rtol=-1.0), ["simulate", PAPER, "--rtol", "-1.0"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), rtol=0.0), ["simulate", PAPER, "--rtol", "0.0"]),
    (lambda: ppcnet.simulate(ppcnet.load(PAPER), rtol="x"), ["simulate", PAPER, "--rtol", "x"]),
    (lambda: ppcnet.emulate(ppcnet.load(PAPER), telemetry_rate="x"),
     ["run", PAPER, "--clock", "virtual", "--telemetry-rate", "x"]),
    (lambda: ppcnet.emulate(ppcnet.load(PAPER), lookahead=-1.0),
     ["run", PAPER, "--clock", "virtual", "--lookahead", "-1.0"]),
])
def test_errors_carry_the_command_lines_message(capsys, call, argv):
    with pytest.raises(ppcnet.ScenarioError) as info:
        call()
    assert str(info.value) == cli_error(capsys, argv).replace("ppcnet run: ", "ppcnet: ")


def test_a_checked_grid_is_used_as_a_number():
    res = ppcnet.simulate(ppcnet.load(PAPER, overrides={"horizon": 0.5}), grid="0.01")
    assert np.allclose(np.diff(res.trace.t), 0.01)


def test_a_step_error_is_a_run_error_with_the_cli_message(capsys, monkeypatch):
    from ppcnet import reference as ref_module
    from ppcnet.flow import StepError

    def broken(*a, **k):
        raise StepError(0.1, 1.0)
    monkeypatch.setattr(ref_module, "simulate", broken)
    with pytest.raises(ppcnet.RunError) as info:
        ppcnet.simulate(ppcnet.load(PAPER))
    assert str(info.value) == cli_error(capsys, ["simulate", PAPER])


def without_run_specific(summary: dict) -> dict:
    s = json.loads(json.dumps(summary))
    s.pop("wall_time")
    s["provenance"].pop("command")
    return s


def test_simulate_command_and_api_give_one_summary(tmp_path, capsys):
    js = tmp_path / "s.json"
    argv = ["simulate", PAPER, "--set", "horizon=3", "--latency", "0.005,0.002", "--seed", "2",
            "--json", str(js)]
    assert main(argv) == 0
    capsys.readouterr()
    cli = json.loads(js.read_text())
    assert cli["provenance"]["command"] == "ppcnet " + " ".join(argv)
    api = ppcnet.simulate(ppcnet.load(PAPER, {"horizon": 3}), latency="0.005,0.002", seed=2)
    assert api.summary["provenance"]["command"] is None
    assert without_run_specific(api.summary) == without_run_specific(cli)


def test_run_command_and_api_give_one_summary(tmp_path, capsys):
    argv = ["run", PAPER, "--clock", "virtual", "--set", "horizon=2", "--latency", "0.005,0.002",
            "--seed", "3", "--no-progress", "--out", str(tmp_path / "o")]
    assert main(argv) == 0
    capsys.readouterr()
    cli = json.loads((tmp_path / "o" / "summary.json").read_text())
    api = ppcnet.emulate(ppcnet.load(PAPER, {"horizon": 2}), latency=(0.005, 0.002), seed=3)
    a, c = without_run_specific(api.summary), without_run_specific(cli)
    a.pop("run"), c.pop("run")
    assert a == c


@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIGS.glob("*.yaml")))
def test_the_resolved_scenario_reads_back_equal(name):
    sc = ppcnet.load(CONFIGS / f"{name}.yaml")
    assert from_dict(resolved_scenario(sc)) == sc


def test_a_baseline_from_the_api_is_the_commands(paper):
    sc = ppcnet.load(PAPER, overrides={"horizon": 3})
    res = ppcnet.simulate(sc, baseline="periodic:0.05")
    from ppcnet.baseline import run
    comm = res.summary["communication"]
    assert comm == run(sc, "periodic:0.05")["communication"]
    assert comm["periodic"]["transmissions"] == 7 * 60        # every node, every 0.05 s, for 3 s
    assert comm["event_triggered"]["transmissions"] == res.summary["transmissions"]["total"]
    with pytest.raises(ppcnet.RunError, match="--baseline compares over the ideal network"):
        ppcnet.simulate(sc, latency="0.005", baseline="continuous")
    with pytest.raises(ppcnet.ScenarioError, match="--baseline must be"):
        ppcnet.simulate(sc, baseline="hourly")
