"""The reference's streamed grid and the compiled advance loop (issue 10 s.1).

simulate() keeps no integrator step: it samples each follower's dense output
on the metric grid as the steps become final. These tests hold it to what
the kept steps give (dense_states, bit for bit) and the compiled loops to
their Python fallbacks (bit for bit)."""

import math

import numpy as np
import pytest

from ppcnet import flow as flow_mod
from ppcnet import trace as trace_mod
from ppcnet.flow import FollowerFlow, Step
from ppcnet.node import held_input, law_of
from ppcnet.reference import simulate
from ppcnet.scenario import load
from ppcnet.trace import dense_states, grid_filler, py_fill, sample_reference, uniform_grid
from ppcnet.transport.latency import LatencyModel, LinkModel
from tests.conftest import CONFIGS

needs_c = pytest.mark.skipif(flow_mod._c_advance is None, reason="the C kernel is not built here")


@pytest.mark.parametrize("name, grid, latency", [
    ("paper.yaml", 1e-3, None), ("cycle.yaml", 0.01, None), ("hetero.yaml", 0.0007, None),
    ("paper.yaml", 1e-3, LatencyModel(LinkModel(0.01, 0.005, 0.05), seed=2))])
def test_the_streamed_grid_is_the_dense_output_of_the_final_steps(name, grid, latency):
    sc = load(CONFIGS / name, ["horizon=6"])
    tr = simulate(sc, latency=latency, grid=grid, keep_steps=True)
    t = uniform_grid(sc.horizon, grid)
    assert tr.grid.dt == grid and tr.grid.t.tobytes() == t.tobytes()
    for k, fid in enumerate(sc.graph.ids):
        steps = tr.steps[fid]
        # the kept steps are one trajectory: each starts where the one before ends
        assert steps[0].t0 == 0.0 and all(b.t0 > a.t0 for a, b in zip(steps, steps[1:]))
        assert tr.grid.z[k].tobytes() == dense_states(steps, t).tobytes()
    plain = simulate(sc, latency=latency, grid=grid)   # keeping the steps changes nothing
    assert plain.steps == {} and plain.grid.z.tobytes() == tr.grid.z.tobytes()
    assert plain.broadcasts == tr.broadcasts and plain.updates == tr.updates


def test_sample_reference_needs_the_grid_it_was_simulated_on():
    sc = load(CONFIGS / "paper.yaml", ["horizon=2"])
    tr = simulate(sc, grid=0.01)
    assert sample_reference(tr, 0.01).z is tr.grid.z
    with pytest.raises(ValueError, match="a 0.01 s grid and no steps"):
        sample_reference(tr, 0.02)
    kept = simulate(sc, grid=0.01, keep_steps=True)
    assert sample_reference(kept, 0.02).z.tobytes() == sample_reference(
        simulate(sc, grid=0.02), 0.02).z.tobytes()


def test_the_compiled_fill_is_the_python_one():
    if not hasattr(flow_mod._flowc, "fill"):
        pytest.skip("the C kernel is not built here")
    sc = load(CONFIGS / "paper.yaml", ["horizon=3"])
    tr = simulate(sc, keep_steps=True)
    t = uniform_grid(sc.horizon, 7e-4)
    a, b = np.zeros((2, t.size)), np.zeros((2, t.size))
    fill_c = grid_filler(t, a)
    steps = tr.steps[sc.graph.ids[0]]
    ga = gb = 0
    for lo in range(0, len(steps), 17):          # in batches, each ending where the next starts
        chunk = steps[lo:lo + 17]
        end = steps[lo + 17].t0 if lo + 17 < len(steps) else math.inf
        ga = fill_c(1, ga, chunk, len(chunk), end)
        gb = py_fill(b, t.tolist(), 1, gb, chunk, len(chunk), end)
    assert ga == gb == t.size
    assert a.tobytes() == b.tobytes() and not a[0].any()
    assert a[1].tobytes() == dense_states(steps, t).tobytes()


@needs_c
@pytest.mark.parametrize("name", ["paper.yaml", "hetero.yaml", "silent.yaml"])
def test_the_compiled_advance_loop_is_the_python_one(name, monkeypatch):
    """flow.advance in one C call against step() + first_crossing() in Python,
    from the same segments, to the same stops: the same steps, crossings,
    state, proposal and counts, bit for bit."""
    sc = load(CONFIGS / name)
    z = sc.initial_state()
    rng = np.random.default_rng(3)
    for fid in sc.graph.ids:
        weights = sc.graph.in_weights(fid)
        flows = [FollowerFlow(law_of(sc, fid)) for _ in range(2)]
        flows[1]._adv = None                     # the Python loop
        for f in flows:
            f.reset(0.0, z[fid], held_input(weights, {q: z[q] for q in weights}), 0.0)
        lists, hits = ([], []), ([], [])
        zhat, c, t_from = z[fid], sc.follower[fid].threshold / 10, 0.0
        t_stop = 0.0
        for _ in range(40):
            t_stop += rng.uniform(0.0, 0.2)
            for f, steps, found in zip(flows, lists, hits):
                found.append(f.advance(steps, t_stop, sc.horizon, t_from, zhat, c))
            assert hits[0] == hits[1]
            if hits[0][-1] is not None:          # restart the search from the crossing
                t_from = hits[0][-1]
                zhat = lists[0][-1].z_at(t_from)
        assert lists[0] == lists[1] and lists[0] and all(type(s) is Step for s in lists[0])
        assert any(h is not None for h in hits[0])
        for attr in ("t", "z", "f", "h_next", "n_steps", "n_rejected"):
            assert getattr(flows[0], attr) == getattr(flows[1], attr), attr


@needs_c
def test_the_advance_loop_reports_a_step_it_cannot_take():
    """A step size that underflows: the compiled loop raises StepError from
    the step it could not take, like step()."""
    law = flow_mod.FollowerLaw(gain=1e308, h=1.0, rho0=2.5, rho_inf=0.08, decay=0.6, theta=10.0)
    for compiled in (True, False):
        f = FollowerFlow(law, compiled=compiled)
        f.reset(0.0, 2.0, 0.0, 0.0)          # tests/cli/test_stiff.py's numbers
        steps = []
        with pytest.raises(flow_mod.StepError, match="cannot step from t = 0 s towards 1 s"):
            f.advance(steps, 1.0, 1.0, 0.0, 2.0, 0.5)
        assert steps == [] and f.t == 0.0


def test_the_python_fallback_gives_the_same_run(monkeypatch):
    """The whole reference without the compiled kernel (advance, step,
    crossing, fill): the same events and grid, bit for bit."""
    if flow_mod._flowc is None:
        pytest.skip("the C kernel is not built here: every run is the fallback")
    sc = load(CONFIGS / "paper.yaml", ["horizon=1.5"])
    compiled = simulate(sc)
    monkeypatch.setattr(flow_mod, "_c_step", None)
    monkeypatch.setattr(flow_mod, "_c_advance", None)
    monkeypatch.setattr(flow_mod, "first_crossing", flow_mod._py_first_crossing)
    monkeypatch.setattr(trace_mod, "_flowc", None)
    import ppcnet.node as node_mod
    import ppcnet.reference as ref_mod
    import ppcnet.reference_compiled as compiled_mod
    monkeypatch.setattr(compiled_mod, "_netc", None)      # reference.py's own loop
    monkeypatch.setattr(node_mod, "first_crossing", flow_mod._py_first_crossing)
    monkeypatch.setattr(ref_mod, "first_crossing", flow_mod._py_first_crossing)
    py = simulate(sc)
    assert py.broadcasts == compiled.broadcasts and py.updates == compiled.updates
    assert py.grid.z.tobytes() == compiled.grid.z.tobytes()


@pytest.mark.parametrize("latency", [None, LatencyModel(LinkModel(0.01, 0.005, 0.05), seed=2)])
def test_the_audit_a_block_at_a_time_is_the_audit_of_the_whole_grid(latency, monkeypatch):
    """summarize over blocks of 77 values (maxima and counts combined) and
    over ReferenceSamples (zhat, s, ehat made per block) gives the summary
    of the whole grid at once, to the last bit; a wrong block (one column
    of s raised) shows."""
    from ppcnet import metrics
    from ppcnet.certificate import certify
    from ppcnet.network_measure import evaluate
    from ppcnet.trace import ReferenceSamples
    sc = load(CONFIGS / "paper.yaml", ["horizon=4"])
    tr = simulate(sc, latency=latency)
    cert = certify(sc)
    net = None
    if latency is not None:
        applied = [(d.sender, d.receiver, d.seq, d.t_sent, d.release) for d in tr.deliveries
                   if d.release is not None and d.release <= sc.horizon]
        net, _ = evaluate(sc, cert, applied, None)
    whole = sample_reference(tr)
    lazy = ReferenceSamples(tr)
    for k in ("t", "z0", "zhat0", "z", "zhat", "s", "ehat"):
        x, y = getattr(whole.columns(10, 3001), k), getattr(lazy.columns(10, 3001), k)
        assert (x is None) == (latency is None and k == "ehat") == (y is None)
        assert x is None or x.tobytes() == y.tobytes(), k
    args = (tr.broadcasts, tr.updates, "reference", 0.0)
    once = metrics.summarize(sc, cert, whole, *args, network=net)
    assert whole.t.size * sc.graph.n < metrics.CHUNK            # one block: as before
    monkeypatch.setattr(metrics, "CHUNK", 77)
    assert metrics.summarize(sc, cert, whole, *args, network=net) == once
    assert metrics.summarize(sc, cert, lazy, *args, network=net) == once
    whole.s[2, 1234] = 1e9                                      # above every sbar_i
    changed = metrics.summarize(sc, cert, whole, *args, network=net)
    assert changed["violations"]["s_bound"] == once["violations"]["s_bound"] + 1
    assert changed["max_s"][str(sc.graph.ids[2])] == 1e9
