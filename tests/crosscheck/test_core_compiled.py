"""The compiled follower core (_corec.c, node_compiled.py) against
node.FollowerCore, which defines it: driven the same way, they give the same
broadcasts, aggregate updates, telemetry rows and faults to the last bit.
Checked through whole virtual-clock runs (every bundled scenario, ideal and
over a link model, generated fleets of every topology, forged samples that
break the barrier) and by driving one core directly with the calls a driver
makes (receptions with sequence gaps, unknown senders, several samples of
one sender, a rejoined core, look-ahead changes, the errors)."""

import math
import random
from array import array

import numpy as np
import pytest

from ppcnet import generate, node_compiled
from ppcnet.flow import StepError
from ppcnet.messages import encode_broadcast
from ppcnet.node import FollowerCore, Sample, build_cores
from ppcnet.scenario import from_dict, load
from ppcnet.testing import virtual_run
from ppcnet.trace import Broadcast
from ppcnet.transport.latency import LinkModel
from tests.conftest import CONFIGS

pytestmark = pytest.mark.skipif(not node_compiled.available(),
                                reason="the compiled core is not built here")


def outcome(sc, **kw):
    """Everything a virtual run gives that the cores decide, as bytes and reprs."""
    agents, monitor, summary = virtual_run(sc, **kw)
    summary.pop("wall_time")
    cores = {q: (repr(a.core.receptions), repr(a.core.faults), a.core.seq, a.core.zhat)
             for q, a in agents.items() if q}
    return (repr(list(monitor.broadcasts)), repr(monitor.receptions),
            monitor.grid.data.tobytes(), monitor.grid.have.tobytes(), repr(summary), cores)


def assert_same_run(sc, **kw):
    py, c = outcome(sc, compiled=False, **kw), outcome(sc, compiled=True, **kw)
    for name, a, b in zip(("broadcasts", "receptions", "telemetry", "telemetry rows",
                           "summary", "cores"), py, c):
        assert a == b, f"{sc.name}: the compiled core's {name} differ"


def test_the_agents_cores_are_compiled(paper):
    agents, _, _ = virtual_run(paper)
    kinds = {q: type(a.core).__name__ for q, a in agents.items()}
    assert kinds == {0: "LeaderCore", **{i: "CompiledFollowerCore" for i in paper.graph.ids}}
    agents, _, _ = virtual_run(paper, compiled=False)
    assert {type(a.core).__name__ for q, a in agents.items() if q} == {"FollowerCore"}


@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIGS.glob("*.yaml")))
@pytest.mark.parametrize("link", [None, LinkModel(0.01, 0.005, 0.02)], ids=["ideal", "link"])
def test_every_bundled_scenario(name, link):
    overrides = ["horizon=2"] if name == "fleet200" else []
    assert_same_run(load(CONFIGS / f"{name}.yaml", overrides), link=link)


@pytest.mark.parametrize("topology", generate.TOPOLOGIES)
def test_generated_fleets(topology):
    sc = from_dict(generate.scenario(30, topology, seed=3, extra_edges=2, horizon=3.0),
                   f"gen-{topology}")
    assert_same_run(sc, link=LinkModel(0.004, 0.004, 0.05), seed=2)


def test_forged_samples_that_break_the_barrier(paper):
    forged = [(5.0 + 0.01 * k, "ppcnet/test/bcast/1", encode_broadcast(Broadcast(5.0, 1, 5.0, 10**6 + k)))
              for k in range(20)]
    assert_same_run(paper, injections=forged)
    agents, _, summary = virtual_run(paper, injections=forged)
    assert summary["barrier_faults"]["total"] == 2          # the fault path ran, compiled


# -- one core, driven directly --------------------------------------------------------------

def pair(sc, fid, lookahead, keep=True):
    core = build_cores(sc, lookahead=lookahead, nodes={fid}, keep_receptions=keep)[fid]
    twin = build_cores(sc, lookahead=lookahead, nodes={fid}, keep_receptions=keep)[fid]
    return core, node_compiled.compile_core(twin)


def drive(core, script):
    """The calls of ``script`` on ``core``: what each returned (reprs; errors by
    type), the telemetry rows it added (also when it raised) and its state after."""
    seen = []
    for call, *args in script:
        rows = None
        try:
            if call == "telemetry_rows":
                ts, into = args
                rows = array(into) if into in ("d", "f") else []
                add = rows if into in ("d", "f") else rows.append
                seen.append(repr(core.telemetry_rows(list(ts), 0.5, add)))
            elif call == "set_lookahead":
                core.set_lookahead(*args)
            else:
                seen.append(repr(getattr(core, call)(*args)))
        except (StepError, ArithmeticError, ValueError, AssertionError, IndexError) as exc:
            seen.append(type(exc).__name__)
        seen.append((repr(rows), core.t, core.seq, core.zhat, repr(core.receptions),
                     repr(core.faults), repr(core.last_reception()), repr(core.held)))
    return seen


def script_for(sc, fid, rng, n=300):
    """Calls a driver makes, in increasing time, with the odd stale or early one."""
    senders = list(sc.graph.in_weights(fid)) + [9999]           # 9999: not an in-neighbour
    seqs = {q: 0 for q in senders}
    t, script = 0.0, []
    for _ in range(n):
        t += rng.expovariate(40.0)
        kind = rng.random()
        if kind < 0.45:
            batch = []
            for _ in range(rng.choice([1, 1, 1, 2, 3])):
                q = rng.choice(senders)
                seqs[q] += rng.choice([1, 1, 1, 2, 5, 200])      # losses, a forged jump
                value = 0.1 * rng.uniform(-1, 1) + (-0.4 if q else 0.2)
                if rng.random() < 0.02:
                    value = rng.choice([math.nan, 3.0])      # a receive that raises, or breaks
                batch.append(Sample(q, value, seqs[q], t))
            script.append(("receive", batch if len(batch) > 1 else batch[0], t))
        elif kind < 0.7:
            script.append(("advance", t))
        elif kind < 0.8:
            script.append(("next_deadline",))
        elif kind < 0.9:
            ts = [t + 0.01 * k for k in range(rng.randint(1, 30))]
            script.append(("telemetry_rows", ts, rng.choice(["d", "d", "f", "callable"])))
            if rng.random() < 0.05:                          # an instant no step holds
                script.append(("telemetry_rows", [t + 0.001, math.nan, t + 0.002], "d"))
            t = ts[-1]
        elif kind < 0.95:
            script.append(("state", t))
            script.append(("telemetry", t))
        else:
            script.append(("set_lookahead", rng.choice([0.0, 0.02, 0.5, math.inf])))
    return script


@pytest.mark.parametrize("keep", [True, False], ids=["keep", "last"])
@pytest.mark.parametrize("seed", range(6))
def test_a_core_driven_directly(paper, seed, keep):
    rng = random.Random(seed)
    fid = rng.choice(paper.graph.ids)
    lookahead = rng.choice([0.02, 0.1, math.inf])
    core, compiled = pair(paper, fid, lookahead, keep)
    assert type(compiled).__name__ == "CompiledFollowerCore"
    script = script_for(paper, fid, rng)
    assert drive(core, script) == drive(compiled, script)


def test_a_rejoined_core(paper):
    """FollowerCore.resume's core (held sequence numbers not known, s decayed,
    possibly broken at its start) compiles to the same core."""
    held = {q: -0.35 for q in paper.graph.in_weights(3)}
    for z in (-0.4, 3.0):                                      # 3.0: broken at the start
        a = FollowerCore.resume(paper, 3, z, 0.02, 4.0, held, 41, 4.5, lookahead=0.05,
                                keep_receptions=False)
        b = node_compiled.compile_core(FollowerCore.resume(paper, 3, z, 0.02, 4.0, held, 41, 4.5,
                                                           lookahead=0.05, keep_receptions=False))
        script = [("advance", 4.6), ("receive", Sample(1, -0.3, 50, 4.6), 4.61),
                  ("telemetry_rows", [4.62, 4.63, 4.7], "d"), ("next_deadline",),
                  ("advance", 6.0), ("receive", Sample(2, -0.2, 7, 6.0), 6.0)]
        assert drive(a, script) == drive(b, script)
        assert b.faults == a.faults and (z < 3.0 or len(b.faults) == 1)
        assert b.start() == a.start()


def test_errors_are_the_pythons(paper):
    core, compiled = pair(paper, 3, 0.02)
    for c in (core, compiled):
        with pytest.raises(TypeError):
            c.telemetry_rows([0.1], 0.0)
    # a step that cannot be taken: a horizon made unreachable
    for c in (core, compiled):
        c.receive(Sample(1, -0.4, 1, 0.0), 0.0)
    script = [("state", math.nan), ("advance", 1.0), ("telemetry_rows", [1.5, float("inf")], "d")]
    assert drive(core, script) == drive(compiled, script)


def test_a_barrier_within_round_off_is_recovered_as_broken(paper):
    """A forged in-range value that puts |xi_3| within 2e-15 of 1 leaves a
    first step (0.1 / stiffness, about 3e-34 at t = 10) that cannot move t.
    Both cores treat it as a broken barrier (a BarrierFault, s_i raised until
    |xi| = 0.9) and go on; it used to end the run (a zero-length step: a
    ZeroDivisionError in Python, NaN broadcasts forever compiled)."""
    forged = Sample(1, 1.9077195475289848, 1, 10.0)
    core, compiled = pair(paper, 3, 0.02, keep=False)
    script = [("advance", 10.0), ("receive", forged, 10.0), ("advance", 10.0),
              ("advance", 12.0), ("telemetry_rows", [12.01, 12.02], "d")]
    seen = drive(core, script)
    assert seen == drive(compiled, script)
    assert not any(isinstance(x, str) and x.endswith("Error") for x in seen)
    for c in (core, compiled):
        (fault,) = c.faults
        assert fault.t == 10.0 and fault.at == "reception" and 0.99 < abs(fault.xi) < 1.0
        assert c.last_reception()[4] == fault.s_raised > fault.s and c.t == 12.02


def test_an_agent_survives_the_forged_value(paper):
    """The same value as a forged broadcast on the wire: the agent's run goes
    on (what ended it with StepError)."""
    from ppcnet.messages import encode_broadcast as enc
    from ppcnet.runtime.agent import build_agents
    from ppcnet.transport.latency import LatencyModel
    agent = build_agents(paper, LatencyModel(), 0.01, lookahead=0.02, telemetry_wake_every=0,
                         nodes={3})[3]
    agent.start()
    agent.wake(10.0)
    agent.on_payload(1, enc(Broadcast(10.0, 1, 1.9077195475289848, 1), 0.0), 10.0)
    agent.wake(10.0)
    agent.wake(paper.horizon)
    assert agent.core.t == paper.horizon and len(agent.faults()) == 1


def test_a_hostile_caller_cannot_crash_it(paper):
    """The compiled core reads copies of what it is given: a callable that
    empties the instants, or a value whose __float__ empties the samples,
    changes nothing it reads."""
    compiled = pair(paper, 3, 0.02)[1]
    ts = [0.01, 0.02, 0.03]
    seen = []
    compiled.telemetry_rows(ts, 0.0, lambda row: (seen.append(row), ts.clear()))
    assert [row[0] for row in seen] == [0.01, 0.02, 0.03]
    samples = []

    class Value:                       # (not a float: the C reads it through __float__)
        def __float__(self):
            samples.clear()
            return -0.4
    samples += [Sample(1, Value(), 1, 0.05), Sample(1, -0.41, 2, 0.05)]
    compiled.receive(samples, 0.05)
    assert compiled.held == {1: -0.41} and compiled.last_reception() is not None


def test_compile_core_keeps_what_it_cannot_compile(paper):
    cores = build_cores(paper)
    assert node_compiled.compile_core(cores[0]) is cores[0]                 # the leader
    started = cores[3]
    started.next_deadline()                                                  # not at its start
    with pytest.raises(ValueError):
        node_compiled.CompiledFollowerCore(started)
    assert node_compiled.compile_core(started) is started
    received = build_cores(paper)[4]
    received.receive(Sample(1, -0.4, 1, 0.0), 0.0)
    received._steps, received._deadline = [], None                           # (as at a start)
    assert node_compiled.compile_core(received) is received                 # it has received
    held = {q: -0.35 for q in paper.graph.in_weights(3)}
    late = FollowerCore.resume(paper, 3, -0.4, 0.02, 4.0, held, 2**63 - 2, 4.5)
    assert node_compiled.compile_core(late) is late                        # seq beyond 2**62
    assert np.isfinite(node_compiled.compile_core(build_cores(paper)[3]).next_deadline())
