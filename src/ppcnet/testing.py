"""ppcnet's pytest plugin (registered through the ``pytest11`` entry point):
test your own scenarios, time-compressed, in process.

    from ppcnet.testing import assert_bounds

    def test_my_fleet(ppcnet_run):
        res = ppcnet_run("fleet.yaml", overrides={"horizon": 5})   # virtual clock
        assert_bounds(res)

* ``ppcnet_run(scenario, overrides=None, *, clock=None, time_scale=None,
  **emulate_args)``: a fixture that loads a scenario (a path, relative to
  the working folder or else to the test file's folder, or a Scenario) and
  emulates it with ppcnet.emulate: on the virtual clock by default, or with
  ``clock="wall"`` over real Zenoh, ``time_scale`` (default 10) times faster
  than real time. The default clock is also ``--ppcnet-clock`` or a test's
  ``@pytest.mark.ppcnet(clock=..., time_scale=...)``. A bad scenario fails
  the test with its one-line message (no traceback).
* ``assert_bounds(result, verdict=None)``: fails with one line per violated
  bound (which bound, which follower, when first, how often, and the worst
  sample: value, bound and by how much).
* ``violations(result, verdict)``: the same, as data (a list of Violation).
* ``virtual_run``: the lower-level run the project's own tests share
  (agents, monitor and summary of a virtual-clock run).

This module imports nothing of ppcnet at import time: pytest loads it in
every session of an environment where ppcnet is installed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import pytest

__all__ = ["assert_bounds", "violations", "Violation", "virtual_run", "BOUNDS"]

#: the bounds audited, in the paper's order: (key in the summary's violations, label)
BOUNDS = (("sampled", "eq:sampled_local |ehat_i| < rho_i + s_i"),
          ("continuous", "eq:actual_local |e_i| < rho_i + Delta_i + s_i"),
          ("s_bound", "eq:s_result s_i <= sbar_i"),
          ("leader_bound", "eq:leader_result ||z - 1 z_0|| <= ||rho + Delta + sbar|| / sigma_min(W)"))

DEFAULT_TIME_SCALE = 10.0


# -- the plugin ---------------------------------------------------------------------------------

def pytest_addoption(parser):
    group = parser.getgroup("ppcnet", "ppcnet scenarios (the ppcnet_run fixture)")
    group.addoption("--ppcnet-clock", choices=("virtual", "wall"), default=None,
                    help="the default clock of ppcnet_run: virtual (default) or wall (real Zenoh)")
    group.addoption("--ppcnet-time-scale", type=float, default=None,
                    help=f"the wall clock's default time scale (default {DEFAULT_TIME_SCALE:g})")


def pytest_configure(config):
    config.addinivalue_line("markers", "ppcnet(clock=None, time_scale=None): ppcnet_run's defaults "
                            "for this test")


@pytest.fixture
def ppcnet_run(request):
    """A function: ``ppcnet_run(scenario, overrides=None, *, clock=None,
    time_scale=None, **emulate_args) -> ppcnet.Result``."""
    marker = request.node.get_closest_marker("ppcnet")
    marked = dict(marker.kwargs) if marker else {}
    default_clock = marked.get("clock") or request.config.getoption("ppcnet_clock") or "virtual"
    default_scale = (marked.get("time_scale") or request.config.getoption("ppcnet_time_scale")
                     or DEFAULT_TIME_SCALE)
    base = Path(str(request.path)).parent

    def run(scenario, overrides=None, *, clock=None, time_scale=None, **emulate_args):
        __tracebackhide__ = True
        from . import api
        clock = clock or default_clock
        failed = None
        try:
            if isinstance(scenario, api.Scenario):
                if overrides:
                    raise api.ScenarioError("ppcnet_run", "", "overrides apply to a scenario file, "
                                            "not to a loaded Scenario")
                sc = scenario
            else:
                path = Path(scenario)
                if not path.is_absolute() and not path.exists() and (base / path).exists():
                    path = base / path
                sc = api.load(path, overrides)
            if clock == "wall":
                time_scale = default_scale if time_scale is None else time_scale
            return api.emulate(sc, clock=clock, time_scale=time_scale, **emulate_args)
        except (api.ScenarioError, api.RunError) as exc:
            failed = str(exc)
        pytest.fail(failed, pytrace=False)       # the one line, outside the except: no chain
    return run


# -- the assertion ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Violation:
    """Bound ``bound`` (a summary key, ``label`` its statement) violated at
    ``count`` samples of follower ``node`` (None: the leader-following bound,
    over the whole network), first at ``t_first``; the worst at ``t_worst``,
    where ``value`` exceeded ``limit``."""

    bound: str
    label: str
    node: int | None
    count: int
    t_first: float
    t_worst: float
    value: float
    limit: float

    def __str__(self) -> str:
        who = "the network" if self.node is None else f"follower {self.node}"
        excess = self.value - self.limit
        rel = (f" ({100 * excess / self.limit:.3g} % over)"
               if self.limit not in (0.0, math.inf) and math.isfinite(excess) else "")
        value = "NaN (the barrier broke)" if math.isnan(self.value) else f"{self.value:.6g}"
        return (f"{self.label}: {who}, {self.count} sample{'s' * (self.count != 1)} from "
                f"t = {self.t_first:.6g} s; worst at t = {self.t_worst:.6g} s: {value} > "
                f"{self.limit:.6g}, by {excess:.3g}{rel}")


def violations(result, verdict: str = "ideal") -> list[Violation]:
    """Every violated bound of ``result`` (a ppcnet.Result) per follower,
    counted exactly as the summary's audit counts (metrics.summarize: the
    grid, and both sides of every reception; metrics' own normalized values
    and comparisons, so a NaN counts where it counts there: in the
    normalized errors, not in s_i or the leader-following bound):
    ``verdict`` "ideal" (the theorem, which assumes zero delay) or "network"
    (the network-aware certificate the run was audited against,
    docs/network.md)."""
    import numpy as np

    from .certificate import certify
    from .metrics import jump_samples, signals
    from .performance import rho

    if verdict not in ("ideal", "network"):
        raise ValueError(f"verdict must be 'ideal' or 'network' (got {verdict!r})")
    sc, smp, updates = result.scenario, result.trace, result.updates
    cert = certify(sc)
    ids = sc.graph.ids
    sig = signals(sc, smp)
    t = smp.t
    delta = {i: sc.delta[i] for i in ids}
    sbar = dict(cert.sbar)
    net = result.network if verdict == "network" else None
    if verdict == "network":
        if net is None:
            raise ValueError("this result has no network-aware verdict (an ideal reference "
                             "without budget): use verdict='ideal'")
        by_id = {f.id: f for f in net.followers}
        delta = {i: by_id[i].delta_net for i in ids}
        sbar = {i: by_id[i].sbar_net for i in ids}
    out: list[Violation] = []

    def add(bound: str, node, times, values, limits, bad, ratio) -> None:
        """``bad``: the samples metrics.summarize counts; ``ratio`` ranks them."""
        if not bad.any():
            return
        tb, vb, lb = (np.asarray(x, float)[bad] for x in (times, values, limits))
        rb = np.where(np.isnan(ratio[bad]), np.inf, ratio[bad])
        k = int(np.argmax(rb))
        out.append(Violation(bound, dict(BOUNDS)[bound], node, int(bad.sum()), float(tb.min()),
                             float(tb[k]), float(vb[k]), float(lb[k])))

    def over(values, limits):
        """metrics' rule for s_i and the leader bound: ``>`` (NaN is not counted there)."""
        values, limits = np.asarray(values, float), np.asarray(limits, float)
        return values > limits, values / np.where(limits > 0, limits, 1.0)

    for k, i in enumerate(ids):
        f = sc.follower[i]
        ups = [u for u in updates if u.node == i]
        tu = np.array([u.t for u in ups])
        ru = rho(tu, f.rho0, f.rho_inf, f.decay) if ups else np.zeros(0)
        varrho = sig["rho"][k] + smp.s[k]
        # eq:sampled_local on the grid and on both sides of every reception: the normalized
        # values metrics.summarize counts (signals' sampled_norm, jump_samples), ~(x < 1)
        ratio = np.concatenate([sig["sampled_norm"][k], jump_samples(sc, ups)])
        add("sampled", i, np.concatenate([t, tu, tu]),
            np.concatenate([np.abs(sig["ehat"][k]), np.abs([u.ehat_before for u in ups]),
                            np.abs([u.ehat_after for u in ups])]),
            np.concatenate([varrho, ru + [u.s_before for u in ups], ru + [u.s_after for u in ups]]),
            ~(ratio < 1.0), ratio)
        ratio = (sig["continuous_norm"][k] if net is None
                 else np.abs(sig["e"][k]) / (sig["rho"][k] + smp.s[k] + delta[i]))
        add("continuous", i, t, np.abs(sig["e"][k]), varrho + delta[i], ~(ratio < 1.0), ratio)
        values = np.concatenate([smp.s[k], [u.s_after for u in ups]])
        limits = np.full(t.size + tu.size, sbar[i])
        add("s_bound", i, np.concatenate([t, tu]), values, limits, *over(values, limits))
    bound = (cert.leader_bound(sig["rho"]) if net is None
             else net.leader_bound(sig["rho"], cert.sigma_min))
    add("leader_bound", None, t, sig["leader_error"], bound, *over(sig["leader_error"], bound))
    order = [b for b, _ in BOUNDS]
    return sorted(out, key=lambda v: (order.index(v.bound), v.t_first))


def assert_bounds(result, verdict: str | None = None) -> None:
    """Fail (AssertionError) unless every bound of ``verdict`` held in
    ``result``: "network" (the network-aware certificate) where the run has
    one, else "ideal" (the theorem). The message names each bound, follower,
    first instant, number of samples and the worst excess; barrier faults
    (an emulation's recoveries, outside the paper) fail it too."""
    __tracebackhide__ = True
    if verdict is None:
        verdict = "network" if getattr(result, "network", None) is not None else "ideal"
    found = violations(result, verdict)
    faults = (result.summary.get("barrier_faults") or {}).get("total", 0)
    if not found and not faults:
        return
    s = result.summary
    lines = [f"ppcnet: {len({v.bound for v in found})} of {len(BOUNDS)} bounds violated in "
             f"scenario '{result.scenario.name}' ({s.get('mode')}, {verdict} verdict):"]
    lines += [f"  {v}" for v in found]
    if faults:
        lines.append(f"  {faults} barrier fault{'s' * (faults != 1)} (|xi_i| reached 1; "
                     f"per node {s['barrier_faults']['per_node']})")
    raise AssertionError("\n".join(lines))


# -- the project's own tests --------------------------------------------------------------------

def virtual_run(sc, link=None, seed: int = 0, injections=(), period: float = 0.01,
                compiled: bool = True):
    """A virtual-clock run at the level of its parts: (agents, monitor,
    summary), as runtime.run does it without outputs; the agents' cores keep
    every aggregate update (``core.receptions``), for comparing them
    (``compiled``: build_agents')."""
    from .certificate import certify
    from .keys import Keys
    from .monitor import Monitor
    from .runtime.agent import build_agents
    from .runtime.virtual import run_virtual
    from .transport.latency import LatencyModel, LinkModel

    agents = build_agents(sc, LatencyModel(link or LinkModel(), seed=seed), period, lookahead=0.02,
                          telemetry_wake_every=0, keep_receptions=True, compiled=compiled)
    monitor = Monitor(sc, certify(sc), period)
    stats = run_virtual(agents, Keys("test"), monitor, injections=list(injections))
    in_flight = {q: a.in_flight() for q, a in agents.items()}
    for q, a in agents.items():                  # as runtime.run does
        monitor.add_faults(q, a.faults())
    return agents, monitor, monitor.summary("virtual", stats["wall_time"], in_flight=in_flight)
