"""Scenarios at any size: ``ppcnet generate`` (issue 10, section 4).

``scenario(followers, topology, seed, extra_edges, horizon)`` builds the raw
mapping of a scenario file and ``text(...)`` its YAML, with a header comment
naming the command that writes it. Every generated scenario

* contains a directed spanning tree rooted at the leader (Assumption
  ass:graph): follower i always hears a node that is reachable already
  (the leader, or a follower built before it);
* starts inside its envelope (eq:initial_condition): rho_i^0 is drawn above
  |e_i(0)|, which is computed from the drawn states and weights;
* has generic values: the leader's amplitude, frequency and phase, every
  threshold c_q, gain, decay, theta, rho_inf, initial state and edge weight
  are drawn from ``random.Random(seed)`` and written with 6 significant
  digits, so that no threshold contact is tangential as on the paper's
  lattice (sin(0.5 t) touches 1 exactly when zhat_0 = 0.99 with c_0 = 0.01);
* is deterministic for a seed: only ``random.random()`` is drawn (the
  Mersenne Twister's stream is the same on every Python), integers are
  derived from it here.

Topologies (the spanning tree first, then ``extra_edges``):

* ``tree``: follower i hears one random earlier node (0..i-1): a random
  recursive tree;
* ``random``: the same tree, and each follower hears up to ``extra_edges``
  (default 2) further random nodes (0 to K of them, uniformly; followers
  later than it too, so cycles occur): the scenarios of issue 10's table;
* ``ring``: follower 1 hears the leader, follower i hears i-1, and follower
  1 also hears follower N (a directed ring of followers, pinned once);
* ``grid``: followers on a ceil(sqrt N)-wide grid, each hearing its left,
  right, upper and lower neighbours; the leader pins follower 1 (a corner);
* ``complete``: every follower hears the leader and every other follower.

``extra_edges`` (default 2 for ``random``, 0 for the others) adds, on any
topology, 0 to K further random in-neighbours per follower.
"""

from __future__ import annotations

import math
import random

__all__ = ["TOPOLOGIES", "scenario", "text", "command"]

TOPOLOGIES = ("tree", "random", "ring", "grid", "complete")
DEFAULT_HORIZON = 10.0


def _g(x: float) -> float:
    """x with 6 significant digits (generic, and short in the file)."""
    return float(f"{x:.6g}")


class _Draw:
    """Uniform draws from random.Random(seed).random() only (stable on every
    Python version)."""

    def __init__(self, seed: int):
        self._r = random.Random(seed)

    def u(self, lo: float, hi: float) -> float:
        return lo + (hi - lo) * self._r.random()

    def index(self, n: int) -> int:
        """An integer in [0, n)."""
        return min(int(self._r.random() * n), n - 1)


def default_name(followers: int, topology: str, seed: int) -> str:
    return f"gen-{topology}-{followers}-s{seed}"


def default_extra_edges(topology: str) -> int:
    return 2 if topology == "random" else 0


def _edges(n: int, topology: str, extra: int, draw: _Draw) -> list[tuple[int, int]]:
    """(from, to) pairs; the first in-edge of every follower i is from a node
    reachable before it (a leader-rooted spanning tree)."""
    into: dict[int, list[int]] = {i: [] for i in range(1, n + 1)}
    if topology in ("tree", "random"):
        for i in range(1, n + 1):
            into[i].append(draw.index(i))                 # 0..i-1
    elif topology == "ring":
        for i in range(1, n + 1):
            into[i].append(i - 1)
        if n > 1:
            into[1].append(n)
    elif topology == "grid":
        width = math.ceil(math.sqrt(n))
        into[1].append(0)
        for i in range(1, n + 1):
            k = i - 1
            r, c = divmod(k, width)
            # left and upper first: the spanning tree (node 1 pinned, rows grow from it)
            for rr, cc in ((r, c - 1), (r - 1, c), (r, c + 1), (r + 1, c)):
                j = rr * width + cc + 1
                if 0 <= cc < width and rr >= 0 and 1 <= j <= n:
                    into[i].append(j)
    elif topology == "complete":
        for i in range(1, n + 1):
            into[i] = [0] + [j for j in range(1, n + 1) if j != i]
    else:  # pragma: no cover - the CLI offers TOPOLOGIES only
        raise ValueError(f"unknown topology {topology!r}")
    for i in range(1, n + 1):
        k = draw.index(extra + 1) if extra else 0
        for _ in range(k):
            have = set(into[i]) | {i}
            free = n + 1 - len(have)
            if free <= 0:
                break
            into[i].append([q for q in range(n + 1) if q not in have][draw.index(free)])
    return [(q, i) for i in range(1, n + 1) for q in into[i]]


def scenario(followers: int, topology: str, seed: int, extra_edges: int | None = None,
             horizon: float = DEFAULT_HORIZON, name: str | None = None) -> dict:
    """The raw mapping of a generated scenario (scenario.from_dict validates it)."""
    if followers < 1:
        raise ValueError("followers must be >= 1")
    extra = default_extra_edges(topology) if extra_edges is None else extra_edges
    draw = _Draw(seed)
    amp, freq, phase = _g(draw.u(0.6, 1.4)), _g(draw.u(0.3, 0.7)), _g(draw.u(0.0, 2 * math.pi))
    c0 = _g(draw.u(0.008, 0.012))
    traj = f"{amp}*sin({freq}*t + {phase})"
    edges = _edges(followers, topology, extra, draw)
    weight = {e: _g(draw.u(0.5, 1.5)) for e in edges}
    z = {0: amp * math.sin(phase)}
    specs = []
    for i in range(1, followers + 1):
        z[i] = _g(draw.u(-2.0, 2.0))
    for i in range(1, followers + 1):
        e0 = sum(w * (z[i] - z[q]) for (q, j), w in weight.items() if j == i)
        rho_inf = _g(draw.u(0.06, 0.1))
        # eq:initial_condition with a margin: rho0 in (1.2, 2) |e_i(0)|, and above rho_inf
        rho0 = _g(max(abs(e0) * draw.u(1.2, 2.0), rho_inf + draw.u(0.5, 1.5)))
        specs.append({"id": i, "z0": z[i], "rho0": rho0, "rho_inf": rho_inf,
                      "decay": _g(draw.u(0.5, 0.7)), "gain": _g(draw.u(0.8, 1.2)),
                      "theta": _g(draw.u(8.0, 12.0)), "threshold": _g(draw.u(0.008, 0.012))})
    return {
        "name": name or default_name(followers, topology, seed),
        "horizon": float(horizon),
        "leader": {"trajectory": traj, "threshold": c0, "bounds": [-amp, amp],
                   "max_rate": _g(amp * freq * (1 + 1e-3))},
        "followers": specs,
        "edges": [{"from": q, "to": i, "weight": weight[q, i]} for q, i in edges],
    }


def command(followers: int, topology: str, seed: int, extra_edges: int | None = None,
            horizon: float = DEFAULT_HORIZON, name: str | None = None) -> str:
    """The command line that writes this scenario."""
    extra = "" if extra_edges is None else f" --extra-edges {extra_edges}"
    hz = "" if horizon == DEFAULT_HORIZON else f" --horizon {horizon!r}"
    nm = "" if name is None else f" --name {name}"
    return (f"ppcnet generate --followers {followers} --topology {topology} --seed {seed}"
            f"{extra}{hz}{nm}")


def text(followers: int, topology: str, seed: int, extra_edges: int | None = None,
         horizon: float = DEFAULT_HORIZON, name: str | None = None) -> str:
    """The scenario file: a header comment (the command that wrote it) and the
    YAML, one flow mapping per follower and edge as in the bundled configs."""
    raw = scenario(followers, topology, seed, extra_edges, horizon, name)
    extra = default_extra_edges(topology) if extra_edges is None else extra_edges
    lead = raw["leader"]
    lines = [
        f"# {followers} followers, topology {topology} ({len(raw['edges'])} edges, up to {extra} "
        f"extra in-neighbours per follower), seed {seed}: generic values.",
        f"# Written by: {command(followers, topology, seed, extra_edges, horizon, name)}",
        f"name: {raw['name']}",
        f"horizon: {raw['horizon']!r}",
        "leader:",
        f"  trajectory: \"{lead['trajectory']}\"",
        f"  threshold: {lead['threshold']!r}",
        f"  bounds: [{lead['bounds'][0]!r}, {lead['bounds'][1]!r}]",
        f"  max_rate: {lead['max_rate']!r}",
        "followers:",
    ]
    for f in raw["followers"]:
        lines.append("  - {" + ", ".join(f"{k}: {v!r}" for k, v in f.items()) + "}")
    lines.append("edges:")
    for e in raw["edges"]:
        lines.append(f"  - {{from: {e['from']}, to: {e['to']}, weight: {e['weight']!r}}}")
    return "\n".join(lines) + "\n"
