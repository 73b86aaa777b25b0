"""The reference's grid streamed (issue 10): where nothing wants the whole
grid, reference.simulate(on_block=...) holds only a window of grid columns
(GridWindow) and hands each block to the audit as soon as every follower
is final past it; StreamSamples makes that block's Samples from the event
records since the last block, each value as trace.sample_reference makes
it, so that metrics.Audit gives the whole grid's summary, bit for bit.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .graph import LEADER
from .performance import s_decay
from .scenario import Scenario
from .trace import DEFAULT_GRID, Samples, Trace, grid_filler, uniform_grid

try:                        # StreamSamples' held values compiled (_auditc.c); else numpy's
    from ._auditc import held as _c_held
except ImportError:
    _c_held = None


#: blocks of columns a streamed window holds before it asks for every follower settled
SETTLE = 4


class GridWindow:
    """The grid columns [off, off + width) of every follower's states: the
    only part of the grid held when the reference streams it (simulate's
    ``on_block``). fill() is grid_filler's, on the window: before a fill
    would write past it, every block of columns every follower has passed
    (final) goes to on_block, in grid order, and the window moves on to the
    first column not yet given (growing if a follower needs more). A follower
    that receives nothing makes nothing final, and would hold the window back:
    when it has grown past SETTLE blocks, ``wants_settle`` asks the reference to
    make every follower final up to its last processed event (and it gives the
    tails at the end a block at a time), so the columns held are bounded by a
    few blocks and the gap between events, not by the horizon."""

    def __init__(self, t: np.ndarray, n: int, block: int, on_block, trace: Trace):
        self.t, self.n, self.block, self.on_block, self.trace = t, n, block, on_block, trace
        self.followers: list = []            # each with .g: its first grid index not written
        self.off = self.done = 0
        self.peak = 0                                 # the widest window held
        self.spent = 0.0                              # seconds spent in on_block
        self.wants_settle = False                     # the window grew past SETTLE blocks
        self._buf = np.empty(0)
        self._place(min(t.size, 4 * block))

    def _place(self, width: int, start: int = 0, kept: int = 0) -> None:
        """The window as ``width`` columns, its columns start:start + kept
        (of the window before) first. They move within the one buffer where it
        is large enough, row by row in the order that never overwrites a row
        not yet moved; else into a new buffer twice the size (its pages are
        touched only as they are written). A new buffer for every move, as
        before, paid its page faults each time: 0.1-0.2 s of a 1000-follower
        simulate (the window then grows to 36 MB)."""
        n, size, buf = self.n, self.n * width, self._buf
        if buf.size >= size:
            old = self.z.shape[1]
            for r in (range(n - 1, -1, -1) if width >= old else range(n)) if kept else ():
                buf[r * width:r * width + kept] = buf[r * old + start:r * old + start + kept]
        else:
            buf = np.empty(2 * size if kept else size)
            if kept:
                buf[:size].reshape(n, width)[:, :kept] = self.z[:, start:start + kept]
        self._buf, z = buf, buf[:size].reshape(n, width)
        self.z, self.tw = z, self.t[self.off:self.off + width]
        self.last = self.tw[-1]
        self.peak = max(self.peak, width)
        self._fill = grid_filler(self.tw, z)

    def fill(self, row: int, g: int, steps: list, k: int, end: float) -> int:
        if end > self.last and self.off + self.tw.size < self.t.size:
            need = self.t.size if end == math.inf else int(np.searchsorted(self.t, end, "left"))
            if need > self.off + self.tw.size:
                self.room(need, min(f.g for f in self.followers))
        return self._fill(row, g - self.off, steps, k, end) + self.off

    def flush(self, low: int) -> None:
        """Every block of columns below ``low`` (every follower has passed it) to on_block."""
        size = self.t.size
        while self.done < size:
            b = min(size, self.done + self.block)
            if b > low:
                break
            t0 = time.perf_counter()
            self.on_block(self.trace, self.t[self.done:b],
                          self.z[:, self.done - self.off:b - self.off])
            self.spent += time.perf_counter() - t0
            self.done = b

    def room(self, need: int, low: int) -> None:
        """Columns up to ``need`` (exclusive) held, every follower having
        passed column ``low``: the blocks below it go to on_block first (fill's,
        and the compiled event loop's, _netc.c)."""
        self.flush(low)
        end = self.off + self.tw.size
        width = self.tw.size
        if need - self.done + self.block > width:
            width = 2 * (need - self.done) + self.block
        width = min(width, self.t.size - self.done)
        if width > SETTLE * self.block:
            self.wants_settle = True
        start, kept = self.done - self.off, end - self.done
        self.off = self.done
        self._place(width, start, kept)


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
        nodes = [LEADER, *self._ids]
        self._theta = np.array([sc.follower[i].theta for i in self._ids])[:, None]
        self._z0 = sc.leader.values
        self._bpos = self._upos = 0
        # per node (the leader first): the last broadcast before the next block
        self._bt = np.zeros(len(nodes))
        self._bv = np.zeros(len(nodes))
        self._known = np.zeros(len(nodes), bool)                # ... once there is one
        n = len(self._ids)
        self._tu, self._su = np.zeros(n), np.zeros(n)            # (t, s_i) of the last update
        self._r = None
        if network:
            z_init = sc.initial_state()
            self._h, self._r = np.empty((n, 1)), np.empty(n)
            for k, i in enumerate(self._ids):
                weights = sc.graph.in_weights(i)
                self._h[k] = sum(weights.values())
                self._r[k] = sum(w * z_init[q] for q, w in weights.items())

    @property
    def t(self) -> np.ndarray:
        """The whole grid (made on demand: the blocks come with their own)."""
        return uniform_grid(self._sc.horizon, self.dt)

    def _rows(self, node: np.ndarray) -> np.ndarray:
        """Each record's row (the leader's 0, then the followers in id order:
        Graph.rows_of, -1 for the leader, plus 1)."""
        return self._sc.graph.rows_of(node) + 1

    def block(self, trace: Trace, t: np.ndarray, z: np.ndarray) -> Samples:
        last = t[-1]
        bc = trace.broadcasts.since(self._bpos)
        nb = int(np.searchsorted(bc["t"], last, "right"))   # the records are in time order
        self._bpos += nb
        bt, bv = bc["t"][:nb], bc["value"][:nb]
        (zhat,), final, unseen = _hold(self._rows(bc["node"][:nb]), bt, t, ((self._bv, bv),),
                                       clip=~self._known)
        if unseen is not None:            # _held's clip: a node's first sample, and it has none
            node = LEADER if unseen == 0 else self._ids[unseen - 1]
            raise ValueError(f"node {node} has no broadcast at or before t = {t[0]!r}")
        done = final >= 0
        self._bt[done], self._bv[done] = bt[final[done]], bv[final[done]]
        self._known |= done
        uc = trace.updates.since(self._upos)
        nu = int(np.searchsorted(uc["t"], last, "right"))
        self._upos += nu
        if self._r is not None and "r" not in uc:
            raise ValueError("the trace's updates carry no held inputs (r_i)")
        cols = [(self._tu, uc["t"][:nu]), (self._su, uc["s_after"][:nu])]
        if self._r is not None:
            cols.append((self._r, uc["r"][:nu]))
        held, final, _ = _hold(self._rows(uc["node"][:nu]) - 1, uc["t"][:nu], t, cols)
        tu, su = held[:2]
        s = s_decay(su, t - tu, self._theta)
        ehat = None if self._r is None else self._h * z - held[2]
        done = final >= 0
        self._tu[done], self._su[done] = tu[done, -1], su[done, -1]
        if self._r is not None:
            self._r[done] = held[2][done, -1]
        return Samples(t, self._z0(t), zhat[0], z, zhat[1:], s, ehat)


def _hold(rows: np.ndarray, times: np.ndarray, t: np.ndarray, cols, clip=None):
    """What each of n rows holds at the instants ``t`` of a block, for each
    (prev (n,), values) of ``cols``: the values of its last record (``rows``,
    ``times``: in time order, none after t[-1]) at or before each instant,
    else prev; where ``clip`` (n,) is set, its first record's before that
    (_held's clip). Returns (the (n, T) arrays, each row's last record or -1,
    the first clipped row without any record or None). _auditc.held where it
    is built, else _last_at's index and numpy's gathers: the same values."""
    n, T = len(cols[0][0]), t.size
    if _c_held is not None:
        held = [np.empty((n, T)) for _ in cols]
        first, final = np.empty(n, np.int64), np.empty(n, np.int64)
        _c_held(np.ascontiguousarray(rows, np.int64), _f64(times), t,
                np.zeros(n, np.uint8) if clip is None else clip.view(np.uint8),
                tuple((prev, _f64(v), out) for (prev, v), out in zip(cols, held)), first, final)
        bad = np.flatnonzero(clip & (first < 0)) if clip is not None else ()
        return held, final, int(bad[0]) if len(bad) else None
    k = _last_at(rows, times, n, t)
    if clip is not None:
        for q in np.flatnonzero((k[:, 0] < n) & clip):
            mine = np.flatnonzero(rows == q)
            if mine.size == 0:
                return [None] * len(cols), k[:, -1], int(q)
            k[q, k[q] < n] = n + mine[0]
    held = [np.concatenate([prev, v])[k] for prev, v in cols]
    return held, np.where(k[:, -1] >= n, k[:, -1] - n, -1), None


def _f64(x) -> np.ndarray:
    return np.ascontiguousarray(x, np.float64)


def _last_at(rows: np.ndarray, times: np.ndarray, n: int, t: np.ndarray) -> np.ndarray:
    """(n, t.size): for each row and instant of ``t``, n + the index of the
    row's last record at or before it (``rows``, ``times``: the records, in
    time order, none after t[-1]), or the row itself where it has none: what
    _held's searchsorted(times, t, "right") - 1 selects, for every row at
    once, as an index into [what each row held before the block, then the
    records] (one gather makes a block's values)."""
    k = np.empty((n, t.size), np.intp)
    k[:] = np.arange(n)[:, None]
    if times.size:
        np.maximum.at(k, (rows, np.searchsorted(t, times, "left")), n + np.arange(times.size))
        np.maximum.accumulate(k, axis=1, out=k)
    return k


def streams(whole: bool, network: bool, budget) -> bool:
    """Whether simulate streams its grid through the audit: nothing wants
    the whole grid (not trace.keeps_whole) and the network-aware constants
    are known before the run (the ideal network, or a declared budget). With
    a measured budget (a network without --budget) they are known only at
    the end, so that case keeps the states whole (trace.ReferenceSamples)."""
    return not whole and (not network or budget is not None)


class StreamedAudit:
    """simulate's audit made during the run: ``options`` for
    reference.simulate, then ``summary(trace, wall_time)`` (metrics.Audit over
    the StreamSamples of each block; with ``budget``, against its
    network-aware constants, the very ones network_measure.evaluate gives)."""

    def __init__(self, sc: Scenario, cert, grid: float, network: bool, budget=None):
        """``cert``: the Certificate, or None: certify(sc) at the first block
        (or the summary), W's SVD started meanwhile on a thread of its own
        (graph.sigma_min_meanwhile), while the event loop runs."""
        from .certificate import certify
        from .graph import sigma_min_meanwhile
        from .metrics import chunk_width
        if cert is None:
            ready = sigma_min_meanwhile(sc.graph)

            def cert():
                ready()
                return certify(sc)
        self._sc, self._cert, self._budget, self._audit = sc, cert, budget, None
        self.samples = StreamSamples(sc, grid, network)
        self.options = {"on_block": self.block, "block": chunk_width(sc.graph.n)}

    @property
    def audit(self):
        if self._audit is None:
            from .metrics import Audit
            from .network_certificate import network_constants
            if callable(self._cert):
                self._cert = self._cert()
            sc, cert, budget = self._sc, self._cert, self._budget
            self._audit = Audit(sc, cert, None if budget is None else network_constants(sc, cert,
                                                                                       budget))
        return self._audit

    @property
    def cert(self):
        return self.audit.cert

    def block(self, trace: Trace, t: np.ndarray, z: np.ndarray) -> None:
        self.audit.add(self.samples.block(trace, t, z))

    def summary(self, trace: Trace, wall_time: float) -> dict:
        return self.audit.result(trace.broadcasts, trace.updates, "reference", wall_time)
