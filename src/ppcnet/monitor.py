"""The monitor: a pure consumer of a run's broadcasts, telemetry and
reception records. The protocol never waits on it; only a rejoining agent
asks it (the fleet's queryable ``state/<node>``) for its last telemetry.

It rebuilds the paper's signals on the common telemetry grid and hands them
to the same metric code as ``ppcnet simulate`` (metrics.py), adds what only
an emulation has (latency, lag, per-edge delivery, dropped packets), and
forwards everything to a viewer sink (viewer.py) as it arrives.

What it keeps grows with the run by typed columns only: every reception
record (reception_store.py, 81 bytes) and broadcast (records.Broadcasts, 32
bytes; on the wall clock 8 more for its trigger error), which the end-of-run
audit reads whole (the updates and their jumps, the measured network per
edge, exact latency quantiles). The telemetry grid is allocated once for the
horizon (65 bytes a node and telemetry instant), because the network-aware
audit is made against the network measured at the end, the lag quantiles are
exact, and the recording's measured envelope and the API's Result read it.
"""

from __future__ import annotations

from array import array
from collections import Counter

import numpy as np

from .certificate import Certificate
from .graph import LEADER
from .network_measure import evaluate
from .event_log import _reception_lines
from .messages import (RECEPTION_DTYPE, DecodeError, ReceptionRecord, Telemetry,
                       decode_broadcast_fields, decode_reception_array, decode_telemetry,
                       reception_records)
from .metrics import summarize
from .reception_store import ReceptionCheck, ReceptionStore
from .records import Broadcasts, Updates
from .scenario import Scenario
from .trace import Samples


#: barrier faults listed per node in a summary (all are counted)
MAX_LISTED_FAULTS = 100
#: broadcast instants whose text the monitor keeps for the receptions' lines
#: (forgotten all at once beyond: a record follows its broadcast closely; about
#: 1 MB at most; a forgotten one is written by repr, the same text)
KNOWN_INSTANTS = 1 << 13


class TelemetryGrid:
    """Telemetry rows of every node, stored by grid index k = t / period
    (rounded) in arrays of a size fixed by the horizon: (node, k, field) with
    fields in Telemetry order; 8 x 8 bytes (and a flag) per node and instant,
    the whole run's. ``index(rows)`` is None for rows off the grid."""

    def __init__(self, nodes: list[int], period: float, horizon: float):
        self.nodes = list(nodes)
        self.row_of = {q: i for i, q in enumerate(self.nodes)}
        self.period = period
        size = int(round(horizon / period)) + 1
        self.data = np.full((len(self.nodes), size, 8), np.nan)
        self.have = np.zeros((len(self.nodes), size), bool)

    def index(self, rows: np.ndarray) -> np.ndarray | None:
        """The grid indices of ``rows`` (t >= 0, finite), or None if one lies
        past the grid's last instant."""
        k = np.rint(rows[:, 0] / self.period)
        return k.astype(np.int64) if k.max() < self.have.shape[1] else None

    def add(self, node: int, rows: np.ndarray, k: np.ndarray | None = None) -> None:
        """Rows of ``node`` on the grid (IndexError for rows off it)."""
        if k is None:
            k = self.index(rows)
            if k is None:
                raise IndexError("telemetry past the grid's last instant")
        i = self.row_of[node]
        self.data[i, k] = rows
        self.have[i, k] = True

    def count(self, node: int) -> int:
        return int(np.count_nonzero(self.have[self.row_of[node]]))     # (counted when asked)

    def total(self) -> int:
        return int(np.count_nonzero(self.have))

    def last(self, node: int) -> Telemetry | None:
        i = self.row_of[node]
        ks = np.nonzero(self.have[i])[0]
        return Telemetry(node, *self.data[i, ks[-1]]) if ks.size else None

    def complete(self) -> np.ndarray:
        """Grid indices every node has reported."""
        return np.nonzero(self.have.all(axis=0))[0]

    def samples(self, ks: np.ndarray, followers: list[int]) -> Samples:
        """The rows of grid instants ``ks`` as Samples (rows ``followers``):
        one copy of those rows, laid out as the audit has always had them
        (data[rows][:, ks], two copies: (N, K, 8) in (K, N, 8) memory order).
        numpy takes the order of its reductions from the strides (the norm
        over followers), so another layout changes last bits."""
        lead = self.data[self.row_of[LEADER], ks]
        rows = [self.row_of[i] for i in followers]
        fol = self.data.transpose(1, 0, 2)[np.ix_(ks, rows)].transpose(1, 0, 2)   # (N, K, 8)
        return Samples(t=lead[:, 0], z0=lead[:, 1], zhat0=lead[:, 2], z=fol[:, :, 1],
                       zhat=fol[:, :, 2], s=fol[:, :, 4], ehat=fol[:, :, 3])


class GridColumns:
    """The grid instants ``ks`` of followers ``followers`` for
    metrics.summarize: ``t`` and ``columns(a, b)``, each block's Samples
    copied when asked for (TelemetryGrid.samples, the same layout), so the
    audit holds one block, not the run's samples."""

    def __init__(self, grid: TelemetryGrid, ks: np.ndarray, followers: list[int]):
        self.grid, self.ks, self.followers = grid, ks, followers
        self.t = grid.data[grid.row_of[LEADER], ks, 0]

    def columns(self, a: int, b: int) -> Samples:
        return self.grid.samples(self.ks[a:b], self.followers)


class Monitor:
    def __init__(self, scenario: Scenario, cert: Certificate, telemetry_period: float,
                 sink=None, log=None):
        self.sc = scenario
        self.cert = cert
        self.period = telemetry_period
        self.sink = sink
        self.log = log                       # where JSON lines go (a LineWriter), or None
        self.nodes = [LEADER, *scenario.graph.ids]
        self.broadcasts = Broadcasts()       # columns: 32 bytes a broadcast (records.py)
        self._recs = ReceptionStore()        # every record: 81 bytes each (reception_store.py)
        self._rec_check = ReceptionCheck(self.nodes, scenario.graph.in_weights, scenario.horizon)
        self._rec_count = 0
        self._rec_of: Counter[int] = Counter()          # records per receiver
        self._rec_list: list[ReceptionRecord] = []      # receptions, built when asked for
        self.grid = TelemetryGrid(self.nodes, telemetry_period, scenario.horizon)
        if sink is not None and hasattr(sink, "share_grid"):
            sink.share_grid(self.grid)       # the sink reads the rows here: no second copy
        self.dropped: Counter[str] = Counter()
        self.rows_rejected: Counter[int] = Counter()   # telemetry rows of a node, refused
        self._last_seq: dict[int, int] = {}
        self.clock = None        # a ScaledWallClock, when the run has one
        self.trigger_errors = array("d")     # 8 bytes each
        self.t_reached = 0.0
        self.faults: list[dict] = []         # barrier faults reported by the agents (listed)
        self.fault_totals: dict[int, int] = {}   # ... and their number per node
        self.network = None      # the network-aware constants of the last summary
        #: flush the sink once it holds so many items (telemetry rows, broadcasts, reception
        #: records; 0: its own thread flushes it)
        self.sink_flush_rows = 0
        self._sink_mark = 0          # items handed to the sink (rows + ...) at its last flush
        self._rows_in = 0            # telemetry rows handed to the sink
        self._routes: dict[str, tuple] = {}      # key -> (handler, node); handler None: a bad key
        self._instants: dict[float, str] = {}    # repr of recent broadcast instants > 0

    # -- inputs (payloads as they arrive on a run's keys) --------------------------------
    def on_broadcast(self, key_node: int | None, payload: bytes) -> None:
        try:     # (the fields alone: the record is kept as columns)
            node, seq, t, value, t_wall = decode_broadcast_fields(payload)
        except DecodeError as exc:
            self.dropped[exc.reason] += 1
            return
        if node != key_node or node not in self.grid.row_of:
            self.dropped["sender_mismatch" if node != key_node else "unknown_node"] += 1
            return
        lo, hi = self.cert.plausible_values   # (as the agents: the seq not taken, docs/wire.md)
        if bad := ("replayed" if seq <= self._last_seq.get(node, -1) else "late_instant"
                   if t > self.sc.horizon else "out_of_range" if not lo <= value <= hi else None):
            self.dropped[bad] += 1
            return
        self._last_seq[node] = seq
        if self.clock is not None and t > 0.0 and t_wall > 0.0:   # publication - crossing, wall
            self.trigger_errors.append(t_wall - self.clock.to_wall(t))
        self.broadcasts.add(t, node, value, seq)
        if self.log:      # json.dumps's text (t, value are finite: decode_broadcast checks)
            text = repr(t)
            if t > 0.0:                     # (not 0.0, which may be -0.0: the same key)
                known = self._instants
                if len(known) >= KNOWN_INSTANTS:
                    known.clear()
                known[t] = text
            self.log.write_text(f'{{"type": "broadcast", "t": {text}, "node": {node}, '
                                f'"seq": {seq}, "value": {value!r}}}\n')
        if self.sink:
            self.sink.broadcast(node, t)

    def on_payload(self, key: str, payload: bytes, *_ignored) -> None:
        """Dispatch a payload from any of the run's keys (``.../<kind>/<node>``;
        a key's route is parsed once, for the first 65536 keys)."""
        handler, node = self._routes.get(key) or self._route(key)
        if handler is None:
            self.dropped["bad_key"] += 1
            return
        handler(node, payload)

    def _route(self, key: str):
        parts = key.rsplit("/", 2)
        handler = None
        if len(parts) == 3 and parts[2].isdigit():
            handler = {"bcast": self.on_broadcast, "telemetry": self.on_telemetry,
                       "event": self.on_reception}.get(parts[1])
        route = (handler, None if handler is None else int(parts[2]))
        if len(self._routes) < 1 << 16:
            self._routes[key] = route
        return route

    def on_telemetry(self, key_node: int | None, payload: bytes) -> None:
        try:
            node, rows = decode_telemetry(payload)
        except DecodeError as exc:
            self.dropped["telemetry_" + exc.reason] += 1
            return
        if node != key_node or node not in self.grid.row_of:
            self.dropped["telemetry_sender_mismatch"] += 1
            return
        k = self.grid.index(rows)
        if k is None:
            self.dropped["telemetry_out_of_range"] += 1
            self.rows_rejected[node] += len(rows)    # they came: not "missing" (monitor_process)
            return
        self.grid.add(node, rows, k)
        self.t_reached = max(self.t_reached, float(rows[-1, 0]))
        if self.sink:
            self.sink.telemetry(node, rows)
            self._rows_in += len(rows)
            if self.sink_flush_rows:
                self._flush_sink_if_full()

    def _flush_sink_if_full(self) -> None:
        """Flush the sink once it holds sink_flush_rows items: what it holds goes
        to the recording, not kept to the end."""
        handed = self._rows_in + len(self.broadcasts) + self._rec_count
        if handed - self._sink_mark >= self.sink_flush_rows:
            self._sink_mark = handed
            self.sink.flush()

    def on_reception(self, key_node: int | None, payload: bytes) -> None:
        try:
            node, rows = decode_reception_array(payload)
        except DecodeError as exc:
            self.dropped["event_" + exc.reason] += 1
            return
        bad = "sender_mismatch" if node != key_node else self._rec_check(node, rows)
        if bad is not None:
            self.dropped["event_" + bad] += 1
            return
        self._recs.add(node, rows)
        self._rec_count += rows.size
        self._rec_of[node] += rows.size
        if self.log:
            self.log.write_text(_reception_lines(node, rows, self._instants))
        if self.sink:
            self.sink.receptions(node, rows)
            if self.sink_flush_rows:
                self._flush_sink_if_full()

    @property
    def n_receptions(self) -> int:
        """The number of reception records received."""
        return self._rec_count

    def n_receptions_of(self, node: int) -> int:
        """The number of reception records received from receiver ``node``."""
        return self._rec_of[node]

    @property
    def receptions(self) -> list[ReceptionRecord]:
        """Every reception record received, in arrival order (built from the
        columns when asked for; use reception_columns() at scale)."""
        done = len(self._rec_list)
        if done < self._rec_count:
            for node, rows in self._recs.runs(done):
                self._rec_list += reception_records(node, rows)
        return self._rec_list

    def reception_columns(self) -> dict[str, np.ndarray]:
        """Every reception record's fields as arrays (RECEPTION_DTYPE's and
        ``node``, the receiver), in arrival order."""
        rows, node = self._recs.arrays()
        cols = {name: rows[name] for name in RECEPTION_DTYPE.names}
        cols["node"] = node
        return cols

    def add_faults(self, node: int, faults: list[dict], total: int | None = None) -> None:
        """The barrier faults agent ``node`` reported (Agent.faults(), checked),
        of ``total`` in all (the first MAX_LISTED_FAULTS are listed): kept for
        the summary, written to the event log and put on the viewer's /faults
        timeline at their simulated time."""
        total = len(faults) if total is None else total
        self.fault_totals[node] = self.fault_totals.get(node, 0) + total
        for fault in faults[:MAX_LISTED_FAULTS]:
            self.faults.append(fault)
            if self.log:
                self.log.write({"type": "fault", **fault})
            if self.sink:
                self.sink.fault(node, fault["t_sim"],
                                f"barrier broken, xi = {fault['xi']:.6g}; s raised to "
                                f"{fault['s_raised']:.6g} (|xi| = 0.9)")

    # -- results ---------------------------------------------------------------------------
    def samples(self) -> tuple[Samples, int]:
        """Signals on the telemetry grid instants every node reported; returns
        (samples, number of grid instants left out for missing telemetry)."""
        smp, missing = self.grid_columns()
        return smp.columns(0, smp.t.size), missing

    def grid_columns(self) -> tuple[GridColumns, int]:
        """samples() a block of columns at a time (as summarize takes them)."""
        g = self.grid
        ks = g.complete()
        reported = int(np.count_nonzero(g.have.any(axis=0)))
        return GridColumns(g, ks, self.sc.graph.ids), reported - ks.size

    def updates(self, cols: dict | None = None) -> Updates:
        """Reception records grouped into aggregate updates (one per node and
        instant, its senders in arrival order), sorted by (t, node): Update
        records (no seqs, m = 1) as columns (records.Updates)."""
        c = self.reception_columns() if cols is None else cols
        if c["t"].size == 0:
            return Updates()
        order = np.lexsort((c["node"], c["t"]))          # stable: arrival order within a group
        node, t = c["node"][order], c["t"][order]
        first = np.flatnonzero(np.r_[True, (node[1:] != node[:-1]) | (t[1:] != t[:-1])])
        pick = order[first]
        return Updates.from_arrays(t[first], node[first], c["ehat_before"][pick],
                                   c["ehat_after"][pick], c["s_before"][pick],
                                   c["s_after"][pick], c["sender"][order],
                                   np.r_[first, order.size])

    def per_edge(self, in_flight: dict[int, Counter] | None = None,
                 cols: dict | None = None) -> dict[str, dict[str, int]]:
        """Broadcasts sent by q, applied by i, and (when the runtime can tell)
        accepted by i but still held at the horizon."""
        c = self.reception_columns() if cols is None else cols
        sent = Counter(self.broadcasts.columns(("node",))["node"].tolist())
        got = Counter(zip(c["sender"].tolist(), c["node"].tolist()))
        out = {}
        for q, i, _ in self.sc.graph.edges:
            row = {"sent": int(sent.get(q, 0)), "received": int(got.get((q, i), 0))}
            if in_flight is not None:
                row["in_flight"] = int(in_flight.get(i, Counter()).get(q, 0))
            out[f"{q}->{i}"] = row
        return out

    def summary(self, mode: str, wall_time: float, extra: dict | None = None,
                in_flight: dict[int, Counter] | None = None, budget=None) -> dict:
        """The run's summary with both verdicts: the ideal-network theorem and
        the network-aware certificate (docs/network.md) under ``budget``
        (network_certificate.NetworkBudget) or, by default, under the network
        the receptions measured (network_measure.evaluate)."""
        smp, missing = self.grid_columns()     # (the audit copies a block at a time)
        c = self.reception_columns()
        net, network = evaluate(self.sc, self.cert, c, budget)
        self.network = net
        out = summarize(self.sc, self.cert, smp, self.broadcasts, self.updates(c), mode, wall_time,
                        network=net)
        out["network"] = network
        lat = c["latency_wall"][np.isfinite(c["latency_wall"])]
        inj = c["latency_injected"]
        lags = self.grid.data[:, :, 7][self.grid.have]
        out["latency"] = quantiles(lat)
        out["trigger_error"] = quantiles(np.array(self.trigger_errors))
        out["latency_injected_sim"] = quantiles(inj)
        out["lag"] = {k: v for k, v in quantiles(lags).items() if k in ("p99", "max")}
        out["edges"] = self.per_edge(in_flight, c)
        out["telemetry"] = {"period": self.period, "instants": int(smp.t.size),
                            "incomplete_instants": missing}
        out["t_reached"] = self.t_reached
        out["monitor_dropped"] = dict(self.dropped)
        if extra:
            out.update(extra)
        # every fault on one timeline: the driver's (outages, rejoins) and the barrier faults
        out["faults"] = sorted([*out.get("faults", []), *self.faults], key=lambda f: f["t_sim"])
        totals = self.fault_totals
        out["barrier_faults"] = {"total": sum(totals.values()),
                                 "per_node": {str(q): totals[q] for q in sorted(totals) if totals[q]}}
        return out


def join_rows(chunks: list[np.ndarray]) -> np.ndarray:
    """RECEPTION_DTYPE batches as one array: their bytes concatenated when
    each is a contiguous RECEPTION_DTYPE array (as decoded; 3-4x faster for a
    virtual run's thousands of small ones), else copied a batch at a time
    (np.concatenate of structured arrays promotes their fields batch by batch)."""
    if chunks and all(r.dtype == RECEPTION_DTYPE and r.flags.c_contiguous for r in chunks):
        return np.concatenate([r.view(np.uint8) for r in chunks]).view(RECEPTION_DTYPE)
    out = np.empty(sum(r.size for r in chunks), RECEPTION_DTYPE)
    a = 0
    for r in chunks:
        out[a:a + r.size] = r
        a += r.size
    return out


def quantiles(a: np.ndarray) -> dict:
    """p50, p99 and max of ``a`` (None each when it is empty)."""
    if a.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}
