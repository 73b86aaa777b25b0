"""The monitor's reception records, kept whole as typed columns.

The end-of-run audit needs every record (the aggregate updates and their
jumps, the network measured per edge, exact latency quantiles), so they are
kept, but as packed rows in fixed-size chunks: RECEPTION_DTYPE's 77 bytes and
the receiver's 4 a record, plus at most one partly filled chunk, instead of
the arrival's payload, array and tuple per batch (about 130 bytes a record
on the paper's virtual run, more for small batches). Pure: no I/O.
"""

from __future__ import annotations

import numpy as np

from .messages import RECEPTION_DTYPE

#: records per chunk (81 bytes each: a chunk is 324 KB)
CHUNK_ROWS = 1 << 12
#: bytes kept per record
RECORD_BYTES = RECEPTION_DTYPE.itemsize + 4
#: batches noted before they are packed (each holds its payload until then)
PENDING = 256


class ReceptionStore:
    """Reception batches of any receiver, in arrival order: a batch is
    noted as it comes (the arrival's rows, a view on its payload) and packed
    into the chunks PENDING batches at a time (one bytes join), so at most
    that many payloads are held."""

    def __init__(self, chunk_rows: int = CHUNK_ROWS):
        self.chunk_rows = chunk_rows
        self._chunks: list[tuple[np.ndarray, np.ndarray]] = []   # (rows, receiver), full
        self._rows = np.empty(0, RECEPTION_DTYPE)                # the chunk being filled
        self._node = np.empty(0, np.uint32)
        self._fill = 0
        self._pending: list[np.ndarray] = []                     # batches not packed yet
        self._pending_of: list[int] = []                         # ... their receivers
        self.count = 0

    def add(self, node: int, rows: np.ndarray) -> None:
        """A batch of RECEPTION_DTYPE rows of receiver ``node`` (packed, a copy,
        within PENDING batches)."""
        self._pending.append(rows)
        self._pending_of.append(node)
        self.count += rows.size
        if len(self._pending) >= PENDING:
            self._pack()

    def _pack(self) -> None:
        batches, of = self._pending, self._pending_of
        if not batches:
            return
        rows = np.frombuffer(b"".join([np.ascontiguousarray(r).data for r in batches]),
                             RECEPTION_DTYPE)
        node = np.repeat(np.array(of, np.uint32), [r.size for r in batches])
        self._pending, self._pending_of = [], []
        n, a = rows.size, 0
        while a < n:
            if self._fill == self._rows.size:
                if self._fill:
                    self._chunks.append((self._rows, self._node))
                self._rows = np.empty(self.chunk_rows, RECEPTION_DTYPE)
                self._node = np.empty(self.chunk_rows, np.uint32)
                self._fill = 0
            f = self._fill
            take = min(n - a, self._rows.size - f)
            self._rows[f:f + take] = rows[a:a + take]
            self._node[f:f + take] = node[a:a + take]
            self._fill = f + take
            a += take

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, receiver as int64): every record, in arrival order (a copy)."""
        self._pack()
        parts = [*self._chunks, (self._rows[:self._fill], self._node[:self._fill])]
        rows = np.concatenate([r for r, _ in parts])
        node = np.concatenate([q for _, q in parts]).astype(np.int64)
        return rows, node

    def runs(self, start: int = 0):
        """(receiver, rows) for the records from ``start`` on, in arrival
        order, a run of one receiver at a time."""
        rows, node = self.arrays()
        rows, node = rows[start:], node[start:]
        if not node.size:
            return
        cut = np.flatnonzero(node[1:] != node[:-1]) + 1
        for a, b in zip([0, *cut.tolist()], [*cut.tolist(), node.size]):
            yield int(node[a]), rows[a:b]

    def nbytes(self) -> int:
        """The bytes held (every chunk allocated, the partly filled one whole,
        the pending batches' rows)."""
        return sum(r.nbytes for r in self._pending) + sum(r.nbytes + q.nbytes for r, q in self._chunks) + self._rows.nbytes + self._node.nbytes


class ReceptionCheck:
    """What the monitor can check of a reception batch against the scenario
    (docs/wire.md): every row's sender is one of the receiver's in-neighbours,
    and its instants ``t`` (applied) and ``t_sent`` lie in [0, horizon] (an
    agent applies nothing after its horizon, and no broadcast comes after
    it). ``check(node, rows)`` gives the reason to drop the whole batch
    (``sender_mismatch`` for a receiver that is not a node of the scenario,
    ``not_in_neighbour``, ``out_of_range``), or None. A genuine agent sends
    no such row (Agent.wake holds a sample released past the horizon): one
    in a batch makes the batch forged or corrupt. Not checked: what a node
    reports of its own state (ehat, s), and whether (sender, seq, t_sent)
    is a broadcast the monitor took (a forged record naming a real
    in-neighbour still counts; docs/wire.md)."""

    def __init__(self, nodes, in_neighbours, horizon: float):
        """``nodes``: every node id; ``in_neighbours(i)``: the ids node i hears."""
        self.horizon = float(horizon)
        self._hears: dict[int, tuple[frozenset, np.ndarray]] = {}    # (ids, the same as an array)
        for i in nodes:
            ids = sorted(in_neighbours(i))
            self._hears[i] = (frozenset(ids), np.array(ids, np.int64))

    def __call__(self, node: int, rows: np.ndarray) -> str | None:
        hears = self._hears.get(node)
        if hears is None:
            return "sender_mismatch"
        h = self.horizon
        if rows.size <= 128:                # (row by row: cheaper up to about that many)
            heard = hears[0]
            for s in rows["sender"].tolist():
                if s not in heard:
                    return "not_in_neighbour"
            for t in rows["t"].tolist() + rows["t_sent"].tolist():
                if not 0.0 <= t <= h:       # (NaN too)
                    return "out_of_range"
            return None
        if not np.isin(rows["sender"], hears[1]).all():
            return "not_in_neighbour"
        with np.errstate(invalid="ignore"):
            for col in (rows["t"], rows["t_sent"]):
                if not ((col >= 0.0).all() and (col <= h).all()):
                    return "out_of_range"
        return None
