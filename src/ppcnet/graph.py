"""The augmented communication graph (Notation and Preliminaries).

Followers are indexed by position k = 0..N-1 in ``ids`` (sorted follower
ids); node 0 is the leader. ``A[k, m] = a_ij`` (i = ids[k] receives from
j = ids[m]), ``b[k] = b_i``, L, B, W = L + B, h_i, Q_i and Delta_i (eq:Delta).
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from functools import cached_property

import numpy as np

LEADER = 0


@dataclass(frozen=True)
class Graph:
    ids: tuple[int, ...]                         # follower ids, sorted
    edges: tuple[tuple[int, int, float], ...]    # (from, to, weight)

    @cached_property
    def index(self) -> dict[int, int]:
        return {node: k for k, node in enumerate(self.ids)}

    @cached_property
    def n(self) -> int:
        return len(self.ids)

    @cached_property
    def A(self) -> np.ndarray:
        a = np.zeros((self.n, self.n))
        for src, dst, w in self.edges:
            if src != LEADER:
                a[self.index[dst], self.index[src]] = w
        return a

    @cached_property
    def b(self) -> np.ndarray:
        b = np.zeros(self.n)
        for src, dst, w in self.edges:
            if src == LEADER:
                b[self.index[dst]] = w
        return b

    @cached_property
    def L(self) -> np.ndarray:
        return np.diag(self.A.sum(axis=1)) - self.A

    @cached_property
    def B(self) -> np.ndarray:
        return np.diag(self.b)

    @cached_property
    def W(self) -> np.ndarray:
        return self.L + self.B

    @cached_property
    def h(self) -> np.ndarray:
        """h_i = sum_j a_ij + b_i (the diagonal of H)."""
        return self.A.sum(axis=1) + self.b

    @cached_property
    def sigma_min(self) -> float:
        """Smallest singular value of W (eq:leader_result)."""
        return float(np.linalg.svd(self.W, compute_uv=False).min())

    @cached_property
    def _in(self) -> dict[int, dict[int, float]]:
        """{i: {q: weight}}: every node's in-weights, in the order of ``edges``."""
        out: dict[int, dict[int, float]] = {}
        for src, dst, w in self.edges:
            out.setdefault(dst, {})[src] = w
        return out

    @cached_property
    def _out(self) -> dict[int, tuple[int, ...]]:
        out: dict[int, list[int]] = {}
        for src, dst, _ in self.edges:
            out.setdefault(src, []).append(dst)
        return {src: tuple(sorted(dsts)) for src, dsts in out.items()}

    def in_weights(self, node: int) -> dict[int, float]:
        """{q: weight} over Q_i, the nodes node i receives from (leader as 0);
        a new dict each call (the index is built once: O(E), not O(E) a call)."""
        return dict(self._in.get(node, {}))

    def out_neighbours(self, node: int) -> tuple[int, ...]:
        return self._out.get(node, ())

    def delta(self, thresholds: dict[int, float]) -> np.ndarray:
        """eq:Delta: Delta_i = sum_j a_ij c_j + b_i c_0, for all followers."""
        return np.array([sum(w * thresholds[q] for q, w in self.in_weights(i).items())
                         for i in self.ids])

    def unreachable(self) -> list[int]:
        """Followers with no directed path from the leader (Assumption ass:graph)."""
        out: dict[int, list[int]] = {}
        for src, dst, _ in self.edges:
            out.setdefault(src, []).append(dst)
        seen = {LEADER}
        todo = deque([LEADER])
        while todo:
            for nxt in out.get(todo.popleft(), ()):
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return [i for i in self.ids if i not in seen]

    def e(self, z: np.ndarray, z0) -> np.ndarray:
        """eq:actual_error_stacked: e = W (z - 1 z_0); z is (N,) or (N, T)."""
        return self.W @ (z - z0)

    @cached_property
    def _row_table(self) -> np.ndarray | None:
        """rows_of's table indexed by node id (None where the ids are too sparse for one)."""
        top = max(self.ids, default=0)
        if top > 8 * self.n + 1024:
            return None
        table = np.full(top + 1, -1, np.intp)
        table[list(self.ids)] = np.arange(self.n)
        return table

    def rows_of(self, node: np.ndarray) -> np.ndarray:
        """Each node's follower row (its place in ``ids``), -1 for the leader or
        a node that is no follower; ``node`` an integer array."""
        node = np.asarray(node, np.int64)
        table = self._row_table
        if table is not None:
            k = table[np.clip(node, 0, table.size - 1)]
            k[node >= table.size] = -1
            return k
        order = np.asarray(self.ids, np.int64)
        k = np.searchsorted(order, node)
        known = k < order.size
        known[known] = order[k[known]] == node[known]
        return np.where(known, k, -1)

    @cached_property
    def _a_slots(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """A's nonzeros as slots: slot j holds every row's (j+1)-th nonzero
        (rows, columns, weights; each row once in a slot)."""
        rows, cols = np.nonzero(self.A)                  # row-major: sorted by row, then column
        first = np.searchsorted(rows, rows, "left")
        rank = np.arange(rows.size) - first              # the nonzero's place in its row
        return [(rows[rank == j], cols[rank == j], self.A[rows[rank == j], cols[rank == j]])
                for j in range(int(rank.max(initial=-1)) + 1)]

    @cached_property
    def in_degree(self) -> int:
        """The most nonzeros in a row of A (0: every follower hears the leader only)."""
        return int(np.count_nonzero(self.A, axis=1).max(initial=0))

    def a_sparse(self, x: np.ndarray) -> np.ndarray:
        """A @ x for x (N, T), summed over each row's nonzeros only: about
        in_degree N T operations instead of N^2 T, but in another order than
        BLAS's dense product, so the last bits may differ (metrics.Audit bounds
        the difference; ``A @ x`` stays the definition)."""
        out = np.zeros(x.shape)
        for j, (rows, cols, w) in enumerate(self._a_slots):
            part = x[cols]
            part *= w[:, None]
            if j:
                out[rows] += part
            else:
                out[rows] = part
        return out

    def a_abs(self, v: np.ndarray) -> np.ndarray:
        """|A| v for a vector v (N,) (A's weights are positive: A v), over the nonzeros."""
        out = np.zeros(self.n)
        for rows, cols, w in self._a_slots:
            out[rows] += np.abs(w) * v[cols]
        return out


#: From this many followers on, simulate starts sigma_min's SVD on a thread
#: of its own (sigma_min_meanwhile): below, the SVD takes a few ms at most.
SIGMA_THREAD_FROM = 256


def sigma_min_meanwhile(g: Graph):
    """Start Graph.sigma_min (W's SVD, O(N^3)) on a thread of its own from
    SIGMA_THREAD_FROM followers on, and return what waits for it (its join;
    below, or if it is known already, nothing is started). LAPACK runs
    without the GIL, so beside the reference's compiled event loop, which
    holds it, the SVD takes a second core instead of wall time (1000
    followers: about 0.27 s). The value is sigma_min's own (the same call,
    cached on the graph); should the thread fail, sigma_min is computed
    again where it is read, and raises there. W is made first, here: its
    Python loop would only wait for the GIL."""
    if g.n < SIGMA_THREAD_FROM or "sigma_min" in g.__dict__:
        return lambda: None
    _ = g.W                                  # made here (see above)

    def work():
        try:
            return g.sigma_min
        except Exception:                    # read again where it is needed, and raised there
            pass
    job = threading.Thread(target=work, name="ppcnet-sigma-min", daemon=True)
    job.start()
    return job.join
