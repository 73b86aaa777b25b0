"""Scenarios: the validated, frozen form of a scenario file.

The file itself (strict YAML, ``--set`` overrides, the error format
``FILE: path.to.field: message (got VALUE)`` of every ScenarioError) is
read by scenario_file.py; this module validates what it read, field by
field and across fields, into the frozen Scenario.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from .graph import LEADER, Graph
from .leader import ExpressionError, LeaderTrajectory, estimate
from .scenario_file import ScenarioError, apply_override, parse_raw, read_raw

__all__ = ["Scenario", "FollowerSpec", "ScenarioError", "load", "loads", "from_dict"]

FOLLOWER_FIELDS = ("id", "z0", "rho0", "rho_inf", "decay", "gain", "theta", "threshold")
DEFAULT_FIELDS = FOLLOWER_FIELDS[2:]
LEADER_FIELDS = ("trajectory", "threshold", "bounds", "max_rate")
EDGE_FIELDS = ("from", "to", "weight")
TOP_FIELDS = ("name", "horizon", "leader", "defaults", "followers", "edges")
NAME_RE = re.compile(r"[a-z0-9_-]+")
#: the most leader broadcasts vbar_0 * horizon / c_0 (eq:leader_dwell) a
#: scenario may allow: a larger rate bound would make every simulation and
#: run walk 4e7 crossing-search steps or more (leader.next_crossing)
MAX_LEADER_EVENTS = 1e7


@dataclass(frozen=True)
class FollowerSpec:
    id: int
    z0: float
    rho0: float
    rho_inf: float
    decay: float
    gain: float
    theta: float
    threshold: float


@dataclass(frozen=True)
class Scenario:
    name: str
    horizon: float
    leader: LeaderTrajectory
    leader_threshold: float           # c_0
    followers: tuple[FollowerSpec, ...]  # sorted by id
    graph: Graph
    source: str = field(default="<memory>", compare=False)

    @cached_property
    def follower(self) -> dict[int, FollowerSpec]:
        return {f.id: f for f in self.followers}

    @cached_property
    def thresholds(self) -> dict[int, float]:
        """c_q for every node q, leader included."""
        return {LEADER: self.leader_threshold, **{f.id: f.threshold for f in self.followers}}

    @cached_property
    def delta(self) -> dict[int, float]:
        """Delta_i of eq:Delta per follower."""
        return dict(zip(self.graph.ids, map(float, self.graph.delta(self.thresholds))))

    def initial_state(self) -> dict[int, float]:
        """z_q(0) for every node q."""
        return {LEADER: self.leader(0.0), **{f.id: f.z0 for f in self.followers}}

    def initial_errors(self) -> dict[int, float]:
        """e_i(0) = ehat_i(0) (every node broadcasts at t = 0)."""
        z = self.initial_state()
        return {i: sum(w * (z[i] - z[q]) for q, w in self.graph.in_weights(i).items())
                for i in self.graph.ids}


def loads(text: str, name: str, overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """The scenario whose file ``name`` held ``text`` (as a run's event log
    keeps it), overridden and validated as load() does."""
    raw = parse_raw(text, name)
    for item in overrides:
        raw = apply_override(name, raw, item)
    return from_dict(raw, name)


def load(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Read, override (``path=value`` strings) and validate a scenario file."""
    name = str(path)
    raw = read_raw(path)
    for item in overrides:
        raw = apply_override(name, raw, item)
    return from_dict(raw, name)


def _number(file: str, path: str, value: Any, *, positive=False, nonneg=False) -> float:
    """A finite float. nan, inf and anything that overflows to inf (``1e400``,
    ``.inf``, a 400-digit integer) are "not a number" like the string 'nan':
    one message for every value that is not a usable number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(file, path, "must be a number", value)
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v):
        raise ScenarioError(file, path, "must be a number", value)
    if positive and not v > 0:
        raise ScenarioError(file, path, "must be > 0", value)
    if nonneg and v < 0:
        raise ScenarioError(file, path, "must be >= 0", value)
    return v


def _mapping(file: str, path: str, value: Any, allowed: tuple[str, ...]) -> dict:
    if not isinstance(value, dict):
        raise ScenarioError(file, path or "(top level)", "must be a mapping", value)
    for key in value:
        if key not in allowed:
            sub = f"{path}.{key}" if path else str(key)
            raise ScenarioError(file, sub, f"unknown key; allowed: {', '.join(allowed)}",
                                value[key])
    return value


def _required(file: str, path: str, mapping: dict, key: str) -> Any:
    if key not in mapping or mapping[key] is None:
        raise ScenarioError(file, f"{path}.{key}" if path else key, "is required")
    return mapping[key]


#: the largest node id: broadcasts carry the sender as a uint32 (messages.py)
MAX_NODE_ID = 2**32 - 1


def _node_id(file: str, path: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ScenarioError(file, path, f"must be an integer >= {minimum}", value)
    if value > MAX_NODE_ID:
        raise ScenarioError(file, path, f"must be an integer <= {MAX_NODE_ID}", value)
    return value


def from_dict(raw: Any, file: str = "<memory>") -> Scenario:
    """Validate a raw mapping (as parsed from YAML) into a Scenario."""
    top = _mapping(file, "", raw, TOP_FIELDS)

    name = _required(file, "", top, "name")
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise ScenarioError(file, "name", "must match [a-z0-9_-]+", name)
    horizon = _number(file, "horizon", _required(file, "", top, "horizon"), positive=True)

    # leader
    lraw = _mapping(file, "leader", _required(file, "", top, "leader"), LEADER_FIELDS)
    text = _required(file, "leader", lraw, "trajectory")
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        try:
            number = float(text)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise ScenarioError(file, "leader.trajectory", f"is not finite on [0, {horizon:g}]",
                                text)
        text = repr(number)
    if not isinstance(text, str):
        raise ScenarioError(file, "leader.trajectory", "must be an expression in t", text)
    try:
        z_lo, z_hi, rate, finite = estimate(text, horizon)
    except ExpressionError as exc:
        raise ScenarioError(file, "leader.trajectory", str(exc), text) from None
    if not finite:
        raise ScenarioError(file, "leader.trajectory", f"is not finite on [0, {horizon:g}]", text)
    c0 = _number(file, "leader.threshold", _required(file, "leader", lraw, "threshold"),
                 positive=True)
    bounds = lraw.get("bounds")
    if bounds is not None:
        if (not isinstance(bounds, list) or len(bounds) != 2):
            raise ScenarioError(file, "leader.bounds", "must be [z_min, z_max]", bounds)
        b_lo = _number(file, "leader.bounds[0]", bounds[0])
        b_hi = _number(file, "leader.bounds[1]", bounds[1])
        if b_lo > b_hi:
            raise ScenarioError(file, "leader.bounds", "must have z_min <= z_max", bounds)
        slack = 1e-9 * (1.0 + max(abs(b_lo), abs(b_hi)))
        if z_lo < b_lo - slack or z_hi > b_hi + slack:
            raise ScenarioError(
                file, "leader.bounds",
                f"the trajectory reaches [{z_lo:.6g}, {z_hi:.6g}] on [0, {horizon:g}], "
                "outside the bounds", bounds)
    else:
        b_lo, b_hi = z_lo, z_hi
    max_rate = lraw.get("max_rate")
    if max_rate is not None:
        vbar0 = _number(file, "leader.max_rate", max_rate, nonneg=True)
        if vbar0 < rate * (1.0 - 1e-6):
            raise ScenarioError(file, "leader.max_rate",
                                f"is below the trajectory's estimated rate {rate:.6g}", max_rate)
    else:
        vbar0 = rate
    # eq:leader_dwell: the leader broadcasts at most once per c_0 / vbar_0, and
    # the crossing search (leader.next_crossing) walks four steps per c_0
    walk = vbar0 * horizon / c0
    if walk > MAX_LEADER_EVENTS:
        where, got = ("leader.max_rate", max_rate) if max_rate is not None else \
            ("leader.trajectory", text)
        raise ScenarioError(
            file, where, f"vbar_0 = {vbar0:.6g} allows up to vbar_0 * horizon / c_0 = {walk:.3g} leader "
            f"broadcasts (eq:leader_dwell), at most {MAX_LEADER_EVENTS:.0e}",
            got)
    leader = LeaderTrajectory(text, b_lo, b_hi, vbar0, bounds is None, max_rate is None)

    # followers
    defaults = _mapping(file, "defaults", top.get("defaults") or {}, DEFAULT_FIELDS)
    for key, value in defaults.items():
        _number(file, f"defaults.{key}", value)
    fraw = _required(file, "", top, "followers")
    if not isinstance(fraw, list) or not fraw:
        raise ScenarioError(file, "followers", "must be a non-empty list", fraw)
    specs: list[FollowerSpec] = []
    seen: dict[int, int] = {}
    for k, item in enumerate(fraw):
        path = f"followers[{k}]"
        m = _mapping(file, path, item, FOLLOWER_FIELDS)
        fid = _node_id(file, f"{path}.id", _required(file, path, m, "id"), 1)
        if fid in seen:
            raise ScenarioError(file, f"{path}.id", f"duplicate id (also followers[{seen[fid]}])",
                                fid)
        seen[fid] = k
        merged = {**defaults, **m}
        values = {}
        for key in FOLLOWER_FIELDS[1:]:
            where = f"{path}.{key}" if key in m else f"defaults.{key}"
            if key not in merged:
                raise ScenarioError(file, f"{path}.{key}", "is required (here or in defaults)")
            values[key] = _number(file, where, merged[key])
            if key not in ("z0",) and not values[key] > 0:
                raise ScenarioError(file, where, "must be > 0", merged[key])
        if not values["rho0"] > values["rho_inf"]:
            where = f"{path}.rho0" if "rho0" in m else "defaults.rho0"
            raise ScenarioError(file, where, f"must be > rho_inf = {values['rho_inf']:g}",
                                merged["rho0"])
        specs.append(FollowerSpec(id=fid, **values))
    specs.sort(key=lambda s: s.id)
    ids = {s.id for s in specs}

    # edges
    eraw = _required(file, "", top, "edges")
    if not isinstance(eraw, list) or not eraw:
        raise ScenarioError(file, "edges", "must be a non-empty list", eraw)
    edges: list[tuple[int, int, float]] = []
    pairs: dict[tuple[int, int], int] = {}
    for k, item in enumerate(eraw):
        path = f"edges[{k}]"
        m = _mapping(file, path, item, EDGE_FIELDS)
        src = _node_id(file, f"{path}.from", _required(file, path, m, "from"), 0)
        dst = _node_id(file, f"{path}.to", _required(file, path, m, "to"), 0)
        if src != LEADER and src not in ids:
            raise ScenarioError(file, f"{path}.from", "is not a node of this scenario", src)
        if dst == LEADER:
            raise ScenarioError(file, f"{path}.to", "the leader (node 0) receives nothing", dst)
        if dst not in ids:
            raise ScenarioError(file, f"{path}.to", "is not a node of this scenario", dst)
        if src == dst:
            raise ScenarioError(file, path, "self-loop", f"from {src} to {dst}")
        if (src, dst) in pairs:
            raise ScenarioError(file, path, f"duplicate edge (also edges[{pairs[src, dst]}])",
                                f"from {src} to {dst}")
        pairs[src, dst] = k
        weight = _number(file, f"{path}.weight", m.get("weight", 1.0), positive=True)
        edges.append((src, dst, weight))

    graph = Graph(tuple(s.id for s in specs), tuple(edges))
    lost = graph.unreachable()
    if lost:
        raise ScenarioError(file, "edges", "followers not reachable from the leader (node 0) "
                            "violate Assumption ass:graph", ", ".join(map(str, lost)))

    scenario = Scenario(name, horizon, leader, c0, tuple(specs), graph, file)
    # eq:initial_condition: |e_i(0)| < rho_i^0
    e0 = scenario.initial_errors()
    for k, item in enumerate(fraw):
        spec = scenario.follower[item["id"]]
        if not abs(e0[spec.id]) < spec.rho0:
            where = f"followers[{k}].rho0" if "rho0" in item else "defaults.rho0"
            raise ScenarioError(
                file, where, f"e_{spec.id}(0) = {e0[spec.id]:.6g}: |e_i(0)| must be < rho0 "
                "(eq:initial_condition)", spec.rho0)
    return scenario
