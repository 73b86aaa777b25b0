"""Hostile leader trajectories: float-only evaluation, caps on length and
depth, scalar and array evaluations that agree and never raise, a crossing
search that stays on [0, t_end], a rate estimate that finds unbounded rates."""

import math
import time

import numpy as np
import pytest

from ppcnet.flow import effective_threshold
from ppcnet.leader import (MAX_DEPTH, MAX_LENGTH, ExpressionError, LeaderTrajectory,
                           compile_expression, estimate, next_crossing)


@pytest.mark.parametrize("text, want", [
    ("1/0", math.inf), ("-1/0", -math.inf), ("0/0", math.nan), ("0**-1", math.inf),
    ("10**400", math.inf), ("9**9**9", math.inf), ("exp(1000)", math.inf),
    ("log(0)", -math.inf), ("log(-1)", math.nan), ("sqrt(-1)", math.nan),
    ("(-8)**(1/3)", math.nan), ("abs((-1)**0.5)", math.nan), ("sin(1e400)", math.nan),
    ("min(0/0, 1)", math.nan), ("max(1, 0/0)", math.nan), ("1" * 400, math.inf),
    ("min(1e400, 2)", 2.0), ("2**0.5", math.sqrt(2.0)),
])
def test_scalar_and_array_give_the_same_ieee_value_and_never_raise(text, want):
    scalar, array = compile_expression(text)
    for got in (scalar(0.5), float(array(np.array([0.5]))[0])):
        assert got == want or (math.isnan(want) and math.isnan(got))


def test_powers_are_float_powers_so_a_tower_is_quick():
    scalar, array = compile_expression("9**9**9*t")
    t0 = time.perf_counter()
    assert scalar(1.0) == math.inf
    assert np.all(array(np.linspace(0.1, 1, 5)) == math.inf)
    assert time.perf_counter() - t0 < 0.1


def test_a_domain_error_at_one_point_falls_back_to_the_ieee_value():
    traj = LeaderTrajectory("1/(t-1)", -10, 10, 1.0, False, False)
    assert traj(1.0) == math.inf and traj(0.0) == -1.0


def test_length_and_depth_are_capped():
    with pytest.raises(ExpressionError, match=f"is {MAX_LENGTH + 1} characters long, at most"):
        compile_expression("t" * (MAX_LENGTH + 1))
    compile_expression("-" * (MAX_DEPTH - 1) + "t")          # MAX_DEPTH deep: accepted
    with pytest.raises(ExpressionError, match=f"nested more than {MAX_DEPTH} deep"):
        compile_expression("-" * MAX_DEPTH + "t")
    with pytest.raises(ExpressionError, match=f"nested more than {MAX_DEPTH} deep"):
        compile_expression("1 + " + "sin(" * MAX_DEPTH + "t" + ")" * MAX_DEPTH)
    with pytest.raises(ExpressionError, match=f"nested more than {MAX_DEPTH} deep"):
        compile_expression("+".join(["t"] * (MAX_DEPTH + 1)))     # left-nested sums


@pytest.mark.parametrize("text, near", [("sqrt(t)", "0"), ("t^0.5", "0"), ("t**0.999", "0"),
                                         ("tan(t)", "1.571"), ("(t-1)/abs(t-1)", "1"),
                                         ("sqrt(abs(t-2))", "2")])
def test_an_unbounded_rate_is_found_and_named(text, near):
    with pytest.raises(ExpressionError, match=rf"unbounded rate \|dz_0/dt\| near t = {near}, "
                                              "but Assumption ass:leader needs a bounded one"):
        estimate(text, 30.0)


@pytest.mark.parametrize("text, rate", [
    ("tanh(1000*(t-1))", 1000.0),         # steeper than the grid resolves at first
    ("sin(0.5*t)", 0.5), ("sqrt(t + 1e-6)", 500.0), ("abs(t - 1)", 1.0), ("0.5", 0.0)])
def test_the_rate_estimate_is_refined_to_the_true_rate(text, rate):
    z_lo, z_hi, got, finite = estimate(text, 30.0)
    assert finite
    assert got == pytest.approx(rate, rel=1e-5, abs=1e-12)


def _recording(traj):
    seen = []
    f = traj._scalar

    def record(t):
        seen.append(t)
        return f(t)
    object.__setattr__(traj, "_scalar", record)
    return seen


@pytest.mark.parametrize("text, t_end, rate", [("sqrt(t + 1e-7)", 1.0, 1582.0),
                                               ("sqrt(1.0000001 - t)", 1.0, 1582.0),
                                               ("sin(0.5*t)", 30.0, 0.5)])
def test_the_crossing_search_evaluates_only_on_0_t_end(text, t_end, rate):
    # undefined just outside [0, t_end]: a probe outside would give nan
    traj = LeaderTrajectory(text, -10, 10, rate, False, False)
    seen = _recording(traj)
    c = effective_threshold(0.05)
    t, zhat, n = 0.0, traj(0.0), 0
    while True:
        nxt = next_crossing(traj, t, zhat, c, t_end)
        if nxt is None:
            break
        assert abs(abs(traj(nxt) - zhat) - c) < 1e-9
        t, zhat, n = nxt, traj(nxt), n + 1
    assert n > 10
    assert seen and min(seen) >= 0.0 and max(seen) <= t_end
