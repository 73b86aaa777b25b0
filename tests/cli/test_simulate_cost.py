"""What `ppcnet simulate` costs beyond the simulation: the modules it loads
(not the emulator's: asyncio, Zenoh, Rerun, matplotlib, the monitor) and the
certificate, computed once per command. No timings: counts and names."""

import json
import os
import platform
import subprocess
import sys

import pytest

import ppcnet.certificate
from ppcnet.cli import COMMANDS, command, main
from ppcnet.graph import Graph
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")

#: what simulate (no --rrd) must not load: the emulator's and the viewer's
HEAVY = ("asyncio", "concurrent", "zenoh", "rerun", "matplotlib", "pyarrow", "pandas", "dask",
         "ppcnet.monitor", "ppcnet.messages", "ppcnet.viewer", "ppcnet.runtime.run",
         "ppcnet.transport.zenoh", "ppcnet.plot", "ppcnet.sweep")

LOADED = """
import json, sys
from ppcnet.cli import main
code = main(sys.argv[1:])
print(json.dumps([code, sorted(sys.modules)]))
"""


def loaded_by(argv: list[str], cwd) -> tuple[int, set[str]]:
    p = subprocess.run([sys.executable, "-c", LOADED, *argv], capture_output=True, text=True,
                       cwd=cwd, check=True)
    code, modules = json.loads(p.stdout.strip().splitlines()[-1])
    return code, set(modules)


def heavy(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY))


@pytest.mark.parametrize("extra", [[], ["--latency", "0.01,0.005", "--budget", "0.02,0.01"],
                                   ["--baseline", "periodic", "--trace", "t.npz"]])
def test_simulate_loads_none_of_the_emulator(tmp_path, extra):
    code, modules = loaded_by(["simulate", PAPER, "--set", "horizon=2", "--json", "s.json",
                               *extra], tmp_path)
    assert code == 0 and (tmp_path / "s.json").is_file()
    assert "ppcnet.reference" in modules          # it did simulate, in this process
    assert heavy(modules) == []


def test_simulate_over_the_ideal_network_loads_no_openssl_nor_the_generator(tmp_path):
    """hashlib (OpenSSL) is for the link models' draws and secrets for run
    names; the generator and the other commands' parsers are not built."""
    code, modules = loaded_by(["simulate", PAPER, "--set", "horizon=2", "--json", "s.json"],
                              tmp_path)
    assert code == 0
    assert not {"hashlib", "_hashlib", "secrets", "ppcnet.generate"} & modules
    code, modules = loaded_by(["simulate", PAPER, "--set", "horizon=2", "--json", "n.json",
                               "--latency", "0.01,0.005"], tmp_path)
    assert code == 0 and "hashlib" in modules         # the probe sees the draws' import


def test_the_loaded_check_sees_an_emulation(tmp_path):
    # the same probe on `run --clock virtual` finds the monitor: it can fail
    code, modules = loaded_by(["run", PAPER, "--clock", "virtual", "--set", "horizon=0.5",
                               "--out", "r", "--no-progress"], tmp_path)
    assert code == 0 and "ppcnet.monitor" in heavy(modules)


@pytest.mark.parametrize("extra", [[], ["--latency", "0.01,0.005"], ["--baseline", "periodic"],
                                   ["--budget", "0.02,0.01", "--json", "-"]])
def test_simulate_certifies_once(monkeypatch, capsys, extra):
    calls = []
    original = ppcnet.certificate._certify
    monkeypatch.setattr(ppcnet.certificate, "_certify", lambda sc: calls.append(sc) or original(sc))
    assert main(["simulate", PAPER, "--set", "horizon=2", *extra]) == 0
    out = capsys.readouterr().out
    assert "transmissions" in out
    assert len(calls) == 1


def test_every_command_resolves_to_its_function():
    for name in COMMANDS:
        fn = command(name)
        assert callable(fn) and fn.__name__ == f"cmd_{name}"


def test_the_graph_index_is_the_edge_scan():
    # duplicates, the leader, a node with no in- or out-edges, edges out of order
    edges = ((0, 3, 1.0), (2, 3, 0.5), (3, 1, 2.0), (0, 1, 1.5), (2, 3, 0.25), (1, 2, 1.0),
             (3, 2, 1.0), (1, 2, 3.0), (3, 1, 1.0))
    g = Graph((1, 2, 3, 4), edges)
    for node in (0, 1, 2, 3, 4):
        scan_in = {src: w for src, dst, w in edges if dst == node}
        assert g.in_weights(node) == scan_in
        assert list(g.in_weights(node)) == list(scan_in)          # the same order
        assert g.out_neighbours(node) == tuple(sorted(d for s, d, _ in edges if s == node))
    g.in_weights(3)[99] = 1.0                                      # a caller's copy
    assert 99 not in g.in_weights(3)



@pytest.mark.parametrize("argv, code", [(["--set", "horizon=2"], 0),
                                        (["--set", "followers[0].gain=-1"], 2)])
def test_simulate_puts_back_the_collectors_thresholds(capsys, argv, code):
    import gc
    before = gc.get_threshold()
    assert main(["simulate", PAPER, *argv]) == code
    assert gc.get_threshold() == before
    out = capsys.readouterr()
    assert ("transmissions" in out.out) if code == 0 else ("gain" in out.err)


@pytest.mark.parametrize("argv, frozen", [(["validate", PAPER], True),
                                          (["example", "paper", "--out", "p.yaml"], False)])
def test_the_script_freezes_the_heap_only_after_a_quick_exit_command(monkeypatch, tmp_path,
                                                                     capsys, argv, frozen):
    import gc

    from ppcnet.cli import console
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["ppcnet", *argv])
    assert gc.get_freeze_count() == 0
    try:
        assert console() == 0
        assert (gc.get_freeze_count() > 0) == frozen
    finally:
        gc.unfreeze()
    assert "paper" in capsys.readouterr().out


def test_the_script_runs_simulate(tmp_path):
    from pathlib import Path
    script = Path(sys.executable).with_name("ppcnet")
    p = subprocess.run([str(script), "simulate", PAPER, "--set", "horizon=2", "--json", "s.json"],
                       cwd=tmp_path, capture_output=True, text=True)
    assert p.returncode == 0 and p.stderr == ""
    assert json.loads((tmp_path / "s.json").read_text())["transmissions"]["total"] > 0


FAULTS = r"""
import resource, sys
import numpy as np
from ppcnet.cli import keep_freed_heap
took = keep_freed_heap() if sys.argv[1] == "keep" else None
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):           # the audit's pattern: a few 2 MB temporaries at a time, then freed
    parts = [np.ones(1 << 18) for _ in range(4)]
    del parts
print(took, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's mallopt")
def test_a_kept_heap_serves_new_arrays_without_new_page_faults():
    """keep_freed_heap: freed 2 MB arrays come back from the heap, not as new
    pages (glibc's defaults trim the heap's top and fault them in again)."""
    def faults(how, **env):
        out = subprocess.run([sys.executable, "-c", FAULTS, how], capture_output=True, text=True,
                             check=True, env={k: v for k, v in os.environ.items()
                                              if not k.startswith("MALLOC_")} | env).stdout
        took, n = out.split()
        return took, int(n)
    took, kept = faults("keep")
    _, plain = faults("plain")
    assert took == "True" and kept * 4 < plain, (kept, plain)       # 50 x 4 x 512 pages plain
    assert faults("keep", MALLOC_TRIM_THRESHOLD_="131072")[0] == "False"   # the user's tuning kept
    assert faults("keep", GLIBC_TUNABLES="glibc.malloc.trim_threshold=131072")[0] == "False"


@pytest.mark.parametrize("argv, kept", [(["simulate", PAPER, "--set", "horizon=1"], True),
                                        (["validate", PAPER], False)])
def test_the_script_keeps_the_heap_for_simulate_only(monkeypatch, capsys, argv, kept):
    import gc

    import ppcnet.cli as cli
    calls = []
    monkeypatch.setattr(cli, "keep_freed_heap", lambda: calls.append(1))
    monkeypatch.setattr(sys, "argv", ["ppcnet", *argv])
    try:
        assert cli.console() == 0
    finally:
        gc.unfreeze()
    assert bool(calls) == kept
    capsys.readouterr()
