"""Issue 7, bad scenario input: non-finite numbers, trajectory arithmetic,
trajectories with an unbounded rate, duplicate keys. Each is one exact line
on stderr with exit code 2 (the style of test_bad_input.py)."""

import copy
import time

import pytest
import yaml

from ppcnet.cli import main
from tests.conftest import CONFIGS

PAPER_PATH = str(CONFIGS / "paper.yaml")
PAPER = yaml.safe_load((CONFIGS / "paper.yaml").read_text())


def run_cli(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


# -- non-finite numbers ------------------------------------------------------------

SET_CASES = [
    ("horizon=.inf", "horizon: must be a number (got inf)"),
    ("horizon=-.inf", "horizon: must be a number (got -inf)"),
    ("horizon=nan", "horizon: must be a number (got 'nan')"),
    ("horizon=.nan", "horizon: must be a number (got nan)"),
    ("horizon=1e400", "horizon: must be a number (got inf)"),
    ("horizon=" + "9" * 400, "horizon: must be a number (got " + "9" * 117 + "...)"),
    ("defaults.theta=.inf", "defaults.theta: must be a number (got inf)"),
    ("defaults.rho_inf=.nan", "defaults.rho_inf: must be a number (got nan)"),
    ("followers[0].z0=.nan", "followers[0].z0: must be a number (got nan)"),
    ("followers[1].rho0=1e400", "followers[1].rho0: must be a number (got inf)"),
    ("followers[0].id=.nan", "followers[0].id: must be an integer >= 1 (got nan)"),
    ("followers[0].id=4294967296", "followers[0].id: must be an integer <= 4294967295 "
     "(got 4294967296)"),
    ("edges[2].weight=.inf", "edges[2].weight: must be a number (got inf)"),
    ("edges[2].from=.inf", "edges[2].from: must be an integer >= 0 (got inf)"),
    ("leader.threshold=.nan", "leader.threshold: must be a number (got nan)"),
    ("leader.max_rate=.inf", "leader.max_rate: must be a number (got inf)"),
    ("leader.bounds=[-.inf, 1]", "leader.bounds[0]: must be a number (got -inf)"),
    ("leader.bounds=[-1, .nan]", "leader.bounds[1]: must be a number (got nan)"),
    ("leader.trajectory=.inf", "leader.trajectory: is not finite on [0, 30] (got inf)"),
    ("leader.trajectory=1e400", "leader.trajectory: is not finite on [0, 30] (got inf)"),
]


@pytest.mark.parametrize("item, message", SET_CASES, ids=[c[0][:30] for c in SET_CASES])
def test_a_non_finite_number_through_set_is_one_line(capsys, item, message):
    code, out, err = run_cli(capsys, "validate", PAPER_PATH, "--set", item)
    assert (code, out, err) == (2, "", f"{PAPER_PATH}: {message}\n")


@pytest.mark.parametrize("old, new, message", [
    ("theta: 10.0", "theta: .inf", "defaults.theta: must be a number (got inf)"),
    ("{id: 3, z0: 1.5,", "{id: 3, z0: .NaN,", "followers[2].z0: must be a number (got nan)"),
    ("horizon: 30.0", "horizon: 1e400", "horizon: must be a number (got inf)"),
    ("max_rate: 0.5", "max_rate: -.Inf", "leader.max_rate: must be a number (got -inf)"),
    ("{from: 1, to: 3, weight: 1.0}", "{from: 1, to: 3, weight: 1.0e+999}",
     "edges[2].weight: must be a number (got inf)"),
    ("horizon: 30.0", "horizon: 1" + "0" * 5000,
     "line 6, column 10: YAML syntax error: an integer with too many digits"),
])
def test_a_non_finite_number_in_the_file_is_one_line(capsys, tmp_path, old, new, message):
    path = tmp_path / "bad.yaml"
    text = (CONFIGS / "paper.yaml").read_text()
    assert old in text
    path.write_text(text.replace(old, new))
    code, out, err = run_cli(capsys, "validate", str(path))
    assert (code, out, err) == (2, "", f"{path}: {message}\n")


# -- trajectory arithmetic ----------------------------------------------------------

TRAJECTORIES = [
    ("1/0", "is not finite on [0, 30] (got '1/0')"),
    ("0**-1", "is not finite on [0, 30] (got '0**-1')"),
    ("10**400*sin(t)", "is not finite on [0, 30] (got '10**400*sin(t)')"),
    ("9**9**9*t", "is not finite on [0, 30] (got '9**9**9*t')"),
    ("exp(1000)*sin(t)", "is not finite on [0, 30] (got 'exp(1000)*sin(t)')"),
    ("(-8)^(1/3) + sin(t)", "is not finite on [0, 30] (got '(-8)^(1/3) + sin(t)')"),
    ("-" * 5000 + "t", "is 5001 characters long, at most 1000 (got '" + "-" * 116 + "...)"),
    ("-" * 100 + "t", "is nested more than 100 deep (got '" + "-" * 100 + "t')"),
    ("(" * 300 + "t" + ")" * 300, "syntax error: too many nested parentheses (got '"
     + "(" * 116 + "...)"),
    ("sqrt(t)", "has an unbounded rate |dz_0/dt| near t = 0, but Assumption ass:leader needs "
     "a bounded one (got 'sqrt(t)')"),
    ("t^0.5", "has an unbounded rate |dz_0/dt| near t = 0, but Assumption ass:leader needs a "
     "bounded one (got 't^0.5')"),
    ("tan(t)", "has an unbounded rate |dz_0/dt| near t = 1.571, but Assumption ass:leader "
     "needs a bounded one (got 'tan(t)')"),
    ("exp(t)", "vbar_0 = 1.06865e+13 allows up to vbar_0 * horizon / c_0 = 3.21e+16 leader "
     "broadcasts (eq:leader_dwell), at most 1e+07 (got 'exp(t)')"),
]


def _free_leader(*items):
    """--set items for the paper with the leader's bounds and rate estimated."""
    out = []
    for item in ("leader.bounds=null", "leader.max_rate=null", *items):
        out += ["--set", item]
    return out


@pytest.mark.parametrize("command", ["validate", "certify", "simulate"])
@pytest.mark.parametrize("text, message", TRAJECTORIES, ids=[t[:20] for t, _ in TRAJECTORIES])
def test_bad_trajectory_arithmetic_is_one_quick_line(capsys, command, text, message):
    t0 = time.perf_counter()
    code, out, err = run_cli(capsys, command, PAPER_PATH,
                             *_free_leader(f"leader.trajectory={text}"))
    assert time.perf_counter() - t0 < 1.0
    assert (code, out, err) == (2, "", f"{PAPER_PATH}: leader.trajectory: {message}\n")


def test_run_refuses_an_unbounded_rate_before_anything_runs(capsys, tmp_path):
    out_dir = tmp_path / "run"
    code, out, err = run_cli(capsys, "run", PAPER_PATH, "--clock", "virtual", "--out",
                             str(out_dir), *_free_leader("leader.trajectory=sqrt(t)"))
    assert (code, out) == (2, "")
    assert err == (f"{PAPER_PATH}: leader.trajectory: has an unbounded rate |dz_0/dt| near "
                   "t = 0, but Assumption ass:leader needs a bounded one (got 'sqrt(t)')\n")
    assert not out_dir.exists()


def test_a_rate_bound_too_large_to_walk_is_refused(capsys):
    code, _, err = run_cli(capsys, "simulate", PAPER_PATH, "--set", "leader.max_rate=1e9")
    assert (code, err) == (2, f"{PAPER_PATH}: leader.max_rate: vbar_0 = 1e+09 allows up to "
                              "vbar_0 * horizon / c_0 = 3e+12 leader broadcasts "
                              "(eq:leader_dwell), at most 1e+07 (got 1000000000.0)\n")


@pytest.mark.parametrize("text, horizon", [("sqrt(t + 1e-6)", "2"),
                                           ("sqrt(2.000001 - t) - sqrt(2.000001)", "2")])
def test_a_trajectory_undefined_outside_the_horizon_simulates(capsys, text, horizon):
    # defined on [0, horizon] only: the crossing search must not probe outside
    code, out, err = run_cli(capsys, "simulate", PAPER_PATH,
                             *_free_leader(f"leader.trajectory={text}", f"horizon={horizon}"))
    assert (code, err) == (0, "")
    assert "all bounds held" in out


# -- duplicate keys -----------------------------------------------------------------

def test_a_duplicate_top_level_key_is_an_error(capsys, tmp_path):
    path = tmp_path / "dup.yaml"
    path.write_text((CONFIGS / "paper.yaml").read_text() + "horizon: 5.0\n")
    code, out, err = run_cli(capsys, "validate", str(path))
    assert (code, out, err) == (2, "", f"{path}: horizon: duplicate key at line 32, column 1 "
                                       "(first at line 6)\n")


def test_a_duplicate_nested_key_is_an_error(capsys, tmp_path):
    path = tmp_path / "dup.yaml"
    text = (CONFIGS / "paper.yaml").read_text()
    path.write_text(text.replace("  gain: 1.0\n", "  gain: 1.0\n  gain: 2.0\n"))
    code, out, err = run_cli(capsys, "validate", str(path))
    assert (code, out, err) == (2, "", f"{path}: defaults.gain: duplicate key at line 16, "
                                       "column 3 (first at line 15)\n")


def test_a_duplicate_key_in_a_flow_mapping_names_the_list_element(capsys, tmp_path):
    path = tmp_path / "dup.yaml"
    text = (CONFIGS / "paper.yaml").read_text()
    path.write_text(text.replace("{id: 4, z0: -2.0,", "{id: 4, z0: -2.0, z0: 0.0,"))
    code, out, err = run_cli(capsys, "validate", str(path))
    assert (code, out, err) == (2, "", f"{path}: followers[3].z0: duplicate key at line 22, "
                                       "column 23 (first at line 22)\n")


def test_the_first_duplicate_in_the_file_is_reported(capsys, tmp_path):
    path = tmp_path / "dup.yaml"
    text = (CONFIGS / "paper.yaml").read_text()
    text = text.replace("  gain: 1.0\n", "  gain: 1.0\n  gain: 2.0\n")
    text = text.replace("{id: 1, z0: 2.0,", "{id: 1, z0: 2.0, id: 7,")
    path.write_text(text)
    _, _, err = run_cli(capsys, "validate", str(path))
    assert err.startswith(f"{path}: defaults.gain: duplicate key at line 16")


def test_a_duplicate_key_in_a_set_value_is_an_error(capsys):
    code, _, err = run_cli(capsys, "validate", PAPER_PATH, "--set",
                           "defaults={rho_inf: 0.08, decay: 0.6, decay: 1}")
    assert (code, err) == (2, f"{PAPER_PATH}: --set defaults: duplicate key 'decay' in the "
                              "value (got 'defaults={rho_inf: 0.08, decay: 0.6, decay: 1}')\n")


def test_a_merge_key_may_be_overridden(capsys, tmp_path):
    # '<<: *defaults' then 'gain: 2.0' is YAML's way to override, not a duplicate
    raw = copy.deepcopy(PAPER)
    text = yaml.safe_dump(raw, sort_keys=False)
    text = text.replace("defaults:\n", "defaults: &d\n")
    text = text.replace("- id: 1\n", "- <<: *d\n  gain: 2.0\n  id: 1\n")
    path = tmp_path / "merge.yaml"
    path.write_text(text)
    code, out, err = run_cli(capsys, "validate", str(path))
    assert (code, err) == (0, ""), err
    from ppcnet.scenario import load
    assert load(path).follower[1].gain == 2.0


def test_yaml_nested_too_deeply_is_one_quick_line(capsys, tmp_path):
    path = tmp_path / "deep.yaml"
    path.write_text("name: " + "[" * 50000 + "]" * 50000 + "\n")    # quadratic in PyYAML
    t0 = time.perf_counter()
    code, _, err = run_cli(capsys, "validate", str(path))
    assert time.perf_counter() - t0 < 1.0
    assert (code, err) == (2, f"{path}: line 1, column 107: YAML syntax error: [ and {{ nested "
                              "more than 100 deep\n")
    path.write_text("name:\n" + "- " * 5000 + "x\n")
    code, _, err = run_cli(capsys, "validate", str(path))
    assert (code, err) == (2, f"{path}: YAML nested too deeply\n")


def test_a_billion_laughs_value_is_shown_quickly(capsys):
    # nine levels of nine aliases: 9^9 leaves if the message printed them all
    lines = ['&a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for prev, cur in zip("abcdefgh", "bcdefghi"):
        lines.append(f"&{cur} [" + ",".join([f"*{prev}"] * 9) + "]")
    t0 = time.perf_counter()
    code, _, err = run_cli(capsys, "validate", PAPER_PATH, "--set",
                           "followers[0].z0=[" + ", ".join(lines) + "]")
    assert time.perf_counter() - t0 < 1.0
    lol = "[" + ", ".join(["'lol'"] * 9) + "]"
    shown = ("[" + lol + ", [" + lol + ", " + lol)[:117] + "..."
    assert (code, err) == (2, f"{PAPER_PATH}: followers[0].z0: must be a number (got {shown})\n")
