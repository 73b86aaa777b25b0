"""The cores' compiled and batched paths against their one-call-per-step
and one-call-per-instant definitions, to the last bit.

FollowerCore._find_trigger integrates with FollowerFlow.advance (the C loop
of step() and first_crossing(), one call per search) where the kernel is
built; the Python loop of node.search_step is its definition. The agents'
telemetry goes through telemetry_rows (many instants in one loop); advance(t)
and telemetry(t) per instant is its definition."""

import math
import struct
from array import array

import pytest

from ppcnet.node import FollowerCore, Sample, build_cores
from tests.conftest import CONFIGS
from ppcnet.api import load

SCENARIOS = sorted(p.stem for p in CONFIGS.glob("*.yaml") if p.stem != "fleet200")


def _scenario(name, horizon=None):
    sc = load(CONFIGS / f"{name}.yaml", [f"horizon={horizon}"] if horizon else None)
    return sc


def drive(sc, lookahead, compiled=True, telemetry=None, period=0.01):
    """Zero-latency delivery between hand-driven cores (tests/protocol/
    test_cores.py's drive); with ``telemetry`` ("batch" or "single"), every
    core also reports its telemetry at each multiple of ``period`` before
    the next event, in one telemetry_rows call per core or one advance +
    telemetry per instant. Returns (broadcasts, updates, steps, rows)."""
    cores = build_cores(sc, lookahead=lookahead)
    if not compiled:
        for c in cores.values():
            if isinstance(c, FollowerCore):
                c.flow._adv = None
    out = {q: sc.graph.out_neighbours(q) for q in cores}
    log, rows = [], {q: [] for q in cores}
    k = 0
    for core in cores.values():
        core.start()
    while True:
        t = min(c.next_deadline() for c in cores.values())
        if telemetry:
            ts = []
            while k * period < min(t, sc.horizon):
                ts.append(k * period)
                k += 1
            for q, c in sorted(cores.items()):
                if telemetry == "batch":
                    log += c.telemetry_rows(ts, 0.5, rows[q].append)
                    continue
                if telemetry == "array":            # the rows' values into an array('d')
                    buf = array("d")
                    log += c.telemetry_rows(ts, 0.5, buf)
                    rows[q] += [tuple(buf[j:j + 8]) for j in range(0, len(buf), 8)]
                    continue
                for s in ts:
                    log += c.advance(s)
                    if isinstance(c, FollowerCore):
                        v = c.telemetry(s)
                        rows[q].append((s, v["z"], v["zhat"], v["ehat"], v["s"], v["rho"],
                                        v["u"], 0.5))
                    else:
                        rows[q].append((s, c.state(s), c.zhat, math.nan, 0.0, math.nan,
                                        math.nan, 0.5))
        if t > sc.horizon:
            break
        due = [q for q, c in sorted(cores.items()) if c.next_deadline() <= t + 1e-12]
        inbox = {}
        for q in due:
            for b in cores[q].advance(cores[q].next_deadline()):
                log.append(b)
                for i in out[q]:
                    inbox.setdefault(i, []).append(Sample(q, b.value, b.seq, b.t))
        for i, samples in sorted(inbox.items()):
            cores[i].receive(samples, t)
    updates = [u for c in cores.values() for u in getattr(c, "receptions", ())]
    steps = {q: (c.flow.n_steps, c.flow.n_rejected, c.flow.t, c.flow.z)
             for q, c in cores.items() if isinstance(c, FollowerCore)}
    return log, updates, steps, rows


def bits(rows):
    """Rows as bytes: equal exactly when every float is the same bit pattern
    (nan included)."""
    return b"".join(struct.pack(f"{len(r)}d", *r) for r in rows)


@pytest.mark.parametrize("lookahead", [0.0, 0.013, 0.25, math.inf])
@pytest.mark.parametrize("name", SCENARIOS)
def test_compiled_advance_loop_finds_the_triggers_of_the_python_loop(name, lookahead):
    """The same broadcasts, updates and integrator steps, bit for bit,
    whatever the look-ahead (0 takes the Python loop in both: one step per
    search)."""
    sc = _scenario(name, horizon=4)
    compiled = drive(sc, lookahead)
    python = drive(sc, lookahead, compiled=False)
    assert len(compiled[0]) > 50
    assert compiled == python


def test_the_compiled_advance_loop_is_used_where_built():
    """Otherwise the test above compares the Python loop with itself."""
    from ppcnet import flow
    if flow._c_advance is None:
        pytest.skip("the C kernel is not built")
    core = build_cores(_scenario("paper", horizon=1), lookahead=0.1)[1]
    assert core.flow._adv is not None


@pytest.mark.parametrize("period", [0.01, 0.0037])
@pytest.mark.parametrize("name", SCENARIOS)
def test_batched_telemetry_equals_telemetry_per_instant(name, period):
    """telemetry_rows over every instant before each event gives the rows,
    broadcasts, updates and steps of advance(t) + telemetry(t) per instant,
    bit for bit (nan included), leader and followers."""
    sc = _scenario(name, horizon=3)
    batch = drive(sc, 0.05, telemetry="batch", period=period)
    single = drive(sc, 0.05, telemetry="single", period=period)
    assert sum(len(r) for r in batch[3].values()) > 100
    assert batch[:3] == single[:3]
    for q in single[3]:
        assert bits(batch[3][q]) == bits(single[3][q]), q


@pytest.mark.parametrize("lookahead", [0.05, math.inf])
@pytest.mark.parametrize("period", [0.01, 0.0037])
@pytest.mark.parametrize("name", SCENARIOS)
def test_telemetry_into_an_array_equals_telemetry_per_instant(name, period, lookahead):
    """telemetry_rows into an array('d') (the agents' way; the compiled loop
    where it is built) gives what advance(t) + telemetry(t) per instant gives,
    bit for bit, nan included."""
    sc = _scenario(name, horizon=3)
    arr = drive(sc, lookahead, telemetry="array", period=period)
    single = drive(sc, lookahead, telemetry="single", period=period)
    assert sum(len(r) for r in arr[3].values()) > 100
    assert arr[:3] == single[:3]
    for q in single[3]:
        assert bits(arr[3][q]) == bits(single[3][q]), q


def test_the_compiled_telemetry_loop_is_used_where_built(monkeypatch):
    """Otherwise the test above compares the Python loop with itself: the
    kernel takes most of the paper's instants."""
    from ppcnet import flow, node
    if flow._c_telemetry is None:
        pytest.skip("the C kernel is not built")
    calls = []

    def counting(*args):
        out = flow._c_telemetry(*args)
        calls.append(out[0] - args[4])
        return out
    monkeypatch.setattr(node, "_c_telemetry", counting)
    sc = _scenario("paper", horizon=3)
    arr = drive(sc, 0.05, telemetry="array")
    done = sum(calls)
    assert done > 0.8 * sum(len(r) for q, r in arr[3].items() if q)
