"""What a run leaves behind, in one form for every mode.

A ``Trace`` is the raw record: broadcasts (t = 0 included), the aggregate
receptions applied by each follower, and, for the reference simulator, every
follower's state on a uniform grid (``GridStates``: sampled from the
integrator's dense output as the run goes, so no step is kept) and, on
request only, every integration step with its dense output. The reference's
records are columns (Broadcasts, Updates, Deliveries: 8 bytes a field, the
record objects made on demand), and where nothing wants its whole grid it
streams it, a block at a time, through the audit (StreamSamples).
``Samples`` holds the signals of the paper's figures on a time grid; the
metrics (metrics.py) read only Samples and the event lists, so the reference
simulator and the emulator's telemetry are audited by the same code.
"""

from __future__ import annotations

import math
import os

from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from itertools import chain
from typing import NamedTuple

import numpy as np

from .flow import Step, _flowc
from .graph import LEADER
from .performance import is_adverse, s_decay
from .scenario import Scenario


@dataclass(frozen=True, slots=True)
class Broadcast:
    """Node ``node`` sent ``value`` at simulated time ``t`` (eq:sample_reset)."""

    t: float
    node: int
    value: float
    seq: int


@dataclass(frozen=True, slots=True)
class Update:
    """Follower ``node`` applied the samples of ``senders`` at ``t`` (eq:s_reset).

    ``seqs``, where known, are the sequence numbers of the newest sample
    applied from each sender (in the order of ``senders``; empty where the
    driver does not know them, as in the monitor's records); ``m`` is the
    largest number of sequence steps any sender advanced in this update
    (1 in the ideal network; more after losses, or when jitter bunches
    samples), and eq:s_reset raised s_i by m Delta_i if it was adverse."""

    t: float
    node: int
    senders: tuple[int, ...]
    ehat_before: float
    ehat_after: float
    s_before: float
    s_after: float
    seqs: tuple[int, ...] = ()
    m: int = 1

    @property
    def adverse(self) -> bool:
        """The verdict of eq:s_reset on this update: |ehat^+| > |ehat^-|
        (performance.is_adverse), the one meaning of "adverse" everywhere
        (the summaries' counts, reception records, the event log). On an
        adverse update s_after = s_before + Delta_i. A barrier recovery
        (node.BarrierFault, outside the paper) raises s_after above what
        eq:s_reset gives, adverse or not; it is counted as a fault, not here.
        """
        return is_adverse(self.ehat_before, self.ehat_after)


class Delivery(NamedTuple):
    """Sample ``seq`` of ``sender``, sent at ``t_sent``, reaches ``receiver``
    at ``release`` (None: lost) in the reference with a network."""

    sender: int
    receiver: int
    seq: int
    t_sent: float
    release: float | None


class _Columns(Sequence):
    """A run's event records held as columns (array.array, 8 bytes a field)
    instead of one Python object each: a list-like view that gives the
    record objects back on demand (indexing, slicing, iteration), equal to
    those appended, and ``columns()``: numpy copies for the vectorised
    consumers. Compares equal to any sequence of equal records."""

    __slots__ = ()
    _record: type

    def __len__(self) -> int:
        return len(self._cols[0])

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self._make(i) for i in range(*k.indices(len(self)))]
        n = len(self)
        if k < 0:
            k += n
        if not 0 <= k < n:
            raise IndexError("event index out of range")
        return self._make(k)

    def __eq__(self, other) -> bool:
        if isinstance(other, type(self)):
            return self.columns_equal(other)
        if isinstance(other, Sequence) and not isinstance(other, str):
            return len(self) == len(other) and all(a == b for a, b in zip(self, other))
        return NotImplemented

    __hash__ = None   # type: ignore[assignment]  (mutable, as a list)

    def __repr__(self) -> str:
        return f"<{type(self).__name__}: {len(self)} records>"

    def columns_equal(self, other) -> bool:
        return all(a == b for a, b in zip(self._cols, other._cols))

    def nbytes(self) -> int:
        return sum(c.itemsize * len(c) for c in self._all())

    def _all(self):
        return self._cols


def _np(a: array, kind, start: int = 0) -> np.ndarray:
    """A numpy copy of an array.array column from ``start`` on (no buffer
    stays exported: the column can grow on)."""
    if start >= len(a):
        return np.zeros(0, kind)
    return np.frombuffer(a, kind, offset=start * a.itemsize).copy()


class Broadcasts(_Columns):
    """Broadcast records as columns t, node, value, seq (see _Columns)."""

    __slots__ = ("_cols",)

    def __init__(self, items=()):
        self._cols = (array("d"), array("q"), array("d"), array("q"))
        for b in items:
            self.append(b)

    def add(self, t: float, node: int, value: float, seq: int) -> None:
        ct, cn, cv, cs = self._cols
        ct.append(t)
        cn.append(node)
        cv.append(value)
        cs.append(seq)

    def append(self, b: Broadcast) -> None:
        self.add(b.t, b.node, b.value, b.seq)

    def _make(self, k: int) -> Broadcast:
        ct, cn, cv, cs = self._cols
        return Broadcast(ct[k], cn[k], cv[k], cs[k])

    def __iter__(self):
        return map(Broadcast, *self._cols)

    def __setitem__(self, k: int, b: Broadcast) -> None:
        k = range(len(self))[k]
        for col, v in zip(self._cols, (b.t, b.node, b.value, b.seq)):
            col[k] = v

    def since(self, p: int) -> dict[str, np.ndarray]:
        """The columns of records p, p + 1, ... (numpy copies)."""
        ct, cn, cv, cs = self._cols
        return {"t": _np(ct, float, p), "node": _np(cn, np.int64, p),
                "value": _np(cv, float, p)}

    def columns(self) -> dict[str, np.ndarray]:
        ct, cn, cv, cs = self._cols
        return {"t": _np(ct, float), "node": _np(cn, np.int64), "value": _np(cv, float),
                "seq": _np(cs, np.int64)}


class Updates(_Columns):
    """Update records as columns (see _Columns): t, node, ehat_before,
    ehat_after, s_before, s_after, m, and senders and seqs flat with their
    offsets. ``r`` (the reference's own, through add(r=...)): r_i with the
    update's samples applied, what the reference passed to apply_samples;
    dropped (None) once any record is set or appended without it, so that
    it never disagrees with the records (trace._held_inputs replays them
    instead)."""

    __slots__ = ("_cols", "_senders", "_sender_at", "_seqs", "_seq_at", "_r")

    def __init__(self, items=()):
        self._cols = tuple(array("d") if k != 1 and k != 6 else array("q") for k in range(7))
        self._senders, self._sender_at = array("q"), array("q", [0])
        self._seqs, self._seq_at = array("q"), array("q", [0])
        self._r: array | None = array("d")
        for u in items:
            self.append(u)

    def add(self, u: Update, r: float | None = None) -> None:
        ct, cn, eb, ea, sb, sa, cm = self._cols
        ct.append(u.t)
        cn.append(u.node)
        eb.append(u.ehat_before)
        ea.append(u.ehat_after)
        sb.append(u.s_before)
        sa.append(u.s_after)
        cm.append(u.m)
        self._senders.extend(u.senders)
        self._sender_at.append(len(self._senders))
        self._seqs.extend(u.seqs)
        self._seq_at.append(len(self._seqs))
        if r is None:
            self._r = None
        elif self._r is not None:
            self._r.append(r)

    def append(self, u: Update) -> None:
        self.add(u)

    def _make(self, k: int) -> Update:
        ct, cn, eb, ea, sb, sa, cm = self._cols
        return Update(ct[k], cn[k], tuple(self._senders[self._sender_at[k]:self._sender_at[k + 1]]),
                      eb[k], ea[k], sb[k], sa[k],
                      tuple(self._seqs[self._seq_at[k]:self._seq_at[k + 1]]), cm[k])

    def __iter__(self):
        return map(self._make, range(len(self)))

    def __setitem__(self, k: int, u: Update) -> None:
        k = range(len(self))[k]
        for col, v in zip(self._cols, (u.t, u.node, u.ehat_before, u.ehat_after, u.s_before,
                                       u.s_after, u.m)):
            col[k] = v
        for flat, at, new in ((self._senders, self._sender_at, u.senders),
                              (self._seqs, self._seq_at, u.seqs)):
            a, b = at[k], at[k + 1]
            flat[a:b] = array("q", new)
            shift = len(new) - (b - a)
            for j in range(k + 1, len(at)):
                at[j] += shift
        self._r = None

    def columns_equal(self, other) -> bool:
        return (super().columns_equal(other) and self._senders == other._senders
                and self._sender_at == other._sender_at and self._seqs == other._seqs
                and self._seq_at == other._seq_at)

    def _all(self):
        return (*self._cols, self._senders, self._sender_at, self._seqs, self._seq_at,
                *(() if self._r is None else (self._r,)))

    def columns(self) -> dict[str, np.ndarray]:
        ct, cn, eb, ea, sb, sa, cm = self._cols
        return {"t": _np(ct, float), "node": _np(cn, np.int64), "ehat_before": _np(eb, float),
                "ehat_after": _np(ea, float), "s_before": _np(sb, float),
                "s_after": _np(sa, float), "m": _np(cm, np.int64)}

    def since(self, p: int) -> dict[str, np.ndarray]:
        """The columns t, node, s_after and (where recorded) r of records p,
        p + 1, ... (numpy copies)."""
        ct, cn, sa = self._cols[0], self._cols[1], self._cols[5]
        out = {"t": _np(ct, float, p), "node": _np(cn, np.int64, p), "s_after": _np(sa, float, p)}
        if self._r is not None and len(self._r) == len(self):
            out["r"] = _np(self._r, float, p)
        return out

    def held_inputs(self) -> np.ndarray | None:
        """The ``r`` column (see the class), or None."""
        return None if self._r is None or len(self._r) != len(self) else _np(self._r, float)


class Deliveries(_Columns):
    """Delivery records as columns sender, receiver, seq, t_sent, release
    (NaN for a lost sample: release None); see _Columns."""

    __slots__ = ("_cols",)

    def __init__(self, items=()):
        self._cols = (array("q"), array("q"), array("q"), array("d"), array("d"))
        for d in items:
            self.append(d)

    def add(self, sender: int, receiver: int, seq: int, t_sent: float,
            release: float | None) -> None:
        cs, cr, cq, ct, cl = self._cols
        cs.append(sender)
        cr.append(receiver)
        cq.append(seq)
        ct.append(t_sent)
        cl.append(math.nan if release is None else release)

    def append(self, d: Delivery) -> None:
        self.add(*d)

    def _make(self, k: int) -> Delivery:
        cs, cr, cq, ct, cl = self._cols
        r = cl[k]
        return Delivery(cs[k], cr[k], cq[k], ct[k], None if r != r else r)

    def __iter__(self):
        return map(self._make, range(len(self)))

    def columns_equal(self, other) -> bool:
        # NaN (lost) != NaN: compare the release column bytes
        return (all(a == b for a, b in zip(self._cols[:4], other._cols[:4]))
                and self._cols[4].tobytes() == other._cols[4].tobytes())


def event_columns(records, kind: str) -> dict[str, np.ndarray]:
    """The columns of ``records`` (a Broadcasts/Updates, or any sequence of
    Broadcast/Update records): numpy arrays by field name."""
    if hasattr(records, "columns"):
        return records.columns()
    n = len(records)
    names = (("t", "node", "value", "seq") if kind == "broadcast" else
             ("t", "node", "ehat_before", "ehat_after", "s_before", "s_after", "m"))
    ints = {"node", "seq", "m"}
    return {k: np.fromiter((getattr(x, k) for x in records), np.int64 if k in ints else float, n)
            for k in names}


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
    limit), else it streams the grid through the audit (StreamSamples) or,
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


class StreamSamples:
    """The Samples of a reference run's grid blocks, made as the run makes
    them final (reference.simulate(on_block=...)): ``block(trace, t, z)``
    with z the states at the instants t of a block of grid columns, called
    for consecutive blocks in grid order, each once every event up to t[-1]
    is in the trace's records (Broadcasts, Updates). zhat, s and, with
    ``network``, ehat (from the r_i the reference recorded) are made from
    the records since the last block and what each node held before it:
    each value exactly as sample_reference makes it (the same selections,
    the same s_decay on the same numbers), so nothing of the whole grid is
    kept (``t``, the whole grid, is made only when asked for)."""

    def __init__(self, sc: Scenario, dt: float = DEFAULT_GRID, network: bool = False):
        self.dt = dt
        self._sc = sc
        self._ids = sc.graph.ids
        self._theta = [sc.follower[i].theta for i in self._ids]
        self._z0 = sc.leader.values
        self._bpos = self._upos = 0
        # per node: the last (instant, value) before the next block (None: none yet)
        self._held: dict[int, tuple[float, float] | None] = dict.fromkeys([LEADER, *self._ids])
        self._s = {i: (0.0, 0.0) for i in self._ids}         # (t, s_i) of the last update
        self._r = None
        if network:
            z_init = sc.initial_state()
            self._h, self._r = {}, {}
            for i in self._ids:
                weights = sc.graph.in_weights(i)
                self._h[i] = sum(weights.values())
                self._r[i] = (0.0, sum(w * z_init[q] for q, w in weights.items()))

    @property
    def t(self) -> np.ndarray:
        """The whole grid (made on demand: the blocks come with their own)."""
        return uniform_grid(self._sc.horizon, self.dt)

    def block(self, trace: Trace, t: np.ndarray, z: np.ndarray) -> Samples:
        last = t[-1]
        bc = trace.broadcasts.since(self._bpos)
        nb = int(np.searchsorted(bc["t"], last, "right"))   # the records are in time order
        self._bpos += nb
        new = {q: (bc["t"][k], bc["value"][k]) for q, k in group_rows(bc["node"][:nb]).items()}
        rows = {}
        for q in [LEADER, *self._ids]:
            rows[q] = _carried(self._held, q, new.get(q), t)
        uc = trace.updates.since(self._upos)
        nu = int(np.searchsorted(uc["t"], last, "right"))
        self._upos += nu
        ups = group_rows(uc["node"][:nu])
        n = len(self._ids)
        s = np.empty((n, t.size))
        ehat = None if self._r is None else np.empty((n, t.size))
        if ehat is not None and "r" not in uc:
            raise ValueError("the trace's updates carry no held inputs (r_i)")
        for k, i in enumerate(self._ids):
            k_new = ups.get(i)
            tu0, su0 = self._s[i]
            tu, su = _prefixed(tu0, su0, uc["t"], uc["s_after"], k_new)
            kk = np.clip(np.searchsorted(tu, t, "right") - 1, 0, None)
            s[k] = s_decay(su[kk], t - tu[kk], self._theta[k])
            self._s[i] = (float(tu[-1]), float(su[-1]))
            if ehat is not None:
                tr0, r0 = self._r[i]
                tr, ru = _prefixed(tr0, r0, uc["t"], uc["r"], k_new)
                ehat[k] = self._h[i] * z[k] - ru[np.clip(np.searchsorted(tr, t, "right") - 1,
                                                         0, None)]
                self._r[i] = (float(tr[-1]), float(ru[-1]))
        zhat = np.vstack([rows[i] for i in self._ids])
        return Samples(t, self._z0(t), rows[LEADER], z, zhat, s, ehat)


def _prefixed(t0: float, v0: float, t: np.ndarray, v: np.ndarray, k) -> tuple[np.ndarray, np.ndarray]:
    """(t0, v0) followed by records k of (t, v)."""
    if k is None:
        return np.array([t0]), np.array([v0])
    return np.concatenate([[t0], t[k]]), np.concatenate([[v0], v[k]])


def _carried(held: dict, q: int, new, t: np.ndarray) -> np.ndarray:
    """Node q's held sample at t: its last broadcast at or before each
    instant, from ``held[q]`` (the last before this block) and ``new`` (its
    broadcasts since), as _held selects it; updates held[q]."""
    prev = held[q]
    if new is None:
        if prev is None:
            raise ValueError(f"node {q} has no broadcast at or before t = {t[0]!r}")
        return np.full(t.size, prev[1])
    ts, vs = new
    if prev is not None:
        ts, vs = np.concatenate([[prev[0]], ts]), np.concatenate([[prev[1]], vs])
    held[q] = (float(ts[-1]), float(vs[-1]))
    return _held(ts, vs, t)


def group_rows(node: np.ndarray) -> dict[int, np.ndarray]:
    """{node: the indices of its records, in record order}."""
    order = np.argsort(node, kind="stable")
    keys, starts = np.unique(node[order], return_index=True)
    ends = [*starts[1:].tolist(), node.size]
    return {q: order[a:b] for q, a, b in zip(keys.tolist(), starts.tolist(), ends)}


def held_series(broadcasts) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """{node: (instants, values) of its broadcasts, in record order}."""
    c = event_columns(broadcasts, "broadcast")
    return {q: (c["t"][k], c["value"][k]) for q, k in group_rows(c["node"]).items()}


def s_series(sc: Scenario, updates) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per follower (scenario.graph.ids order): the instants and s_i after
    each of its updates, s_i = 0 at t = 0 first."""
    c = event_columns(updates, "update")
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
        c = event_columns(trace.updates, "update")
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
