"""Injected latency: fixed delay, jitter and loss, globally or per edge, seeded.

Applied on the receiving side on top of whatever the real network adds, in
simulated seconds; reported separately from the measured network latency.

Every draw is a pure function of (seed, sender, receiver, seq) (``draw``):
the 16-byte BLAKE2b digest of the text "seed,sender,receiver,seq" gives two
uniforms in [0, 1), u_loss from its first 8 bytes and u_jitter from the
next 8 (little-endian, the top 53 bits of each, times 2^-53); the sample is
lost if u_loss < LOSS, else delayed by DELAY + u_jitter JITTER. So a draw
does not depend on the order in which samples arrive, and the agents
(runtime/agent.py) and the reference with delivery (reference.py) draw the
same delays and losses for the same options. A zero link model draws
nothing: delay 0, never lost.

Delivery on an edge is in order, as a reliable ordered transport delivers
(``release``): a sample is applied no earlier than the previous one from
the same sender.
"""

from __future__ import annotations

import math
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
    """A link model per edge (from, to), falling back to ``default``; the
    draws are a pure function of (``seed``, sender, receiver, seq)."""

    default: LinkModel = field(default_factory=LinkModel)
    edges: dict[tuple[int, int], LinkModel] = field(default_factory=dict)
    seed: int = 0

    def link(self, src: int, dst: int) -> LinkModel:
        return self.edges.get((src, dst), self.default)

    def draw(self, sender: int, receiver: int, seq: int) -> float | None:
        """The injected delay of sample ``seq`` of ``sender`` at ``receiver``,
        or None if it is lost (draw()). The t = 0 samples (seq 0) are known
        to every node at t = 0, as in the paper: never delayed nor lost."""
        if seq == 0:
            return 0.0
        return draw(self.link(sender, receiver), self.seed, sender, receiver, seq)

    @property
    def is_zero(self) -> bool:
        return self.default.is_zero and all(m.is_zero for m in self.edges.values())


_TO_UNIT = 2.0 ** -53


def uniforms(seed: int, sender: int, receiver: int, seq: int) -> tuple[float, float]:
    """(u_loss, u_jitter), each in [0, 1): the two halves of the 16-byte
    BLAKE2b digest of "seed,sender,receiver,seq", top 53 bits each."""
    import hashlib      # (here: it loads OpenSSL, which a run over the ideal network never needs)
    d = hashlib.blake2b(f"{seed},{sender},{receiver},{seq}".encode(), digest_size=16).digest()
    return ((int.from_bytes(d[:8], "little") >> 11) * _TO_UNIT,
            (int.from_bytes(d[8:], "little") >> 11) * _TO_UNIT)


def draw(link: LinkModel, seed: int, sender: int, receiver: int, seq: int) -> float | None:
    """The injected delay of one sample, or None if it is lost: a pure
    function of its link model and (seed, sender, receiver, seq); nothing is
    drawn on a zero link model (0.0)."""
    if link.is_zero:
        return 0.0
    u_loss, u_jitter = uniforms(seed, sender, receiver, seq)
    if link.loss and u_loss < link.loss:
        return None
    return link.delay + (u_jitter * link.jitter if link.jitter else 0.0)


def release(t_arrival: float, delay: float, previous: float) -> float:
    """When a sample arriving at ``t_arrival`` with injected ``delay`` is
    applied on an in-order edge whose previous sample is applied at
    ``previous`` (-inf: none): max(t_arrival + delay, previous)."""
    t = t_arrival + delay
    return t if t >= previous else previous
