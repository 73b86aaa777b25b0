"""A run's memory over the horizon: what the monitor keeps grows by typed
columns only (a stated number of bytes per record), and the viewer sink
holds a bounded amount between its flushes on the virtual clock, whatever
the horizon. Counted, not timed: the objects reachable from the monitor and
the items the sink held, after N and 2N simulated seconds."""

import gc
import types
from array import array

import numpy as np
import pytest

from ppcnet.certificate import certify
from ppcnet.keys import Keys
from ppcnet.monitor import KNOWN_INSTANTS, Monitor
from ppcnet.reception_store import CHUNK_ROWS, PENDING, RECORD_BYTES, ReceptionStore
from ppcnet.runtime import virtual
from ppcnet.runtime.agent import build_agents
from ppcnet.scenario import load
from ppcnet.transport.latency import LatencyModel, LinkModel
from ppcnet.viewer import RerunSink
from tests.conftest import CONFIGS

PERIOD = 0.01


class Log:
    """An event log that keeps nothing."""

    def write(self, record):
        pass

    def write_text(self, text):
        pass


def run(horizon: float, tmp_path, flush_items: int, monkeypatch, link=None):
    """The paper over ``horizon`` on the virtual clock, with a recording sink
    whose inbox is measured at each flush: (monitor, sink, inbox sizes)."""
    monkeypatch.setattr(virtual, "VIRTUAL_SINK_FLUSH_ITEMS", flush_items)
    monkeypatch.setattr(virtual, "VIRTUAL_SINK_FLUSH_PER_NODE", 1)
    sc = load(CONFIGS / "paper.yaml", [f"horizon={horizon!r}"])
    cert = certify(sc)
    sink = RerunSink(sc, cert, rrd=str(tmp_path / f"h{horizon:g}.rrd"), telemetry_rate=1 / PERIOD)
    held = []
    flush = sink.flush

    def measured_flush():
        held.append(len(sink._inbox))
        flush()
    sink.flush = measured_flush
    monitor = Monitor(sc, cert, PERIOD, sink=sink, log=Log())
    agents = build_agents(sc, LatencyModel(link or LinkModel(), seed=3), PERIOD, lookahead=0.02,
                          telemetry_wake_every=0)
    virtual.run_virtual(agents, Keys("mem"), monitor)
    return monitor, sink, held


#: what the monitor's state refers to but does not own (a route's bound method, classes)
CODE = (type, types.FunctionType, types.MethodType, types.BuiltinFunctionType, types.ModuleType)


def reachable(monitor) -> tuple[int, int]:
    """(Python objects reachable from the monitor's own state, bytes of the
    typed columns among them); not the scenario, certificate, sink or log,
    nor the bounded text cache of recent broadcast instants (tested apart)."""
    skip = {id(monitor.sc), id(monitor.cert), id(monitor.sink), id(monitor.log),
            id(monitor._instants)}
    seen, todo, typed = set(), [v for v in vars(monitor).values() if id(v) not in skip], 0
    while todo:
        o = todo.pop()
        if id(o) in seen or id(o) in skip or isinstance(o, CODE):
            continue
        seen.add(id(o))
        if isinstance(o, np.ndarray):
            typed += o.nbytes if o.base is None else 0
            if o.base is not None:
                todo.append(o.base)
            continue
        if isinstance(o, array):
            typed += o.itemsize * len(o)
            continue
        if isinstance(o, (bytes, bytearray)):
            typed += len(o)
            continue
        todo.extend(gc.get_referents(o))
    return len(seen), typed


@pytest.mark.parametrize("link", [None, LinkModel(0.005, 0.002, 0.02)], ids=["ideal", "link"])
def test_the_monitor_keeps_typed_columns_only(tmp_path, monkeypatch, link):
    short, _, _ = run(8.0, tmp_path, 1 << 11, monkeypatch, link)
    long, _, _ = run(16.0, tmp_path, 1 << 11, monkeypatch, link)
    assert long.n_receptions > 1.5 * short.n_receptions > 0
    assert len(long.broadcasts) > 1.5 * len(short.broadcasts)
    for m in (short, long):        # fewer than PENDING batches wait to be packed, then none
        assert len(m._recs._pending) < PENDING
        m._recs._pack()
    objects_short, bytes_short = reachable(short)
    objects_long, bytes_long = reachable(long)
    # a new chunk of records is three objects (its two arrays and their tuple)
    chunks = long.n_receptions // CHUNK_ROWS - short.n_receptions // CHUNK_ROWS
    assert objects_long <= objects_short + 3 * chunks + 8
    # and the bytes grow by the records and broadcasts kept: RECORD_BYTES (81) a record
    # (in chunks of CHUNK_ROWS) and 32 a broadcast (array growth: up to 1/8 more)
    grown = bytes_long - bytes_short
    records = long.n_receptions - short.n_receptions
    broadcasts = len(long.broadcasts) - len(short.broadcasts)
    grid = long.grid.data.nbytes + long.grid.have.nbytes - short.grid.data.nbytes - short.grid.have.nbytes
    assert grown - grid <= RECORD_BYTES * (records + CHUNK_ROWS) + 32 * broadcasts * 1.25 + 4096
    assert len(long._instants) <= KNOWN_INSTANTS


def test_the_sink_holds_a_bounded_amount_between_flushes(tmp_path, monkeypatch):
    items = 1 << 10
    short, _, held_short = run(8.0, tmp_path, items, monkeypatch)
    long, sink, held_long = run(16.0, tmp_path, items, monkeypatch)
    # flushed as it went, about twice as often over twice the horizon
    assert len(held_long) >= 1.5 * len(held_short) > 10
    # never more held than the items counted since the last flush, plus what
    # came between two checks (broadcasts: at most one telemetry batch apart)
    assert max(held_long) <= 2 * items and max(held_short) <= 2 * items
    assert not sink._buf or not any(sink._buf.values())      # (sent at close)


def test_the_grid_gives_the_samples_the_old_two_copies_gave_in_one(tmp_path, monkeypatch):
    monitor, _, _ = run(2.0, tmp_path, 1 << 11, monkeypatch)
    g, ids = monitor.grid, monitor.sc.graph.ids
    ks = g.complete()[::3]
    smp = g.samples(ks, ids)
    lead = g.data[g.row_of[0], ks]
    fol = g.data[[g.row_of[i] for i in ids]][:, ks]          # the two copies it replaced
    for got, want in ((smp.t, lead[:, 0]), (smp.z0, lead[:, 1]), (smp.zhat0, lead[:, 2]),
                      (smp.z, fol[:, :, 1]), (smp.zhat, fol[:, :, 2]), (smp.s, fol[:, :, 4]),
                      (smp.ehat, fol[:, :, 3])):
        # the same values in the same layout: numpy's reductions (the norm over
        # followers) take their order from the strides, so their last bits too
        assert got.shape == want.shape and got.strides == want.strides
        assert np.array_equal(got, want, equal_nan=True)


def test_the_store_gives_every_batch_back_in_arrival_order(monkeypatch):
    from ppcnet import reception_store
    from ppcnet.messages import RECEPTION_DTYPE
    monkeypatch.setattr(reception_store, "PENDING", 3)
    rng = np.random.default_rng(5)
    store, batches = ReceptionStore(chunk_rows=7), []
    for _ in range(40):
        rows = np.zeros(int(rng.integers(0, 12)), RECEPTION_DTYPE)
        for name in RECEPTION_DTYPE.names:
            rows[name] = rng.integers(0, 1000, rows.size)
        rows = np.frombuffer(b"xx" + rows.tobytes(), RECEPTION_DTYPE, offset=2)   # as decoded
        node = int(rng.integers(1, 4))
        store.add(node, rows)
        batches.append((node, rows.copy()))
        assert len(store._pending) < 3 and store.count == sum(r.size for _, r in batches)
    rows, node = store.arrays()
    want = np.concatenate([r for _, r in batches])
    assert rows.tobytes() == want.tobytes()
    assert node.tolist() == [q for q, r in batches for _ in range(r.size)]
    runs = list(store.runs(5))
    assert np.concatenate([r for _, r in runs]).tobytes() == want[5:].tobytes()
    assert all(a[0] != b[0] for a, b in zip(runs, runs[1:]))     # runs of one receiver
    assert store.nbytes() <= RECORD_BYTES * (want.size + 7)


def test_the_summary_audits_blocks_laid_out_as_the_whole_samples(tmp_path, monkeypatch):
    monitor, _, _ = run(3.0, tmp_path, 1 << 11, monkeypatch)
    whole, missing = monitor.samples()
    cols, missing_too = monitor.grid_columns()
    assert missing == missing_too and np.array_equal(cols.t, whole.t)
    for a, b in ((0, 7), (5, 90), (100, cols.t.size)):
        got, want = cols.columns(a, b), whole.columns(a, b)
        for f in ("t", "z0", "zhat0", "z", "zhat", "s", "ehat"):
            g, w = getattr(got, f), getattr(want, f)
            assert g.strides == w.strides and np.array_equal(g, w, equal_nan=True)
