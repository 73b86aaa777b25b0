"""simulate's memory independent of the horizon (issue 10): the event
records held as columns, and the grid audited a block at a time as the
reference makes it final, instead of kept whole.

The streamed summary must be the whole grid's, to the last bit, wherever
the stream is used (the ideal network, a declared budget); the compact
records must give back the very records appended."""

import math
import pickle

import numpy as np
import pytest

from ppcnet import metrics
from ppcnet.api import _budget, _injected, reference
from ppcnet.certificate import certify
from ppcnet.reference import simulate
from ppcnet.scenario import load
from ppcnet.records import (Broadcast, Broadcasts, Deliveries, Delivery, Update, Updates,
                            event_columns)
from ppcnet.stream import SETTLE, StreamSamples
from ppcnet.trace import _held_inputs, sample_reference, uniform_grid
from ppcnet.transport.latency import LatencyModel, LinkModel
from tests.conftest import CONFIGS

BUNDLED = sorted(p.name for p in CONFIGS.glob("*.yaml"))
#: the large ones over a shorter horizon (the streamed and the whole run both)
SHORT = {"fleet200.yaml": ["horizon=2"], "large.yaml": ["horizon=6"]}


def _both(sc, inj, budget=None):
    """api.reference as the command calls it (keep_samples=False: streamed
    where it can be) and as the API does (every signal kept whole)."""
    streamed = reference(sc, inj, budget=budget, keep_samples=False)
    whole = reference(sc, inj, budget=budget, keep_samples=True)
    a, b = dict(streamed.summary), dict(whole.summary)
    assert a.pop("wall_time") >= 0 and b.pop("wall_time") >= 0
    return streamed, whole, a, b


@pytest.mark.parametrize("name", BUNDLED)
def test_the_streamed_summary_is_the_whole_grid_summary(name, monkeypatch):
    """Every bundled scenario, the audit cut into many blocks (a small
    CHUNK: both paths cut the grid where metrics.chunk_width says): the
    command's streamed summary equals the whole grid's, every key, and the
    streamed run kept no grid, only a window a fraction of it."""
    monkeypatch.setattr(metrics, "CHUNK", 4001)
    sc = load(CONFIGS / name, SHORT.get(name, []))
    streamed, whole, a, b = _both(sc, _injected(sc, None, 0, None))
    assert a == b
    size = uniform_grid(sc.horizon, 1e-3).size
    width = metrics.chunk_width(sc.graph.n)
    assert size > 3 * width                                  # several blocks
    assert streamed.reference.grid is None and whole.reference.grid.z.shape == (sc.graph.n, size)
    assert streamed.reference.grid_held < size
    assert streamed.broadcasts == whole.broadcasts and streamed.updates == whole.updates


def test_the_streamed_summary_at_the_default_chunk_on_the_paper():
    sc = load(CONFIGS / "paper.yaml", ["horizon=100"])       # 100001 x 6 > 2 CHUNK: 3 blocks
    streamed, _, a, b = _both(sc, _injected(sc, None, 0, None))
    assert a == b and streamed.reference.grid is None
    assert 100001 * sc.graph.n > 2 * metrics.CHUNK


@pytest.mark.parametrize("budget", ["0.02,0.01,2", "0.001,0.0005"])
def test_a_network_with_a_declared_budget_is_streamed_bit_for_bit(budget, monkeypatch):
    """Latency, jitter and loss with --budget: the network-aware constants
    are known before the run, so it streams (ehat from the held inputs the
    reference applied); the summary, network verdict included, is the whole
    grid's. (A tight budget: samples outside it, violations counted.)"""
    monkeypatch.setattr(metrics, "CHUNK", 3001)
    sc = load(CONFIGS / "paper.yaml", ["horizon=8"])
    inj = _injected(sc, "0.01,0.005,0.05", 3, None)
    streamed, whole, a, b = _both(sc, inj, _budget(budget))
    assert a == b and "violations_network" in a and a["network"]["source"] == "budget"
    assert streamed.reference.grid is None


def test_a_measured_network_keeps_the_whole_grid(monkeypatch):
    """Without --budget the network-aware constants come from the network
    the run measured, known only at the end: that case is not streamed
    (the grid is kept, audited a block at a time after the run)."""
    monkeypatch.setattr(metrics, "CHUNK", 3001)
    sc = load(CONFIGS / "paper.yaml", ["horizon=5"])
    inj = _injected(sc, "0.01,0.005,0.05", 3, None)
    streamed, _, a, b = _both(sc, inj)
    assert a == b and a["network"]["source"] == "measured"
    assert streamed.reference.grid is not None


def test_a_block_of_the_stream_is_the_whole_samples_there(monkeypatch):
    """StreamSamples' blocks against sample_reference's columns, signal by
    signal, over a network (ehat from the held inputs)."""
    sc = load(CONFIGS / "hetero.yaml", ["horizon=4"])
    lat = LatencyModel(LinkModel(0.01, 0.005, 0.05), seed=2)
    whole = sample_reference(simulate(sc, latency=lat))
    stream = StreamSamples(sc, 1e-3, network=True)
    seen = []

    def check(tr, t, z):
        part = stream.block(tr, t, z)
        a = len(np.concatenate(seen)) if seen else 0
        seen.append(t)
        ref = whole.columns(a, a + t.size)
        for k in ("t", "z0", "zhat0", "z", "zhat", "s", "ehat"):
            assert getattr(part, k).tobytes() == getattr(ref, k).tobytes(), (k, a)

    tr = simulate(sc, latency=lat, on_block=check, block=333)
    assert np.concatenate(seen).tobytes() == whole.t.tobytes()
    assert tr.grid is None and tr.grid_held < whole.t.size


def test_the_streamed_window_does_not_grow_with_the_horizon():
    """Structural, not timed: the most grid columns the streamed reference
    held at once, over 20 s and 80 s of the paper, in blocks of 500
    columns: a few blocks either way, not the grid."""
    held = {}
    for h in (20, 80):
        sc = load(CONFIGS / "paper.yaml", [f"horizon={h}"])
        blocks = []
        tr = simulate(sc, on_block=lambda tr, t, z: blocks.append(t.size), block=500)
        assert sum(blocks) == uniform_grid(h, 1e-3).size and set(blocks[:-1]) == {500}
        held[h] = tr.grid_held
    assert held[80] <= 4 * 500 * 2 and held[80] < uniform_grid(20, 1e-3).size / 5
    assert held[80] <= 2 * held[20] + 500


def test_followers_that_receive_nothing_do_not_hold_the_window_back():
    """constant_leader: after 3.6 s nobody broadcasts, so no follower makes a
    step final by a reception; the window asks for every follower settled
    (stream.SETTLE) and the reference gives the tails a block at a time, so
    the columns held stay a few blocks at 60 s and 240 s alike (before: the
    whole grid, 60001 and 240001 columns), and the summary is still the
    whole grid's."""
    held = {}
    for h in (60, 240):
        sc = load(CONFIGS / "constant_leader.yaml", [f"horizon={h}"])
        blocks = []
        tr = simulate(sc, on_block=lambda tr, t, z: blocks.append(t.size), block=500)
        assert sum(blocks) == uniform_grid(h, 1e-3).size
        assert tr.updates[-1].t < 5.0                          # quiet for most of the run
        held[h] = tr.grid_held
    assert max(held.values()) <= (2 * SETTLE + 2) * 500
    sc = load(CONFIGS / "constant_leader.yaml", ["horizon=240"])
    _, _, a, b = _both(sc, _injected(sc, None, 0, None))
    assert a == b


@pytest.mark.parametrize("name", ["paper.yaml", "large.yaml", "hetero.yaml"])
def test_settling_every_follower_changes_no_bit(name, monkeypatch):
    """stream.SETTLE 0: the window asks for every follower settled each time
    it moves, the reference makes every step final up to its last event
    then; summary and events are those of the whole grid all the same."""
    import ppcnet.stream as stream
    monkeypatch.setattr(stream, "SETTLE", 0)
    monkeypatch.setattr(metrics, "CHUNK", 4001)
    sc = load(CONFIGS / name, SHORT.get(name, ["horizon=10"]))
    streamed, whole, a, b = _both(sc, _injected(sc, None, 0, None))
    assert a == b and streamed.broadcasts == whole.broadcasts


def test_the_streamed_reference_gives_the_same_events():
    sc = load(CONFIGS / "paper.yaml", ["horizon=6"])
    lat = LatencyModel(LinkModel(0.01, 0.005, 0.05), seed=2)
    for latency in (None, lat):
        a = simulate(sc, latency=latency)
        b = simulate(sc, latency=latency, on_block=lambda *_: None, block=100)
        assert a.broadcasts == b.broadcasts and a.updates == b.updates
        assert a.deliveries == b.deliveries and a.stats == b.stats
    slow = []
    busy = simulate(sc, on_block=lambda *_: slow.append(sum(range(200_000))), block=100)
    assert len(slow) > 10 and busy.wall_time >= 0.0     # on_block's time is not the simulation's
    with pytest.raises(ValueError, match="block must be a positive"):
        simulate(sc, on_block=lambda *_: None)


# -- the compact records -------------------------------------------------------------------

def test_the_columns_give_back_the_records():
    bs = [Broadcast(0.0, 0, 1.5, 0), Broadcast(0.25, 3, -2.0, 1), Broadcast(0.5, 0, 1e-300, 2)]
    us = [Update(0.25, 1, (0, 3), 0.1, -0.2, 0.01, 0.02, (1, 1), 1),
          Update(0.5, 2, (), 0.3, 0.1, 0.0, 0.0),
          Update(0.75, 1, (3,), -0.5, 0.6, 0.02, 0.05, (4,), 3)]
    ds = [Delivery(0, 1, 1, 0.25, 0.26), Delivery(0, 2, 1, 0.25, None)]
    cb, cu, cd = Broadcasts(bs), Updates(us), Deliveries(ds)
    for cols, items in ((cb, bs), (cu, us), (cd, ds)):
        assert len(cols) == len(items) and list(cols) == items and cols == items
        assert cols[-1] == items[-1] and cols[1:] == items[1:] and cols[::2] == items[::2]
        assert cols == type(cols)(items) and cols != items[:-1]
        with pytest.raises(IndexError):
            cols[len(items)]
    assert type(cu[0].senders) is tuple and cu[0].senders == (0, 3) and cd[1].release is None
    for cols in (cb, cu, cd):                    # a Result crosses processes (sweep): pickled
        assert pickle.loads(pickle.dumps(cols)) == cols
    assert event_columns(cu, "update")["s_after"].tolist() == [0.02, 0.0, 0.05]
    assert event_columns(us, "update")["node"].tolist() == [1, 2, 1]
    for recs in (cu, us):                        # only the columns asked for
        assert list(event_columns(recs, "update", ("node", "m"))) == ["node", "m"]
    assert cd.columns(("release",))["release"][1] != cd.columns(("release",))["release"][1]
    assert cb.since(1)["t"].tolist() == [0.25, 0.5] and cb.since(3)["t"].size == 0
    # a record set in place, with another number of senders: the rest unmoved
    new = Update(0.25, 1, (0, 3, 5), 0.1, -0.2, 0.01, 0.03, (1, 1, 2), 2)
    cu[0] = new
    assert list(cu) == [new, *us[1:]]
    cb.append(Broadcast(1.0, 3, 4.0, 2))
    assert cb[3] == Broadcast(1.0, 3, 4.0, 2) and len(cb) == 4
    assert cb.nbytes() == 4 * 8 * len(cb)        # 8 bytes a field, no object per record


def test_the_recorded_held_inputs_are_the_replayed_ones():
    """The r_i the reference applied (Updates' r column) against the replay
    of the records through the senders and seqs (what _held_inputs does for
    any other trace): equal bit for bit; a record set by hand drops the
    column, so the two can never disagree."""
    sc = load(CONFIGS / "cycle.yaml", ["horizon=5"])
    tr = simulate(sc, latency=LatencyModel(LinkModel(0.02, 0.01, 0.1), seed=5))
    assert tr.updates.held_inputs() is not None
    recorded = _held_inputs(tr)
    tr.updates = list(tr.updates)                           # no r column: the replay
    replayed = _held_inputs(tr)
    for (h1, t1, r1), (h2, t2, r2) in zip(recorded, replayed, strict=True):
        assert h1 == h2 and t1.tobytes() == t2.tobytes() and r1.tobytes() == r2.tobytes()
    ups = Updates([tr.updates[0]])
    assert ups.held_inputs() is None                        # appended without r
    mine = simulate(sc, latency=LatencyModel(LinkModel(0.02, 0.01, 0.1), seed=5)).updates
    mine[0] = mine[0]
    assert mine.held_inputs() is None


def test_the_event_figures_from_columns_are_those_from_objects():
    """event_stats, jump_samples and the s_i jumps on the columns and on
    plain lists of the same records: equal (the monitor's traces are lists)."""
    sc = load(CONFIGS / "hetero.yaml", ["horizon=5"])
    tr = simulate(sc)
    bl, ul = list(tr.broadcasts), list(tr.updates)
    assert metrics.event_stats(sc, tr.broadcasts, tr.updates) == metrics.event_stats(sc, bl, ul)
    assert (metrics.jump_samples(sc, tr.updates).tobytes()
            == metrics.jump_samples(sc, ul).tobytes())
    cert = certify(sc)
    assert metrics.s_jumps(sc, tr.updates, cert.sbar) == metrics.s_jumps(sc, ul, cert.sbar)
    peak, _ = metrics.s_jumps(sc, ul, cert.sbar)
    for i in sc.graph.ids:
        mine = [u.s_after for u in ul if u.node == i]
        assert peak[i] == (max(mine) if mine else None)
    assert not math.isnan(metrics.jump_samples(sc, ul).max())


def test_a_copy_of_the_records_has_columns_of_its_own():
    import copy
    tr = simulate(load(CONFIGS / "paper.yaml", ["horizon=1"]))
    for recs in (tr.broadcasts, tr.updates):
        n = len(recs)
        for c in (copy.copy(recs), recs.copy()):
            assert c == recs and type(c) is type(recs)
            c.append(recs[0])
            assert len(c) == n + 1 and len(recs) == n


def test_the_largest_follower_ids_stream_too(monkeypatch):
    """Follower ids up to scenario.MAX_NODE_ID (2**32 - 1): the streamed
    sampling finds each record's row by search, with no table indexed by id
    (one once asked for 30 GB here); the summary is the whole grid's."""
    from ppcnet import generate
    from ppcnet.scenario import MAX_NODE_ID, from_dict
    monkeypatch.setattr(metrics, "CHUNK", 997)
    raw = generate.scenario(5, "random", 2, horizon=2.0)
    new = {i: MAX_NODE_ID - 5 + i for i in range(1, 6)}      # the largest ids there are
    for f in raw["followers"]:
        f["id"] = new[f["id"]]
    for e in raw["edges"]:
        e["from"], e["to"] = new.get(e["from"], e["from"]), new[e["to"]]
    sc = from_dict(raw, "big-ids")
    assert max(sc.graph.ids) == MAX_NODE_ID
    streamed, whole, a, b = _both(sc, _injected(sc, None, 0, None))
    assert a == b and streamed.reference.grid is None
    assert a["transmissions"]["total"] > 50


@pytest.mark.parametrize("held", ["compiled", "numpy"])
def test_stream_blocks_hold_what_held_selects_with_late_first_samples(held, monkeypatch):
    """StreamSamples.block on made-up records, three blocks: a node whose
    first broadcast comes after the first block's start takes that sample
    before it (_held's clip), values change inside and between blocks, a
    block with no records keeps what each node held; s_i decays from each
    follower's last update; a node with no broadcast at all is refused.
    Both ways: _auditc.held, and numpy's _last_at and gathers."""
    from ppcnet import stream
    if held == "numpy":
        monkeypatch.setattr(stream, "_c_held", None)
    elif stream._c_held is None:
        pytest.skip("ppcnet._auditc not built")
    from ppcnet.performance import s_decay
    from ppcnet.trace import Trace, _held
    sc = load(CONFIGS / "paper.yaml", ["horizon=3"])
    nodes = [0, *sc.graph.ids]
    rng = np.random.default_rng(3)
    bcs = [Broadcast(0.0, q, float(q), 0) for q in nodes if q != 2]
    bcs += [Broadcast(0.35, 2, 20.0, 0)]                  # node 2: first sample late
    bcs += [Broadcast(float(t), int(q), float(rng.normal()), 1)
            for t, q in sorted(zip(rng.uniform(0.0, 1.6, 40).round(3), rng.choice(nodes, 40)))
            if q != 2 or t > 0.35]
    bcs.sort(key=lambda b: b.t)
    ups = [Update(float(t), int(q), (0,), 0.0, 0.0, 0.0, float(s))
           for t, q, s in sorted(zip(rng.uniform(0.0, 1.6, 30).round(3),
                                     rng.choice(sc.graph.ids, 30), rng.uniform(0, 1, 30)))]
    trace = Trace(sc, "reference", Broadcasts(bcs), Updates(ups))
    grid = uniform_grid(3.0, 0.01)
    samples = StreamSamples(sc, 0.01)
    parts = [samples.block(trace, grid[a:b], np.zeros((sc.graph.n, b - a)))
             for a, b in ((0, 50), (50, 170), (170, grid.size))]
    zhat = np.hstack([np.vstack([p.zhat0, p.zhat]) for p in parts])
    for row, q in enumerate(nodes):
        mine = [b for b in bcs if b.node == q]
        want = _held(np.array([b.t for b in mine]), np.array([b.value for b in mine]), grid)
        assert (zhat[row] == want).all()
    assert (zhat[2, :35] == 20.0).all()
    s = np.hstack([p.s for p in parts])
    for row, i in enumerate(sc.graph.ids):
        tu = np.array([0.0] + [u.t for u in ups if u.node == i])
        su = np.array([0.0] + [u.s_after for u in ups if u.node == i])
        k = np.searchsorted(tu, grid, "right") - 1
        assert (s[row] == s_decay(su[k], grid - tu[k], sc.follower[i].theta)).all()
    lonely = Trace(sc, "reference", Broadcasts([b for b in bcs if b.node != 3]), Updates([]))
    with pytest.raises(ValueError, match="node 3 has no broadcast"):
        StreamSamples(sc, 0.01).block(lonely, grid[:50], np.zeros((sc.graph.n, 50)))


def test_the_window_moves_its_columns_within_its_buffer_both_ways():
    """GridWindow._place: the kept columns first, moved within the buffer
    where it is large enough (wider and narrower rows), else copied into a
    new one twice the size."""
    from ppcnet.stream import GridWindow
    n = 7
    w = GridWindow(np.arange(200.0), n, 5, lambda *a: None, None)      # 20 columns
    w.z[:] = np.arange(n * 20.0).reshape(n, 20)

    def move(width, start, kept):
        before, buf = w.z[:, start:start + kept].copy(), w._buf
        w._place(width, start, kept)
        assert w.z.shape == (n, width) and (w.z[:, :kept] == before).all()
        w.z[:, kept:] = -1.0                                          # what fill() would write
        return w._buf is buf
    assert not move(30, 4, 16)            # wider than the buffer: a new one, 2 x 7 x 30
    assert w._buf.size == 2 * n * 30
    assert move(50, 9, 21)                # wider rows, in place (from the last row)
    assert move(12, 30, 12)               # narrower rows, in place (from the first)
    assert move(12, 0, 12)                # the same rows
    assert move(9, 0, 0)                  # nothing kept: the buffer reused as it is
    assert not move(70, 2, 7) and w.peak == 70


def test_the_compiled_held_values_are_numpys(monkeypatch):
    """StreamSamples.block from _auditc.held and from numpy (_last_at and its
    gathers): every array of every block the same, bit for bit, over a
    network (held inputs r_i, receptions out of order). Made-up records, the
    clip and the refusal: test_stream_blocks_hold_what_held_selects_..."""
    from ppcnet import stream
    if stream._c_held is None:
        pytest.skip("ppcnet._auditc not built")
    sc = load(CONFIGS / "hetero.yaml", ["horizon=3"])
    tr = simulate(sc, latency=LatencyModel(LinkModel(0.01, 0.005, 0.05), seed=4))
    whole = sample_reference(tr)
    parts = {}
    for how in ("compiled", "numpy"):
        if how == "numpy":
            monkeypatch.setattr(stream, "_c_held", None)
        ss = StreamSamples(sc, 1e-3, network=True)
        parts[how] = [ss.block(tr, whole.t[a:a + 211], whole.z[:, a:a + 211])
                      for a in range(0, whole.t.size, 211)]
        monkeypatch.undo()
    for c, p in zip(*parts.values()):
        for k in ("z0", "zhat0", "zhat", "s", "ehat"):
            assert getattr(c, k).tobytes() == getattr(p, k).tobytes(), k
