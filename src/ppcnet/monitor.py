"""The monitor: a pure consumer of a run's broadcasts, telemetry and
reception records. Nothing in a run depends on it.

It rebuilds the paper's signals on the common telemetry grid and hands them
to the same metric code as ``ppcnet simulate`` (metrics.py), adds what only
an emulation has (latency, lag, per-edge delivery, dropped packets), and
forwards everything to a viewer sink (viewer.py) as it arrives.
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict

import numpy as np

from .certificate import Certificate
from .graph import LEADER
from .messages import (DecodeError, decode_broadcast, decode_reception, decode_telemetry)
from .metrics import summarize
from .scenario import Scenario
from .trace import Broadcast, Samples, Update


class Monitor:
    def __init__(self, scenario: Scenario, cert: Certificate, telemetry_period: float,
                 sink=None, log=None):
        self.sc = scenario
        self.cert = cert
        self.period = telemetry_period
        self.sink = sink
        self.log = log                       # a text file for JSON lines, or None
        self.nodes = [LEADER, *scenario.graph.ids]
        self.broadcasts: list[Broadcast] = []
        self.receptions = []                 # ReceptionRecord
        self.telemetry: dict[int, dict[int, object]] = {q: {} for q in self.nodes}
        self.dropped: Counter[str] = Counter()
        self._last_seq: dict[int, int] = {}
        self.clock = None        # a ScaledWallClock, when the run has one
        self.trigger_errors: list[float] = []
        self.t_reached = 0.0

    # -- inputs (payloads as they arrive on a run's keys) --------------------------------
    def on_broadcast(self, key_node: int | None, payload: bytes) -> None:
        try:
            m = decode_broadcast(payload)
        except DecodeError as exc:
            self.dropped[exc.reason] += 1
            return
        if m.sender != key_node or m.sender not in self.telemetry:
            self.dropped["sender_mismatch" if m.sender != key_node else "unknown_node"] += 1
            return
        if m.seq <= self._last_seq.get(m.sender, -1):
            self.dropped["replayed"] += 1
            return
        self._last_seq[m.sender] = m.seq
        if self.clock is not None and m.t_sim > 0.0 and m.t_wall > 0.0:
            # publication time minus the exact crossing instant on the wall clock
            self.trigger_errors.append(m.t_wall - self.clock.to_wall(m.t_sim))
        b = Broadcast(m.t_sim, m.sender, m.value, m.seq)
        self.broadcasts.append(b)
        if self.log:
            self.log.write(json.dumps({"type": "broadcast", "t": m.t_sim, "node": m.sender,
                                       "seq": m.seq, "value": m.value}) + "\n")
        if self.sink:
            self.sink.broadcast(b)

    def on_payload(self, key: str, payload: bytes, *_ignored) -> None:
        """Dispatch a payload from any of the run's keys (``.../<kind>/<node>``)."""
        parts = key.rsplit("/", 2)
        if len(parts) != 3 or not parts[2].isdigit():
            self.dropped["bad_key"] += 1
            return
        handler = {"bcast": self.on_broadcast, "telemetry": self.on_telemetry,
                   "event": self.on_reception}.get(parts[1])
        if handler is None:
            self.dropped["bad_key"] += 1
            return
        handler(int(parts[2]), payload)

    def on_telemetry(self, key_node: int | None, payload: bytes) -> None:
        try:
            rows = decode_telemetry(payload)
        except DecodeError as exc:
            self.dropped["telemetry_" + exc.reason] += 1
            return
        if rows[0].node != key_node or key_node not in self.telemetry:
            self.dropped["telemetry_sender_mismatch"] += 1
            return
        table = self.telemetry[key_node]
        for m in rows:
            table[round(m.t / self.period)] = m
        self.t_reached = max(self.t_reached, rows[-1].t)
        if self.sink:
            self.sink.telemetry(rows)

    def on_reception(self, key_node: int | None, payload: bytes) -> None:
        try:
            rows = decode_reception(payload)
        except DecodeError as exc:
            self.dropped["event_" + exc.reason] += 1
            return
        if rows[0].node != key_node:
            self.dropped["event_sender_mismatch"] += 1
            return
        self.receptions += rows
        if self.log:
            for m in rows:
                self.log.write(json.dumps({
                    "type": "reception", "t": m.t, "node": m.node, "sender": m.sender,
                    "seq": m.seq, "t_sent": m.t_sent, "adverse": m.adverse,
                    "s_before": m.s_before, "s_after": m.s_after,
                    "latency_wall": _finite(m.latency_wall),
                    "latency_injected": m.latency_injected}) + "\n")
        if self.sink:
            self.sink.receptions(rows)

    # -- results ---------------------------------------------------------------------------
    def samples(self) -> tuple[Samples, int]:
        """Signals on the telemetry grid instants every node reported; returns
        (samples, number of grid instants left out for missing telemetry)."""
        ks = set.intersection(*(set(v) for v in self.telemetry.values())) if self.telemetry else set()
        allk = set().union(*(set(v) for v in self.telemetry.values()))
        ks = sorted(ks)
        ids = self.sc.graph.ids
        lead = self.telemetry[LEADER]

        def rows(field):
            return np.array([[getattr(self.telemetry[i][k], field) for k in ks] for i in ids])

        smp = Samples(
            t=np.array([lead[k].t for k in ks]),
            z0=np.array([lead[k].z for k in ks]), zhat0=np.array([lead[k].zhat for k in ks]),
            z=rows("z"), zhat=rows("zhat"), s=rows("s"), ehat=rows("ehat"))
        return smp, len(allk) - len(ks)

    def updates(self) -> list[Update]:
        """Reception records grouped into aggregate updates (one per node, instant)."""
        groups: dict[tuple[int, float], list] = defaultdict(list)
        for r in self.receptions:
            groups[r.node, r.t].append(r)
        out = []
        for (node, t), recs in sorted(groups.items(), key=lambda kv: (kv[0][1], kv[0][0])):
            r = recs[0]
            out.append(Update(t, node, tuple(x.sender for x in recs), r.ehat_before, r.ehat_after,
                              r.s_before, r.s_after))
        return out

    def per_edge(self, in_flight: dict[int, Counter] | None = None) -> dict[str, dict[str, int]]:
        """Broadcasts sent by q, applied by i, and (when the runtime can tell)
        accepted by i but still held at the horizon."""
        sent = Counter(b.node for b in self.broadcasts)
        got = Counter((r.sender, r.node) for r in self.receptions)
        out = {}
        for q, i, _ in self.sc.graph.edges:
            row = {"sent": int(sent.get(q, 0)), "received": int(got.get((q, i), 0))}
            if in_flight is not None:
                row["in_flight"] = int(in_flight.get(i, Counter()).get(q, 0))
            out[f"{q}->{i}"] = row
        return out

    def summary(self, mode: str, wall_time: float, extra: dict | None = None,
                in_flight: dict[int, Counter] | None = None) -> dict:
        smp, missing = self.samples()
        out = summarize(self.sc, self.cert, smp, self.broadcasts, self.updates(), mode, wall_time)
        lat = np.array([r.latency_wall for r in self.receptions if math.isfinite(r.latency_wall)])
        inj = np.array([r.latency_injected for r in self.receptions])
        lags = np.array([m.lag for tel in self.telemetry.values() for m in tel.values()])
        out["latency"] = _quantiles(lat)
        out["trigger_error"] = _quantiles(np.array(self.trigger_errors))
        out["latency_injected_sim"] = _quantiles(inj)
        out["lag"] = {k: v for k, v in _quantiles(lags).items() if k in ("p99", "max")}
        out["edges"] = self.per_edge(in_flight)
        out["telemetry"] = {"period": self.period, "instants": int(smp.t.size),
                            "incomplete_instants": missing}
        out["t_reached"] = self.t_reached
        out["monitor_dropped"] = dict(self.dropped)
        if extra:
            out.update(extra)
        return out


def _finite(x: float):
    return x if math.isfinite(x) else None


def _quantiles(a: np.ndarray) -> dict:
    if a.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}
