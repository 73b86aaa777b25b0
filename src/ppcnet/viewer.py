"""Rerun sink: the entity layout, live gRPC server and .rrd file (see
../shared/notes/zenoh_rerun.md); the blueprint, colours and names are in
viewer_layout.py; recording.py reads a recording back into numpy.

Everything is logged on the ``sim_time`` timeline (a duration, simulated
seconds) in batches, a chunk per entity and flush; an emulation's rows also
carry ``wall_time`` (UNIX time at which the monitor had them). A flush hands
``rerun_bindings.send_arrow_chunk`` the arrow arrays ``rr.send_columns``
would build (rerun-sdk is pinned to 0.41.x; tests/runtime/test_viewer_flush.py
compares the two recordings row for row): send_columns' Python (its
TimeColumn, Scalars.columns and wrappers) cost 4-5x the call itself. The reference
simulator and the emulator's monitor write the same entities:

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
    scenario                                    (static text) the resolved scenario, Delta_i, sbar_i
    graph                                       (static) the graph: GraphNodes, GraphEdges
    faults/node_<q>                             TextLog of a fault (outage, rejoin, barrier)
    fleet/{continuous_norm,sampled_norm,s_ratio}/{max,p95,median,bound}   above FLEET followers:
        the distributions over followers of the normalized errors and s_i/sbar_i; (static)
    fleet/broadcast_heatmap (node x time bin), fleet/broadcast_rate (per node), fleet/worst,
    fleet/rates (static text): the rates of the per-follower series and of the distributions

Above FLEET followers the per-follower series (states, inputs, correction,
envelope) are thinned: an emulation's to every k-th telemetry instant,
FLEET_SERIES_RATE (10 Hz) at most; the reference's to the telemetry period.
The maxima and distributions keep every instant. The sink keeps no copy of
the telemetry: it reads the rows from the Monitor's grid (share_grid).

This module is longer than 400 lines: the sink is one class, whose inbox,
batches and flush share its state.

``network(net, source)`` adds the network-aware envelope (docs/network.md)
for a declared budget (``source="budget"``, at the start) or the measured
network (``source="measured"``, at the end, for every instant logged so far).
"""

from __future__ import annotations

import math
import os
import threading
import time
import uuid
from collections import defaultdict, deque

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun_bindings as bindings

from .certificate import Certificate
from .graph import LEADER
from .metrics import signals
from .performance import rho
from .scenario import Scenario
from .trace import Samples
from .viewer_layout import (FLEET_SERIES_RATE, PALETTE, STATS, TIMELINE, WALL_TIMELINE, WORST, Layout, blueprint,
                            certificate_text, fleet_stats, log_rates, worst_text,
                            delay_entity, is_fleet, log_scenario, style_rows)

__all__ = ["RerunSink", "log_reference", "blueprint", "certificate_text", "TIMELINE"]


class RerunSink:
    """Batches signals and events and sends them to the chosen sinks.

    ``mode`` names the recording in the viewer (``reference``, ``virtual``,
    ``wall``, ``processes``...; None: named at close from what arrived);
    ``recording_id`` (default: the scenario's name) gets a random suffix, so
    two recordings of one scenario never merge in a viewer."""

    def __init__(self, sc: Scenario, cert: Certificate, rrd: str | None = None,
                 serve_port: int | None = None, spawn: bool = False, recording_id: str | None = None,
                 memory: bool = False, telemetry_rate: float = 100.0, mode: str | None = None):
        self.sc, self.cert, self.mode = sc, cert, mode
        self.recording_id = f"{recording_id or sc.name}-{uuid.uuid4().hex[:12]}"
        self.rec = rr.RecordingStream("ppcnet", recording_id=self.recording_id)
        self.layout = Layout()
        self._sent_layout = self.layout.key()
        sinks = []
        if serve_port is not None:
            sinks.append(rr.GrpcServerSink(bind_ip="127.0.0.1", port=serve_port))
        if rrd:
            sinks.append(rr.FileSink(rrd))
        self.memory = self.rec.memory_recording() if memory else None
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=blueprint(sc, self.layout))
        elif not memory and not spawn:
            raise ValueError("RerunSink needs a sink")
        if spawn:
            if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
                raise RuntimeError("--spawn needs a display (DISPLAY or WAYLAND_DISPLAY is unset)")
            self.rec.spawn(default_blueprint=blueprint(sc, self.layout))
        self.url = f"rerun+http://127.0.0.1:{serve_port}/proxy" if serve_port is not None else None
        self._ids = sc.graph.ids
        self._nodes = [LEADER, *sc.graph.ids]
        self._node_sorted = np.array(sorted(self._nodes), np.int64)    # node id -> its row (heat map)
        row_of = {q: r for r, q in enumerate(self._nodes)}
        self._row_of_sorted = np.array([row_of[q] for q in self._node_sorted.tolist()], np.int64)
        self._grid = None            # the rows: a Monitor's grid (share_grid) or one of its own
        self._period = 1.0 / telemetry_rate
        size = int(round(sc.horizon / self._period)) + 1
        self._have = np.zeros((len(self._nodes), size), bool)   # rows drained from the inbox
        self._logged = np.zeros(size, bool)
        self._arrived = np.full(size, np.nan)   # wall time a row completed
        self._inbox: deque = deque()      # appended and popped without a lock (thread-safe)
        self._flush_lock = threading.Lock()
        self._shared = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._buf: dict[str, list] = defaultdict(list)      # entity -> [(t, values, wall or None)]
        self._delta = np.array([sc.delta[i] for i in self._ids])[:, None]
        self._sbar = np.array([f.sbar for f in cert.followers])[:, None]
        self._hist: list[tuple] = []     # (t, rho, s) of grid() calls not from the rows, for network()
        self._nets: dict[str, object] = {}          # source -> NetworkConstants
        self._worst = np.zeros(len(self._ids))      # max_t |e_i|/(rho_i+Delta_i+s_i) so far
        self._fleet = is_fleet(sc)
        #: the per-follower series of telemetry are logged at every k-th grid instant (k = 0,
        #: k, 2k...): 1 up to FLEET followers, above a FLEET_SERIES_RATE Hz at most
        self.series_every = (max(1, math.ceil(telemetry_rate / FLEET_SERIES_RATE - 1e-9))
                             if self._fleet else 1)
        self._rates: tuple[float, float] | None = None   # (per-follower, fleet) Hz logged
        self._bin = sc.horizon / 100                 # heat map: 100 bins over the horizon
        self._bins = np.zeros((len(self._ids) + 1, max(1, int(np.ceil(sc.horizon / self._bin - 1e-9)))))
        self._bins_changed = False
        self._closed = False
        log_static(self.rec, style_rows(sc))
        log_scenario(self.rec, sc, cert)
        if self._fleet:
            self.rec.log("fleet/worst", rr.TextDocument(
                "The worst followers are named here when the run ends."), static=True)
        if mode is not None:
            self.rec.send_recording_name(f"{mode} · {sc.name}")
        self._log_certificate()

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
            log_static(self.rec, [
                *((f"envelope/follower_{i}/net_{source}/{side}", rr.SeriesLines,
                   {"colors": c, "names": f"{side} envelope ({source} network)"})
                  for i in self._ids for side in ("upper", "lower")),
                (f"leader_error/bound_net_{source}", rr.SeriesLines,
                 {"colors": c, "names": f"bound ({source} network)"})])
            hist = list(self._hist)
            if self._logged.any():       # the instants logged from the rows: read back from them
                ks = np.flatnonzero(self._logged)
                smp = self._samples(ks)
                hist.append((smp.t, self._rho(smp.t), smp.s, ks % self.series_every == 0))
            if hist:
                self._net_cols(source, net, *(np.concatenate([h[k] for h in hist], axis=-1)
                                              for k in range(4)))
            self._flush()

    def _rho(self, t) -> np.ndarray:
        f = self.sc.follower
        return np.vstack([rho(t, f[i].rho0, f[i].rho_inf, f[i].decay) for i in self._ids])

    def _net_cols(self, source: str, net, t, rho, s, keep) -> None:
        """``keep``: the instants of the per-follower series (those of grid()'s thinning)."""
        delta_net = np.array([f.delta_net for f in net.followers])[:, None]
        env = (rho + s + delta_net)[:, keep]
        tk = np.asarray(t)[keep]
        for k, i in enumerate(self._ids):
            self._col(f"envelope/follower_{i}/net_{source}/upper", tk, env[k])
            self._col(f"envelope/follower_{i}/net_{source}/lower", tk, -env[k])
        self._col(f"leader_error/bound_net_{source}", t, net.leader_bound(rho, self.cert.sigma_min))

    # -- signals on a grid ---------------------------------------------------------------
    def grid(self, smp: Samples, wall=None, every=1, _kept: bool = False) -> None:
        """Signals on a grid: the paper's quantities as metrics.signals derives
        them, so the viewer shows what the audit counts. ``wall``: the UNIX
        time of each instant on the wall_time timeline (emulations).
        ``every``: log the per-follower series at every k-th instant only, or
        (a boolean array over the instants) at those it marks; the maxima and
        fleet distributions at all of them. ``_kept``: the
        instants are the telemetry rows' (network() reads them back there)."""
        t = smp.t
        if t.size == 0:
            return
        sig = signals(self.sc, smp)
        env = sig["rho"] + smp.s + self._delta
        col = self._col
        col("states/leader", t, smp.z0, wall)
        col("normalized/sampled_max", t, np.max(sig["sampled_norm"], axis=0), wall)
        col("normalized/continuous_max", t, np.max(sig["continuous_norm"], axis=0), wall)
        col("normalized/bound", t, np.ones(t.size), wall)
        col("leader_error/norm", t, sig["leader_error"], wall)
        col("leader_error/bound", t, self.cert.leader_bound(sig["rho"]), wall)
        if self._fleet:       # first: the default views' data comes first in the file
            for kind, x in (("continuous_norm", sig["continuous_norm"]),
                            ("sampled_norm", sig["sampled_norm"]),
                            ("s_ratio", np.asarray(smp.s, float) / self._sbar)):
                for stat, v in zip(STATS, fleet_stats(x)):
                    col(f"fleet/{kind}/{stat}", t, v, wall)
                col(f"fleet/{kind}/bound", t, np.ones(t.size), wall)
        d = every if isinstance(every, np.ndarray) else slice(None, None, every)   # thinned
        td, wd = t[d], None if wall is None else np.asarray(wall)[d]
        for k, i in enumerate(self._ids):
            col(f"states/follower_{i}", td, smp.z[k][d], wd)
            col(f"inputs/follower_{i}", td, sig["u"][k][d], wd)
            col(f"correction/follower_{i}", td, smp.s[k][d], wd)
            col(f"envelope/follower_{i}/e", td, sig["e"][k][d], wd)
            col(f"envelope/follower_{i}/ehat", td, sig["ehat"][k][d], wd)
            col(f"envelope/follower_{i}/upper", td, env[k][d], wd)
            col(f"envelope/follower_{i}/lower", td, -env[k][d], wd)
        self._worst = np.fmax(self._worst, np.nanmax(sig["continuous_norm"], axis=1))
        keep = np.zeros(t.size, bool)
        keep[d] = True
        if not _kept:
            self._hist.append((np.asarray(t, float), sig["rho"], np.asarray(smp.s, float), keep))
        for source, net in self._nets.items():
            if net is not None:
                self._net_cols(source, net, t, sig["rho"], smp.s, keep)

    def _col(self, entity: str, t, values, wall=None) -> None:
        t, values = np.asarray(t, float), np.asarray(values, float)
        wall = None if wall is None else np.asarray(wall, float)
        if t.shape != values.shape or (wall is not None and wall.shape != t.shape):
            # (rr.send_columns warned and dropped such a column; the bindings would raise at
            # the flush, on the sink's thread: refused here, where the mistake is)
            raise ValueError(f"{entity}: {values.size} values for {t.size} instants")
        self._buf[entity].append((t, values, wall))

    # -- live input from the monitor: queued with their arrival, converted at flush() -----
    def share_grid(self, grid) -> None:
        """Read the telemetry rows from ``grid`` (a Monitor's TelemetryGrid,
        which keeps them for the audit) rather than keeping a copy: telemetry()
        then notes only which rows arrived, and when (a flag per node and
        instant). Before any telemetry; the grid's nodes, period and size
        must be the sink's."""
        if self._grid is not None or self._have.any():
            raise RuntimeError("share_grid() after telemetry")
        if (list(grid.nodes) != self._nodes or grid.period != self._period
                or grid.have.shape != self._have.shape):
            raise ValueError("share_grid(): the grid's nodes, period or size are not the sink's")
        self._grid, self._shared = grid, True

    def telemetry(self, node: int, rows, k=None) -> None:
        """A batch of telemetry rows of ``node``: a (n, 8) array, Telemetry
        order; ``k``, their grid indices, if known. With a shared grid the
        rows must already be in it."""
        item = (node, None if self._shared else rows,
                np.rint(rows[:, 0] / self._period).astype(np.int64) if k is None else k)
        self._inbox.append(("t", item, time.time()))

    def broadcast(self, node: int, t: float) -> None:
        """Node ``node`` broadcast at simulated time ``t``."""
        self._inbox.append(("b", (node, t), time.time()))

    def receptions(self, node: int, rows) -> None:
        """A batch of reception records of receiver ``node`` (RECEPTION_DTYPE rows)."""
        self._inbox.append(("r", (node, rows), time.time()))

    def _drain_inbox(self) -> None:
        q = self._inbox
        inbox = [q.popleft() for _ in range(len(q))]
        b_nodes, b_ts, b_walls = [], [], []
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
                b_nodes.append(item[0])
                b_ts.append(item[1])
                b_walls.append(wall)
            else:
                recs.append(item)
                rec_walls.append(wall)
        if tel_ks:              # marked once per drain
            sizes = [k.size for k in tel_ks]
            ks = np.concatenate(tel_ks)
            self._have[np.repeat(tel_rows, sizes), ks] = True
            np.fmax.at(self._arrived, ks, np.repeat(tel_walls, sizes))
        if b_nodes:
            self._events(np.array(b_nodes, np.int64), np.array(b_ts, float), np.array(b_walls, float))
        if recs:
            from .monitor import join_rows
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

    def _own_grid(self):
        if self._grid is None:
            from .monitor import TelemetryGrid
            self._grid = TelemetryGrid(self._nodes, self._period, self.sc.horizon)
        return self._grid

    def _events(self, nodes: np.ndarray, ts: np.ndarray, walls=None) -> None:
        """Broadcasts of ``nodes[j]`` at ``ts[j]`` (arrived at ``walls[j]``):
        one point (value q) each in events/node_<q>, the nodes in the order
        they first come, each one's in theirs; and the heat map's counts."""
        if not nodes.size:
            return
        at = np.minimum(np.searchsorted(self._node_sorted, nodes), self._node_sorted.size - 1)
        if not np.array_equal(self._node_sorted[at], nodes):
            raise ValueError(f"broadcasts of nodes not in the graph: "
                             f"{sorted(set(nodes.tolist()) - set(self._nodes))}")
        order = np.argsort(nodes, kind="stable")
        by_node = nodes[order]
        first = np.flatnonzero(np.r_[True, by_node[1:] != by_node[:-1]])
        ends = [*first[1:].tolist(), nodes.size]
        for j in np.argsort(order[first], kind="stable").tolist():      # first come first
            part = order[first[j]:ends[j]]
            q = int(by_node[first[j]])
            self._col(f"events/node_{q}", ts[part], np.full(part.size, float(q)),
                      None if walls is None else walls[part])
        row = self._row_of_sorted[at]
        k = np.clip((ts / self._bin).astype(int), 0, self._bins.shape[1] - 1)
        np.add.at(self._bins, (row, k), 1.0)
        self._bins_changed = True

    def _delays(self, recs) -> None:
        """Per-edge delays of (sender, receiver, seq, t_sent, t_applied) tuples."""
        cols = np.array(list(recs), float).reshape(-1, 5).T
        self._delay_cols(*cols)

    def _delay_cols(self, sender, receiver, seq, t_sent, t_applied, wall=None) -> None:
        """Per-edge delays of the records with seq > 0, in arrival order, in
        ms to the whole nanosecond as the timeline (a constant delay is then
        one value, not a band of rounding noise for the plot's autoscale);
        ``wall``: their arrival (UNIX time) or None."""
        sel = np.asarray(seq) > 0
        if not sel.any():
            return
        q, i = np.asarray(sender, np.int64)[sel], np.asarray(receiver, np.int64)[sel]
        ta = np.asarray(t_applied, float)[sel]
        v = np.rint((ta - np.asarray(t_sent, float)[sel]) * 1e9) / 1e6
        w = None if wall is None else np.asarray(wall, float)[sel]
        order = np.lexsort((i, q))                      # stable: arrival order within an edge
        q, i = q[order], i[order]
        first = np.flatnonzero(np.r_[True, (q[1:] != q[:-1]) | (i[1:] != i[:-1])])
        for a, b in zip(first.tolist(), [*first[1:].tolist(), q.size]):
            part = order[a:b]
            vs = v[part]
            self.layout.delay = self.layout.delay or bool(vs.any())   # all 0: the ideal network
            self._col(delay_entity(int(q[a]), int(i[a])), ta[part], vs,
                      None if w is None else w[part])

    def fault(self, node: int, t_sim: float, what: str) -> None:
        """A fault (an outage, a rejoin, a broken barrier) on the timeline at once."""
        with self._flush_lock:
            self.layout.faults = True
            self.rec.set_time(TIMELINE, duration=np.timedelta64(round(t_sim * 1e9), "ns"))
            self.rec.set_time(WALL_TIMELINE, timestamp=time.time())
            self.rec.log(f"faults/node_{node}", rr.TextLog(f"node {node}: {what}",
                                                          level=rr.TextLogLevel.WARN))
            self.rec.reset_time()
            self._send_layout()

    def start_background(self, period: float | None = None) -> None:
        """Flush from a thread every ``period`` wall s: 0.25, a fleet's 2 (each
        flush sends every entity that has new rows: 7 per follower, an edge's
        delays, a node's broadcasts)."""
        period = period or (2.0 if self._fleet else 0.25)

        def loop():
            while not self._stop.wait(period):
                self.flush()
        self._thread = threading.Thread(target=loop, name="rerun-sink", daemon=True)
        self._thread.start()

    def _complete_rows(self) -> None:
        """Log the grid instants every node has now reported, once each."""
        ks = np.flatnonzero(self._have.all(axis=0) & ~self._logged)
        if not ks.size:
            return
        self._logged[ks] = True
        self._rates = (1.0 / (self._period * self.series_every), 1.0 / self._period)
        self.grid(self._samples(ks), wall=self._arrived[ks], every=ks % self.series_every == 0,
                  _kept=True)

    def _samples(self, ks) -> Samples:
        """The rows of grid instants ``ks`` (every node's drained) as Samples."""
        g = self._grid
        lead = g.data[g.row_of[LEADER], ks]
        fol = g.data[np.ix_([g.row_of[i] for i in self._ids], ks)]        # (N, K, 8)
        return Samples(t=lead[:, 0], z0=lead[:, 1], zhat0=lead[:, 2], z=fol[:, :, 1],
                       zhat=fol[:, :, 2], s=fol[:, :, 4], ehat=fol[:, :, 3])

    # -- output ---------------------------------------------------------------------------
    def flush(self) -> None:
        with self._flush_lock:
            self._flush()

    def _flush(self) -> None:
        self._drain_inbox()
        self._complete_rows()
        sends: list[tuple] = []     # (entity, key, value arrays, rows) in the order they are sent
        times: dict[tuple, list] = {}      # key -> its parts: the time columns, once per set of instants
        for entity, parts in self._buf.items():
            for timed in (True, False):      # rows with a wall time, and those without
                sel = [p for p in parts if (p[2] is not None) == timed]
                if not sel:
                    continue
                # the series of one grid() call share their time arrays (alive until the
                # parts are cleared below), so their identities name the instants
                key = (timed, *(id(p[0]) for p in sel), *(id(p[2]) for p in sel if timed))
                times.setdefault(key, sel)
                sends.append((entity, key, [p[1] for p in sel], sum(p[1].size for p in sel)))
        try:
            if sends:
                index = _indexes(times)
                # (a copy, even of one array: the recording must not follow the caller's buffer)
                flat = pa.array(np.concatenate([v for s in sends for v in s[2]]), pa.float64())
                offsets = _offsets(max(s[3] for s in sends))
                a = 0
                native = self.rec.to_native()
                for entity, key, _, n in sends:
                    # what rec.send_columns(entity, indexes=[rr.TimeColumn(...)], columns=
                    # rr.Scalars.columns(scalars=v)) hands to the bindings: n rows of one scalar
                    bindings.send_arrow_chunk(entity, timelines=index[key], components={
                        _SCALARS: pa.ListArray.from_arrays(offsets.slice(0, n + 1),
                                                           flat.slice(a, n))}, recording=native)
                    a += n
        finally:        # what was handed over (or failed) is never sent twice
            for parts in self._buf.values():
                parts.clear()
        if self._fleet and self._bins_changed:
            self._bins_changed = False
            log_rates(self.rec, self._bins, self._bin, self.sc.horizon)
        self._send_layout()

    def _send_layout(self) -> None:
        if self.layout.key() != self._sent_layout:
            self._sent_layout = self.layout.key()
            self.rec.send_blueprint(blueprint(self.sc, self.layout))   # active and default

    def worst(self, k: int = WORST) -> list[tuple[int, float]]:
        order = np.argsort(-self._worst, kind="stable")[:k]   # largest max_t |xi_i| so far
        return [(self._ids[j], float(self._worst[j])) for j in order]

    def close(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        try:
            with self._flush_lock:
                self._drain_inbox()
                self._complete_rows()
                if self._fleet:
                    worst = self.worst()
                    self.layout.worst = tuple(i for i, _ in worst)
                    self.layout.worst_values = dict(worst)
                    self.rec.log("fleet/worst", rr.TextDocument(worst_text(worst),
                                                                media_type=rr.MediaType.MARKDOWN),
                                 static=True)
                    if self._rates is not None:
                        self.rec.log("fleet/rates", rr.TextDocument(
                            "The per-follower series (states, inputs, correction, envelope) are "
                            f"sampled at {self._rates[0]:g} Hz; the maxima and the fleet's "
                            f"distributions at {self._rates[1]:g} Hz."), static=True)
                if self.mode is None:        # named by what arrived: wall latency only on a wall clock
                    self.rec.send_recording_name(
                        f"{'wall clock' if self.layout.latency else 'virtual clock'} · {self.sc.name}")
                self._flush()
                self._closed = True
        finally:        # the recording is finished (its footer written) whatever happened
            self.rec.flush()
            self.rec.disconnect()


_SCALARS = rr.Scalars.descriptor_scalars()
_OFFSETS = [pa.array(np.arange(1025, dtype=np.int32))]


def _offsets(n: int) -> pa.Array:
    """0, 1... n (int32, at least): a list array's offsets of n one-value rows (sliced)."""
    off = _OFFSETS[0]
    if len(off) <= n:
        off = _OFFSETS[0] = pa.array(np.arange(2 * n + 1, dtype=np.int32))
    return off


def _indexes(times: dict[tuple, list]) -> dict[tuple, dict]:
    """The timelines of each key's parts, as rr.TimeColumn would build them
    (sim_time a duration, wall_time a timestamp, whole nanoseconds), each
    computed once for every key of a flush and sliced per key (a float
    duration truncates: 2.05 s -> 2049999999 ns; these are rounded)."""
    t = np.concatenate([p[0] for parts in times.values() for p in parts])
    sim = pa.array(np.round(t * 1e9).astype(np.int64), pa.duration("ns"))
    walls = [p[2] for key, parts in times.items() if key[0] for p in parts]
    wall = pa.array(np.round(np.nan_to_num(np.concatenate(walls)) * 1e9).astype(np.int64),
                    pa.timestamp("ns")) if walls else None
    out, a, b = {}, 0, 0
    for key, parts in times.items():
        n = sum(p[0].size for p in parts)
        out[key] = {TIMELINE: sim.slice(a, n)}
        if key[0]:
            out[key][WALL_TIMELINE] = wall.slice(b, n)
            b += n
        a += n
    return out


def log_static(rec: rr.RecordingStream, rows) -> None:
    """Static components of many entities: ``rows`` of (entity, archetype,
    {field: value}) logged as ``rec.log(entity, archetype(field=[value], ...),
    static=True)`` logs each, in their order, but with each field's batch
    built once (by the archetype's own batch class) for every row that has
    it, each entity taking its one-row slice, handed to the bindings as
    rec.log hands them (an archetype per entity costs some 80 us, rec.log's
    own Python some 8 us; a fleet has 7 entities a follower and one an edge)."""
    rows = list(rows)
    groups: dict[tuple, list[int]] = {}
    for k, (_, arch, fields) in enumerate(rows):
        groups.setdefault((arch, *fields), []).append(k)
    parts: list = [None] * len(rows)
    for (arch, *names), ks in groups.items():
        one = arch(**{f: [rows[ks[0]][2][f]] for f in names})       # its batch classes
        cols = [(getattr(arch, f"descriptor_{f}")(),
                 type(getattr(one, f))([rows[k][2][f] for k in ks]).as_arrow_array()) for f in names]
        for j, k in enumerate(ks):
            parts[k] = {d: a.slice(j, 1) for d, a in cols}
    native = rec.to_native()
    for (entity, _, _), components in zip(rows, parts):
        bindings.log_arrow_msg(entity, components=components, static_=True, recording=native)


def log_reference(sink: RerunSink, trace, smp: Samples) -> None:
    """The reference run in the emulator's entity layout (no wall timeline).
    Above FLEET followers the per-follower series are thinned to the
    telemetry period (a 1 ms grid of 200 followers over 10 s is some 300 MB
    of recording); the maxima and distributions keep every grid instant."""
    dt = float(smp.t[1] - smp.t[0]) if smp.t.size > 1 else 0.0
    every = max(1, int(round(sink._period / dt))) if sink._fleet and dt > 0 else 1
    if dt > 0:
        sink._rates = (1.0 / (dt * every), 1.0 / dt)
    sink.grid(smp, every=every)
    if trace.broadcasts:
        sink._events(np.array([b.node for b in trace.broadcasts], np.int64),
                     np.array([b.t for b in trace.broadcasts], float))
    horizon = trace.scenario.horizon        # the samples applied by then (lost: release None)
    sink._delays((d.sender, d.receiver, d.seq, d.t_sent, d.release) for d in trace.deliveries
                 if d.release is not None and d.release <= horizon)
    sink.flush()
