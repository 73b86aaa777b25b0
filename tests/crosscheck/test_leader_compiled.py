"""The compiled leader crossing search (_flowc.leader_crossing, the default
leader.next_crossing) against leader._py_next_crossing, which defines it:
the same crossing instants to the last bit, or the same None, or the same
error; on the bundled trajectories and on expressions that take the scalar
function's numpy path (division by zero, log of 0, sqrt of a negative
number, exp overflow, pow of non-finite values), which the program hands
back to the scalar function. And whole runs: the leader's broadcasts with
either search are the same."""

import math
import random
import struct

import pytest

from ppcnet import leader
from ppcnet.leader import LeaderTrajectory, _py_next_crossing
from ppcnet.scenario import load
from ppcnet.testing import virtual_run
from tests.conftest import CONFIGS

pytestmark = pytest.mark.skipif(leader._c_crossing is None,
                                reason="the compiled crossing search is not built here")

#: (expression, max_rate): every operation and function of the whitelist
PLAIN = [("sin(0.5*t)", 0.5), ("0.8*sin(0.4*t) + 0.3*cos(0.9*t)", 0.6),
         ("0.707491*sin(0.638973*t + 4.79894)", 0.46), ("tanh(t - 3) + atan(0.1*t)", 1.2),
         ("exp(-0.2*t)*cos(t)", 1.3), ("log(t + 1)", 1.0), ("sqrt(t + 1)/2", 0.3),
         ("abs(t - 2.5)", 1.0), ("min(sin(t), cos(t))", 1.0), ("max(sin(t), -0.5)", 1.0),
         ("-t + +t*0.5", 0.5), ("(t + 1)**0.5 - 2**(-t)", 1.5), ("tan(0.1*t)", 0.5),
         ("t^2/50", 0.4), ("pi*sin(e*t)/10", 0.9), ("1/(t + 2)", 0.25), ("0.1*t", 0.1)]
#: expressions the scalar function evaluates through numpy at some points
FALLBACK = [("log(t)", 1.0), ("log(t - 1)", 1.0), ("1/(t - t)", 1.0), ("sqrt(t - 1)", 1.0),
            ("exp(100*t)", 5.0), ("(t - 2)**0.5", 1.0), ("(0*t)**(-1) + t", 1.0),
            ("min(t, 1/(0*t))", 1.0), ("atan(exp(1000*(t - 2)))", 5.0),
            ("sin(exp(800*t))", 5.0), ("9**9**9*t", 1.0)]
#: non-finite values without an error (Python gives inf and nan for these)
PLAIN.append(("t*(1e308*1e308 - 1e308*1e308)", 1.0))
#: trajectories that never cross (nan everywhere; inf, so |z_0 - zhat| is nan)
NEVER = ("t*(1e308*1e308 - 1e308*1e308)", "(0*t)**(-1) + t", "1/(t - t)", "9**9**9*t")


def traj(text: str, rate: float) -> LeaderTrajectory:
    return LeaderTrajectory(text, -10.0, 10.0, rate, False, False)


def bits(x):
    return None if x is None else struct.pack("<d", x)


def outcome(search, tr, *args):
    try:
        return bits(search(tr, *args))
    except Exception as exc:         # noqa: BLE001 - the same error is part of the contract
        return type(exc).__name__


def calls(rng: random.Random, tr: LeaderTrajectory, n: int):
    """(t_from, zhat, c_eff, t_end) of the kinds the cores make, and wilder ones."""
    # at most some 2000 steps of the walk (c_eff / (4 max_rate) each), 200 where numpy
    # evaluates (the Python search is slow)
    steps = 200 if any(tr.text == text for text, _ in FALLBACK) else 2000
    for _ in range(n):
        t_end = rng.choice([1.0, 5.0, 10.0, 30.0, rng.uniform(0.5, 50.0)])
        t_from = rng.choice([0.0, rng.uniform(0.0, t_end), t_end])
        z = tr(t_from)
        zhat = z if rng.random() < 0.7 or not math.isfinite(z) else z + rng.uniform(-0.05, 0.05)
        c_eff = rng.choice([0.01 * (1 - 1e-9), 10 ** rng.uniform(-4, 0), rng.uniform(0.001, 2.0)])
        c_eff = max(c_eff, 4 * tr.max_rate * (t_end - t_from) / steps)
        yield t_from, zhat, c_eff, t_end


@pytest.mark.parametrize("text,rate", PLAIN + FALLBACK)
def test_the_same_crossings_bit_for_bit(text, rate):
    tr = traj(text, rate)
    rng = random.Random(text)
    found = 0
    for args in calls(rng, tr, 40):
        want = outcome(_py_next_crossing, tr, *args)
        assert outcome(leader.next_crossing, tr, *args) == want, (text, args)
        found += isinstance(want, bytes)
    assert found > 0 or text in NEVER                        # the searches found crossings


def test_a_walk_of_crossings_as_a_leader_makes_them():
    """Crossing after crossing, each from the last (LeaderCore._plan)."""
    for text, rate in PLAIN[:6]:
        tr = traj(text, rate)
        t, n = 0.0, 0
        while True:
            zhat = tr(t)
            want = _py_next_crossing(tr, t, zhat, 0.01 * (1 - 1e-9), 30.0)
            assert bits(leader.next_crossing(tr, t, zhat, 0.01 * (1 - 1e-9), 30.0)) == bits(want)
            if want is None:
                break
            t, n = want, n + 1
        assert n > 50, text


def test_the_points_handed_back_are_the_scalar_functions():
    """The fallback expressions do reach the scalar function; the plain ones never do."""
    def counted(tr):
        seen = []

        def scalar(t):
            seen.append(t)
            return tr(t)
        return seen, scalar
    for text, rate in PLAIN + FALLBACK:
        tr = traj(text, rate)
        seen, scalar = counted(tr)
        for t_from, zhat, c_eff, t_end in calls(random.Random(text), tr, 15):
            got = leader._c_crossing(*tr._program, scalar, rate, t_from, zhat, c_eff, t_end)
            assert bits(got) == bits(_py_next_crossing(tr, t_from, zhat, c_eff, t_end))
        assert bool(seen) == ((text, rate) in FALLBACK), text


def test_errors_are_the_same():
    # a constant beyond the threshold with a declared rate: Illinois divides by zero
    tr = traj("5 + 0*t", 1.0)
    for search in (_py_next_crossing, leader.next_crossing):
        with pytest.raises(ZeroDivisionError):
            search(tr, 0.0, 0.0, 1.0, 10.0)
    assert leader.next_crossing(traj("t", 0.0), 0.0, 0.0, 0.01, 1.0) is None   # no rate: None

    def broken(t):
        raise RuntimeError("no value")
    ops, values = traj("log(t)", 1.0)._program
    with pytest.raises(RuntimeError, match="no value"):
        leader._c_crossing(ops, values, broken, 1.0, 0.0, 0.0, 0.1, 1.0)
    for bad in [(b"\x03", values), (b"\x00\x00", b""), (b"\x01", b""), (b"\xff", b""),
                (ops, values + b"\x00" * 8)]:
        with pytest.raises(ValueError, match="not a trajectory's program"):
            leader._c_crossing(*bad, math.sin, 1.0, 0.0, 0.0, 0.1, 1.0)
    with pytest.raises(TypeError):
        leader._c_crossing("t", b"", math.sin, 1.0, 0.0, 0.0, 0.1, 1.0)
    with pytest.raises(TypeError):
        leader._c_crossing(ops, values, math.sin, "1", 0.0, 0.0, 0.1, 1.0)


def test_a_deep_program_is_evaluated_off_the_small_stack():
    text = "+".join(["sin(t)"] * 80)                 # 80 values on the stack at the end
    tr = traj(text, 80.0)
    assert bits(leader.next_crossing(tr, 0.0, 0.0, 0.5, 10.0)) == \
        bits(_py_next_crossing(tr, 0.0, 0.0, 0.5, 10.0))


@pytest.mark.parametrize("name", ["paper.yaml", "hetero.yaml", "cycle.yaml"])
def test_whole_runs_broadcast_the_same(name, monkeypatch):
    sc = load(CONFIGS / name)
    _, compiled, _ = virtual_run(sc)
    import ppcnet.node
    monkeypatch.setattr(ppcnet.node, "next_crossing", _py_next_crossing)
    _, python, _ = virtual_run(sc)
    lead = [b for b in compiled.broadcasts if b.node == 0]
    assert len(lead) > 10
    assert repr(list(compiled.broadcasts)) == repr(list(python.broadcasts))
