"""The Rerun sink reads a Monitor's telemetry grid rather than keeping a
second copy of it (issue 10, "run memory flat"): the recording it writes is
the one a sink with a grid of its own writes from the same input."""

import numpy as np
import pytest

from ppcnet.certificate import certify
from ppcnet.keys import Keys
from ppcnet.monitor import Monitor
from ppcnet.recording import read_rrd
from ppcnet.runtime.agent import build_agents
from ppcnet.runtime.virtual import run_virtual
from ppcnet.scenario import load
from ppcnet.transport.latency import LatencyModel, LinkModel
from ppcnet.viewer import RerunSink
from tests.conftest import CONFIGS

PERIOD = 0.01


@pytest.fixture(scope="module")
def two_recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("sink_grid")
    sc = load(CONFIGS / "paper.yaml", ["horizon=2"])
    cert = certify(sc)
    shared = RerunSink(sc, cert, rrd=str(d / "shared.rrd"), telemetry_rate=1 / PERIOD)
    monitor = Monitor(sc, cert, PERIOD, sink=shared)
    agents = build_agents(sc, LatencyModel(LinkModel(0.01, 0.004), seed=2), PERIOD,
                          lookahead=0.02, telemetry_wake_every=0)
    run_virtual(agents, Keys("sink-grid"), monitor, injections=[])
    shared.close()
    # the same input to a sink of its own, in another order: telemetry last
    own = RerunSink(sc, cert, rrd=str(d / "own.rrd"), telemetry_rate=1 / PERIOD)
    for b in monitor.broadcasts:
        own.broadcast(b.node, b.t)
    for node, rows in monitor._recs.runs():
        own.receptions(node, rows)
    g = monitor.grid
    for q in g.nodes:
        ks = np.flatnonzero(g.have[g.row_of[q]])
        for part in np.array_split(ks, 7):
            own.telemetry(q, g.data[g.row_of[q], part])
    own.close()
    return shared, own, monitor, d


def test_the_sink_reads_the_monitors_grid_and_holds_no_rows(two_recordings):
    shared, own, monitor, _ = two_recordings
    assert shared._grid is monitor.grid
    assert own._grid is not None and own._grid is not monitor.grid
    assert shared._have.dtype == bool and shared._have.shape == monitor.grid.have.shape
    with pytest.raises(RuntimeError):
        shared.share_grid(monitor.grid)       # once, before any telemetry


def test_both_sinks_record_the_same_series(two_recordings):
    *_, d = two_recordings
    a, b = read_rrd(d / "shared.rrd"), read_rrd(d / "own.rrd")
    assert set(a) == set(b) and len(a) > 60
    assert any(e.startswith("/delay/") for e in a) and "/latency/reception_ms" not in a
    for entity in a:
        ta, va = a[entity]
        tb, vb = b[entity]
        oa, ob = np.argsort(ta, kind="stable"), np.argsort(tb, kind="stable")
        assert np.array_equal(ta[oa], tb[ob]), entity
        assert np.array_equal(va[oa], vb[ob], equal_nan=True), entity
    t, _ = a["/envelope/follower_4/upper"]
    assert t.size == round(2 / PERIOD) + 1


def test_a_telemetry_batch_in_the_inbox_holds_indices_not_rows(tmp_path):
    sc = load(CONFIGS / "paper.yaml", ["horizon=1"])
    cert = certify(sc)
    sink = RerunSink(sc, cert, memory=True)
    monitor = Monitor(sc, cert, PERIOD, sink=sink)
    from ppcnet.messages import Telemetry, encode_telemetry
    monitor.on_payload("ppcnet/r/telemetry/3", encode_telemetry(
        [Telemetry(3, PERIOD * k, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0) for k in range(4)]))
    (kind, (node, rows, k), _), = list(sink._inbox)
    assert (kind, node, rows) == ("t", 3, None) and k.tolist() == [0, 1, 2, 3]
    sink.flush()
    assert sink._have[sc.graph.ids.index(3) + 1, :4].all() and not sink._logged.any()
    sink.close()


def test_a_monitor_that_cannot_be_made_leaves_no_files(tmp_path, monkeypatch):
    """RunOutputs.open makes the folder, the event log and the sink, then the
    Monitor on the sink's grid: a failure there too closes and discards them."""
    import ppcnet.monitor
    from ppcnet.options import OutputOptions
    from ppcnet.runtime.outputs import RunOutputs

    def broken(*args, **kwargs):
        raise ValueError("share_grid: periods differ")
    monkeypatch.setattr(ppcnet.monitor, "Monitor", broken)
    sc = load(CONFIGS / "paper.yaml", ["horizon=1"])
    out = RunOutputs(sc, certify(sc), "r", OutputOptions(out_dir=tmp_path / "o"), 100.0)
    with pytest.raises(ValueError, match="periods differ"):
        out.open()
    assert not (tmp_path / "o").exists() and out.sink is None and out.log is None
