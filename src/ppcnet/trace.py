"""What a run leaves behind, in one form for every mode.

A ``Trace`` is the raw record: broadcasts (t = 0 included), the aggregate
receptions applied by each follower, and, for the reference simulator, every
follower's state on a uniform grid (``GridStates``: sampled from the
integrator's dense output as the run goes, so no step is kept) and, on
request only, every integration step with its dense output. The reference's
records are columns (Broadcasts, Updates, Deliveries: 8 bytes a field, the
record objects made on demand: records.py), and where nothing wants its
whole grid it streams it, a block at a time, through the audit (stream.py).
``Samples`` holds the signals of the paper's figures on a time grid; the
metrics (metrics.py) read only Samples and the event lists, so the reference
simulator and the emulator's telemetry are audited by the same code.
"""

from __future__ import annotations

import os

from dataclasses import dataclass, field
from functools import partial
from itertools import chain

import numpy as np

from .flow import Step, _flowc
from .graph import LEADER
from .performance import s_decay
from .records import (Broadcast, Broadcasts, Deliveries, Delivery, Update, Updates,  # noqa: F401
                      event_columns, group_rows)
from .scenario import Scenario


#: The metric grid's default spacing, seconds of simulated time.
DEFAULT_GRID = 1e-3


@dataclass
class GridStates:
    """Every follower's state on the uniform grid ``t`` (uniform_grid(horizon,
    dt)): ``z[k]`` is follower ``scenario.graph.ids[k]``, bit for bit what
    dense_states gives on its final steps at ``t``."""

    dt: float
    t: np.ndarray
    z: np.ndarray


@dataclass
class Trace:
    """``network``: the LatencyModel of a reference run with delivery (None:
    the ideal network), whose samples are all in ``deliveries``. ``grid``:
    the reference's follower states on its metric grid (GridStates; None
    where it streamed them, reference.simulate(on_block=...));
    ``steps``: its integrator steps per follower, only where asked for
    (reference.simulate(keep_steps=True))."""

    scenario: Scenario
    mode: str
    broadcasts: list[Broadcast] = field(default_factory=list)
    updates: list[Update] = field(default_factory=list)
    steps: dict[int, list[Step]] = field(default_factory=dict)
    wall_time: float = 0.0
    stats: dict = field(default_factory=dict)
    network: object = None
    deliveries: list[Delivery] = field(default_factory=list)
    grid: GridStates | None = None
    grid_held: int = 0          # the most grid columns the reference held at once


@dataclass
class Samples:
    """Signals on a grid ``t``; rows follow ``scenario.graph.ids``. ``ehat``
    is what each follower computed on the samples it held (with network
    latency these differ from the senders' own last broadcasts); when absent
    it is computed from ``zhat`` (eq:sampled_error_stacked), exact for the
    instantaneous network of the reference."""

    t: np.ndarray
    z0: np.ndarray        # z_0(t)
    zhat0: np.ndarray     # the leader's last broadcast
    z: np.ndarray         # (N, T) follower states
    zhat: np.ndarray      # (N, T) their last broadcasts
    s: np.ndarray         # (N, T) correction terms
    ehat: np.ndarray | None = None


    def columns(self, a: int, b: int) -> Samples:
        """The grid columns a:b (views)."""
        return Samples(self.t[a:b], self.z0[a:b], self.zhat0[a:b], self.z[:, a:b],
                       self.zhat[:, a:b], self.s[:, a:b],
                       None if self.ehat is None else self.ehat[:, a:b])


def keeps_whole(trace, rrd, baseline, keep_samples: bool = True) -> bool:
    """Whether simulate keeps every signal on the grid whole (a trace, a
    recording, a baseline and the API's Result want them: the larger grid
    limit), else it streams the grid through the audit (stream.py) or,
    over a measured network, audits a ReferenceSamples a block at a time
    (api.reference)."""
    return bool(trace or rrd) or keep_samples or baseline is not None


class ReferenceSamples:
    """A reference trace's Samples computed a block of grid columns at a time
    (``columns(a, b)``), so that the audit of a large run holds one N x T
    array (the states, trace.grid) instead of one per signal: zhat, s and,
    over a network, ehat are made per block from the event records, each
    value exactly as sample_reference makes it. ``t`` is the whole grid."""

    def __init__(self, trace: Trace, dt: float = DEFAULT_GRID):
        sc = trace.scenario
        if trace.grid is None or trace.grid.dt != dt:
            raise ValueError(f"the trace was not simulated on a {dt:g} s grid")
        self.t, self._z = trace.grid.t, trace.grid.z
        self.z0 = sc.leader.values(self.t)
        self._held = held_series(trace.broadcasts)
        self.zhat0 = _held(*self._held[LEADER], self.t)
        self._s = [(tu, su, sc.follower[fid].theta)
                   for fid, (tu, su) in zip(sc.graph.ids, s_series(sc, trace.updates))]
        self._ids = sc.graph.ids
        self._r = None if trace.network is None else _held_inputs(trace)

    def columns(self, a: int, b: int) -> Samples:
        t = self.t[a:b]
        n = len(self._ids)
        z = self._z[:, a:b]
        zhat = np.vstack([_held(*self._held[fid], t) for fid in self._ids])
        s = np.empty((n, t.size))
        for k, (tu, su, theta) in enumerate(self._s):
            kk = np.clip(np.searchsorted(tu, t, "right") - 1, 0, None)
            s[k] = s_decay(su[kk], t - tu[kk], theta)
        ehat = None
        if self._r is not None:
            ehat = np.empty((n, t.size))
            for k, (h, tu, ru) in enumerate(self._r):
                ehat[k] = h * z[k] - ru[np.clip(np.searchsorted(tu, t, "right") - 1, 0, None)]
        return Samples(t, self.z0[a:b], self.zhat0[a:b], z, zhat, s, ehat)


def held_series(broadcasts) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """{node: (instants, values) of its broadcasts, in record order}."""
    c = event_columns(broadcasts, "broadcast", ("t", "node", "value"))
    return {q: (c["t"][k], c["value"][k]) for q, k in group_rows(c["node"]).items()}


def s_series(sc: Scenario, updates) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per follower (scenario.graph.ids order): the instants and s_i after
    each of its updates, s_i = 0 at t = 0 first."""
    c = event_columns(updates, "update", ("t", "node", "s_after"))
    rows = group_rows(c["node"])
    none = np.zeros(0, np.intp)
    return [(np.concatenate([[0.0], c["t"][k]]), np.concatenate([[0.0], c["s_after"][k]]))
            for k in (rows.get(fid, none) for fid in sc.graph.ids)]


def _held(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Piecewise-constant, right-continuous signal sampled at t."""
    return values[np.clip(np.searchsorted(times, t, "right") - 1, 0, None)]


def uniform_grid(horizon: float, dt: float) -> np.ndarray:
    return np.linspace(0.0, horizon, int(np.ceil(horizon / dt - 1e-9)) + 1)


def dense_states(steps: list[Step], t: np.ndarray) -> np.ndarray:
    """Evaluate a follower's recorded steps (dense output) at times t."""
    arr = np.fromiter(chain.from_iterable(steps), float, count=10 * len(steps)).reshape(-1, 10)
    t0, h, z0, q0, q1, q2, q3 = arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 6], arr[:, 7], arr[:, 8], arr[:, 9]
    k = np.clip(np.searchsorted(t0, t, "right") - 1, 0, len(steps) - 1)
    th = np.clip((t - t0[k]) / np.where(h[k] > 0, h[k], 1.0), 0.0, 1.0)
    return z0[k] + h[k] * th * (q0[k] + th * (q1[k] + th * (q2[k] + th * q3[k])))


def grid_filler(t: np.ndarray, z: np.ndarray):
    """fill(row, g, steps, k, end) -> g': for each of steps[:k] in turn, writes
    z[row, j] for j = g, g + 1, ... while t[j] is before the next step's t0
    (``end`` after steps[k - 1]) from that step's dense output, exactly as
    dense_states evaluates it (th clipped to [0, 1]), and returns the first j
    not written. ``t`` is the grid, ``z`` a C-contiguous (N, t.size) float64
    array; compiled where the kernel is built (_flowc.fill), else Python."""
    if _flowc is not None and hasattr(_flowc, "fill"):
        c_fill = _flowc.fill
        return lambda row, g, steps, k, end: c_fill(z, t, row, g, steps, k, end)
    return partial(py_fill, z, t.tolist())


def py_fill(z: np.ndarray, grid: list[float], row: int, g: int, steps: list[Step], k: int,
            end: float) -> int:
    """grid_filler's fill in Python (the compiled one computes the same)."""
    size = len(grid)
    out = z[row]
    start = g
    vals = []
    for n in range(k):
        t0, h, z0, _, _, _, q0, q1, q2, q3 = steps[n]
        stop = steps[n + 1][0] if n + 1 < k else end
        hh = h if h > 0 else 1.0
        while g < size and grid[g] < stop:
            th = (grid[g] - t0) / hh
            th = 0.0 if th < 0.0 else 1.0 if th > 1.0 else th
            vals.append(z0 + h * th * (q0 + th * (q1 + th * (q2 + th * q3))))
            g += 1
    if vals:
        out[start:g] = vals
    return g


def sample_reference(trace: Trace, dt: float = DEFAULT_GRID) -> Samples:
    """Samples of a reference trace on a uniform grid of spacing <= dt (the
    jumps at events are audited from the Update records, see metrics.py):
    the states from ``trace.grid`` (simulated with this dt) or, where the
    steps were kept, from them. Raises ValueError if neither is there."""
    sc = trace.scenario
    if trace.grid is not None and trace.grid.dt == dt:
        t, z = trace.grid.t, trace.grid.z
    elif trace.steps:
        t = uniform_grid(sc.horizon, dt)
        z = np.empty((sc.graph.n, t.size))
        for k, fid in enumerate(sc.graph.ids):
            z[k] = dense_states(trace.steps[fid], t)
    else:
        have = "no grid" if trace.grid is None else f"a {trace.grid.dt:g} s grid"
        raise ValueError(f"the trace has {have} and no steps: simulate it with grid={dt:g} "
                         f"(or keep_steps=True) to sample it on a {dt:g} s grid")
    held = {q: _held(ts, vs, t) for q, (ts, vs) in held_series(trace.broadcasts).items()}
    n = sc.graph.n
    s = np.empty((n, t.size))
    for k, (fid, (tu, su)) in enumerate(zip(sc.graph.ids, s_series(sc, trace.updates))):
        kk = np.clip(np.searchsorted(tu, t, "right") - 1, 0, None)
        s[k] = s_decay(su[kk], t - tu[kk], sc.follower[fid].theta)
    zhat = np.vstack([held[fid] for fid in sc.graph.ids])
    ehat = None if trace.network is None else _held_ehat(trace, t, z)
    return Samples(t, sc.leader.values(t), held[LEADER], z, zhat, s, ehat)


def _held_inputs(trace: Trace):
    """Per follower (h_i, update instants, r_i from each on): r_i = sum_q
    a_iq zhat_q^(i) on the samples follower i held, replayed through its
    Update records (senders and seqs), summed in the order of its
    in-weights, as the simulator did; or, where the reference recorded the
    r_i it applied (Updates.held_inputs: the same sums, tested equal), those."""
    sc = trace.scenario
    z_init = sc.initial_state()
    recorded = getattr(trace.updates, "held_inputs", lambda: None)()
    out = []
    if recorded is not None:
        c = event_columns(trace.updates, "update", ("t", "node"))
        rows = group_rows(c["node"])
        none = np.zeros(0, np.intp)
        for fid in sc.graph.ids:
            weights = sc.graph.in_weights(fid)
            k = rows.get(fid, none)
            r0 = sum(w * z_init[q] for q, w in weights.items())
            out.append((sum(weights.values()), np.concatenate([[0.0], c["t"][k]]),
                        np.concatenate([[r0], recorded[k]])))
        return out
    value = {(b.node, b.seq): b.value for b in trace.broadcasts}
    by_follower: dict[int, list[Update]] = {fid: [] for fid in sc.graph.ids}
    for u in trace.updates:
        by_follower[u.node].append(u)
    for fid in sc.graph.ids:
        weights = sc.graph.in_weights(fid)
        held = {q: z_init[q] for q in weights}
        tu, ru = [0.0], [sum(w * held[q] for q, w in weights.items())]
        for u in by_follower[fid]:
            for q, seq in zip(u.senders, u.seqs):
                held[q] = value[q, seq]
            tu.append(u.t)
            ru.append(sum(w * held[q] for q, w in weights.items()))
        out.append((sum(weights.values()), np.array(tu), np.array(ru)))
    return out


def _held_ehat(trace: Trace, t: np.ndarray, z: np.ndarray) -> np.ndarray:
    """ehat_i on the grid from the samples follower i held (a reference with
    a network, where they lag the senders' own last broadcasts): h_i z_i -
    r_i with r_i from _held_inputs."""
    ehat = np.empty_like(z)
    for k, (h, tu, ru) in enumerate(_held_inputs(trace)):
        ehat[k] = h * z[k] - ru[np.clip(np.searchsorted(tu, t, "right") - 1, 0, None)]
    return ehat


def save_npz(path, trace: Trace, smp: Samples, sig: dict[str, np.ndarray]) -> None:
    """Trajectories on the grid plus every event, for plotting.

    Arrays: t, ids, z0, zhat0, and (N, T) z, zhat, s, ehat, e, u, rho on the
    grid; events as bcast_t/bcast_node/bcast_value/bcast_seq and
    update_t/update_node/update_adverse/update_ehat_before/update_ehat_after/
    update_s_before/update_s_after.
    """
    sc = trace.scenario
    if isinstance(path, (str, os.PathLike)):   # numpy would append .npz to another name
        with open(path, "wb") as f:
            return save_npz(f, trace, smp, sig)
    bc = event_columns(trace.broadcasts, "broadcast")
    uc = event_columns(trace.updates, "update")
    np.savez_compressed(
        path, scenario=sc.name, mode=trace.mode, t=smp.t, ids=np.array(sc.graph.ids),
        z0=smp.z0, zhat0=smp.zhat0, z=smp.z, zhat=smp.zhat, s=smp.s,
        ehat=sig["ehat"], e=sig["e"], u=sig["u"], rho=sig["rho"],
        bcast_t=bc["t"], bcast_node=bc["node"].astype(int), bcast_value=bc["value"],
        bcast_seq=bc["seq"].astype(int),
        update_t=uc["t"], update_node=uc["node"].astype(int),
        update_adverse=np.abs(uc["ehat_after"]) > np.abs(uc["ehat_before"]),  # is_adverse
        update_ehat_before=uc["ehat_before"], update_ehat_after=uc["ehat_after"],
        update_s_before=uc["s_before"], update_s_after=uc["s_after"],
    )
