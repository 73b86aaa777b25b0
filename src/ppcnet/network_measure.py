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
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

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


def _by_edge(receptions: Iterable[Reception]) -> dict[tuple[int, int], list[tuple[int, float]]]:
    edges: dict[tuple[int, int], list[tuple[int, float]]] = defaultdict(list)
    for q, i, seq, t_sent, t_applied in receptions:
        if seq > 0:
            edges[q, i].append((seq, t_applied - t_sent))
    return edges


def _missing_runs(rows: list[tuple[int, float]]) -> list[int]:
    """The lengths of the runs of sequence numbers missing before each
    applied one (from seq 1 on)."""
    seqs = sorted({s for s, _ in rows})
    return [b - a - 1 for a, b in zip([0, *seqs], seqs)]


def measure(receptions: Iterable[Reception]) -> dict[tuple[int, int], EdgeMeasure]:
    """The measured network per edge that carried a sample after t = 0."""
    out = {}
    for edge, rows in sorted(_by_edge(receptions).items()):
        delays = [d for _, d in rows]
        gaps = _missing_runs(rows)
        out[edge] = EdgeMeasure(len(rows), min(delays), max(delays), max(gaps, default=0),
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


def outside_budget(receptions: Iterable[Reception], budget: NetworkBudget) -> dict[str, int]:
    """Samples that break ``budget``, per kind, counted as generously as the
    budget allows: on each edge the delay window [d_min, d_min + J] inside
    [0, D] is placed where it holds the most samples; ``delay`` counts the
    samples outside every such window (beyond D, or beyond the jitter), and
    ``losses`` the sequence numbers missing in runs longer than L (each
    missing one of such a run counts)."""
    delay_bad = loss_bad = 0
    for (q, i), rows in _by_edge(receptions).items():
        e = budget.on(q, i)
        delays = sorted(d for _, d in rows)
        inside = [d for d in delays if -ROUNDING <= d <= e.delay + ROUNDING]
        best = 0
        for k, lo in enumerate(inside):            # the window starting at each sample
            best = max(best, bisect.bisect_right(inside, lo + e.jitter + ROUNDING) - k)
        delay_bad += len(delays) - best
        loss_bad += sum(g for g in _missing_runs(rows) if g > e.losses)
    return {"delay": delay_bad, "losses": loss_bad}


def evaluate(sc, cert, receptions: Iterable[Reception], budget: NetworkBudget | None = None):
    """The network-aware certificate a run is audited against: under the
    declared ``budget``, or else under the network the run measured (its
    tightest budget). ``cert`` is the ideal certificate. Returns the
    NetworkConstants and the summary's ``network``: the measured figures,
    the source (``budget`` or ``measured``), and with a budget the budget
    and the samples outside it."""
    from .network_certificate import network_constants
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
