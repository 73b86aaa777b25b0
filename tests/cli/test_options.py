"""Every numeric option of every command: checked as it is parsed, one line
``ppcnet: --OPTION must be RULE (got VALUE)``, exit 2, before anything runs."""

import pytest

from ppcnet import flow
from ppcnet.cli import UsageError, main, version_text
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")

# (command and its required arguments) for the options each one takes
BASE = {
    "simulate": ["simulate", PAPER],
    "run": ["run", PAPER, "--clock", "wall"],
    "agent": ["agent", PAPER, "--node", "1", "--run-name", "x"],
    "monitor": ["monitor", PAPER, "--run-name", "x"],
    "launch": ["launch", PAPER],
    "start": ["start", PAPER, "--run-name", "x"],
    "secure": ["secure", PAPER, "--run-name", "x", "--out", "s"],
}

# option, value, the line, the commands that take it
CASES = [
    ("--time-scale", "-1", "ppcnet: --time-scale must be > 0 (got -1)", ["run", "launch", "start"]),
    ("--time-scale", "nan", "ppcnet: --time-scale must be a finite number (got nan)",
     ["run", "launch", "start"]),
    ("--time-scale", "1e400", "ppcnet: --time-scale must be a finite number (got 1e400)",
     ["run", "launch", "start"]),
    ("--time-scale", "fast", "ppcnet: --time-scale must be a number (got 'fast')", ["run", "launch"]),
    ("--telemetry-rate", "inf", "ppcnet: --telemetry-rate must be a finite number (got inf)",
     ["run", "agent", "monitor", "launch"]),
    ("--telemetry-rate", "0", "ppcnet: --telemetry-rate must be > 0 (got 0)",
     ["run", "agent", "monitor", "launch"]),
    ("--lookahead", "nan", "ppcnet: --lookahead must be a finite number (got nan)", ["run"]),
    ("--lookahead", "0", "ppcnet: --lookahead must be > 0 (got 0)", ["run"]),
    ("--grid", "inf", "ppcnet: --grid must be a finite number (got inf)", ["simulate"]),
    ("--grid", "-0.1", "ppcnet: --grid must be > 0 (got -0.1)", ["simulate"]),
    ("--rtol", "nan", "ppcnet: --rtol must be a finite number (got nan)", ["simulate"]),
    ("--rtol", "1", "ppcnet: --rtol must be in (0, 1) (got 1)", ["simulate"]),
    ("--atol", "inf", "ppcnet: --atol must be a finite number (got inf)", ["simulate"]),
    ("--atol", "0", "ppcnet: --atol must be > 0 (got 0)", ["simulate"]),
    ("--start-timeout", "inf", "ppcnet: --start-timeout must be a finite number (got inf)",
     ["agent", "monitor"]),
    ("--start-timeout", "-1", "ppcnet: --start-timeout must be > 0 (got -1)", ["agent", "monitor"]),
    ("--alive-timeout", "nan", "ppcnet: --alive-timeout must be a finite number (got nan)", ["start"]),
    ("--seed", "1.5", "ppcnet: --seed must be an integer (got '1.5')",
     ["run", "agent", "monitor", "launch"]),
    ("--seed", "nan", "ppcnet: --seed must be an integer (got 'nan')", ["run", "launch"]),
    ("--seed", "-3", "ppcnet: --seed must be an integer >= 0 (got -3)", ["run", "launch"]),
    ("--serve", "70000", "ppcnet: --serve must be a port 0-65535 (got 70000)",
     ["run", "monitor", "launch"]),
    ("--serve", "inf", "ppcnet: --serve must be an integer (got 'inf')", ["run", "monitor", "launch"]),
    ("--port", "0", "ppcnet: --port must be a port 1-65535 (got 0)", ["secure"]),
    ("--port", "nan", "ppcnet: --port must be an integer (got 'nan')", ["secure"]),
    ("--latency", "nan", "ppcnet: --latency DELAY must be a finite number (got 'nan')",
     ["run", "agent", "monitor", "launch"]),
    ("--latency", "inf", "ppcnet: --latency DELAY must be a finite number (got 'inf')",
     ["run", "agent", "monitor", "launch"]),
    ("--latency", "0.01,inf", "ppcnet: --latency JITTER must be a finite number (got '0.01,inf')",
     ["run", "launch"]),
    ("--latency", "-0.01", "ppcnet: --latency DELAY must be >= 0 (simulated seconds) (got '-0.01')",
     ["run", "agent", "monitor", "launch"]),
    ("--latency", "0,0,1", "ppcnet: --latency LOSS must be a probability, 0 <= LOSS < 1 "
     "(got '0,0,1')", ["run", "agent", "monitor", "launch"]),
    ("--latency", "0,0,-0.5", "ppcnet: --latency LOSS must be a probability, 0 <= LOSS < 1 "
     "(got '0,0,-0.5')", ["run", "launch"]),
    ("--latency", "0,0,nan", "ppcnet: --latency LOSS must be a finite number (got '0,0,nan')",
     ["run", "launch"]),
    ("--edge-latency", "0-1=nan", "ppcnet: --edge-latency DELAY must be a finite number "
     "(got '0-1=nan')", ["run", "agent", "monitor", "launch"]),
    ("--edge-latency", "0-1=0,0,2", "ppcnet: --edge-latency LOSS must be a probability, "
     "0 <= LOSS < 1 (got '0-1=0,0,2')", ["run", "agent", "monitor", "launch"]),
    ("--node", "-1", "ppcnet: --node must be an integer >= 0 (got -1)", ["agent"]),
]

PARAMS = [(cmd, opt, value, line) for opt, value, line, cmds in CASES for cmd in cmds]


@pytest.mark.parametrize("cmd, option, value, line", PARAMS,
                         ids=[f"{c}{o}={v}" for c, o, v, _ in PARAMS])
def test_each_bad_number_is_one_line_in_every_command(tmp_path, monkeypatch, capsys,
                                                      cmd, option, value, line):
    monkeypatch.chdir(tmp_path)
    argv = [*BASE[cmd], f"{option}={value}"]
    if option == "--node":
        argv = [a for a in BASE[cmd] if a not in ("--node", "1")] + [option, value]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert (out, err) == ("", line + "\n")
    assert list(tmp_path.iterdir()) == []             # nothing made, nothing started


def test_separate_values_work_the_same(capsys):
    # --opt VALUE as well as --opt=VALUE; argparse takes "-1" as a value
    assert main(["run", PAPER, "--time-scale", "-1"]) == 2
    assert capsys.readouterr().err == "ppcnet: --time-scale must be > 0 (got -1)\n"


def test_time_scale_is_for_the_wall_clock_only(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", PAPER, "--clock", "virtual", "--time-scale", "5"]) == 2
    assert capsys.readouterr().err == ("ppcnet: --time-scale applies to the wall clock only; "
                                       "--clock virtual runs as fast as it computes "
                                       "(got --time-scale 5)\n")
    assert list(tmp_path.iterdir()) == []


def test_a_bare_ppcnet_lists_its_commands(capsys):
    assert main([]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("usage: ppcnet [-h] [--version] COMMAND ...")
    for cmd in ("validate", "certify", "simulate", "run", "agent", "monitor", "launch",
                "start", "secure", "router", "example"):
        assert f"\n    {cmd} " in err


def test_help_shows_the_defaults(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--help"])
    assert exit_.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for shown in ("telemetry per simulated second (default: 100.0)",
                  "seed of the injected latency model (default: 0)",
                  "(default: wall)", "(default: 1, real time; the wall clock only)",
                  "(default: none)"):
        assert shown in text
    with pytest.raises(SystemExit):
        main(["agent", "--help"])
    assert "exit if no start arrives within S wall seconds (default: 30.0)" in " ".join(
        capsys.readouterr().out.split())


def test_version_says_whether_the_c_kernel_is_used(capsys, monkeypatch):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out == version_text() + "\n"
    if flow._c_step is not None:
        assert out.startswith("ppcnet 0.1.0 (C kernel ppcnet._flowc in use")
        from ppcnet import reference_compiled
        from ppcnet import node_compiled
        loop = ", the reference's event loop ppcnet._netc too" if reference_compiled.available() else ""
        cores = ", the agents' follower cores ppcnet._corec too" if node_compiled.available() else ""
        from ppcnet import event_log
        text = ", the event log's reception lines ppcnet._textc too" if event_log._c_lines else ""
        from ppcnet import audit_compiled
        audit = ", the audit's block passes ppcnet._auditc too" if audit_compiled.available() else ""
        assert out.startswith(f"ppcnet 0.1.0 (C kernel ppcnet._flowc in use{loop}{cores}{text}"
                              f"{audit}; Python ")
    monkeypatch.setattr(flow, "_c_step", None)
    assert version_text().startswith("ppcnet 0.1.0 (C kernel ppcnet._flowc not built: "
                                     "pure-Python flow (same results, slower); Python ")


@pytest.mark.parametrize("cmd", ["monitor", "launch"])
def test_monitor_and_launch_write_their_summary_to_a_file(tmp_path, monkeypatch, capsys, cmd):
    monkeypatch.chdir(tmp_path)
    assert main([*BASE[cmd], "--json", "-"]) == 2
    assert capsys.readouterr().err == (f"ppcnet {cmd}: --json must be a file here; '-' (stdout) is "
                                       "for run and simulate (got '-')\n")
    assert list(tmp_path.iterdir()) == []             # before: a file named '-' after the run


def test_a_commands_own_parser_is_the_whole_ones(capsys):
    """build_parser(only=COMMAND) (what main builds for `ppcnet COMMAND ...`)
    gives every command the same help and the same options (defaults,
    choices, types) as the whole parser, and simulate the same parse and
    errors."""
    from ppcnet.cli import COMMANDS, build_parser
    for name in COMMANDS:
        texts = []
        for only in (None, name):
            with pytest.raises(SystemExit):
                build_parser(only).parse_args([name, "--help"])
            texts.append(capsys.readouterr().out)
        assert texts[0] == texts[1] and name in texts[0]
    def options(parser, name):
        sub = next(a for a in parser._actions if a.dest == "command").choices[name]
        return sub.prog, sub._defaults, [
            (a.dest, tuple(a.option_strings), repr(a.default), a.nargs, a.required,
             None if a.choices is None else tuple(a.choices), a.const,
             getattr(a.type, "__qualname__", repr(a.type))) for a in sub._actions]
    whole = build_parser()
    for name in COMMANDS:                    # every option, default, choice and type alike
        assert options(whole, name) == options(build_parser(name), name), name
    full, one = whole, build_parser("simulate")
    argv = ["simulate", "configs/paper.yaml", "--grid", "0.002", "--set", "horizon=3"]
    assert vars(full.parse_args(argv)) == vars(one.parse_args(argv))
    errors = []
    for parser in (full, one):
        with pytest.raises(UsageError) as exc:
            parser.parse_args(["simulate", "configs/paper.yaml", "--grid", "-1"])
        errors.append(str(exc.value))
    assert errors[0] == errors[1] and "--grid" in errors[0]


def test_the_command_runs_blas_on_one_thread_unless_told_otherwise():
    """cli sets OPENBLAS/OMP/MKL_NUM_THREADS=1 before numpy loads (results that
    do not depend on the cores; no spinning BLAS threads beside a run's
    processes), and leaves a value the environment gives alone."""
    import os
    import subprocess
    import sys
    probe = ("import sys, os, ppcnet.cli; assert 'numpy' not in sys.modules; import numpy; "
             "print([os.environ[v] for v in ppcnet.cli.BLAS_THREADS])")
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS",
                                                            "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "['1', '1', '1']"
    out = subprocess.run([sys.executable, "-c", probe], env={**env, "OPENBLAS_NUM_THREADS": "2"},
                         capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['2', '1', '1']"
