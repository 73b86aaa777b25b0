"""The sink's flush hands Rerun's bindings the arrow arrays rr.send_columns
would build (issue 10: fewer Python costs per entity): the recording is the
one the send_columns path writes, chunk for chunk. Two virtual runs of a
fleet (more than FLEET followers) under an injected network, with a budget
declared at the start and the measured network added at the end, and the
reference's path (log_reference) on the same scenario: one sink through
viewer.py, the other through the flush, inbox and broadcasts of ee875f0
(below, kept as the oracle: rec.send_columns an entity at a time). Every chunk of every entity is compared:
its timelines, components, field metadata and values; only the row and
chunk ids (random) are left out."""

from collections import defaultdict

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from ppcnet import generate, viewer
from ppcnet.certificate import certify
from ppcnet.keys import Keys
from ppcnet.graph import LEADER
from ppcnet.monitor import Monitor, join_rows
from ppcnet.network_certificate import NetworkBudget
from ppcnet.network_measure import as_budget, measure
from ppcnet.recording import read_rrd
from ppcnet.reference import simulate
from ppcnet.runtime.agent import build_agents
from ppcnet.runtime import virtual
from ppcnet.runtime.virtual import run_virtual
from ppcnet.scenario import from_dict
from ppcnet.trace import sample_reference
from ppcnet.transport.latency import LatencyModel, LinkModel
from ppcnet.viewer import RerunSink, log_reference
from ppcnet.viewer_layout import FLEET, TIMELINE, WALL_TIMELINE, log_rates

PERIOD = 0.01
ROW_ID = "rerun.controls.RowId"
MOMENT = {ROW_ID, "RecordingInfo:start_time"}      # random, or the moment


def _send_columns_flush(self) -> None:
    """RerunSink._flush of ee875f0: rr.TimeColumn and rr.Scalars.columns per
    entity through rec.send_columns."""
    self._drain_inbox()
    self._complete_rows()
    indexes: dict[tuple, list] = {}
    for entity, parts in self._buf.items():
        if not parts:
            continue
        for timed in (True, False):
            sel = [p for p in parts if (p[2] is not None) == timed]
            if not sel:
                continue
            v = np.concatenate([p[1] for p in sel])
            key = (timed, *(id(p[0]) for p in sel), *(id(p[2]) for p in sel if timed))
            index = indexes.get(key)
            if index is None:
                t = np.concatenate([p[0] for p in sel])
                ns = np.round(t * 1e9).astype(np.int64).astype("timedelta64[ns]")
                index = [rr.TimeColumn(TIMELINE, duration=ns)]
                if timed:
                    w = np.concatenate([p[2] for p in sel])
                    index.append(rr.TimeColumn(WALL_TIMELINE, timestamp=np.round(
                        np.nan_to_num(w) * 1e9).astype(np.int64).astype("datetime64[ns]")))
                indexes[key] = index
            self.rec.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=v))
        parts.clear()
    if self._fleet and self._bins_changed:
        self._bins_changed = False
        log_rates(self.rec, self._bins, self._bin, self.sc.horizon)
    self._send_layout()


def _old_drain_inbox(self) -> None:
    """RerunSink._drain_inbox of ee875f0: a broadcast list per node, join_rows."""
    q = self._inbox
    inbox = [q.popleft() for _ in range(len(q))]
    events: dict[int, tuple[list, list]] = defaultdict(lambda: ([], []))
    recs, rec_walls = [], []
    tel_rows, tel_ks, tel_walls = [], [], []
    row_of = {q: r for r, q in enumerate(self._nodes)}
    for kind, item, wall in inbox:
        if kind == "t":
            node, rows, k = item
            if rows is not None:
                self._own_grid().add(node, rows, k)
            tel_rows.append(row_of[node])
            tel_ks.append(k)
            tel_walls.append(wall)
        elif kind == "b":
            ts, ws = events[item[0]]
            ts.append(item[1])
            ws.append(wall)
        else:
            recs.append(item)
            rec_walls.append(wall)
    if tel_ks:
        sizes = [k.size for k in tel_ks]
        ks = np.concatenate(tel_ks)
        self._have[np.repeat(tel_rows, sizes), ks] = True
        np.fmax.at(self._arrived, ks, np.repeat(tel_walls, sizes))
    for q, (ts, ws) in events.items():
        _old_events(self, q, ts, ws)
    if recs:
        rows = join_rows([r for _, r in recs])
        sizes = [r.size for _, r in recs]
        node = np.repeat(np.array([q for q, _ in recs], np.int64), sizes)
        wall = np.repeat(np.array(rec_walls, float), sizes)
        lw = rows["latency_wall"]
        fin = np.isfinite(lw)
        if fin.any():
            self.layout.latency = True
            self._col("latency/reception_ms", rows["t"][fin], lw[fin] * 1e3, wall[fin])
        self._delay_cols(rows["sender"], node, rows["seq"], rows["t_sent"], rows["t"], wall)


def _old_events(self, q: int, ts, walls=None) -> None:
    self._col(f"events/node_{q}", ts, [float(q)] * len(ts), walls)
    row = q if q == LEADER else 1 + self._ids.index(q)
    k = np.clip((np.asarray(ts, float) / self._bin).astype(int), 0, self._bins.shape[1] - 1)
    np.add.at(self._bins[row], k, 1.0)
    self._bins_changed = True


def _old_log_reference(sink, trace, smp) -> None:
    """viewer.log_reference of ee875f0 (the broadcasts a node at a time)."""
    dt = float(smp.t[1] - smp.t[0]) if smp.t.size > 1 else 0.0
    every = max(1, int(round(sink._period / dt))) if sink._fleet and dt > 0 else 1
    if dt > 0:
        sink._rates = (1.0 / (dt * every), 1.0 / dt)
    sink.grid(smp, every=every)
    by_node: dict[int, list[float]] = defaultdict(list)
    for b in trace.broadcasts:
        by_node[b.node].append(b.t)
    for q, ts in by_node.items():
        _old_events(sink, q, ts)
    horizon = trace.scenario.horizon
    sink._delays((d.sender, d.receiver, d.seq, d.t_sent, d.release) for d in trace.deliveries
                 if d.release is not None and d.release <= horizon)
    sink.flush()


class _Clock:
    """time.time() for the sink: the same walls in both runs (0.5 ms apart)."""

    def __init__(self) -> None:
        self.now = 1.8e9

    def time(self) -> float:
        self.now += 5e-4
        return self.now


def _values(c: pa.Array) -> list:
    """A column's values, exactly: times as int64 nanoseconds, floats by repr
    (shortest round trip; NaN as nan)."""
    if pa.types.is_duration(c.type) or pa.types.is_timestamp(c.type):
        c = c.cast(pa.int64())
    return [repr(v) for v in c.to_pylist()]


def content(path) -> tuple[dict[str, list], dict[str, list]]:
    """entity -> its rows in row id order (the order they were sent), each its
    static flag, schema metadata, fields (name, type, metadata) and values;
    and entity -> the sizes of its temporal chunks. Without the row ids,
    the chunk ids and the recording's start time; without the chunking of
    static rows (rec.log's batcher merges them as its timing falls)."""
    rows: dict[str, list] = defaultdict(list)
    sizes: dict[str, list] = defaultdict(list)
    for chunk in RrdReader(str(path)).stream():
        b = chunk.to_record_batch()
        meta = sorted((k, v) for k, v in (b.schema.metadata or {}).items() if k != b"rerun:id")
        fields = sorted(((f.name, str(f.type), sorted((f.metadata or {}).items())), _values(c))
                        for f, c in zip(b.schema, b.columns) if f.name not in MOMENT)
        head = (chunk.is_static, meta, [f for f, _ in fields])
        for j, row_id in enumerate(b.column(ROW_ID).to_pylist()):
            rows[chunk.entity_path].append((row_id, repr((head, [v[j] for _, v in fields]))))
        if not chunk.is_static:
            sizes[chunk.entity_path].append(b.num_rows)
    return ({e: [r for _, r in sorted(rs)] for e, rs in rows.items()},
            {e: sorted(n) for e, n in sizes.items()})


def _record(path, sc, old: bool, monkeypatch, reference: bool = False) -> RerunSink:
    monkeypatch.setattr(viewer, "time", _Clock())
    budget = NetworkBudget(0.008, 0.004, 2)
    cert = certify(sc)
    sink = RerunSink(sc, cert, rrd=str(path), recording_id="flush", telemetry_rate=1 / PERIOD)
    if old:
        sink._flush = _send_columns_flush.__get__(sink)
        sink._drain_inbox = _old_drain_inbox.__get__(sink)
    sink.network(certify(sc, network=budget).network, "budget")   # with every grid() call
    link = LatencyModel(LinkModel(0.005, 0.002, 0.05), seed=4)
    if reference:
        trace = simulate(sc, latency=link, grid=0.002)
        (_old_log_reference if old else log_reference)(sink, trace, sample_reference(trace, 0.002))
        sink.close()
        return sink
    monkeypatch.setattr(virtual, "VIRTUAL_SINK_FLUSH_ITEMS", 400)     # several flushes
    monkeypatch.setattr(virtual, "VIRTUAL_SINK_FLUSH_PER_NODE", 1)
    monkeypatch.setattr(virtual, "VIRTUAL_TELEMETRY_BATCH", 40)        # rows complete as it runs
    monitor = Monitor(sc, cert, PERIOD, sink=sink)
    agents = build_agents(sc, link, PERIOD, lookahead=0.02, telemetry_wake_every=0)
    run_virtual(agents, Keys("flush"), monitor, injections=[])
    sink.flush()
    measured = measure((m.sender, m.node, m.seq, m.t_sent, m.t) for m in monitor.receptions)
    sink.network(certify(sc, network=as_budget(measured)).network, "measured")   # read back
    sink.close()
    return sink


@pytest.fixture(scope="module")
def fleet():
    return from_dict(generate.scenario(FLEET + 4, "random", 3, horizon=1.5))


@pytest.mark.parametrize("reference", [False, True], ids=["virtual", "reference"])
def test_the_flush_writes_what_send_columns_writes(tmp_path, fleet, monkeypatch, reference):
    sinks = [_record(tmp_path / f"{name}.rrd", fleet, name == "old", monkeypatch, reference)
             for name in ("new", "old")]
    (new, new_sizes), (old, old_sizes) = content(tmp_path / "new.rrd"), content(tmp_path / "old.rrd")
    assert set(new) == set(old)
    for entity in old:
        assert new[entity] == old[entity], entity
    assert new_sizes == old_sizes                 # the same chunks: one a send
    # what the comparison covered: every kind of series, both timelines, several flushes
    ids = fleet.graph.ids
    scalars = {e for e, rs in old.items() if any("Scalars:scalars" in r for r in rs)}
    assert {f"/envelope/follower_{ids[-1]}/net_budget/upper", "/fleet/s_ratio/p95",
            "/leader_error/bound_net_budget", "/events/node_0"} <= scalars
    assert any(e.startswith("/delay/edge_") for e in scalars)
    timed = [e for e in scalars if any(f"'{WALL_TIMELINE}'" in r for r in old[e])]
    if reference:
        assert not timed
    else:
        assert "/leader_error/bound_net_measured" in scalars and len(timed) > 7 * len(ids)
        assert len(old_sizes[f"/states/follower_{ids[0]}"]) >= 3       # flushed more than once
    assert sum(map(len, old.values())) > 5000
    assert not any(s._buf.get(e) for s in sinks for e in s._buf)


def test_the_comparison_sees_one_value_changed(tmp_path, fleet, monkeypatch):
    # the same input but one value of one series: content() tells them apart
    paths = []
    for name, x in (("a", 0.25), ("b", 0.25 + 2 ** -50)):
        sink = RerunSink(fleet, certify(fleet), rrd=str(tmp_path / f"{name}.rrd"),
                         recording_id="one")
        sink._col("states/leader", np.array([0.0, 0.5]), np.array([0.125, x]))
        sink._col("events/node_0", np.array([0.0]), np.array([0.0]), np.array([1.8e9]))
        sink.close()
        paths.append(tmp_path / f"{name}.rrd")
    (a, _), (b, _) = content(paths[0]), content(paths[1])
    assert set(a) == set(b) and a["/events/node_0"] == b["/events/node_0"]
    assert a["/states/leader"] != b["/states/leader"]


def test_an_entity_with_several_parts_in_one_flush_sends_them_all(tmp_path, fleet):
    # two grid() calls' worth of one series (700 rows each) before a flush: one chunk of 1400
    sink = RerunSink(fleet, certify(fleet), rrd=str(tmp_path / "parts.rrd"), recording_id="parts")
    t = np.arange(1400) * 1e-3
    v = np.sin(t)
    sink._col("states/leader", t[:700], v[:700])
    sink._col("states/leader", t[700:], v[700:])
    sink.close()
    got_t, got_v = read_rrd(tmp_path / "parts.rrd")["/states/leader"]
    assert np.array_equal(got_v, v) and np.array_equal(np.round(got_t * 1e9), np.round(t * 1e9))
    assert content(tmp_path / "parts.rrd")[1]["/states/leader"] == [1400]


def test_a_broadcast_of_a_node_not_in_the_graph_is_refused(tmp_path, fleet):
    sink = RerunSink(fleet, certify(fleet), memory=True)
    with pytest.raises(ValueError, match=r"not in the graph: \[999\]"):
        sink._events(np.array([0, 999, 1]), np.array([0.0, 0.1, 0.2]))
    assert not sink._bins.any() and not sink._buf
    sink._events(np.array([3, 0, 3]), np.array([0.0, 0.1, 0.2]))
    assert sink._bins[0].sum() == 1 and sink._bins[fleet.graph.ids.index(3) + 1].sum() == 2
    assert list(sink._buf) == ["events/node_3", "events/node_0"]         # first come first


def test_a_column_of_another_length_is_refused_where_it_is_made(tmp_path, fleet):
    sink = RerunSink(fleet, certify(fleet), memory=True)
    with pytest.raises(ValueError, match=r"states/leader: 1 values for 2 instants"):
        sink._col("states/leader", [0.0, 0.1], [1.0])
    with pytest.raises(ValueError, match=r"states/leader: 2 values for 2 instants"):
        sink._col("states/leader", [0.0, 0.1], [1.0, 2.0], wall=[1.0])
    assert not sink._buf["states/leader"]


def test_a_failed_send_sends_nothing_twice_and_the_recording_is_finished(tmp_path, fleet,
                                                                          monkeypatch):
    """A send the bindings refuse ends that flush (the error is raised), but
    what it held is not sent again by the next, and close() still writes the
    recording whole (its footer: readable)."""
    path = tmp_path / "failed.rrd"
    sink = RerunSink(fleet, certify(fleet), rrd=str(path), recording_id="failed")
    real, calls = viewer.bindings.send_arrow_chunk, []

    def once_failing(entity, **kw):
        calls.append(entity)
        if entity == "states/bad":
            raise RuntimeError("refused")
        return real(entity, **kw)
    monkeypatch.setattr(viewer.bindings, "send_arrow_chunk", once_failing)
    for name in ("good", "bad"):
        sink._col(f"states/{name}", [0.0, 0.1], [1.0, 2.0])
    with pytest.raises(RuntimeError, match="refused"):
        sink.flush()
    sink._col("states/later", [0.2], [3.0])
    sink.close()
    assert calls == ["states/good", "states/bad", "states/later"]
    got = read_rrd(path)
    assert got["/states/good"][1].tolist() == [1.0, 2.0] and got["/states/later"][1].tolist() == [3.0]
    assert "/states/bad" not in got


def test_the_recording_does_not_follow_the_callers_buffer(tmp_path, fleet):
    path = tmp_path / "copy.rrd"
    sink = RerunSink(fleet, certify(fleet), rrd=str(path), recording_id="copy")
    v = np.array([1.0, 2.0])
    sink._col("states/leader", [0.0, 0.1], v)
    sink.flush()
    v[:] = 7.0
    sink.close()
    assert read_rrd(path)["/states/leader"][1].tolist() == [1.0, 2.0]


def test_no_broadcasts_log_nothing(fleet):
    sink = RerunSink(fleet, certify(fleet), memory=True)
    sink._events(np.array([], int), np.array([]))
    assert not sink._buf and not sink._bins.any()
