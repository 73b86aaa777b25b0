import math

import numpy as np
import pytest

from ppcnet.flow import effective_threshold
from ppcnet.leader import ExpressionError, LeaderTrajectory, compile_expression, next_crossing


@pytest.mark.parametrize("text, t, want", [
    ("sin(0.5*t)", 1.0, math.sin(0.5)),
    ("2*t**2 - 3", 2.0, 5.0),
    ("max(t, 1) + min(t, -1) + abs(-t)", 0.5, 1.0 - 1.0 + 0.5),
    ("exp(-t) * cos(pi*t) + sqrt(t) + log(e) + tanh(t) + atan(t) + tan(t)", 0.3,
     math.exp(-0.3) * math.cos(math.pi * 0.3) + math.sqrt(0.3) + 1 + math.tanh(0.3)
     + math.atan(0.3) + math.tan(0.3)),
    ("-t^2", 3.0, -9.0),
])
def test_expressions_evaluate_like_python(text, t, want):
    scalar, array = compile_expression(text)
    assert math.isclose(scalar(t), want, rel_tol=1e-12)
    assert math.isclose(array(np.array([t]))[0], want, rel_tol=1e-12)


def test_a_constant_expression_broadcasts_over_arrays():
    _, array = compile_expression("0.5")
    assert array(np.zeros(4)).tolist() == [0.5] * 4


@pytest.mark.parametrize("text, message", [
    ("__import__('os').system('true')", "unknown function"),
    ("t.real", "not allowed"),
    ("(lambda: 1)()", "unknown function"),
    ("x + 1", "unknown name 'x'"),
    ("sin(t, 2)", "takes 1 argument"),
    ("'a'", "only numbers"),
    ("sin(", "syntax error"),
    ("t if t else 1", "not allowed"),
    ("[t]", "not allowed"),
    ("", "non-empty"),
])
def test_anything_but_arithmetic_is_rejected(text, message):
    with pytest.raises(ExpressionError, match=message):
        compile_expression(text)


def _first_crossing_by_brute_force(f, zhat, c, t0, t1, n=2_000_001):
    t = np.linspace(t0, t1, n)
    hit = np.nonzero(np.abs(f(t) - zhat) >= c)[0]
    return t[hit[0]] if hit.size else None


@pytest.mark.parametrize("text, zhat, t_from", [
    ("sin(0.5*t)", 0.0, 0.0),
    ("sin(0.5*t)", 0.5, 1.0),
    ("0.3*sin(3*t) + 0.2*cos(7*t)", 0.2, 0.0),
])
def test_leader_crossings_match_a_dense_scan(text, zhat, t_from):
    _, array = compile_expression(text)
    grid = np.linspace(0, 10, 100001)
    rate = float(np.max(np.abs(np.gradient(array(grid), grid)))) * 1.01
    traj = LeaderTrajectory(text, -2, 2, rate, False, False)
    c = 0.05
    got = next_crossing(traj, t_from, zhat, effective_threshold(c), 10.0)
    want = _first_crossing_by_brute_force(array, zhat, effective_threshold(c), t_from, 10.0)
    assert got is not None and want is not None
    assert abs(got - want) < 1e-5
    assert abs(abs(traj(got) - zhat) - effective_threshold(c)) < 1e-12


def test_a_tangential_contact_with_the_threshold_fires():
    # z_0 = sin(0.5 t) touches 1 at t = pi: from zhat = 0.99 with c = 0.01 the
    # contact is exactly tangential and fires (>= in eq:trigger_rule).
    traj = LeaderTrajectory("sin(0.5*t)", -1, 1, 0.5, False, False)
    t_from = 2 * math.asin(0.99)
    t = next_crossing(traj, t_from, 0.99, effective_threshold(0.01), 10.0)
    assert t is not None and abs(t - math.pi) < 1e-4


def test_a_constant_leader_never_fires():
    traj = LeaderTrajectory("0.5", 0.5, 0.5, 0.0, False, False)
    assert next_crossing(traj, 0.0, 0.5, 0.01, 100.0) is None
