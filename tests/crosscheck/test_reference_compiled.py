"""The reference's compiled event loop (_netc.c, reference_compiled.py)
against reference.py's own loop, which defines it: the same broadcasts,
updates (with the r_i applied), deliveries, integrator steps and grid, to
the last bit, on every bundled scenario and on generated fleets of every
topology, over the ideal network and link models, with the whole grid and
streamed in blocks; and the same errors."""

import math

import numpy as np
import pytest

from ppcnet import generate, reference_compiled
from ppcnet.flow import StepError
from ppcnet.reference import simulate
from ppcnet.scenario import from_dict, load
from ppcnet.transport.latency import LatencyModel, LinkModel
from tests.conftest import CONFIGS

needs_loop = pytest.mark.skipif(not reference_compiled.available(),
                                reason="the compiled event loop is not built here")


def records(trace):
    return ([bytes(c) for c in trace.broadcasts._cols] + [bytes(c) for c in trace.updates._all()]
            + [bytes(c) for c in trace.deliveries._cols])


def run(sc, compiled, block=0, **kw):
    blocks = []
    if block:
        kw.update(on_block=lambda tr, t, z: blocks.append((t.copy(), z.copy())), block=block)
    tr = simulate(sc, compiled=compiled, **kw)
    grid = (tr.grid.z.tobytes() if not block else
            b"".join(t.tobytes() + z.tobytes() for t, z in blocks))
    return records(tr), grid, tr.stats, tr.grid_held


def assert_same(sc, block=0, **kw):
    py, c = run(sc, False, block, **kw), run(sc, True, block, **kw)
    assert c[0] == py[0], "records differ"
    assert c[1] == py[1], "grid differs"
    assert c[2] == py[2] and c[3] == py[3]
    return c


@needs_loop
@pytest.mark.parametrize("name", sorted(p.name for p in CONFIGS.glob("*.yaml")))
@pytest.mark.parametrize("block", [0, 53])
def test_every_bundled_scenario(name, block):
    sc = load(CONFIGS / name, ["horizon=4"] if name == "fleet200.yaml" else [])
    recs, _, stats, _ = assert_same(sc, block)
    assert len(recs[0]) > 8 * (sc.graph.n + 1) and stats["steps"] > 0   # events after t = 0


@needs_loop
@pytest.mark.parametrize("topology", ["tree", "random", "ring", "grid", "complete"])
def test_generated_fleets(topology):
    sc = from_dict(generate.scenario(30, topology, 7, horizon=3.0), topology)
    assert_same(sc)
    assert_same(sc, block=17)


@needs_loop
def test_a_coarse_grid_and_tolerances():
    sc = load(CONFIGS / "hetero.yaml")
    assert_same(sc, grid=0.013, rtol=1e-7, atol=1e-9)


@needs_loop
def test_the_paper_is_the_papers_run():
    """6960 broadcasts after t = 0 (the paper's figure), compiled."""
    tr = simulate(load(CONFIGS / "paper.yaml"))
    assert len(tr.broadcasts) - 7 == 6960


LINKS = [LinkModel(0.002, 0.001, 0.02), LinkModel(0.02, 0.01, 0.1), LinkModel(0.0, 0.003, 0.0)]


@needs_loop
@pytest.mark.parametrize("name", ["paper.yaml", "large.yaml", "hetero.yaml"])
@pytest.mark.parametrize("link", range(len(LINKS)))
def test_over_a_link_model(name, link):
    """Delays, jitter that reorders releases (held back in order per edge)
    and losses (sequence gaps: m > 1): the same deliveries too."""
    sc = load(CONFIGS / name, ["horizon=6"])
    for block in (0, 61):
        assert_same(sc, block, latency=LatencyModel(LINKS[link], {}, 3))
    tr = simulate(sc, latency=LatencyModel(LINKS[link], {}, 3))
    py = simulate(sc, latency=LatencyModel(LINKS[link], {}, 3), compiled=False)
    assert [bytes(x) for x in tr.deliveries._cols] == [bytes(x) for x in py.deliveries._cols]
    assert len(tr.deliveries) > 100 and tr.network is not None
    if LINKS[link].loss:
        assert any(d.release is None for d in tr.deliveries)
        assert max(tr.updates.columns(("m",))["m"]) > 1


@needs_loop
def test_per_edge_models_and_a_generated_fleet():
    sc = from_dict(generate.scenario(40, "random", 5, horizon=3.0), "r")
    edges = {(q, i): LinkModel(0.01 * (k % 3), 0.002, 0.05 * (k % 2))
             for k, (q, i, _) in enumerate(sc.graph.edges)}
    for block in (0, 29):
        assert_same(sc, block, latency=LatencyModel(LinkModel(0.001), edges, 9))


def test_kept_steps_run_the_python_loop(monkeypatch):
    """keep_steps (the steps themselves, for tests and resampling) is the
    Python loop's alone."""
    def refuse(*a, **k):
        raise AssertionError("the compiled loop ran")
    monkeypatch.setattr(reference_compiled, "run", refuse)
    sc = load(CONFIGS / "paper.yaml", ["horizon=2"])
    tr = simulate(sc, keep_steps=True)
    assert sum(len(v) for v in tr.steps.values()) == tr.stats["steps"]
    if reference_compiled.available():
        with pytest.raises(AssertionError, match="compiled loop ran"):
            simulate(sc)


@needs_loop
def test_the_same_step_error():
    """A step size that underflows (tests/cli/test_stiff.py's numbers): both
    loops raise the same StepError, with the same message."""
    raw = generate.scenario(2, "tree", 1, horizon=1.0)
    raw["followers"][0]["gain"] = 1e308
    sc = from_dict(raw, "stiff")
    msgs = []
    for compiled in (False, True):
        with pytest.raises(StepError) as exc:
            simulate(sc, compiled=compiled)
        msgs.append(str(exc.value))
    assert msgs[0] == msgs[1] and "cannot step" in msgs[0]


@needs_loop
def test_an_error_in_a_block_propagates_with_the_records_so_far():
    sc = load(CONFIGS / "paper.yaml")
    seen = []

    def block(tr, t, z):
        seen.append(len(tr.broadcasts))
        if t[-1] > 5.0:
            raise KeyError("stop")
    with pytest.raises(KeyError, match="stop"):
        simulate(sc, on_block=block, block=500)
    assert seen == sorted(seen) and seen[-1] > 7 and math.isfinite(seen[-1])
    assert np.all(np.diff(seen) >= 0)


def _small(followers, edges, horizon=6.0, trajectory="0.5*sin(0.5*t)"):
    return from_dict(dict(name="x", horizon=horizon,
                          leader=dict(trajectory=trajectory, threshold=0.01),
                          defaults=dict(rho_inf=0.1, decay=0.6, gain=1.0, theta=10.0,
                                        threshold=0.01),
                          followers=followers,
                          edges=[{"from": q, "to": i} for q, i in edges]), "x")


@needs_loop
@pytest.mark.parametrize("block", [0, 1, 7])
def test_simultaneous_triggers_and_updates_of_several_senders(block):
    """Identical followers 1 and 2 hear the leader and each other: they fire
    at the same instants, and follower 3 applies both at once (the firing
    order by position, the receivers by id, several senders per update)."""
    sc = _small([dict(id=1, z0=0.3, rho0=1.5), dict(id=2, z0=0.3, rho0=1.5),
                 dict(id=3, z0=-0.2, rho0=2.0)],
                [(0, 1), (0, 2), (1, 2), (2, 1), (1, 3), (2, 3)])
    recs, *_ = assert_same(sc, block)
    tr = simulate(sc)
    assert sum(len(u.senders) > 1 for u in tr.updates) > 10


@needs_loop
def test_sparse_ids_and_a_follower_that_hears_a_silent_one():
    """Sparse ids (positions are not ids); follower 5 hears 9 and 2, and 2
    (a huge threshold) never fires after t = 0, so 7 receives nothing: its
    steps pile up past the buffer and the streamed window asks for settling."""
    sc = _small([dict(id=9, z0=1.0, rho0=1.5), dict(id=2, z0=-1.5, rho0=2.5, threshold=5.0),
                 dict(id=5, z0=0.0, rho0=3.0), dict(id=7, z0=0.4, rho0=3.0)],
                [(0, 9), (0, 2), (9, 5), (2, 5), (2, 7)], horizon=20.0)
    assert sc.graph.ids == (2, 5, 7, 9)
    for block in (0, 1, 50):
        assert_same(sc, block)


@needs_loop
def test_a_horizon_on_an_event():
    """The horizon exactly at a leader trigger and at a follower's: events at
    t = horizon, landing on a step's end, the last step filled at the end."""
    raw = generate.scenario(6, "random", 11, horizon=3.0)
    tr = simulate(from_dict(raw, "h"))
    t, node = np.array(tr.broadcasts._cols[0]), np.array(tr.broadcasts._cols[1])
    for horizon in (t[(node == 0) & (t > 0)][3], t[(node != 0) & (t > 0)][40]):
        sc = from_dict({**raw, "horizon": float(horizon)}, "h")
        assert_same(sc)
        assert_same(sc, 3)
        assert_same(sc, 1, grid=float(horizon) / 7)
