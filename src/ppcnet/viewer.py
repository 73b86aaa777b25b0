"""Rerun sink: the entity layout, the default blueprint, live gRPC server and
.rrd file (see ../shared/notes/zenoh_rerun.md).

Everything is logged on the ``sim_time`` timeline (a duration, simulated
seconds) in batches with ``send_columns``. The reference simulator and the
emulator's monitor write the same entities:

    states/leader, states/follower_<i>          z_0, z_i
    inputs/follower_<i>                         u_i
    normalized/sampled_max, normalized/continuous_max, normalized/bound
                                                max_i |ehat_i|/(rho_i+s_i), max_i |e_i|/(rho_i+Delta_i+s_i), 1
    envelope/follower_<i>/{e,ehat,upper,lower}  e_i, ehat_i, +-(rho_i+Delta_i+s_i)
    envelope/follower_<i>/net_<source>/{upper,lower}
                                                +-(rho_i+Delta_i^net+s_i), after network()
    correction/follower_<i>                     s_i
    leader_error/{norm,bound}                   ||z - 1 z_0||, eq:leader_result
    leader_error/bound_net_<source>             eq:leader_result with Delta^net, sbar^net
    events/node_<q>                             one point (value q) per broadcast
    latency/reception_ms                        measured network latency per reception (emulation)
    delay/edge_<q>_<i>                          t_applied - t_sent [ms simulated], per sample after t = 0
    certificate                                 (static text) the certificate the envelopes use

``network(net, source)`` adds the network-aware envelope (docs/network.md)
for a declared budget (``source="budget"``, at the start) or the measured
network (``source="measured"``, at the end, for every instant logged so far).
"""

from __future__ import annotations

import os
import threading
from collections import defaultdict

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .certificate import Certificate
from .graph import LEADER
from .metrics import signals
from .scenario import Scenario
from .trace import Samples

TIMELINE = "sim_time"
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def _color(k: int):
    return PALETTE[k % len(PALETTE)]


def highlighted_follower(sc: Scenario) -> int:
    """The follower whose envelope gets its own view: 4 as in the paper's
    figure when it exists, else the last follower."""
    return 4 if 4 in sc.graph.ids else sc.graph.ids[-1]


def blueprint(sc: Scenario) -> rrb.Blueprint:
    f = highlighted_follower(sc)
    views = [
        rrb.TimeSeriesView(origin="/states", name="Leader and follower states"),
        rrb.TimeSeriesView(origin="/inputs", name="Follower inputs u_i"),
        rrb.TimeSeriesView(origin="/normalized", name="Max normalized errors (bound 1)"),
        rrb.TimeSeriesView(origin=f"/envelope/follower_{f}",
                           name=f"e_{f} and its envelope +-(rho+Delta+s)"),
        rrb.TimeSeriesView(origin="/correction", name="Correction terms s_i"),
        rrb.TimeSeriesView(origin="/events", name="Broadcasts per node"),
        rrb.TimeSeriesView(origin="/latency", name="Reception latency [ms wall]"),
        rrb.TimeSeriesView(origin="/delay", name="Delay per edge [ms simulated]"),
        rrb.TimeSeriesView(origin="/leader_error", name="||z - 1 z0|| and eq:leader_result"),
        rrb.TextLogView(origin="/faults", name="Faults"),
        rrb.TextDocumentView(origin="/certificate", name="Certificate"),
    ]
    return rrb.Blueprint(rrb.Grid(*views), rrb.TimePanel(timeline=TIMELINE), collapse_panels=False)


class RerunSink:
    """Batches signals and events and sends them to the chosen sinks."""

    def __init__(self, sc: Scenario, cert: Certificate, rrd: str | None = None,
                 serve_port: int | None = None, spawn: bool = False, recording_id: str | None = None,
                 memory: bool = False, telemetry_rate: float = 100.0):
        self.sc, self.cert = sc, cert
        self.rec = rr.RecordingStream("ppcnet", recording_id=recording_id)
        sinks = []
        if serve_port is not None:
            sinks.append(rr.GrpcServerSink(bind_ip="127.0.0.1", port=serve_port))
        if rrd:
            sinks.append(rr.FileSink(rrd))
        self.memory = self.rec.memory_recording() if memory else None
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=blueprint(sc))
        elif not memory and not spawn:
            raise ValueError("RerunSink needs a sink")
        if spawn:
            if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
                raise RuntimeError("--spawn needs a display (DISPLAY or WAYLAND_DISPLAY is unset)")
            self.rec.spawn(default_blueprint=blueprint(sc))
        self.url = f"rerun+http://127.0.0.1:{serve_port}/proxy" if serve_port is not None else None
        self._ids = sc.graph.ids
        from .monitor import TelemetryGrid
        self._grid = TelemetryGrid([LEADER, *sc.graph.ids], 1.0 / telemetry_rate, sc.horizon)
        self._logged = np.zeros(self._grid.have.shape[1], bool)
        self._inbox: list = []
        self._lock = threading.Lock()
        self._flush_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._buf: dict[str, tuple[list, list]] = defaultdict(lambda: ([], []))
        self._delta = np.array([sc.delta[i] for i in self._ids])[:, None]
        self._hist: list[tuple] = []     # (t, rho, s) of every grid() so far, for network()
        self._nets: dict[str, object] = {}          # source -> NetworkConstants
        self._closed = False
        self._style()
        self._log_certificate()

    def _style(self) -> None:
        log = self.rec.log
        log("states/leader", rr.SeriesLines(colors=[(0, 0, 0)], names=["z_0 (leader)"], widths=[2.0]),
            static=True)
        log("normalized/sampled_max", rr.SeriesLines(colors=[_color(0)], names=["max sampled"]), static=True)
        log("normalized/continuous_max", rr.SeriesLines(colors=[_color(1)], names=["max continuous"]),
            static=True)
        log("normalized/bound", rr.SeriesLines(colors=[(200, 0, 0)], names=["1"]), static=True)
        log("leader_error/norm", rr.SeriesLines(colors=[_color(0)], names=["||z - 1 z0||"]), static=True)
        log("leader_error/bound", rr.SeriesLines(colors=[(200, 0, 0)], names=["bound"]), static=True)
        log("latency/reception_ms", rr.SeriesPoints(colors=[_color(2)], names=["latency"],
                                                     marker_sizes=[1.5]), static=True)
        for k, i in enumerate(self._ids):
            c = _color(k)
            name = f"follower {i}"
            log(f"states/follower_{i}", rr.SeriesLines(colors=[c], names=[f"z_{i}"]), static=True)
            log(f"inputs/follower_{i}", rr.SeriesLines(colors=[c], names=[f"u_{i}"]), static=True)
            log(f"correction/follower_{i}", rr.SeriesLines(colors=[c], names=[f"s_{i}"]), static=True)
            log(f"envelope/follower_{i}/e", rr.SeriesLines(colors=[c], names=[f"e_{i}"]), static=True)
            log(f"envelope/follower_{i}/ehat", rr.SeriesLines(colors=[(150, 150, 150)],
                                                              names=[f"ehat_{i}"]), static=True)
            for side in ("upper", "lower"):
                log(f"envelope/follower_{i}/{side}", rr.SeriesLines(colors=[(200, 0, 0)],
                                                                    names=[f"{side} envelope"]),
                    static=True)
            log(f"events/node_{i}", rr.SeriesPoints(colors=[c], names=[name], marker_sizes=[2.0]),
                static=True)
        log("events/node_0", rr.SeriesPoints(colors=[(0, 0, 0)], names=["leader"], marker_sizes=[2.0]),
            static=True)
        for k, (q, i, _) in enumerate(self.sc.graph.edges):
            log(_delay_entity(q, i), rr.SeriesPoints(colors=[_color(k)], names=[f"{q}->{i}"],
                                                     marker_sizes=[1.5]), static=True)

    # -- the certificate the envelopes use ------------------------------------------------
    def _log_certificate(self) -> None:
        self.rec.log("certificate", rr.TextDocument(certificate_text(self.sc, self.cert, self._nets),
                                                    media_type=rr.MediaType.MARKDOWN), static=True)

    def network(self, net, source: str) -> None:
        """Add the network-aware certificate ``net`` (a NetworkConstants:
        ``certify(sc, network=budget).network``) from ``source``: "budget"
        (declared) or "measured" (network_measure.as_budget of the receptions).
        Records it in ``/certificate`` and logs +-(rho_i + Delta_i^net + s_i)
        in each follower's envelope view (``envelope/follower_<i>/net_<source>/
        {upper,lower}``) and eq:leader_result with Delta^net, sbar^net
        (``leader_error/bound_net_<source>``) at every grid instant logged
        before this call and after it. Call it before close(), once per source.
        ``net`` None (certify's answer to a zero budget: no delay, jitter or
        loss after t = 0) is recorded as such; nothing more is plotted."""
        if source not in ("budget", "measured"):
            raise ValueError(f"source must be 'budget' or 'measured' (got {source!r})")
        if net is not None and tuple(f.id for f in net.followers) != tuple(self._ids):
            raise ValueError(f"network constants for other followers than {self._ids}")
        with self._flush_lock:
            if self._closed:
                raise RuntimeError("network() after close(): the recording is finished")
            if source in self._nets:
                raise ValueError(f"network(..., {source!r}) was already called")
            self._nets[source] = net
            self._log_certificate()
            if net is None:
                return
            c = PALETTE[4] if source == "budget" else PALETTE[1]
            for i in self._ids:
                for side in ("upper", "lower"):
                    self.rec.log(f"envelope/follower_{i}/net_{source}/{side}",
                                 rr.SeriesLines(colors=[c], names=[f"{side} envelope ({source} network)"]),
                                 static=True)
            self.rec.log(f"leader_error/bound_net_{source}",
                         rr.SeriesLines(colors=[c], names=[f"bound ({source} network)"]), static=True)
            if self._hist:
                self._net_cols(source, net, *(np.concatenate([h[k] for h in self._hist], axis=-1)
                                              for k in range(3)))
            self._flush()

    def _net_cols(self, source: str, net, t, rho, s) -> None:
        delta_net = np.array([f.delta_net for f in net.followers])[:, None]
        env = rho + s + delta_net
        for k, i in enumerate(self._ids):
            self._col(f"envelope/follower_{i}/net_{source}/upper", t, env[k])
            self._col(f"envelope/follower_{i}/net_{source}/lower", t, -env[k])
        self._col(f"leader_error/bound_net_{source}", t, net.leader_bound(rho, self.cert.sigma_min))

    # -- signals on a grid ---------------------------------------------------------------
    def grid(self, smp: Samples) -> None:
        """Signals on a grid: the paper's quantities as metrics.signals derives
        them, so the viewer shows what the audit counts."""
        t = smp.t
        if t.size == 0:
            return
        sig = signals(self.sc, smp)
        env = sig["rho"] + smp.s + self._delta
        self._col("states/leader", t, smp.z0)
        self._col("normalized/sampled_max", t, np.max(sig["sampled_norm"], axis=0))
        self._col("normalized/continuous_max", t, np.max(sig["continuous_norm"], axis=0))
        self._col("normalized/bound", t, np.ones(t.size))
        self._col("leader_error/norm", t, sig["leader_error"])
        self._col("leader_error/bound", t, self.cert.leader_bound(sig["rho"]))
        for k, i in enumerate(self._ids):
            self._col(f"states/follower_{i}", t, smp.z[k])
            self._col(f"inputs/follower_{i}", t, sig["u"][k])
            self._col(f"correction/follower_{i}", t, smp.s[k])
            self._col(f"envelope/follower_{i}/e", t, sig["e"][k])
            self._col(f"envelope/follower_{i}/ehat", t, sig["ehat"][k])
            self._col(f"envelope/follower_{i}/upper", t, env[k])
            self._col(f"envelope/follower_{i}/lower", t, -env[k])
        self._hist.append((np.asarray(t, float), sig["rho"], np.asarray(smp.s, float)))
        for source, net in self._nets.items():
            if net is not None:
                self._net_cols(source, net, t, sig["rho"], smp.s)

    def _col(self, entity: str, t, values) -> None:
        ts, vs = self._buf[entity]
        ts.append(np.asarray(t, float))
        vs.append(np.asarray(values, float))

    # -- live input from the monitor: queued, converted at flush() ------------------------
    def telemetry(self, node: int, rows) -> None:
        """A batch of telemetry rows of ``node``: a (n, 8) array, Telemetry order."""
        with self._lock:
            self._inbox.append(("t", (node, rows)))

    def broadcast(self, b) -> None:
        with self._lock:
            self._inbox.append(("b", b))

    def receptions(self, rows) -> None:
        with self._lock:
            self._inbox.append(("r", rows))

    def _drain_inbox(self) -> None:
        with self._lock:
            inbox, self._inbox = self._inbox, []
        events: dict[int, list[float]] = defaultdict(list)
        lat_t, lat_v = [], []
        recs = []
        for kind, item in inbox:
            if kind == "t":
                self._grid.add(*item)
            elif kind == "b":
                events[item.node].append(item.t)
            else:
                recs += [(m.sender, m.node, m.seq, m.t_sent, m.t) for m in item]
                for m in item:
                    if np.isfinite(m.latency_wall):
                        lat_t.append(m.t)
                        lat_v.append(m.latency_wall * 1e3)
        for q, ts in events.items():
            self._col(f"events/node_{q}", ts, [float(q)] * len(ts))
        if lat_t:
            self._col("latency/reception_ms", lat_t, lat_v)
        self._delays(recs)

    def _delays(self, recs) -> None:
        """Per-edge delays of (sender, receiver, seq, t_sent, t_applied), seq > 0,
        in ms to the whole nanosecond as the timeline (a constant delay is then
        one value, not a band of rounding noise for the plot's autoscale)."""
        by_edge: dict[tuple[int, int], tuple[list, list]] = defaultdict(lambda: ([], []))
        for q, i, seq, t_sent, t_applied in recs:
            if seq > 0:
                by_edge[q, i][0].append(t_applied)
                by_edge[q, i][1].append(round((t_applied - t_sent) * 1e9) / 1e6)
        for (q, i), (ts, vs) in by_edge.items():
            self._col(_delay_entity(q, i), ts, vs)

    def fault(self, node: int, t_sim: float, what: str) -> None:
        """A fault (an outage, a rejoin, a broken barrier) on the timeline at once."""
        with self._flush_lock:
            self.rec.set_time(TIMELINE, duration=np.timedelta64(round(t_sim * 1e9), "ns"))
            self.rec.log(f"faults/node_{node}", rr.TextLog(f"node {node}: {what}",
                                                          level=rr.TextLogLevel.WARN))

    def start_background(self, period: float = 0.25) -> None:
        """Flush from a thread of its own every ``period`` wall seconds, so the
        agents' event loop never waits for Rerun."""
        def loop():
            while not self._stop.wait(period):
                self.flush()
        self._thread = threading.Thread(target=loop, name="rerun-sink", daemon=True)
        self._thread.start()

    def _complete_rows(self) -> None:
        """Log the grid instants every node has now reported, once each."""
        g = self._grid
        if self._logged.size < g.have.shape[1]:            # the grid grew
            self._logged = np.concatenate(
                [self._logged, np.zeros(g.have.shape[1] - self._logged.size, bool)])
        ks = g.complete()
        ks = ks[~self._logged[ks]]
        if not ks.size:
            return
        self._logged[ks] = True
        lead = g.data[g.row_of[LEADER], ks]
        fol = g.data[[g.row_of[i] for i in self._ids]][:, ks]
        self.grid(Samples(t=lead[:, 0], z0=lead[:, 1], zhat0=lead[:, 2], z=fol[:, :, 1],
                          zhat=fol[:, :, 2], s=fol[:, :, 4], ehat=fol[:, :, 3]))

    # -- output ---------------------------------------------------------------------------
    def flush(self) -> None:
        with self._flush_lock:
            self._flush()

    def _flush(self) -> None:
        self._drain_inbox()
        self._complete_rows()
        for entity, (ts, vs) in self._buf.items():
            if not ts:
                continue
            t = np.concatenate(ts)
            v = np.concatenate(vs)
            # whole nanoseconds, rounded (a float duration would be truncated: 2.05 s -> 2049999999 ns)
            ns = np.round(t * 1e9).astype(np.int64).astype("timedelta64[ns]")
            self.rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=ns)],
                                  columns=rr.Scalars.columns(scalars=v))
            ts.clear()
            vs.clear()

    def close(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        self.flush()
        self._closed = True
        self.rec.flush()
        self.rec.disconnect()


def log_reference(sink: RerunSink, trace, smp: Samples) -> None:
    """The reference run in the emulator's entity layout."""
    sink.grid(smp)
    for b in trace.broadcasts:
        sink.broadcast(b)
    horizon = trace.scenario.horizon        # the samples applied by then (lost: release None)
    sink._delays((d.sender, d.receiver, d.seq, d.t_sent, d.release) for d in trace.deliveries
                 if d.release is not None and d.release <= horizon)
    sink.flush()


def _delay_entity(q: int, i: int) -> str:
    return f"delay/edge_{q}_{i}"


def _g(x: float) -> str:
    return f"{x:.6g}"


def certificate_text(sc: Scenario, cert: Certificate, nets: dict) -> str:
    """/certificate: the constants the envelopes use (markdown)."""
    kind = "network-aware (" + ", ".join(nets) + ")" if nets else "ideal network"
    lines = [f"# Certificate: {kind}", "",
             f"Scenario `{sc.name}`. Ideal envelope +-(rho_i + Delta_i + s_i), "
             "s_i <= sbar_i (thm:main, instantaneous lossless network)."]
    ideal = ["", "| follower | Delta_i | sbar_i |", "|---|---|---|",
             *(f"| {f.id} | {_g(f.delta)} | {_g(f.sbar)} |" for f in cert.followers)]
    if not nets:
        lines += ["", "No network budget: the envelopes are the ideal ones.", *ideal]
        return "\n".join(lines) + "\n"
    for source, net in nets.items():
        if net is None:
            lines += ["", f"## Network-aware: {source} network", "",
                      "No delay, jitter or loss after t = 0 (a zero budget): the network-aware "
                      "constants are the ideal ones.", *ideal]
            continue
        b = net.budget
        lines += ["", f"## Network-aware: {source} network (docs/network.md)", "",
                  f"Envelope +-(rho_i + Delta_i^net + s_i). Budget per edge (D = {_g(b.delay)} s, "
                  f"J = {_g(b.jitter)} s, L = {b.losses} where none is given for the edge):", "",
                  "| edge | D [s] | J [s] | L |", "|---|---|---|---|"]
        for q, i, _ in sc.graph.edges:
            e = b.on(q, i)
            lines.append(f"| {q}->{i} | {_g(e.delay)} | {_g(e.jitter)} | {e.losses} |")
        lines += ["", "| follower | Delta_i | Delta_i^net | sbar_i | sbar_i^net "
                  "| rho_i^inf+Delta_i^net+sbar_i^net | h_i D_z |", "|---|---|---|---|---|---|---|"]
        for f, n in zip(cert.followers, net.followers):
            lines.append(f"| {f.id} | {_g(f.delta)} | {_g(n.delta_net)} | {_g(f.sbar)} | "
                         f"{_g(n.sbar_net)} | {_g(n.envelope_inf)} | {_g(n.ebar)} |")
        lines += ["", "Where rho_i^inf + Delta_i^net + sbar_i^net >= h_i D_z the network-aware "
                  "bound says no more than eq:ehat_bound (|e_i| <= h_i D_z) already does."]
        margin = "none" if net.delay_margin is None else _g(net.delay_margin) + " s"
        lines += ["", f"Delay margin: {margin}."]
    return "\n".join(lines) + "\n"
