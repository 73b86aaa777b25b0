"""The viewer under a network (issue 9, section 5): the per-edge delay
series, the network-aware envelope RerunSink.network() adds (at the end of
a run, for the measured network; at the start, for a declared budget) and
the certificate recorded in /certificate. The .rrd files are read back with
rerun.chunk.RrdReader, as in test_rrd.py."""

from collections import defaultdict

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from ppcnet.certificate import certify
from ppcnet.metrics import signals
from ppcnet.monitor import Monitor
from ppcnet.keys import Keys
from ppcnet.network_certificate import NetworkBudget
from ppcnet.network_measure import as_budget, measure
from ppcnet.reference import simulate
from ppcnet.scenario import load
from ppcnet.runtime.agent import build_agents
from ppcnet.runtime.virtual import run_virtual
from ppcnet.trace import sample_reference
from ppcnet.transport.latency import LatencyModel, LinkModel
from ppcnet.viewer import RerunSink, log_reference
from ppcnet.viewer_layout import _g, certificate_text
from tests.conftest import CONFIGS

DELAY = 0.01          # a constant injected delay, simulated seconds
PERIOD = 0.01         # telemetry period


def read(path):
    """entity -> {sim_time ns: [values]} for scalar entities, and the texts of
    the text entities."""
    series = defaultdict(lambda: defaultdict(list))
    texts = defaultdict(list)
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        scal = [n for n in names if n.endswith("Scalars:scalars")]
        text = [n for n in names if n.endswith("TextDocument:text")]
        if text:
            texts[chunk.entity_path] += [v[0] if isinstance(v, list) else v
                                         for v in batch.column(text[0]).to_pylist() if v]
        if scal and "sim_time" in names:
            ts = batch.column("sim_time").cast(pa.int64()).to_pylist()
            for t, v in zip(ts, batch.column(scal[0]).to_pylist()):
                if v is not None:
                    series[chunk.entity_path][t] += v
    return series, texts


@pytest.fixture(scope="module")
def virtual_recording(tmp_path_factory):
    """A 3 s virtual run with a constant 10 ms injected delay on every edge,
    written to an .rrd; at the end, as the run's verdict would, the measured
    network's certificate is handed to sink.network(.., "measured")."""
    sc = load(CONFIGS / "paper.yaml", ["horizon=3"])
    path = tmp_path_factory.mktemp("viewer_net") / "virtual.rrd"
    cert = certify(sc)
    sink = RerunSink(sc, cert, rrd=str(path), recording_id="virtual-net")
    agents = build_agents(sc, LatencyModel(LinkModel(DELAY), seed=0), PERIOD, lookahead=0.02,
                          telemetry_wake_every=0)
    monitor = Monitor(sc, cert, PERIOD, sink=sink)
    run_virtual(agents, Keys("viewer-net"), monitor, injections=[])
    sink.flush()
    # every grid instant of the run is logged before network(): the envelope comes from
    # what was already logged, none is left for close()
    assert sink._logged.all() and sink._logged.size == round(3.0 / PERIOD) + 1 and not sink._hist
    measured = measure((m.sender, m.node, m.seq, m.t_sent, m.t) for m in monitor.receptions)
    net = certify(sc, network=as_budget(measured)).network
    sink.network(net, "measured")
    sink.close()
    return sc, cert, net, monitor, path


def test_every_delay_sample_is_the_injected_10_ms(virtual_recording):
    sc, _, _, monitor, path = virtual_recording
    series, _ = read(path)
    delay = {e: s for e, s in series.items() if e.startswith("/delay/")}
    carried = {(m.sender, m.node) for m in monitor.receptions if m.seq > 0}
    assert carried and {f"/delay/edge_{q}_{i}" for q, i in carried} == set(delay)
    values = [v for s in delay.values() for vs in s.values() for v in vs]
    assert len(values) == sum(m.seq > 0 for m in monitor.receptions)
    assert values == [DELAY * 1e3] * len(values)        # to the nanosecond: exactly 10 ms
    # at t_applied: each sample on the timeline where its receiver applied it
    applied = sorted(round(m.t * 1e9) for m in monitor.receptions if m.seq > 0)
    assert sorted(t for s in delay.values() for t, vs in s.items() for _ in vs) == applied
    assert {(q, i) for q, i, _ in sc.graph.edges} >= carried


def test_the_measured_envelope_is_rho_plus_delta_net_plus_s_at_every_grid_instant(
        virtual_recording):
    sc, cert, net, _, path = virtual_recording
    series, _ = read(path)
    delta_net = {f.id: f.delta_net for f in net.followers}
    ideal_delta = {f.id: f.delta for f in cert.followers}
    assert all(delta_net[i] > ideal_delta[i] for i in sc.graph.ids)   # 10 ms is not free
    for i in sc.graph.ids:
        ideal = series[f"/envelope/follower_{i}/upper"]
        up = series[f"/envelope/follower_{i}/net_measured/upper"]
        low = series[f"/envelope/follower_{i}/net_measured/lower"]
        assert len(ideal) == round(sc.horizon / PERIOD) + 1
        assert set(up) == set(ideal) == set(low)        # the same grid instants, each once
        for t, (v,) in ideal.items():
            # ideal = rho + Delta + s, so rho + s = ideal - Delta
            expect = v - ideal_delta[i] + delta_net[i]
            assert up[t] == pytest.approx([expect], rel=1e-12, abs=1e-12)
            assert low[t] == pytest.approx([-expect], rel=1e-12, abs=1e-12)
    bound = series["/leader_error/bound_net_measured"]
    assert set(bound) == set(series["/leader_error/bound"])
    assert all(bound[t][0] > series["/leader_error/bound"][t][0] for t in bound)


def test_the_certificate_entity_names_the_measured_network(virtual_recording):
    sc, cert, net, _, path = virtual_recording
    _, texts = read(path)
    doc = texts["/certificate"][-1]           # static: the last one logged is what a user sees
    assert doc.startswith("# Certificate: network-aware (measured)")
    assert "## Network-aware: measured network" in doc
    f = net.followers[0]
    assert f"| {f.id} | {cert.followers[0].delta:.6g} | {f.delta_net:.6g} |" in doc
    for q, i, _ in sc.graph.edges:
        e = net.budget.on(q, i)
        assert f"| {q}->{i} | {e.delay:.6g} | {e.jitter:.6g} | {e.losses} |" in doc


def test_without_network_the_recording_names_the_ideal_certificate(tmp_path):
    sc = load(CONFIGS / "paper.yaml", ["horizon=3"])
    path = tmp_path / "ideal.rrd"
    trace = simulate(sc, grid=0.05)
    smp = sample_reference(trace, 0.05)
    sink = RerunSink(sc, certify(sc), rrd=str(path))
    log_reference(sink, trace, smp)
    sink.close()
    series, texts = read(path)
    assert texts["/certificate"][-1].startswith("# Certificate: ideal network")
    assert not [e for e in series if "net_" in e or e.startswith("/delay/")]


def test_a_declared_budget_at_the_start_and_the_reference_delays(tmp_path):
    # the reference over a network: delays from trace.deliveries; the budget declared
    # before anything is logged, so its envelope comes with every grid() call
    sc = load(CONFIGS / "paper.yaml", ["horizon=5"])
    link = LatencyModel(LinkModel(0.004, 0.002, 0.1), seed=3)
    trace = simulate(sc, latency=link, grid=0.05)
    smp = sample_reference(trace, 0.05)
    budget = NetworkBudget(0.006, 0.002, 3)
    cert = certify(sc, network=budget)
    path = tmp_path / "ref.rrd"
    sink = RerunSink(sc, cert, rrd=str(path))
    sink.network(cert.network, "budget")
    with pytest.raises(ValueError, match="already"):
        sink.network(cert.network, "budget")
    with pytest.raises(ValueError, match="source"):
        sink.network(cert.network, "declared")
    log_reference(sink, trace, smp)
    sink.close()
    series, texts = read(path)
    applied = [d for d in trace.deliveries
               if d.release is not None and d.seq > 0 and d.release <= sc.horizon]
    lost = [d for d in trace.deliveries if d.release is None]
    assert lost and applied                              # the link model loses and delivers
    got = sorted((e, t, v) for e, s in series.items() if e.startswith("/delay/")
                 for t, vs in s.items() for v in vs)
    want = sorted((f"/delay/edge_{d.sender}_{d.receiver}", round(d.release * 1e9),
                   (d.release - d.t_sent) * 1e3) for d in applied)
    assert [g[:2] for g in got] == [w[:2] for w in want]
    assert np.allclose([g[2] for g in got], [w[2] for w in want], rtol=0, atol=5e-7)   # 1 ns
    assert all(4 - 1e-9 <= g[2] <= 6 + 1e-9 for g in got)
    # the envelope from the certificate's own numbers and the reference's rho, s
    sig = signals(sc, smp)
    ns = np.round(smp.t * 1e9).astype(np.int64)
    for k, f in enumerate(cert.network.followers):
        up = series[f"/envelope/follower_{f.id}/net_budget/upper"]
        expect = sig["rho"][k] + smp.s[k] + f.delta_net
        assert [up[t][0] for t in ns] == pytest.approx(list(expect), rel=1e-12)
    doc = texts["/certificate"][-1]
    assert doc.startswith("# Certificate: network-aware (budget)")
    assert "(D = 0.006 s, J = 0.002 s, L = 3 where none" in doc


def test_a_zero_measured_network_is_recorded_as_the_ideal_constants(tmp_path):
    # certify gives network None for a zero budget: network(None, ...) says so in
    # /certificate and plots nothing more than the ideal envelope
    sc = load(CONFIGS / "paper.yaml", ["horizon=2"])
    cert = certify(sc)
    assert certify(sc, network=NetworkBudget(0.0)).network is None
    path = tmp_path / "zero.rrd"
    trace = simulate(sc, grid=0.05)
    sink = RerunSink(sc, cert, rrd=str(path))
    log_reference(sink, trace, sample_reference(trace, 0.05))
    sink.network(None, "measured")
    sink.close()
    with pytest.raises(RuntimeError, match="after close"):
        sink.network(None, "budget")
    series, texts = read(path)
    doc = texts["/certificate"][-1]
    assert doc.startswith("# Certificate: network-aware (measured)")
    assert "No delay, jitter or loss after t = 0" in doc
    assert f"| {cert.followers[0].id} | {cert.followers[0].delta:.6g} | " \
        f"{cert.followers[0].sbar:.6g} |" in doc
    assert not [e for e in series if "net_" in e]


def test_the_blueprint_adds_the_delay_view_once_delays_arrive():
    # the layout itself is tested in test_viewer_layout.py
    from ppcnet.viewer_layout import Layout, blueprint, views
    sc = load(CONFIGS / "paper.yaml")
    origins = {str(v.origin) for v in views(blueprint(sc))}
    assert "/delay" not in origins and "/certificate" in origins
    assert "/delay" in {str(v.origin) for v in views(blueprint(sc, Layout(delay=True)))}


def test_the_certificate_gives_each_edge_its_own_budget_or_the_default(paper):
    # edges given their own budget and the others the default, as NetworkBudget.on says
    edges = [(q, i) for q, i, _ in paper.graph.edges]
    budget = NetworkBudget(0.006, 0.002, 3, edges={edges[0]: (0.009, 0.001, 1),
                                                   edges[-1]: (0.004, 0.0, 0)})
    cert = certify(paper, network=budget)
    text = certificate_text(paper, cert, {"budget": cert.network})
    rows = [f"| {q}->{i} | {_g(e.delay)} | {_g(e.jitter)} | {e.losses} |"
            for q, i in edges for e in [budget.on(q, i)]]
    lines = text.splitlines()
    at = lines.index(rows[0])
    assert lines[at:at + len(rows)] == rows
    assert len({r.split(" | ", 1)[1] for r in rows}) == 3          # both given and the default
