"""The leader trajectory z_0(t): a safe arithmetic expression of t, its bounds
and rate (Assumption ass:leader), and the exact location of its trigger
crossings (eq:trigger_rule for q = 0).

Expressions are parsed with :mod:`ast` and checked against a whitelist
(numbers, t, pi, e, + - * / **, and the functions in ``FUNCTIONS``) before
being compiled; nothing else can run.
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass

import numpy as np

from .roots import bracketed_root, sign_change

FUNCTIONS = ("sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "atan", "abs", "min", "max")
CONSTANTS = {"pi": math.pi, "e": math.e}

_SCALAR_NS = {name: getattr(math, name) for name in FUNCTIONS if hasattr(math, name)}
_SCALAR_NS.update(abs=abs, min=min, max=max, **CONSTANTS)
_ARRAY_NS = {"sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log,
             "sqrt": np.sqrt, "tanh": np.tanh, "atan": np.arctan, "abs": np.abs,
             "min": np.minimum, "max": np.maximum, **CONSTANTS}
_BINOPS = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow)


class ExpressionError(ValueError):
    pass


def _check(node: ast.AST) -> None:
    if isinstance(node, ast.Expression):
        _check(node.body)
    elif isinstance(node, ast.BinOp) and isinstance(node.op, _BINOPS):
        _check(node.left)
        _check(node.right)
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
        _check(node.operand)
    elif isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise ExpressionError(f"only numbers are allowed, not {node.value!r}")
    elif isinstance(node, ast.Name):
        if node.id != "t" and node.id not in CONSTANTS:
            raise ExpressionError(f"unknown name '{node.id}'")
    elif isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            raise ExpressionError(f"unknown function '{ast.unparse(node.func)}'")
        if node.keywords:
            raise ExpressionError("functions take no keyword arguments")
        want = 2 if node.func.id in ("min", "max") else 1
        if len(node.args) != want:
            raise ExpressionError(f"{node.func.id}() takes {want} argument(s)")
        for arg in node.args:
            _check(arg)
    else:
        raise ExpressionError(f"'{ast.unparse(node)}' is not allowed")


def compile_expression(text: str):
    """Parse and whitelist ``text``; returns (scalar function, array function)."""
    if not isinstance(text, str) or not text.strip():
        raise ExpressionError("must be a non-empty expression in t")
    try:
        tree = ast.parse(text.strip().replace("^", "**"), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"syntax error: {exc.msg}") from None
    _check(tree)
    lam = ast.Expression(ast.Lambda(
        args=ast.arguments(posonlyargs=[], args=[ast.arg("t")], kwonlyargs=[], kw_defaults=[],
                           defaults=[]),
        body=tree.body))
    code = compile(ast.fix_missing_locations(lam), "<trajectory>", "eval")
    # the AST is whitelisted above: only numbers, t, pi, e and FUNCTIONS can appear
    scalar_fn = eval(code, {"__builtins__": {}, **_SCALAR_NS})  # noqa: S307
    array_fn = eval(code, {"__builtins__": {}, **_ARRAY_NS})  # noqa: S307

    def scalar(t: float) -> float:
        return float(scalar_fn(t))

    def array(t: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            v = array_fn(t)
        return np.broadcast_to(np.asarray(v, dtype=float), np.shape(t)).copy()

    return scalar, array


@dataclass(frozen=True)
class LeaderTrajectory:
    """z_0(t) with its bounds [z_min, z_max] and rate bound vbar_0."""

    text: str
    z_min: float
    z_max: float
    max_rate: float
    bounds_estimated: bool
    rate_estimated: bool

    def __post_init__(self):
        scalar, array = compile_expression(self.text)
        object.__setattr__(self, "_scalar", scalar)
        object.__setattr__(self, "_array", array)

    def __call__(self, t: float) -> float:
        return self._scalar(t)  # type: ignore[attr-defined]

    def values(self, t: np.ndarray) -> np.ndarray:
        return self._array(t)  # type: ignore[attr-defined]


def estimate(text: str, horizon: float, n: int = 200_001):
    """Dense estimate of (min, max, max |dz/dt|, finite) of z_0 on [0, horizon].

    The rate is taken from difference quotients on the grid (exactly 0 for a
    constant), which resolves
    any trajectory whose features are wider than horizon / n.
    """
    _, array = compile_expression(text)
    t = np.linspace(0.0, horizon, n)
    z = array(t)
    finite = bool(np.all(np.isfinite(z)))
    if not finite:
        return math.nan, math.nan, math.nan, False
    rate = float(np.max(np.abs(np.diff(z) / np.diff(t)))) if n > 1 and horizon > 0 else 0.0
    return float(z.min()), float(z.max()), rate, True


def next_crossing(traj: LeaderTrajectory, t_from: float, zhat: float, c_eff: float,
                  t_end: float) -> float | None:
    """First t in (t_from, t_end] with |z_0(t) - zhat| >= c_eff, or None.

    The search walks intervals of width c_eff / (4 vbar_0), across which z_0
    moves by at most a quarter of the threshold (vbar_0 bounds the rate,
    checked at load in scenario.py). In each interval the maximum of
    |z_0 - zhat| lies at an end or at an extremum of z_0 (a sign change of
    dz_0/dt, located by bisection), so tangential contacts are found too.
    """
    v = traj.max_rate
    if v <= 0.0:
        return None           # a constant leader never drifts from its sample
    f = traj._scalar  # type: ignore[attr-defined]
    span = max(1.0, abs(t_end))
    delta = 1e-6 * span

    def g(t: float) -> float:
        return abs(f(t) - zhat)

    def d(t: float) -> float:
        return f(t + delta) - f(t - delta)

    width = 0.25 * c_eff / v
    a = t_from
    da = d(a)
    while a < t_end:
        b = min(a + width, t_end)
        db = d(b)
        hit, g_hit = b, g(b)
        if g_hit < c_eff and da * db < 0.0:          # an extremum of z_0 inside
            hit = sign_change(d, a, b, da, 1e-13 * span)
            g_hit = g(hit)
        if g_hit >= c_eff:
            return bracketed_root(lambda t: g(t) - c_eff, a, hit, g(a) - c_eff, g_hit - c_eff,
                                  1e-16 * (c_eff + 1.0), 1e-15 * max(1.0, abs(hit)))
        a, da = b, db
    return None
