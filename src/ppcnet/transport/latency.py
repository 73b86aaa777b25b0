"""Injected latency: fixed delay, jitter and loss, globally or per edge, seeded.

Applied on the receiving side on top of whatever the real network adds, in
simulated seconds; reported separately from the measured network latency.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field


@dataclass(frozen=True)
class LinkModel:
    delay: float = 0.0      # simulated seconds
    jitter: float = 0.0     # uniform in [0, jitter] added to delay
    loss: float = 0.0       # probability that a sample is dropped

    def __post_init__(self):
        for name, value in (("DELAY", self.delay), ("JITTER", self.jitter), ("LOSS", self.loss)):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number")
        if self.delay < 0 or self.jitter < 0:
            raise ValueError(f"{'DELAY' if self.delay < 0 else 'JITTER'} must be >= 0 (simulated seconds)")
        if not 0 <= self.loss < 1:
            raise ValueError("LOSS must be a probability, 0 <= LOSS < 1")

    @property
    def is_zero(self) -> bool:
        return self.delay == 0 and self.jitter == 0 and self.loss == 0


def parse_link(text: str) -> LinkModel:
    """'DELAY[,JITTER[,LOSS]]' in simulated seconds and a probability, each
    finite (ValueError naming the part otherwise: a NaN or infinite delay
    would pass every comparison and break the agents' reception queues)."""
    parts = [p.strip() for p in text.split(",")]
    if not 1 <= len(parts) <= 3 or any(p == "" for p in parts):
        raise ValueError("must be DELAY[,JITTER[,LOSS]], e.g. 0.02,0.005,0.01")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError("must be DELAY[,JITTER[,LOSS]] with numbers, e.g. 0.02,0.005,0.01") from None
    return LinkModel(*values)


@dataclass
class LatencyModel:
    """A link model per edge (from, to), falling back to ``default``; each
    receiver draws from its own seeded stream so runs are reproducible."""

    default: LinkModel = field(default_factory=LinkModel)
    edges: dict[tuple[int, int], LinkModel] = field(default_factory=dict)
    seed: int = 0

    def link(self, src: int, dst: int) -> LinkModel:
        return self.edges.get((src, dst), self.default)

    def stream(self, receiver: int) -> random.Random:
        return random.Random(self.seed * 1_000_003 + receiver)

    @property
    def is_zero(self) -> bool:
        return self.default.is_zero and all(m.is_zero for m in self.edges.values())


def draw(link: LinkModel, rng: random.Random) -> float | None:
    """The injected delay for one sample, or None if it is lost."""
    if link.is_zero:
        return 0.0
    if link.loss and rng.random() < link.loss:
        return None
    return link.delay + (rng.random() * link.jitter if link.jitter else 0.0)
