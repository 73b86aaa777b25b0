"""The network a run really had, measured from its receptions, and the
samples that fell outside a declared budget (issue 9, the network-aware
verdict; the budget's meaning is network_certificate.NetworkBudget's).

A reception is ``(sender, receiver, seq, t_sent, t_applied)`` on the
simulated clock: the sender's broadcast instant and the instant the
receiver applied the sample (for an emulation, the monitor's reception
records; for the reference with a network, trace.Delivery with a release).
The t = 0 samples (seq 0), known to every node as in the paper, are not
part of the budget and are left out.

Per edge (from, to):

- delay: t_applied - t_sent, its smallest and largest value; the jitter is
  their difference;
- losses: the longest run of consecutive sequence numbers missing between
  two samples the receiver applied. Samples after the last one applied
  are not counted (they may still be in flight at the horizon).

Pure: no I/O.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from .network_certificate import EdgeBudget, NetworkBudget

Reception = tuple[int, int, int, float, float]     # sender, receiver, seq, t_sent, t_applied

#: delays are differences of simulated instants: a sample within this many
#: seconds of a budget's edge is inside it (the measured jitter max - min,
#: added back to min, can miss max by an ulp)
ROUNDING = 1e-12


@dataclass(frozen=True)
class EdgeMeasure:
    received: int                  # samples applied after t = 0
    delay_min: float
    delay_max: float
    losses_max_consecutive: int    # the longest run of missing sequence numbers
    lost: int                      # sequence numbers missing between applied ones

    @property
    def jitter(self) -> float:
        return self.delay_max - self.delay_min

    def to_dict(self) -> dict:
        return {"received": self.received, "delay_min": self.delay_min,
                "delay_max": self.delay_max, "jitter": self.jitter,
                "losses_max_consecutive": self.losses_max_consecutive, "lost": self.lost}


def _by_edge(receptions) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
    """Per edge (from, to) its samples after t = 0 as (seq, delay) arrays,
    in arrival order. ``receptions``: Reception tuples, or columns (a dict of
    arrays ``sender``, ``node``, ``seq``, ``t_sent``, ``t``: the monitor's
    reception_columns)."""
    if isinstance(receptions, dict):
        q, i, seq, t_sent, t = (np.asarray(receptions[k]) for k in
                                ("sender", "node", "seq", "t_sent", "t"))
    else:
        rows = list(receptions)
        q, i, seq = (np.array([r[k] for r in rows], dt).reshape(-1)
                     for k, dt in ((0, np.int64), (1, np.int64), (2, np.uint64)))
        t_sent, t = (np.array([r[k] for r in rows], float).reshape(-1) for k in (3, 4))
    sel = seq > 0
    q, i, seq = q[sel].astype(np.int64), i[sel].astype(np.int64), seq[sel]
    if not q.size:
        return {}
    delay = t[sel] - t_sent[sel]               # (the same double as Python's a - b)
    order = np.lexsort((i, q))                 # stable: arrival order within an edge
    q, i = q[order], i[order]
    first = np.flatnonzero(np.r_[True, (q[1:] != q[:-1]) | (i[1:] != i[:-1])]).tolist()
    return {(int(q[a]), int(i[a])): (seq[order[a:b]], delay[order[a:b]])
            for a, b in zip(first, [*first[1:], q.size])}


def _missing_runs(seqs: np.ndarray) -> list[int]:
    """The lengths (> 0) of the runs of sequence numbers missing before
    applied ones (from seq 1 on)."""
    u = np.unique(seqs)
    gaps = np.diff(u, prepend=np.uint64(0)) - np.uint64(1)
    return gaps[gaps > 0].tolist()


def _extremes(delays: np.ndarray) -> tuple[float, float]:
    """min and max as Python's min() and max() of the list give them (a NaN,
    which only a forged record can carry, keeps their order-dependent answer)."""
    if np.isnan(delays).any():
        d = delays.tolist()
        return min(d), max(d)
    return float(delays.min()), float(delays.max())


def measure(receptions) -> dict[tuple[int, int], EdgeMeasure]:
    """The measured network per edge that carried a sample after t = 0
    (``receptions``: Reception tuples or columns, as _by_edge takes)."""
    out = {}
    for edge, (seqs, delays) in sorted(_by_edge(receptions).items()):
        gaps = _missing_runs(seqs)
        out[edge] = EdgeMeasure(int(seqs.size), *_extremes(delays), max(gaps, default=0),
                                sum(gaps))
    return out


def as_budget(measured: dict[tuple[int, int], EdgeMeasure]) -> NetworkBudget:
    """The tightest budget the measured network satisfies: per edge its own
    largest delay, jitter and loss run; globally (the edges that carried
    nothing) zero. A delay below 0 (a sample applied before the instant it
    claims to have been sent: forged, or clocks apart across hosts) cannot be
    in any budget: the window is clamped to [0, D], and those samples stay
    visible as delay_min < 0 in the summary."""
    edges = {}
    for e, m in measured.items():
        d = max(0.0, m.delay_max)
        edges[e] = EdgeBudget(d, d - min(d, max(0.0, m.delay_min)), m.losses_max_consecutive)
    return NetworkBudget(0.0, 0.0, 0, edges=edges)


def summary(measured: dict[tuple[int, int], EdgeMeasure], source: str = "measured") -> dict:
    """The summary's ``network``: the largest delay, jitter and loss run over
    all edges, and where they come from (``measured`` or ``budget``)."""
    ms = measured.values()
    return {"delay_max": max((m.delay_max for m in ms), default=0.0),
            "jitter_max": max((m.jitter for m in ms), default=0.0),
            "losses_max_consecutive": max((m.losses_max_consecutive for m in ms), default=0),
            "source": source,
            "edges": {f"{q}->{i}": m.to_dict() for (q, i), m in measured.items()}}


def outside_budget(receptions, budget: NetworkBudget) -> dict[str, int]:
    """Samples that break ``budget``, per kind, counted as generously as the
    budget allows: on each edge the delay window [d_min, d_min + J] inside
    [0, D] is placed where it holds the most samples; ``delay`` counts the
    samples outside every such window (beyond D, or beyond the jitter), and
    ``losses`` the sequence numbers missing in runs longer than L (each
    missing one of such a run counts)."""
    delay_bad = loss_bad = 0
    for (q, i), (seqs, delays) in _by_edge(receptions).items():
        e = budget.on(q, i)
        delay_bad += delays.size - _best_window(delays, e.delay, e.jitter)
        loss_bad += sum(g for g in _missing_runs(seqs) if g > e.losses)
    return {"delay": delay_bad, "losses": loss_bad}


def _best_window(delays: np.ndarray, bound: float, jitter: float) -> int:
    """The most samples a window [d, d + jitter] inside [0, bound] holds."""
    if np.isnan(delays).any():             # (forged records only: Python's sort and bisect)
        inside = [d for d in sorted(delays.tolist()) if -ROUNDING <= d <= bound + ROUNDING]
        return max((bisect.bisect_right(inside, lo + jitter + ROUNDING) - k
                    for k, lo in enumerate(inside)), default=0)
    d = np.sort(delays)
    inside = d[(-ROUNDING <= d) & (d <= bound + ROUNDING)]
    if not inside.size:
        return 0
    ends = np.searchsorted(inside, inside + jitter + ROUNDING, side="right")
    return int((ends - np.arange(inside.size)).max())


def evaluate(sc, cert, receptions, budget: NetworkBudget | None = None):
    """The network-aware certificate a run is audited against: under the
    declared ``budget``, or else under the network the run measured (its
    tightest budget). ``cert`` is the ideal certificate. Returns the
    NetworkConstants and the summary's ``network``: the measured figures,
    the source (``budget`` or ``measured``), and with a budget the budget
    and the samples outside it."""
    from .network_certificate import network_constants
    if not isinstance(receptions, dict):
        receptions = list(receptions)
    measured = measure(receptions)
    used = as_budget(measured) if budget is None else budget
    info = summary(measured, "measured" if budget is None else "budget")
    if budget is not None:
        info["budget"] = budget.to_dict()
        info["outside_budget"] = outside_budget(receptions, budget)
    return network_constants(sc, cert, used), info


def parse_budget(text: str) -> NetworkBudget:
    """'D,J[,L]': a delay bound and a jitter in simulated seconds, and a
    number of consecutive losses (ValueError naming the part otherwise)."""
    parts = [p.strip() for p in text.split(",")]
    if not 2 <= len(parts) <= 3 or any(p == "" for p in parts):
        raise ValueError("must be D,J[,L], e.g. 0.007,0.002 or 0.007,0.002,1")
    try:
        delay, jitter = float(parts[0]), float(parts[1])
        losses = int(parts[2]) if len(parts) == 3 else 0
    except ValueError:
        raise ValueError("must be D,J[,L] with numbers (L an integer), e.g. 0.007,0.002,1") from None
    if not (math.isfinite(delay) and math.isfinite(jitter) and delay >= 0 and jitter >= 0):
        raise ValueError("D and J must be finite numbers >= 0 (simulated seconds)")
    if jitter > delay:
        raise ValueError("J must be <= D (the delay window lies inside [0, D])")
    if losses < 0:
        raise ValueError("L must be an integer >= 0")
    return NetworkBudget(delay, jitter, losses)


def budget_text(budget: NetworkBudget) -> str:
    """A global budget as --budget text (exact: repr round-trips floats)."""
    if budget.edges:
        raise ValueError("--budget takes one budget for every edge")
    return f"{budget.delay!r},{budget.jitter!r},{budget.losses}"
