"""Every validation rule: one exact line on stderr, exit code 2, no traceback."""

import copy
import subprocess
import sys

import pytest
import yaml

from ppcnet.cli import main
from tests.conftest import CONFIGS

PAPER = yaml.safe_load((CONFIGS / "paper.yaml").read_text())


def run_cli(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def write(tmp_path, mutate):
    raw = copy.deepcopy(PAPER)
    mutate(raw)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def setter(path, value):
    def mutate(raw):
        node = raw
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return mutate


CASES = [
    ("name", setter(["name"], "Paper Run"), "name: must match [a-z0-9_-]+ (got 'Paper Run')"),
    ("horizon", setter(["horizon"], -1), "horizon: must be > 0 (got -1)"),
    ("unknown top key", setter(["horizn"], 3), "horizn: unknown key; allowed: name, horizon, "
     "leader, defaults, followers, edges (got 3)"),
    ("unknown follower key", setter(["followers", 2, "gian"], 2),
     "followers[2].gian: unknown key; allowed: id, z0, rho0, rho_inf, decay, gain, theta, "
     "threshold (got 2)"),
    ("id not integer", setter(["followers", 1, "id"], 2.5),
     "followers[1].id: must be an integer >= 1 (got 2.5)"),
    ("id zero", setter(["followers", 1, "id"], 0), "followers[1].id: must be an integer >= 1 (got 0)"),
    ("duplicate id", setter(["followers", 1, "id"], 1),
     "followers[1].id: duplicate id (also followers[0]) (got 1)"),
    ("gain", setter(["followers", 3, "gain"], -1), "followers[3].gain: must be > 0 (got -1)"),
    ("theta", setter(["defaults", "theta"], 0), "defaults.theta: must be > 0 (got 0)"),
    ("decay", setter(["followers", 0, "decay"], 0), "followers[0].decay: must be > 0 (got 0)"),
    ("follower threshold", setter(["followers", 5, "threshold"], -0.01),
     "followers[5].threshold: must be > 0 (got -0.01)"),
    ("leader threshold", setter(["leader", "threshold"], 0), "leader.threshold: must be > 0 (got 0)"),
    ("rho_inf", setter(["defaults", "rho_inf"], 0), "defaults.rho_inf: must be > 0 (got 0)"),
    ("rho0 <= rho_inf", setter(["followers", 2, "rho0"], 0.05),
     "followers[2].rho0: must be > rho_inf = 0.08 (got 0.05)"),
    ("initial condition", setter(["followers", 3, "rho0"], 3.0),
     "followers[3].rho0: e_4(0) = -4: |e_i(0)| must be < rho0 (eq:initial_condition) (got 3.0)"),
    ("number type", setter(["followers", 0, "z0"], "two"), "followers[0].z0: must be a number (got 'two')"),
    ("weight", setter(["edges", 2, "weight"], 0), "edges[2].weight: must be > 0 (got 0)"),
    ("self loop", setter(["edges", 2], {"from": 3, "to": 3, "weight": 1.0}),
     "edges[2]: self-loop (got 'from 3 to 3')"),
    ("duplicate edge", lambda raw: raw["edges"].append({"from": 0, "to": 1, "weight": 2.0}),
     "edges[6]: duplicate edge (also edges[0]) (got 'from 0 to 1')"),
    ("unknown node", setter(["edges", 2, "from"], 9), "edges[2].from: is not a node of this scenario (got 9)"),
    ("edge into the leader", setter(["edges", 2, "to"], 0),
     "edges[2].to: the leader (node 0) receives nothing (got 0)"),
    ("unreachable", lambda raw: raw["edges"].__delitem__(1),
     "edges: followers not reachable from the leader (node 0) violate Assumption ass:graph "
     "(got '2, 5, 6')"),
    ("trajectory name", setter(["leader", "trajectory"], "sin(x)"),
     "leader.trajectory: unknown name 'x' (got 'sin(x)')"),
    ("trajectory call", setter(["leader", "trajectory"], "open('f')"),
     "leader.trajectory: unknown function 'open' (got \"open('f')\")"),
    ("trajectory syntax", setter(["leader", "trajectory"], "sin(t"),
     "leader.trajectory: syntax error: '(' was never closed (got 'sin(t')"),
    ("trajectory not finite", setter(["leader", "trajectory"], "log(t)"),
     "leader.trajectory: is not finite on [0, 30] (got 'log(t)')"),
    ("bounds", setter(["leader", "bounds"], [-0.5, 0.5]),
     "leader.bounds: the trajectory reaches [-1, 1] on [0, 30], outside the bounds (got [-0.5, 0.5])"),
    ("max_rate", setter(["leader", "max_rate"], 0.4),
     "leader.max_rate: is below the trajectory's estimated rate 0.5 (got 0.4)"),
    ("missing", lambda raw: raw.pop("horizon"), "horizon: is required"),
    ("missing follower field", lambda raw: raw["defaults"].pop("gain"),
     "followers[0].gain: is required (here or in defaults)"),
]


@pytest.mark.parametrize("label, mutate, message", CASES, ids=[c[0] for c in CASES])
def test_each_rule_has_one_exact_line(tmp_path, capsys, label, mutate, message):
    path = write(tmp_path, mutate)
    code, out, err = run_cli(capsys, "validate", str(path))
    assert code == 2
    assert out == ""
    assert err == f"{path}: {message}\n"


def test_the_paper_validates(capsys):
    code, out, err = run_cli(capsys, "validate", str(CONFIGS / "paper.yaml"))
    assert code == 0 and err == ""
    assert out.startswith(f"{CONFIGS / 'paper.yaml'}: OK: scenario 'paper', 6 followers")


def test_missing_file(capsys, tmp_path):
    code, _, err = run_cli(capsys, "simulate", str(tmp_path / "nope.yaml"))
    assert code == 2 and err == f"{tmp_path / 'nope.yaml'}: no such file\n"


def test_yaml_syntax_error_names_the_line(capsys, tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("name: x\nhorizon: [1, 2\nleader: {}\n")
    code, _, err = run_cli(capsys, "validate", str(path))
    assert code == 2
    assert err.startswith(f"{path}: line 3, column 7: YAML syntax error: ")
    assert err.count("\n") == 1


def test_set_overrides_before_validation(capsys):
    paper = str(CONFIGS / "paper.yaml")
    code, _, err = run_cli(capsys, "validate", paper, "--set", "followers[3].gain=-2")
    assert code == 2 and err == f"{paper}: followers[3].gain: must be > 0 (got -2)\n"
    code, out, _ = run_cli(capsys, "validate", paper, "--set", "horizon=5", "--set", "name=short")
    assert code == 0 and "scenario 'short'" in out and "horizon 5 s" in out
    code, _, err = run_cli(capsys, "validate", paper, "--set", "followers[9].gain=1")
    assert code == 2 and err == f"{paper}: --set followers[9].gain: no such list element (got 'followers[9].gain=1')\n"
    code, _, err = run_cli(capsys, "validate", paper, "--set", "gain")
    assert code == 2 and "must be PATH=VALUE" in err


def test_exponent_notation_is_a_number(capsys, tmp_path):
    # PyYAML reads YAML 1.1, where 3e1 (no dot) would be the string '3e1'
    path = tmp_path / "exp.yaml"
    path.write_text((CONFIGS / "paper.yaml").read_text().replace("horizon: 30.0", "horizon: 3e1"))
    code, out, err = run_cli(capsys, "validate", str(path), "--set", "leader.threshold=1E-2")
    assert code == 0 and err == "" and "horizon 30 s" in out
    code, _, err = run_cli(capsys, "validate", str(path), "--set", "leader.threshold=-1e-2")
    assert code == 2 and err == f"{path}: leader.threshold: must be > 0 (got -0.01)\n"


def test_bad_options_are_one_line(capsys):
    code, _, err = run_cli(capsys, "simulate", str(CONFIGS / "paper.yaml"), "--rtol", "-1")
    assert (code, err) == (2, "ppcnet: --rtol must be in (0, 1) (got -1)\n")
    code, _, err = run_cli(capsys, "frobnicate")
    assert code == 2 and err.count("\n") == 1 and "invalid choice" in err


def test_unwritable_output_is_one_line(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, _, err = run_cli(capsys, "certify", str(CONFIGS / "paper.yaml"), "--json",
                           str(blocker / "x.json"))
    assert code == 2 and err.startswith(f"{blocker / 'x.json'}: cannot write") and err.count("\n") == 1


@pytest.mark.parametrize("argv", [
    ["simulate", "--json"], ["simulate", "--trace"], ["simulate", "--rrd"],
    ["run", "--clock", "virtual", "--json"], ["run", "--clock", "virtual", "--log"],
    ["run", "--clock", "virtual", "--rrd"]])
def test_an_unwritable_output_stops_before_the_run(capsys, tmp_path, argv):
    blocker = tmp_path / "file"
    blocker.write_text("")
    bad = blocker / "out"
    code, out, err = run_cli(capsys, argv[0], str(CONFIGS / "paper.yaml"), *argv[1:], str(bad),
                             "--out" if argv[0] == "run" else "--grid", str(tmp_path / "o")
                             if argv[0] == "run" else "0.001")
    assert (code, err) == (2, f"{bad}: cannot write: {blocker} is not a folder\n")
    assert out == ""                                  # nothing ran
    assert not (tmp_path / "o" / "summary.json").exists()


def test_a_grid_too_fine_for_memory_is_refused(capsys):
    paper = str(CONFIGS / "paper.yaml")
    # streamed through the audit (stream.streams), simulate keeps the grid's instants only
    code, _, err = run_cli(capsys, "simulate", paper, "--grid", "1e-9")
    assert (code, err) == (2, "ppcnet: --grid gives 3e+10 grid instants over 30 s, "
                              "at most 5e+07 (got 1e-09)\n")
    # over a network it measures, the states are kept whole: one value per follower and instant
    code, _, err = run_cli(capsys, "simulate", paper, "--grid", "1e-7", "--latency", "0.01")
    assert (code, err) == (2, "ppcnet: --grid gives 2.1e+09 grid rows over 30 s for 7 nodes, "
                              "at most 5e+07 (got 1e-07)\n")
    # simulate keeps the whole grid of every signal only for --trace and --rrd
    code, _, err = run_cli(capsys, "simulate", paper, "--grid", "1e-6", "--trace", "t.npz")
    assert (code, err) == (2, "ppcnet: --grid gives 2.1e+08 grid rows over 30 s for 7 nodes, "
                              "at most 1e+07 (got 1e-06)\n")
    code, _, err = run_cli(capsys, "run", paper, "--clock", "virtual", "--telemetry-rate", "1e9")
    assert code == 2 and err.startswith("ppcnet: --telemetry-rate gives 2.1e+11 grid rows")


def test_the_installed_command_exits_2_without_traceback(tmp_path):
    path = write(tmp_path, setter(["followers", 3, "gain"], -1))
    proc = subprocess.run([sys.executable, "-m", "ppcnet", "simulate", str(path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr == f"{path}: followers[3].gain: must be > 0 (got -1)\n"
    assert "Traceback" not in proc.stderr + proc.stdout


def test_secure_refuses_a_bad_port_or_host(capsys, tmp_path):
    paper = str(CONFIGS / "paper.yaml")
    base = ["secure", paper, "--run-name", "x", "--out", str(tmp_path / "s")]
    code, _, err = run_cli(capsys, *base, "--port", "99999")
    assert (code, err) == (2, "ppcnet: --port must be a port 1-65535 (got 99999)\n")
    code, _, err = run_cli(capsys, *base, "--host", "bad host")
    assert (code, err) == (2, "ppcnet secure: --host must be an address or host name, e.g. "
                              "127.0.0.1 or [::1] (got 'bad host')\n")
    assert not (tmp_path / "s").exists()
    code, out, _ = run_cli(capsys, *base, "--host", "[::1]", "--port", "7448")
    assert code == 0 and "router.json5" in out


def test_running_out_of_memory_is_one_line(capsys, monkeypatch, tmp_path):
    """A MemoryError (the grid of a huge run) is one line and exit 1, and the
    files a run makes at its end are not made."""
    import ppcnet.reference

    def exhausted(*args, **kwargs):
        raise MemoryError
    monkeypatch.setattr(ppcnet.reference, "simulate", exhausted)
    out = tmp_path / "s.json"
    code, _, err = run_cli(capsys, "simulate", str(CONFIGS / "paper.yaml"), "--json", str(out))
    assert (code, err) == (1, "ppcnet: out of memory (a coarser --grid, a lower --telemetry-rate "
                              "or a shorter horizon needs less)\n")
    assert not out.exists()
