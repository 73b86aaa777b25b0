"""Run folders: a unique new one per run, made only once every check has
passed, never an earlier run's overwritten, nothing left by a failed command."""

import json
import shlex
import socket

import pytest

from ppcnet.cli import main
from ppcnet.runtime import outputs as run_module
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")
SHORT = ["--set", "horizon=0.3", "--no-progress"]


def files_under(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_two_runs_in_the_same_second_get_two_folders(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(run_module.time, "strftime", lambda fmt: "20260101-000000")
    for _ in range(2):
        assert main(["run", PAPER, "--clock", "virtual", *SHORT]) == 0
    dirs = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert len(dirs) == 2
    for d in dirs:
        assert d.startswith("paper-20260101-000000-") and len(d) == len("paper-20260101-000000-") + 4
        summary = json.loads((tmp_path / "runs" / d / "summary.json").read_text())
        assert summary["run"] == d                     # the key scope is the folder's name
    capsys.readouterr()


def test_a_name_drawn_twice_is_drawn_again(tmp_path, monkeypatch, capsys):
    # the folder is made with mkdir(exist_ok=False): a taken name is never shared
    monkeypatch.chdir(tmp_path)
    names = iter(["paper-a", "paper-a", "paper-b"])
    monkeypatch.setattr(run_module, "default_run_name", lambda scenario: next(names))
    assert main(["run", PAPER, "--clock", "virtual", *SHORT]) == 0
    first = (tmp_path / "runs" / "paper-a" / "summary.json").read_text()
    assert main(["run", PAPER, "--clock", "virtual", *SHORT]) == 0
    assert (tmp_path / "runs" / "paper-a" / "summary.json").read_text() == first
    assert json.loads((tmp_path / "runs" / "paper-b" / "summary.json").read_text())["run"] == "paper-b"
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["paper-a", "paper-b"]
    capsys.readouterr()


@pytest.mark.parametrize("how", ["--out", "--run-name"])
def test_an_earlier_runs_outputs_are_refused(tmp_path, monkeypatch, capsys, how):
    monkeypatch.chdir(tmp_path)
    where = ["--out", str(tmp_path / "o")] if how == "--out" else ["--run-name", "mine"]
    folder = tmp_path / "o" if how == "--out" else tmp_path / "runs" / "mine"
    assert main(["run", PAPER, "--clock", "virtual", *SHORT, *where]) == 0
    before = {p: p.read_bytes() for p in folder.iterdir()}
    capsys.readouterr()
    assert main(["run", PAPER, "--clock", "virtual", *SHORT, *where]) == 2
    shown = folder if how == "--out" else "runs/mine"
    assert capsys.readouterr().err == (f"{shown}: already holds a run's outputs (summary.json); "
                                       "choose another --out or --run-name\n")
    assert {p: p.read_bytes() for p in folder.iterdir()} == before


def test_an_empty_out_folder_is_used(tmp_path, capsys):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "notes.txt").write_text("mine")
    assert main(["run", PAPER, "--clock", "virtual", *SHORT, "--out", str(tmp_path / "o")]) == 0
    assert files_under(tmp_path / "o") == ["events.jsonl", "notes.txt", "recording.rrd", "scenario.yaml",
                                             "summary.json"]
    capsys.readouterr()


def busy_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s


@pytest.fixture
def blocker(tmp_path):
    b = tmp_path / "blocker"
    b.write_text("")
    return b


# every failing case: argv (after the command and scenario) and the line it gives
def failing_cases(tmp_path, port):
    b = tmp_path / "blocker"
    return {
        "bad --log": (["--log", str(b / "e.jsonl")],
                      f"{b / 'e.jsonl'}: cannot write: {b} is not a folder"),
        "bad --rrd": (["--rrd", str(b / "r.rrd")], f"{b / 'r.rrd'}: cannot write: {b} is not a folder"),
        "bad --json": (["--json", str(b / "s.json")],
                       f"{b / 's.json'}: cannot write: {b} is not a folder"),
        "--serve busy": (["--serve", str(port)], f"--serve {port}: port already in use on 127.0.0.1"),
        "missing --zenoh-config": (["--zenoh-config", str(tmp_path / "nope.json5")],
                                   f"{tmp_path / 'nope.json5'}: invalid Zenoh config: No such file "
                                   "or directory (os error 2)"),
        "bad --listen": (["--listen", "tcp/192.0.2.1:7447"],
                         "cannot open a Zenoh session: Can not create a new TCP listener bound to "
                         "tcp/192.0.2.1:7447: [192.0.2.1:7447: Cannot assign requested address "
                         "(os error 99)]"),
        "--latency nan": (["--latency", "nan"], "ppcnet: --latency DELAY must be a finite number "
                          "(got 'nan')"),
    }


CASE_NAMES = ["bad --log", "bad --rrd", "bad --json", "--serve busy", "missing --zenoh-config",
              "bad --listen", "--latency nan"]


@pytest.mark.parametrize("case", CASE_NAMES)
@pytest.mark.parametrize("out", [False, True], ids=["default-folder", "--out"])
def test_a_failed_run_leaves_nothing(tmp_path, monkeypatch, capsys, blocker, case, out):
    monkeypatch.chdir(tmp_path)
    with busy_port() as s:
        argv, line = failing_cases(tmp_path, s.getsockname()[1])[case]
        extra = ["--out", str(tmp_path / "o" / "deep")] if out else []
        assert main(["run", PAPER, *SHORT, *argv, *extra]) == 2
    assert capsys.readouterr().err == line + "\n"
    assert files_under(tmp_path) == ["blocker"]


@pytest.mark.parametrize("case", CASE_NAMES)
def test_a_failed_monitor_leaves_nothing(tmp_path, monkeypatch, capsys, blocker, case):
    monkeypatch.chdir(tmp_path)
    with busy_port() as s:
        argv, line = failing_cases(tmp_path, s.getsockname()[1])[case]
        assert main(["monitor", PAPER, "--run-name", "x", "--start-timeout", "1", *argv]) == 2
    err = capsys.readouterr().err
    assert err == (line if line.startswith("ppcnet: ") else "ppcnet monitor: " + line) + "\n"
    assert files_under(tmp_path) == ["blocker"]


@pytest.mark.parametrize("case", ["bad --log", "bad --rrd", "bad --json", "--serve busy",
                                  "--latency nan"])
def test_a_failed_launch_leaves_nothing_and_starts_nothing(tmp_path, monkeypatch, capsys, blocker,
                                                           case):
    import subprocess
    monkeypatch.chdir(tmp_path)

    def no_process(*args, **kwargs):
        raise AssertionError(f"launch started {args[0]}")
    monkeypatch.setattr(subprocess, "Popen", no_process)
    with busy_port() as s:
        argv, line = failing_cases(tmp_path, s.getsockname()[1])[case]
        assert main(["launch", PAPER, *argv]) == 2
    err = capsys.readouterr().err
    assert err == (line if line.startswith("ppcnet: ") else "ppcnet launch: " + line) + "\n"
    assert files_under(tmp_path) == ["blocker"]


def test_launch_refuses_an_earlier_runs_folder(tmp_path, monkeypatch, capsys):
    import subprocess
    monkeypatch.setattr(subprocess, "Popen", lambda *a, **k: pytest.fail("launch started a process"))
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "events.jsonl").write_text("earlier\n")
    assert main(["launch", PAPER, "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == (f"ppcnet launch: {tmp_path / 'o'}: already holds a run's "
                                       "outputs (events.jsonl); choose another --out or --run-name\n")
    assert (tmp_path / "o" / "events.jsonl").read_text() == "earlier\n"


def test_simulate_writes_its_outputs_only_after_every_check(tmp_path, monkeypatch, capsys, blocker):
    monkeypatch.chdir(tmp_path)
    js = tmp_path / "new" / "s.json"
    assert main(["simulate", PAPER, "--set", "horizon=0.3", "--json", str(js),
                 "--rrd", str(blocker / "r.rrd")]) == 2
    assert capsys.readouterr().err == f"{blocker / 'r.rrd'}: cannot write: {blocker} is not a folder\n"
    assert files_under(tmp_path) == ["blocker"]
    npz = tmp_path / "t.npz"
    assert main(["simulate", PAPER, "--set", "horizon=0.3", "--json", str(js), "--trace", str(npz)]) == 0
    out = capsys.readouterr().out
    assert out.endswith(f"\n  wrote {js}, {npz}\n")
    assert json.loads(js.read_text())["horizon"] == 0.3


def test_certify_says_what_it_wrote(tmp_path, capsys):
    assert main(["certify", PAPER, "--json", str(tmp_path / "c.json")]) == 0
    assert capsys.readouterr().out.endswith(f"\n  wrote {tmp_path / 'c.json'}\n")


def test_the_run_folder_carries_provenance_and_the_resolved_scenario(tmp_path, monkeypatch, capsys):
    from ppcnet import __version__
    from ppcnet.scenario import load
    monkeypatch.chdir(tmp_path)
    argv = ["run", PAPER, "--clock", "virtual", *SHORT, "--set", "followers[1].gain=2",
            "--latency", "0.01,0.002,0.1", "--seed", "7"]
    assert main(argv) == 0
    capsys.readouterr()
    [folder] = (tmp_path / "runs").iterdir()
    prov = json.loads((folder / "summary.json").read_text())["provenance"]
    assert prov["ppcnet"] == __version__ and prov["command"] == shlex.join(["ppcnet", *argv])
    assert prov["overrides"] == ["horizon=0.3", "followers[1].gain=2"] and prov["seed"] == 7
    assert prov["link"] == {"delay": 0.01, "jitter": 0.002, "loss": 0.1, "seed": 7}
    assert prov["mode"] == "virtual" and prov["scenario_file"] == PAPER
    sc = load(PAPER, ["horizon=0.3", "followers[1].gain=2"])
    assert sc.follower[2].gain == 2.0
    assert load(folder / "scenario.yaml") == sc                     # the scenario as it ran
    assert prov["scenario"]["followers"][1]["gain"] == 2.0 and prov["scenario"]["horizon"] == 0.3


def test_a_folder_that_holds_a_scenario_yaml_is_refused_not_overwritten(tmp_path, capsys):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "scenario.yaml").write_text("mine")
    assert main(["run", PAPER, "--clock", "virtual", *SHORT, "--out", str(tmp_path / "o")]) == 2
    assert "already holds a run's outputs (scenario.yaml)" in capsys.readouterr().err
    assert files_under(tmp_path / "o") == ["scenario.yaml"]
    assert (tmp_path / "o" / "scenario.yaml").read_text() == "mine"
