"""Two launches of one scenario started together, with the default names:
two folders, two key scopes, neither event log mixed with the other."""

import json
import subprocess

import pytest

from ppcnet.scenario import load
from tests.conftest import CONFIGS
from tests.processes.conftest import PPCNET, stop_processes

PAPER = str(CONFIGS / "paper.yaml")


@pytest.mark.slow
def test_two_default_launches_at_once_get_their_own_folders(tmp_path):
    procs = [subprocess.Popen([*PPCNET, "launch", PAPER, "--time-scale", "2", "--set", "horizon=1"],
                              cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    try:
        for p in procs:
            out, err = p.communicate(timeout=120)
            assert p.returncode == 0, err
    finally:
        stop_processes(procs)
    folders = sorted((tmp_path / "runs").iterdir())
    assert len(folders) == 2 and folders[0].name != folders[1].name
    for folder in folders:
        assert folder.name.startswith("paper-")
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["run"] == folder.name and summary["complete"] is True
        # the launcher claimed scenario.yaml with the folder, the monitor wrote it
        assert load(folder / "scenario.yaml") == load(PAPER, ["horizon=1"])
        assert summary["provenance"]["overrides"] == ["horizon=1"]
        events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
        # one t = 0 broadcast per node: nothing of the other run
        assert sum(1 for e in events if e["type"] == "broadcast" and e["t"] == 0.0) == 7
