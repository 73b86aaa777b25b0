"""The lockstep twin (issue 9, section 4): a finished run re-simulated from
its event log.

Every follower is given the samples it really received, at the instants it
really applied them (the log's reception records; each sample's value from
the sender's broadcast record), and its exact core (node.FollowerCore, the
protocol every driver runs) computes what it would have done with them: its
trigger instants and the states it broadcast. The leader's broadcasts are a
function of its trajectory alone. Compared with the run's own broadcasts:

- the trigger-instant error, emulated minus exact, per node (p50, p99, max);
- the largest deviation of a broadcast value (the emulated state at its
  trigger) from the exact one;
- the difference in transmission counts.

The network is reported apart (network_measure: per edge delay from the
sender's broadcast instant to the receiver's application instant, jitter,
loss runs), so what the network did and what the emulator's timing did
are seen separately.

One finding shapes what this shows: the cores stamp every broadcast with
its exact crossing instant on every clock, and a sample's application
instant is the one the log records. A faithful emulator therefore replays
with trigger error 0; its timing errors (late publication, late wake-ups)
appear as delay in the measured network, not as shifted triggers. A nonzero
error here means the run's core did not do what the protocol prescribes
given its inputs.

Pure apart from ``read_log``; a node that rejoined (its core restarted from
the monitor's state) cannot be replayed from t = 0 and is reported as such.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from .monitor import quantiles
from .node import FollowerCore, LeaderCore, Sample, build_cores
from .scenario import Scenario, loads
from .trace import Broadcast


class ReplayError(ValueError):
    """An event log that cannot be replayed: one line."""


def read_log(path: str | Path) -> tuple[dict, list[Broadcast], list[dict]]:
    """(header, broadcasts, reception records) of an event log."""
    header, broadcasts, receptions = None, [], []
    try:
        with open(path) as f:
            for n, line in enumerate(f, 1):
                try:
                    r = json.loads(line)
                    kind = r["type"]
                    if kind == "header":
                        header = r
                    elif kind == "broadcast":
                        broadcasts.append(Broadcast(float(r["t"]), int(r["node"]),
                                                    float(r["value"]), int(r["seq"])))
                    elif kind == "reception":
                        receptions.append({k: r[k] for k in ("t", "node", "sender", "seq",
                                                             "t_sent", "s_before", "s_after")})
                except (ValueError, KeyError, TypeError):
                    raise ReplayError(f"{path}: line {n}: not an event record") from None
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if header is None or not header.get("scenario_yaml"):
        raise ReplayError(f"{path}: no header record with the scenario (a log written before "
                          "ppcnet recorded one cannot be replayed)")
    return header, broadcasts, receptions


def scenario_of(header: dict) -> Scenario:
    return loads(header["scenario_yaml"], header.get("scenario_file", "<event log>"),
                 header.get("overrides", ()))


def read_states(rrd: str | Path, period: float) -> dict[int, dict[int, float]]:
    """The followers' states the run recorded on its telemetry grid:
    {follower: {grid index k (t = k period): z}} from ``states/follower_<i>``
    of its recording (sim_time in ns, hence the index)."""
    import pyarrow as pa
    from rerun.chunk import RrdReader
    out: dict[int, dict[int, float]] = defaultdict(dict)
    for chunk in RrdReader(str(rrd)).stream():
        path = chunk.entity_path.strip("/")
        if not path.startswith("states/follower_"):
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        scal = [n for n in names if n.endswith("Scalars:scalars")]
        if not scal or "sim_time" not in names:
            continue
        node = int(path.rsplit("_", 1)[1])
        ts = batch.column("sim_time").cast(pa.int64()).to_pylist()
        for t, v in zip(ts, batch.column(scal[0]).to_pylist()):
            if v:
                out[node][round(t * 1e-9 / period)] = float(v[0])
    return out


def replay(sc: Scenario, broadcasts: list[Broadcast], receptions: list[dict],
           rejoined: set[int] = frozenset(), states: dict | None = None,
           period: float | None = None) -> dict:
    """The comparison of the run's broadcasts with what every node's exact
    core computes from the samples the run applied (see the module text);
    with ``states`` (read_states) and ``period``, also the largest deviation
    of the recorded states from the exact ones on the telemetry grid."""
    value = {(b.node, b.seq): b.value for b in broadcasts}
    emulated = defaultdict(list)
    for b in broadcasts:
        if b.t > 0:
            emulated[b.node].append(b)
    by_node = defaultdict(list)
    for r in receptions:
        if r["seq"] > 0:                      # the t = 0 samples are every core's initial ones
            by_node[r["node"]].append(r)
    cores = build_cores(sc)
    nodes: dict[str, dict] = {}
    for q, core in cores.items():
        if q in rejoined:
            nodes[str(q)] = {"replayed": False, "why": "rejoined: its core restarted mid-run"}
            continue
        grid = (states or {}).get(q, {}) if isinstance(core, FollowerCore) else {}
        exact, dz = _exact_broadcasts(core, sorted(by_node.get(q, []), key=lambda r: r["t"]),
                                      value, sc.horizon, grid, period)
        if exact is None:
            nodes[str(q)] = {"replayed": False,
                             "why": "a reception of a sample whose broadcast is not in the log"}
            continue
        em = {b.seq: b for b in emulated.get(q, [])}
        ex = {b.seq: b for b in exact}
        both = sorted(em.keys() & ex.keys())
        dt = np.array([em[k].t - ex[k].t for k in both])
        dv = np.array([abs(em[k].value - ex[k].value) for k in both])
        nodes[str(q)] = {"replayed": True, "tx_emulated": len(em), "tx_exact": len(ex),
                         "tx_difference": len(em) - len(ex),
                         "trigger_error": quantiles(np.abs(dt)),
                         "trigger_error_signed_max": float(dt[np.argmax(np.abs(dt))]) if dt.size
                         else None,
                         "value_deviation_max": float(dv.max()) if dv.size else None,
                         "state_deviation_max": dz, "grid_instants": len(grid)}
    done = [v for v in nodes.values() if v["replayed"]]
    worst = [v["trigger_error"]["max"] for v in done if v["trigger_error"]["max"] is not None]
    dev = [v["value_deviation_max"] for v in done if v["value_deviation_max"] is not None]
    zs = [v["state_deviation_max"] for v in done if v.get("state_deviation_max") is not None]
    return {"nodes": nodes,
            "trigger_error_max": max(worst, default=None),
            "value_deviation_max": max(dev, default=None),
            "state_deviation_max": max(zs, default=None),
            "tx_difference": sum(v["tx_difference"] for v in done)}


def _exact_broadcasts(core, receptions: list[dict], value: dict, horizon: float,
                      grid: dict[int, float], period: float | None):
    """The broadcasts after t = 0 of ``core`` fed ``receptions`` at their
    instants, and the largest |z recorded - z exact| over the grid instants
    of ``grid`` ({k: z}; a reception at an instant comes before its
    telemetry, as in the agent), None without any."""
    if isinstance(core, LeaderCore):
        core.start()
        return [b for b in core.advance(horizon) if b.t > 0], None
    assert isinstance(core, FollowerCore)
    out: list[Broadcast] = []
    ks = sorted(grid) if period else []
    dz = None
    g = 0

    def sample_grid(until: float, inclusive: bool) -> None:
        nonlocal g, dz
        while g < len(ks) and (ks[g] * period < until or inclusive and ks[g] * period <= until):
            t = ks[g] * period
            out.extend(core.advance(t))
            d = abs(grid[ks[g]] - core.state(t))
            dz = d if dz is None else max(dz, d)
            g += 1

    k = 0
    while k < len(receptions):
        # one aggregate update: the records of one reception instant and one
        # s jump (a late agent can apply two updates at one instant)
        first = receptions[k]
        t, key = first["t"], (first["t"], first["s_before"], first["s_after"])
        sample_grid(t, inclusive=False)
        batch = []
        while k < len(receptions) and (receptions[k]["t"], receptions[k]["s_before"],
                                       receptions[k]["s_after"]) == key:
            r = receptions[k]
            v = value.get((r["sender"], r["seq"]))
            if v is None:
                return None, None
            batch.append(Sample(r["sender"], v, r["seq"], r["t_sent"]))
            k += 1
        out += core.receive(batch, t)
    sample_grid(horizon, inclusive=True)
    out += core.advance(horizon)
    return [b for b in out if b.t > 0], dz
