"""The audit's neighbourhood products summed over the graph's edges
(metrics.Audit._add_bounded, issue 10: events per second at 1000 followers)
give the dense product's figures, bit for bit: a block is left out only
where the bound proves that the dense values add nothing to a maximum or a
count; everywhere else the dense product is made.

Each case audits the same blocks both ways (Audit.bounded True / False) and
compares every figure; a spy on Audit._settled_rows shows that blocks were
really left out (else the test would compare the dense path with itself).
Every case runs with the block's passes compiled (_auditc.c) and in numpy."""

import math

import numpy as np
import pytest

from ppcnet import audit_compiled, generate, metrics
from ppcnet.api import _budget, _injected, reference
from ppcnet.certificate import certify
from ppcnet.scenario import from_dict, load
from ppcnet.trace import Samples
from tests.conftest import CONFIGS


@pytest.fixture(autouse=True, params=["compiled", "numpy"])
def passes(request, monkeypatch):
    """Every case twice: the block's passes compiled (audit_compiled, where
    _auditc is built) and numpy's (_add_bounded, the definition)."""
    if request.param == "numpy":
        monkeypatch.setattr(audit_compiled, "_auditc", None)
    elif not audit_compiled.available():
        pytest.skip("ppcnet._auditc not built")
    return request.param


@pytest.fixture
def settled(monkeypatch):
    """The verdicts of Audit._settled_rows during the test (True: a block
    left out; both ways of making a block's bound come to it)."""
    seen = []
    real = metrics.Audit._settled_rows

    def spy(self, *args):
        seen.append(real(self, *args))
        return seen[-1]

    monkeypatch.setattr(metrics.Audit, "_settled_rows", spy)
    return seen


def _summaries(sc, monkeypatch, inj=None, budget=None):
    """The command's summary (streamed) with the dense products and with the
    edges' (forced on whatever the size), wall_time taken out."""
    out = []
    inj = inj or _injected(sc, None, 0, None)
    for edges in (False, True):
        monkeypatch.setattr(metrics, "by_edges", lambda g, edges=edges: edges)
        s = dict(reference(sc, inj, budget=budget, keep_samples=False).summary)
        assert s.pop("wall_time") >= 0
        out.append(s)
    return out


def _generated(n, topology, seed, horizon):
    return from_dict(generate.scenario(n, topology, seed, horizon=horizon))


@pytest.mark.parametrize("case", ["fleet200", "paper", "random-120", "tree-90", "grid-64"])
def test_the_edges_audit_gives_the_dense_figures(case, monkeypatch, settled):
    monkeypatch.setattr(metrics, "CHUNK", 20000)      # many blocks in a short run
    if case == "fleet200":
        sc = load(CONFIGS / "fleet200.yaml", ["horizon=2"])
    elif case == "paper":
        sc = load(CONFIGS / "paper.yaml", ["horizon=10"])
    else:
        topology, n = case.split("-")
        sc = _generated(int(n), topology, 5, 3.0)
    dense, edges = _summaries(sc, monkeypatch)
    assert edges == dense
    assert any(settled) and not all(settled)          # blocks left out, and the first made


def test_a_declared_budget_network_audit_gives_the_dense_figures(monkeypatch, settled):
    """ehat given (the held inputs) and the network-aware verdict: continuous_net
    from the same products, judged against Delta_i^net; a tight budget has
    samples outside it."""
    monkeypatch.setattr(metrics, "CHUNK", 20000)
    sc = _generated(70, "random", 2, 2.0)
    inj = _injected(sc, "0.01,0.005,0.05", 3, None)
    dense, edges = _summaries(sc, monkeypatch, inj, _budget("0.001,0.0005"))
    assert edges == dense and "violations_network" in dense
    assert any(settled)


def _random_blocks(sc, rng, blocks, width):
    """Samples of made-up signals: errors growing block by block (new maxima
    late), a few samples over the bounds, one block with a NaN."""
    n = sc.graph.n
    out = []
    for k in range(blocks):
        t = np.linspace(k, k + 1, width, endpoint=False)
        scale = 0.02 * (1 + k) if k != 3 else 0.001
        z = rng.normal(size=(n, width)) * scale + 1.0
        zhat = z + rng.normal(size=(n, width)) * scale
        s = np.abs(rng.normal(size=(n, width))) * 1e-3
        if k == 5:
            z[7, 3] = math.nan
        if k == 6:
            zhat[2, :4] *= 50.0                       # sampled violations
        out.append(Samples(t, np.ones(width), np.ones(width), z, zhat, s))
    return out


def _both_ways(sc, parts):
    """Audits of ``parts`` with the dense products and with the edges'."""
    cert = certify(sc)
    audits = []
    for bounded in (False, True):
        a = metrics.Audit(sc, cert)
        a.bounded = bounded
        for p in parts:
            a.add(p)
        audits.append(a)
    return audits


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_made_up_blocks_give_the_dense_figures(seed, settled):
    """Violations, a NaN, maxima in late blocks and in early ones: the same
    maxima (NaN included), counts and last values both ways."""
    sc = _generated(96, "random", seed, 10.0)
    rng = np.random.default_rng(seed)
    dense, edges = _both_ways(sc, _random_blocks(sc, rng, 9, 150))
    assert edges.counts == dense.counts and dense.counts["sampled"] > 0
    for key in ("sampled", "continuous", "leader_error"):
        assert repr(edges.acc.max(key)) == repr(dense.acc.max(key))
    assert math.isnan(dense.acc.max("continuous"))
    assert (edges.max_s == dense.max_s).all() and edges.leader_final == dense.leader_final
    assert any(settled) and not all(settled)


def test_a_non_finite_held_value_of_a_node_nobody_hears_is_seen(settled):
    """The dense A zhat multiplies every column, so a NaN zhat_j of a node no
    follower hears makes every row NaN: the edge sums never read it, so such
    a block must be made dense (helper-35's case)."""
    sc = _generated(96, "tree", 0, 10.0)
    g = sc.graph
    unheard = np.flatnonzero(np.count_nonzero(g.A, axis=0) == 0)
    assert metrics.by_edges(g) and unheard.size
    rng = np.random.default_rng(0)
    parts = []
    for k in range(3):
        t = np.linspace(k, k + 1, 50, endpoint=False)
        z = 1.0 + 0.01 * rng.normal(size=(g.n, 50)) * (3 - k)
        zhat = z.copy()
        if k == 2:
            zhat[unheard[0], 10] = math.nan
        parts.append(Samples(t, np.ones(50), np.ones(50), z, zhat, np.full((g.n, 50), 1e-3)))
    dense, edges = _both_ways(sc, parts)
    assert math.isnan(dense.acc.max("sampled")) and dense.counts["sampled"] > 0
    assert repr(edges.acc.max("sampled")) == repr(dense.acc.max("sampled"))
    assert edges.counts == dense.counts
    assert any(settled)


def test_a_block_with_a_new_maximum_below_one_is_made(settled):
    """Errors growing block by block but every normalized value below 1: a
    block is left out only when its bound is not above the maximum so far,
    so each new maximum is still found."""
    sc = _generated(96, "random", 3, 10.0)
    rng = np.random.default_rng(3)
    n, parts = sc.graph.n, []
    for k in range(6):
        t = np.linspace(k, k + 1, 80, endpoint=False)
        z = 1.0 + rng.normal(size=(n, 80)) * 1e-4 * (1 + k) ** 2
        parts.append(Samples(t, np.ones(80), np.ones(80), z, z.copy(), np.full((n, 80), 1e-3)))
    dense, edges = _both_ways(sc, parts)
    assert dense.counts["sampled"] == 0 and dense.counts["continuous"] == 0
    for key in ("sampled", "continuous"):
        assert repr(edges.acc.max(key)) == repr(dense.acc.max(key))
    assert edges.counts == dense.counts


def test_the_edge_sums_are_within_the_slack_of_the_dense_product():
    """Graph.a_sparse against BLAS's A @ x, and |A| v: within _slack (the
    bound the audit relies on), on a graph with rows of up to 4 nonzeros."""
    g = _generated(300, "random", 4, 1.0).graph
    rng = np.random.default_rng(7)
    x = rng.normal(size=(g.n, 500)) * np.exp(rng.normal(size=(g.n, 1)) * 3)
    size = np.abs(g.A) @ np.abs(x)
    assert (np.abs(g.a_sparse(x) - g.A @ x) <= metrics._slack(g.in_degree) * size).all()
    v = np.abs(x[:, 0])
    assert np.allclose(g.a_abs(v), np.abs(g.A) @ v, rtol=1e-14, atol=0)
    assert g.in_degree == int(np.count_nonzero(g.A, axis=1).max()) >= 2


def _old_s_jumps(sc, updates, bound):
    """metrics.s_jumps as it was (per follower, group_rows): the oracle."""
    from ppcnet.records import event_columns, group_rows
    c = event_columns(updates, "update", ("node", "s_after"))
    rows = group_rows(c["node"])
    peak, bad = {}, 0
    for i in sc.graph.ids:
        v = c["s_after"][rows[i]] if i in rows else np.zeros(0)
        peak[i] = float(v.max()) if v.size else None
        bad += int(np.sum(v > bound[i]))
    return peak, bad


def _old_adverse(sc, updates):
    from collections import Counter
    from ppcnet.records import event_columns
    uc = event_columns(updates, "update", ("node", "ehat_before", "ehat_after"))
    adverse = Counter(uc["node"][np.abs(uc["ehat_after"]) > np.abs(uc["ehat_before"])].tolist())
    return {str(i): int(adverse.get(i, 0)) for i in sc.graph.ids}


def test_the_event_figures_by_rows_are_the_per_follower_ones():
    """s_jumps, the adverse receptions and jump_samples from row indices
    (metrics._rows_of) against the per-follower code they replace, on a run's
    records and on made-up ones: a follower without updates, a NaN s_i,
    an update of a node that is no follower (ignored; jump_samples refuses it)."""
    from ppcnet.records import Update, Updates
    sc = load(CONFIGS / "paper.yaml", ["horizon=4"])
    cert = certify(sc)
    run = reference(sc, _injected(sc, None, 0, None), keep_samples=False)
    rng = np.random.default_rng(1)
    made = [Update(float(t), int(q), (0,), float(a), float(b), 0.0, float(s))
            for t, q, a, b, s in zip(np.sort(rng.uniform(0, 4, 200)), rng.choice([1, 2, 3, 5], 200),
                                     rng.normal(size=200), rng.normal(size=200),
                                     rng.uniform(0, 0.05, 200))]
    made[17] = Update(made[17].t, 2, (0,), 0.1, 0.2, 0.0, math.nan)
    tight = {i: 0.02 for i in sc.graph.ids}

    def same(a, b):
        return repr(a) == repr(b)                   # NaN equal to NaN

    for updates in (run.updates, Updates(made)):
        for bound in (cert.sbar, tight):
            assert same(metrics.s_jumps(sc, updates, bound), _old_s_jumps(sc, updates, bound))
        got = metrics.event_stats(sc, [], updates)["adverse_receptions"]
        assert got == _old_adverse(sc, updates)
    peak, bad = metrics.s_jumps(sc, Updates(made), tight)
    assert math.isnan(peak[2]) and peak[4] is None and peak[6] is None and bad > 0
    stranger = Updates([*made[:5], Update(3.9, 99, (0,), 0.0, 0.0, 0.0, 1.0)])
    assert same(metrics.s_jumps(sc, stranger, tight), _old_s_jumps(sc, stranger, tight))
    with pytest.raises(KeyError):
        metrics.jump_samples(sc, stranger)
    assert metrics.jump_samples(sc, Updates(made[:5])).size == 10


def test_rows_of_by_table_and_by_search():
    """Graph.rows_of: a table indexed by id where the ids are dense, a search
    where they are sparse (ids up to scenario.MAX_NODE_ID); the same rows,
    -1 for the leader and for nodes that are no followers."""
    from ppcnet.graph import Graph
    dense = Graph((1, 2, 5, 9), ((0, 1, 1.0), (1, 2, 1.0), (2, 5, 1.0), (5, 9, 1.0)))
    sparse = Graph((1, 2, 5, 2**32 - 1), ((0, 1, 1.0), (1, 2, 1.0), (2, 5, 1.0),
                                           (5, 2**32 - 1, 1.0)))
    assert dense._row_table is not None and sparse._row_table is None
    nodes = np.array([0, 1, 2, 3, 5, 9, 10, 2**32 - 1, 2**33, 5])
    assert dense.rows_of(nodes).tolist() == [-1, 0, 1, -1, 2, 3, -1, -1, -1, 2]
    assert sparse.rows_of(nodes).tolist() == [-1, 0, 1, -1, 2, -1, -1, 3, -1, 2]
    assert dense.rows_of(np.zeros(0, np.int64)).size == 0


def _old_dbar_sup(h, k, ebar, d0, rho0, rho_inf, decay, theta):
    """certificate._dbar_sup as it was (through d_condition_sides): the oracle."""
    from ppcnet.certificate import d_condition_sides
    top = min(d0, rho_inf)

    def ok(d):
        lhs, rhs = d_condition_sides(d, h, k, ebar, rho0, rho_inf, decay, theta)
        return lhs > rhs

    if ok(top * (1.0 - 1e-15)):
        return top
    lo, hi = math.log(top) - 700.0, math.log(top)
    lo = max(lo, math.log(5e-324) + 1.0)
    if not lo < hi or not ok(math.exp(lo)):
        return 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid == lo or mid == hi:
            break
        if ok(math.exp(mid)):
            lo = mid
        else:
            hi = mid
    return min(math.exp(lo), top)


def test_dbar_sup_written_out_is_the_old_one_bit_for_bit():
    """certificate._dbar_sup's condition written out (no call per step)
    against the old one through d_condition_sides, on 3000 drawn followers
    (wide ranges: admissible everywhere, nowhere, or in between)."""
    from ppcnet.certificate import _dbar_sup
    rng = np.random.default_rng(11)
    for _ in range(3000):
        h, k = rng.uniform(0.1, 5), rng.uniform(0.01, 3)
        rho_inf = 10 ** rng.uniform(-3, 0)
        rho0 = rho_inf + 10 ** rng.uniform(-3, 1)
        args = (h, k, h * 10 ** rng.uniform(-2, 1), rho0 * rng.uniform(0.01, 1.0), rho0,
                rho_inf, 10 ** rng.uniform(-2, 1), 10 ** rng.uniform(-1, 2))
        assert repr(_dbar_sup(*args)) == repr(_old_dbar_sup(*args)), args


def test_a_block_in_the_monitors_layout_is_audited_as_numpy_does(passes):
    """The monitor's grid has the followers as the fast axis (monitor.TelemetryGrid.samples),
    where numpy's norm over followers sums pairwise: such a block is not the kernel's
    (audit_compiled.takes), and the figures are numpy's whichever way (helper-41's case)."""
    sc = _generated(200, "random", 1, 10.0)
    rng = np.random.default_rng(11)
    parts = []
    for p in _random_blocks(sc, rng, 6, 120):
        z, zhat, s = (np.ascontiguousarray(x.T).T for x in (p.z, p.zhat, p.s))  # (N, T), N fast
        parts.append(Samples(p.t, p.z0, p.zhat0, z, zhat, s))
    assert not audit_compiled.takes(True, parts[0]) and parts[0].z.strides[0] == 8
    cert = certify(sc)
    audits = []
    for kernel in (True, False):
        a = metrics.Audit(sc, cert)
        if not kernel:
            a._kernel = None
        for p in parts:
            a.add(p)
        audits.append(a)
    ours, numpys = audits
    assert repr(ours.leader_final) == repr(numpys.leader_final) and ours.counts == numpys.counts
    for key in ("sampled", "continuous", "leader_error"):
        assert repr(ours.acc.max(key)) == repr(numpys.acc.max(key))
