"""A run's event records: Broadcast, Update, Delivery, and the reference's
compact form of them, columns (Broadcasts, Updates, Deliveries: one
array.array per field, 8 bytes a value) behind list-like views that give
the record objects back on demand, so that a long run keeps no Python
object per event. trace.py re-exports the record types.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from copy import deepcopy
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .performance import is_adverse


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

    def __copy__(self):
        """A copy with columns of its own, as a list's copy shares no storage."""
        return deepcopy(self)

    copy = __copy__

    def __repr__(self) -> str:
        return f"<{type(self).__name__}: {len(self)} records>"

    def columns_equal(self, other) -> bool:
        return all(a == b for a, b in zip(self._cols, other._cols))

    def columns(self, names=None) -> dict[str, np.ndarray]:
        """Numpy copies of the columns ``names`` (default: every field but
        the variable-length ones)."""
        return {k: _np(c, np.int64 if c.typecode == "q" else float)
                for k, c in zip(self._names, self._cols) if names is None or k in names}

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
    _names = ("t", "node", "value", "seq")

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



class Updates(_Columns):
    """Update records as columns (see _Columns): t, node, ehat_before,
    ehat_after, s_before, s_after, m, and senders and seqs flat with their
    offsets. ``r`` (the reference's own, through add(r=...)): r_i with the
    update's samples applied, what the reference passed to apply_samples;
    dropped (None) once any record is set or appended without it, so that
    it never disagrees with the records (trace._held_inputs replays them
    instead)."""

    __slots__ = ("_cols", "_senders", "_sender_at", "_seqs", "_seq_at", "_r")
    _names = ("t", "node", "ehat_before", "ehat_after", "s_before", "s_after", "m")

    def __init__(self, items=()):
        self._cols = tuple(array("d") if k != 1 and k != 6 else array("q") for k in range(7))
        self._senders, self._sender_at = array("q"), array("q", [0])
        self._seqs, self._seq_at = array("q"), array("q", [0])
        self._r: array | None = array("d")
        for u in items:
            self.append(u)

    @classmethod
    def from_arrays(cls, t, node, ehat_before, ehat_after, s_before, s_after, senders,
                    sender_at) -> Updates:
        """Records from numpy columns (no seqs, m = 1: what the monitor's
        reception records give); ``senders`` flat, update k's are
        senders[sender_at[k]:sender_at[k + 1]] (sender_at: len + 1 offsets)."""
        u = cls()
        n = len(t)
        for col, v, kind in zip(u._cols, (t, node, ehat_before, ehat_after, s_before, s_after,
                                          np.ones(n, np.int64)),
                                (float, np.int64, float, float, float, float, np.int64)):
            col.frombytes(np.ascontiguousarray(v, kind).tobytes())
        u._senders.frombytes(np.ascontiguousarray(senders, np.int64).tobytes())
        del u._sender_at[:]
        u._sender_at.frombytes(np.ascontiguousarray(sender_at, np.int64).tobytes())
        u._seq_at.frombytes(np.zeros(n, np.int64).tobytes())
        u._r = None
        return u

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
    _names = ("sender", "receiver", "seq", "t_sent", "release")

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


def event_columns(records, kind: str, names=None) -> dict[str, np.ndarray]:
    """The columns ``names`` (default: all) of ``records`` (a Broadcasts/
    Updates, or any sequence of Broadcast/Update records): numpy arrays by
    field name."""
    if hasattr(records, "columns"):
        return records.columns(names)
    n = len(records)
    every = (("t", "node", "value", "seq") if kind == "broadcast" else
             ("t", "node", "ehat_before", "ehat_after", "s_before", "s_after", "m"))
    ints = {"node", "seq", "m"}
    return {k: np.fromiter((getattr(x, k) for x in records), np.int64 if k in ints else float, n)
            for k in every if names is None or k in names}


def group_rows(node: np.ndarray) -> dict[int, np.ndarray]:
    """{node: the indices of its records, in record order}."""
    order = np.argsort(node, kind="stable")
    keys, starts = np.unique(node[order], return_index=True)
    ends = [*starts[1:].tolist(), node.size]
    return {q: order[a:b] for q, a, b in zip(keys.tolist(), starts.tolist(), ends)}
