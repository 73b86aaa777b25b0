"""The leader trajectory z_0(t): a safe arithmetic expression of t, its bounds
and rate (Assumption ass:leader), and the exact location of its trigger
crossings (eq:trigger_rule for q = 0).

Expressions are parsed with :mod:`ast` and checked against a whitelist
(numbers, t, pi, e, + - * / **, and the functions in ``FUNCTIONS``) before
being compiled; nothing else can run. An expression is at most
``MAX_LENGTH`` characters and ``MAX_DEPTH`` nodes deep, and it is evaluated
in floating point only: every number is a float, so ``9**9**9`` is an
overflow, not a big-integer computation.

Both evaluations follow IEEE arithmetic and agree on what is an error:
the array function (numpy, all constants ``np.float64``) never raises and
gives inf or nan; the scalar function (``math``, for speed) falls back to
the array function at the point where Python raises (``1/0``, ``0**-1``,
``exp(1000)``, ``sqrt(-1)``), so it gives the same inf or nan and never
raises either. A validated trajectory is finite on its whole grid; where
it is used (``estimate``) a non-finite value is the error.
"""

from __future__ import annotations

import ast
import math
import struct
from dataclasses import dataclass

import numpy as np

from .roots import bracketed_root, sign_change

try:  # the compiled crossing search (setup.py); next_crossing below defines it
    from ._flowc import leader_crossing as _c_crossing
except ImportError:  # pragma: no cover - exercised where no compiler is available
    _c_crossing = None

FUNCTIONS = ("sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "atan", "abs", "min", "max")
CONSTANTS = {"pi": math.pi, "e": math.e}
#: the longest expression accepted, in characters
MAX_LENGTH = 1000
#: the deepest nesting of operations accepted (``-(-(-t))`` is 4 deep)
MAX_DEPTH = 100


def _min(a, b):
    """min that propagates nan either side, like np.minimum."""
    return a if a <= b else b if b < a else math.nan


def _max(a, b):
    return a if a >= b else b if b > a else math.nan


_SCALAR_NS = {name: getattr(math, name) for name in FUNCTIONS if hasattr(math, name)}
_SCALAR_NS.update(abs=abs, min=_min, max=_max, _pow=math.pow, **CONSTANTS)
_ARRAY_NS = {"sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log,
             "sqrt": np.sqrt, "tanh": np.tanh, "atan": np.arctan, "abs": np.abs,
             "min": np.minimum, "max": np.maximum, "_pow": np.power,
             **{k: np.float64(v) for k, v in CONSTANTS.items()}}
_BINOPS = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow)


class ExpressionError(ValueError):
    pass


def _depth(tree: ast.AST) -> int:
    """The nesting depth of the expression nodes in ``tree``, found without
    recursion (so that a deep tree cannot exhaust the stack here)."""
    deepest = 0
    todo = [(tree, 0)]
    while todo:
        node, depth = todo.pop()
        if isinstance(node, ast.expr):
            depth += 1
            if depth > deepest:
                deepest = depth
                if deepest > MAX_DEPTH:
                    break
        todo.extend((child, depth) for child in ast.iter_child_nodes(node))
    return deepest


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


class _Floats(ast.NodeTransformer):
    """Every number becomes a float named ``_k<i>`` (bound per evaluation:
    a Python float for the scalar function, ``np.float64`` for the array
    one) and every ``a ** b`` becomes ``_pow(a, b)`` (``math.pow``, which
    raises instead of returning a complex number, or ``np.power``)."""

    def __init__(self):
        self.numbers: list[float] = []

    def visit_Constant(self, node: ast.Constant) -> ast.AST:
        try:
            value = float(node.value)
        except OverflowError:            # an integer literal beyond the float range
            value = math.inf
        self.numbers.append(value)
        return ast.copy_location(ast.Name(f"_k{len(self.numbers) - 1}", ast.Load()), node)

    def visit_BinOp(self, node: ast.BinOp) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.op, ast.Pow):
            return ast.copy_location(
                ast.Call(ast.Name("_pow", ast.Load()), [node.left, node.right], []), node)
        return node


def compile_expression(text: str):
    """Parse and whitelist ``text``; returns (scalar function, array function).

    Neither function raises: see the module docstring."""
    return _compile(text)[:2]


def _compile(text: str):
    """compile_expression's two functions and the expression as a program
    for the compiled crossing search (``_program``)."""
    if not isinstance(text, str) or not text.strip():
        raise ExpressionError("must be a non-empty expression in t")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"is {len(text)} characters long, at most {MAX_LENGTH}")
    too_deep = f"is nested more than {MAX_DEPTH} deep"
    try:
        tree = ast.parse(text.strip().replace("^", "**"), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"syntax error: {exc.msg}") from None
    except (RecursionError, MemoryError):
        raise ExpressionError(too_deep) from None
    except ValueError as exc:          # e.g. a null byte
        raise ExpressionError(f"syntax error: {exc}") from None
    if _depth(tree) > MAX_DEPTH:
        raise ExpressionError(too_deep)
    _check(tree)
    floats = _Floats()
    body = floats.visit(tree.body)
    lam = ast.Expression(ast.Lambda(
        args=ast.arguments(posonlyargs=[], args=[ast.arg("t")], kwonlyargs=[], kw_defaults=[],
                           defaults=[]),
        body=body))
    code = compile(ast.fix_missing_locations(lam), "<trajectory>", "eval")
    names = {f"_k{i}": v for i, v in enumerate(floats.numbers)}
    # the AST is whitelisted above: only numbers, t, pi, e and FUNCTIONS can appear
    scalar_fn = eval(code, {"__builtins__": {}, **_SCALAR_NS, **names})  # noqa: S307
    array_fn = eval(code, {"__builtins__": {}, **_ARRAY_NS,  # noqa: S307
                           **{k: np.float64(v) for k, v in names.items()}})

    def array(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        with np.errstate(all="ignore"):
            v = array_fn(t)
        return np.broadcast_to(np.asarray(v, dtype=float), np.shape(t)).copy()

    def scalar(t: float) -> float:
        try:
            return float(scalar_fn(t))
        except (ArithmeticError, ValueError, TypeError):
            # 1/0, 0**-1, exp(1000), sqrt(-1)...: the IEEE value numpy gives
            return float(array(t))

    return scalar, array, _program(body, floats.numbers)


#: the compiled evaluator's operations (_flowc.c's OP_*, in this order): t, a number,
#: unary minus, the binary operations, the functions of one argument, min and max
_OPS = {name: k for k, name in enumerate(
    ("t", "number", "neg", "add", "sub", "mul", "div", "pow",
     "sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "atan", "abs", "min", "max"))}
_BINOP_NAMES = {ast.Add: "add", ast.Sub: "sub", ast.Mult: "mul", ast.Div: "div"}


def _program(body: ast.AST, numbers: list[float]) -> tuple[bytes, bytes]:
    """The expression ``body`` (after _Floats) in postfix: (operations, one byte
    each; the numbers they push, as doubles). The compiled evaluator computes
    what the scalar function computes, operation for operation, and hands
    back to it every point where that would raise (see _flowc.c)."""
    ops, values = bytearray(), []

    def emit(node: ast.AST) -> None:       # at most MAX_DEPTH deep (checked before)
        if isinstance(node, ast.Name):
            if node.id == "t":
                ops.append(_OPS["t"])
            else:                                      # _k<i>, pi, e
                ops.append(_OPS["number"])
                values.append(numbers[int(node.id[2:])] if node.id.startswith("_k")
                              else CONSTANTS[node.id])
        elif isinstance(node, ast.UnaryOp):
            emit(node.operand)
            if isinstance(node.op, ast.USub):
                ops.append(_OPS["neg"])                # (+x is x)
        elif isinstance(node, ast.BinOp):
            emit(node.left)
            emit(node.right)
            ops.append(_OPS[_BINOP_NAMES[type(node.op)]])
        else:                                          # a call: FUNCTIONS or _pow
            for arg in node.args:
                emit(arg)
            ops.append(_OPS["pow" if node.func.id == "_pow" else node.func.id])
    emit(body)
    return bytes(ops), struct.pack(f"={len(values)}d", *values)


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
        scalar, array, program = _compile(self.text)
        object.__setattr__(self, "_scalar", scalar)
        object.__setattr__(self, "_array", array)
        object.__setattr__(self, "_program", program)

    def __call__(self, t: float) -> float:
        return self._scalar(t)  # type: ignore[attr-defined]

    def values(self, t: np.ndarray) -> np.ndarray:
        return self._array(t)  # type: ignore[attr-defined]


#: rate refinement (see ``estimate``): rounds, cells per round, and the
#: relative growth below which the estimate has converged
REFINE_ROUNDS = 4
REFINE_CELLS = 300
REFINE_GROWTH = 1e-3


def _quotients(t: np.ndarray, z: np.ndarray) -> np.ndarray:
    dt = np.diff(t)
    with np.errstate(all="ignore"):
        q = np.abs(np.diff(z)) / dt
    return np.where(dt > 0, q, 0.0)


def estimate(text: str, horizon: float, n: int = 200_001):
    """Dense estimate of (min, max, max |dz/dt|, finite) of z_0 on [0, horizon].

    The rate is taken from difference quotients on the grid (exactly 0 for a
    constant), which resolves any trajectory whose features are wider than
    horizon / n. It is then refined around the steepest cell: the three
    cells there are cut into ``REFINE_CELLS``, up to ``REFINE_ROUNDS``
    times, following the steepest new cell. The estimate of a trajectory
    that is continuously differentiable (Assumption ass:leader) stops
    growing after a round or two; if it still grows by more than
    ``REFINE_GROWTH`` after the last round (cells 10^8 times narrower than
    the grid's), the rate is unbounded, as for ``sqrt(t)`` at t = 0, a pole
    of ``tan(t)`` or a jump, and ``ExpressionError`` says so. Such a
    trajectory has no vbar_0: the crossing search (``next_crossing``) and
    the leader's dwell time tau_0 = c_0 / vbar_0 (eq:leader_dwell) would
    rest on a rate the trajectory exceeds.
    """
    _, array = compile_expression(text)
    t = np.linspace(0.0, horizon, n)
    z = array(t)
    if not bool(np.all(np.isfinite(z))):
        return math.nan, math.nan, math.nan, False
    if n < 2 or not horizon > 0:
        return float(z.min()), float(z.max()), 0.0, True
    q = _quotients(t, z)
    k = int(np.argmax(q))
    rate = float(q[k])
    lo, hi = t[max(k - 1, 0)], t[min(k + 2, n - 1)]
    for _ in range(REFINE_ROUNDS):
        if not math.isfinite(rate):
            break
        tt = np.linspace(lo, hi, REFINE_CELLS + 1)
        zz = array(tt)
        if not bool(np.all(np.isfinite(zz))):
            return math.nan, math.nan, math.nan, False
        qq = _quotients(tt, zz)
        j = int(np.argmax(qq))
        new = float(qq[j])
        lo, hi = tt[max(j - 1, 0)], tt[min(j + 2, REFINE_CELLS)]
        if not new > rate * (1.0 + REFINE_GROWTH):
            rate = max(rate, new)
            break
        rate = new
    else:
        rate = math.inf
    if not math.isfinite(rate):
        where = float(t[int(np.argmin(np.abs(t - (lo + 0.5 * (hi - lo)))))])   # (no overflow)
        raise ExpressionError(f"has an unbounded rate |dz_0/dt| near t = {where:.4g}, but "
                              "Assumption ass:leader needs a bounded one")
    return float(z.min()), float(z.max()), rate, True


def _py_next_crossing(traj: LeaderTrajectory, t_from: float, zhat: float, c_eff: float,
                      t_end: float) -> float | None:
    """First t in (t_from, t_end] with |z_0(t) - zhat| >= c_eff, or None.

    The search walks intervals of width c_eff / (4 vbar_0), across which z_0
    moves by at most a quarter of the threshold (vbar_0 bounds the rate,
    checked at load in scenario.py). In each interval the maximum of
    |z_0 - zhat| lies at an end or at an extremum of z_0 (a sign change of
    dz_0/dt, located by bisection), so tangential contacts are found too.

    z_0 is evaluated on [0, t_end] only, where it was validated: the
    derivative probe is a central difference inside, one-sided at 0 and at
    t_end (``sqrt(t + 1e-6)`` is not defined at t = -1e-6).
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
        return f(min(t + delta, t_end)) - f(max(t - delta, 0.0))

    width = max(0.25 * c_eff / v, 4.0 * math.ulp(span))   # a + width > a on [0, t_end]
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


def _compiled_next_crossing(traj: LeaderTrajectory, t_from: float, zhat: float, c_eff: float,
                            t_end: float) -> float | None:
    """_py_next_crossing, compiled (_flowc.leader_crossing): the same walk,
    bisection and Illinois steps, with z_0 evaluated from the trajectory's
    program, and by its scalar function at any point where that function
    would take numpy's path (a division by zero, a math function at or to
    a non-finite value)."""
    ops, values = traj._program  # type: ignore[attr-defined]
    return _c_crossing(ops, values, traj._scalar, traj.max_rate,  # type: ignore[attr-defined]
                       t_from, zhat, c_eff, t_end)


#: next_crossing(traj, t_from, zhat, c_eff, t_end): compiled when the kernel is
#: built (it computes what _py_next_crossing computes, bit for bit:
#: tests/crosscheck/test_leader_compiled.py), else the Python one.
next_crossing = _compiled_next_crossing if _c_crossing is not None else _py_next_crossing
