"""Agents sharded over processes: launch --agents-per-process and run --workers."""

import json
import subprocess

import numpy as np
import pytest

from tests.conftest import CONFIGS
from tests.processes.conftest import PPCNET, pids_of

PAPER = str(CONFIGS / "paper.yaml")


def pids_line(stdout: str) -> dict[str, int]:
    """The launcher's 'pids NAME=PID ...' line, as {name: pid}."""
    line = next(ln for ln in stdout.splitlines() if " pids " in ln)
    return {k: int(v) for k, v in (kv.split("=") for kv in line.split(" pids ")[1].split())}


@pytest.fixture(scope="module")
def grouped(tmp_path_factory):
    out = tmp_path_factory.mktemp("grouped")
    proc = subprocess.run([*PPCNET, "launch", PAPER, "--time-scale", "5", "--out", str(out),
                           "--run-name", "grouped-test", "--agents-per-process", "3",
                           "--trace", str(out / "run.npz")],
                          capture_output=True, text=True, timeout=120)
    return proc, json.loads((out / "summary.json").read_text()), out


def test_agents_per_process_groups_the_nodes(grouped, paper_trace):
    proc, summary, out = grouped
    assert proc.returncode == 0, proc.stderr
    # 7 nodes, 3 a process: 0-2, 3-5 and 6 alone, beside the monitor
    assert set(pids_line(proc.stdout)) == {"monitor", "0-2", "3-5", "6"}
    ref = sum(1 for b in paper_trace.broadcasts if b.t > 0)
    assert summary["mode"] == "processes" and summary["complete"] is True
    assert abs(summary["transmissions"]["total"] - ref) <= 0.02 * ref
    # every node ended normally (its done message), none was taken for lost
    assert summary["faults"] == [] and summary["dropped_packets"] == {}
    assert set(summary["lag"]["per_node"]) == {str(q) for q in range(7)}
    for edge, row in summary["edges"].items():
        assert row["sent"] == row["received"] + row["in_flight"], edge
    # nothing was shed: the whole telemetry grid arrived
    tel = summary["telemetry"]
    assert tel["rows_missing"] == 0 and tel["rows_received"] == tel["rows_announced"] > 0
    assert pids_of("grouped-test") == []
    # the provenance names the launch the user typed, and the monitor's own command apart
    prov = summary["provenance"]
    assert prov["command"].startswith(f"ppcnet launch {PAPER} --time-scale 5")
    assert prov["process_command"].startswith("ppcnet monitor ")
    # --trace reaches the monitor: its grid, with the broadcasts it heard
    trace = np.load(out / "run.npz")
    assert trace["z"].shape == (6, tel["instants"])
    assert trace["bcast_t"].size == summary["transmissions"]["total"] + 7


def test_run_workers_shards_over_processes(tmp_path, paper_trace):
    out = tmp_path / "w"
    proc = subprocess.run([*PPCNET, "run", PAPER, "--workers", "2", "--time-scale", "5",
                           "--set", "horizon=10", "--out", str(out), "--run-name", "workers-test"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    # 7 nodes over 2 workers: 4 and 3
    assert set(pids_line(proc.stdout)) == {"monitor", "0-3", "4-6"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is True and summary["faults"] == []
    ref = sum(1 for b in paper_trace.broadcasts if 0 < b.t <= 10)
    assert abs(summary["transmissions"]["total"] - ref) <= 0.02 * ref


def test_workers_are_the_number_of_processes_of_nearly_equal_sizes():
    from ppcnet.runtime.launcher import process_groups
    nodes = list(range(7))
    for k in range(1, 9):
        groups = list(process_groups(nodes, processes=k).values())
        assert len(groups) == min(k, 7) and sum(groups, []) == nodes
        assert max(map(len, groups)) - min(map(len, groups)) <= 1
    assert list(process_groups(nodes, 3).values()) == [[0, 1, 2], [3, 4, 5], [6]]


@pytest.mark.parametrize("flag, named", [(["--clock", "virtual"], "--clock virtual"),
                                         (["--lookahead", "0.1"], "--lookahead"),
                                         (["--json", "-"], "--json -"),
                                         (["--listen", "tcp/127.0.0.1:0"], "--listen")])
def test_run_workers_refuses_what_it_cannot_do(tmp_path, flag, named):
    proc = subprocess.run([*PPCNET, "run", PAPER, "--workers", "2", *flag],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr == (f"ppcnet run: --workers 2 runs the agents in their own processes over "
                           f"the run's own router; it does not take {named}\n")
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("args, text", [
    (["run", PAPER, "--workers", "0"], "ppcnet: --workers must be an integer >= 1 (got 0)"),
    (["launch", PAPER, "--agents-per-process", "x"],
     "ppcnet: --agents-per-process must be an integer (got 'x')"),
    (["agent", PAPER, "--node", "1,2,1", "--run-name", "r"],
     "ppcnet: --node must list each node once (got 1,2,1)"),
    (["agent", PAPER, "--node", "1,2", "--run-name", "r", "--rejoin"],
     "ppcnet agent 1,2: --rejoin: one follower per process"),
])
def test_bad_sharding_arguments_are_one_line(tmp_path, args, text):
    proc = subprocess.run([*PPCNET, *args], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == text + "\n"
