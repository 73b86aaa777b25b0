"""Fuzzing the scenario input: hypothesis mutates configs/paper.yaml (values of
every type, missing and extra keys, trajectory expressions from the whitelist
grammar and junk, duplicated lines) and adds ``--set`` overrides. ``validate``
and ``certify`` each end with exit 0, or exit 2 and exactly one line on
stderr; never an exception, and each within 5 s."""

from __future__ import annotations

import copy
import os
import time

import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from ppcnet.cli import main
from tests.conftest import CONFIGS

PAPER = yaml.safe_load((CONFIGS / "paper.yaml").read_text())
SECONDS = 5.0


def _paths(node, prefix=()):
    """Every path into the paper's mapping, internal nodes included."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for k, v in enumerate(node):
            out += _paths(v, prefix + (k,))
    return out


PATHS = _paths(PAPER)


def _get(node, path):
    for part in path:
        node = node[part]
    return node


def _dotted(path) -> str:
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else part)
    return text


SET_PATHS = [_dotted(p) for p in PATHS] + [
    "followers[9].gain", "leader.x", "horizn", "a.b.c", "edges[0]", "followers[0].id.x", "[0]"]

SPECIAL_NUMBERS = [0, -1, 1, 0.0, -0.0, 1e308, -1e308, 1e-320, 5e-324, 1e15, 2**32, 2**63,
                   10**400, float("nan"), float("inf"), float("-inf"), 1e-9, 1e9]
VALUES = st.one_of(
    st.sampled_from(SPECIAL_NUMBERS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10**30, max_value=10**30),
    st.text(max_size=8),
    st.none(),
    st.booleans(),
    st.lists(st.one_of(st.floats(), st.integers(), st.text(max_size=3)), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)

NUMBER_TEXT = st.one_of(
    st.sampled_from(["0", "1", "2.5", "9", "10", "400", "1e400", "1e-320", "0.5", "1e308"]),
    st.floats(allow_nan=False, allow_infinity=False, min_value=0).map(repr),
    st.integers(min_value=0, max_value=10**20).map(str))
LEAF = st.one_of(st.just("t"), st.sampled_from(["pi", "e"]), NUMBER_TEXT)
ONE_ARG = ["sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "atan", "abs"]
EXPRESSIONS = st.recursive(LEAF, lambda sub: st.one_of(
    st.tuples(sub, st.sampled_from(["+", "-", "*", "/", "**", "^"]), sub).map(
        lambda x: f"({x[0]}){x[1]}({x[2]})" if x[0] != x[2] else f"{x[0]}{x[1]}{x[2]}"),
    st.tuples(st.sampled_from(["-", "+"]), sub).map("".join),
    st.tuples(st.sampled_from(ONE_ARG), sub).map(lambda x: f"{x[0]}({x[1]})"),
    st.tuples(st.sampled_from(["min", "max"]), sub, sub).map(lambda x: f"{x[0]}({x[1]}, {x[2]})"),
), max_leaves=12)
JUNK = st.one_of(st.text(max_size=20), st.sampled_from([
    "-" * 5000 + "t", "-" * 150 + "t", "(" * 200 + "t" + ")" * 200, "9**9**9*t", "1/0",
    "0**-1", "10**400*sin(t)", "__import__('os')", "t.real", "(lambda: 1)()", "sqrt(t)",
    "t^0.5", "tan(t)", "1/(t-1)", "x", "sin(t", "1_000*t", "0x10", "1j", "sin(t, 2)",
    "sin(t=1)", "exp(1000*t)", "exp(t)", "log(t)", "1e400*t", "t" * 1001, "\x00"]))
TRAJECTORIES = st.one_of(EXPRESSIONS, EXPRESSIONS, JUNK, VALUES)

YAML_TEXT = st.one_of(
    st.sampled_from([".nan", ".inf", "-.inf", "nan", "inf", "1e400", "-1", "0", "[1, 2]",
                     "{a: 1}", "{a: 1, a: 2}", "null", "'x'", "", "[", "sqrt(t)", "9**9**9*t",
                     "2", "0.5", "1e-320", "99999999999999", "true", "[[[[1]]]]", "&a [*a]"]),
    EXPRESSIONS, st.text(max_size=8))
OVERRIDES = st.lists(st.one_of(
    st.tuples(st.sampled_from(SET_PATHS), YAML_TEXT).map(lambda x: f"{x[0]}={x[1]}"),
    st.text(max_size=10)), max_size=3)

NUMBER_PATHS = [p for p in PATHS if isinstance(_get(PAPER, p), float) or p[-1] == "weight"]
#: a valid number of any magnitude, so that more scenarios reach certify
MAGNITUDES = st.one_of(st.floats(min_value=5e-324, max_value=1.7e308),
                       st.integers(-325, 308).map(lambda k: float(f"1e{k}")))

MUTATIONS = st.lists(st.one_of(
    st.tuples(st.just("set"), st.sampled_from(NUMBER_PATHS), MAGNITUDES),
    st.tuples(st.just("set"), st.sampled_from(NUMBER_PATHS), MAGNITUDES),
    st.tuples(st.just("set"), st.sampled_from(PATHS), VALUES),
    st.tuples(st.just("set"), st.just(("leader", "trajectory")), TRAJECTORIES),
    st.tuples(st.just("del"), st.sampled_from(PATHS), st.none()),
    st.tuples(st.just("add"), st.sampled_from([()] + PATHS), st.tuples(st.text(max_size=6),
                                                                       VALUES)),
), max_size=4)


def _mutate(raw, ops):
    for op, path, arg in ops:
        parent = raw
        try:
            for part in path[:-1] if op != "add" else path:
                parent = parent[part]
        except (KeyError, IndexError, TypeError):
            continue
        if op == "add":
            if isinstance(parent, dict):
                parent[arg[0]] = arg[1]
            continue
        last = path[-1]
        if isinstance(parent, dict) or (isinstance(parent, list) and isinstance(last, int)
                                        and last < len(parent)):
            if op == "set":
                parent[last] = arg
            elif op == "del" and (isinstance(parent, list) or last in parent):
                del parent[last]
    return raw


#: half the cases change one or two numbers only, so that many reach certify
CASES = st.one_of(
    st.tuples(st.lists(st.tuples(st.just("set"), st.sampled_from(NUMBER_PATHS), MAGNITUDES),
                       min_size=1, max_size=2), st.just([]), st.none()),
    st.tuples(MUTATIONS, OVERRIDES, st.one_of(st.none(), st.integers(0, 40))))


@settings(max_examples=int(os.environ.get("PPCNET_FUZZ_EXAMPLES", "150")), deadline=None,
          database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=CASES)
def test_every_scenario_is_accepted_or_one_line(tmp_path, capsys, case):
    ops, overrides, dup_line = case
    raw = _mutate(copy.deepcopy(PAPER), ops)
    text = yaml.safe_dump(raw, sort_keys=False)
    if dup_line is not None:                   # a line twice: duplicate keys, or a syntax error
        lines = text.splitlines(keepends=True)
        line = lines[dup_line % len(lines)]
        lines.insert(dup_line % len(lines), line)
        text = "".join(lines)
    path = tmp_path / "fuzz.yaml"
    path.write_text(text)
    sets = [f"--set={item}" for item in overrides]
    for command in ("validate", "certify"):
        t0 = time.perf_counter()
        code = main([command, str(path), *sets])
        elapsed = time.perf_counter() - t0
        out, err = capsys.readouterr()
        event(f"{command} exit {code}")
        assert elapsed < SECONDS, (command, text, sets, elapsed)
        assert code in (0, 2), (command, text, sets, code, err)
        if code == 0:
            assert err == "" and out
        else:
            assert out == "" and err.endswith("\n") and err.count("\n") == 1, (text, sets, err)


@pytest.mark.parametrize("text", ["-" * 5000 + "t", "9**9**9*t", "t" * 1001, "(" * 300 + "t"
                                  + ")" * 300, "1/0", "0**-1", "10**400*sin(t)"])
def test_the_issue_trajectories_are_quick(tmp_path, capsys, text):
    raw = copy.deepcopy(PAPER)
    raw["leader"]["trajectory"] = text
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump(raw))
    t0 = time.perf_counter()
    code = main(["validate", str(path)])
    assert time.perf_counter() - t0 < 1.0
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith(f"{path}: leader.trajectory: ")
