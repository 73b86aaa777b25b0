"""The Python API: load a scenario, simulate it exactly, emulate it (virtual
clock, or the scaled wall clock over real Zenoh), in memory.

    import ppcnet
    sc = ppcnet.load("configs/paper.yaml", overrides={"horizon": 10})
    ref = ppcnet.simulate(sc, latency="0.005,0.002", seed=1)
    emu = ppcnet.emulate(sc, clock="virtual")
    ref.summary["transmissions"]["total"]; ref.trace.t; ref.trace.z

Every result stays in memory unless ``out=`` names a folder; a call leaves
no global state behind (the wall clock's GC freeze and GIL switch interval
are undone, no signal handler is left). Errors are exceptions carrying the
command line's one-line message: ``ScenarioError`` for a bad scenario or
argument, ``RunError`` for a run that cannot start, be computed or be
written. The ``ppcnet`` commands call these same functions (``reference``
for ``simulate``, ``run.emulation`` for ``run``).
"""

from __future__ import annotations

import json as _json
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .certificate import Certificate, certify
from .options import Injected, OutputOptions, RunOptions
from .provenance import provenance, scenario_yaml
from .runtime.outputs import Outputs, RunError
from .scenario import Scenario, ScenarioError
from .trace import Broadcast, Samples, Trace, Update

__all__ = ["load", "simulate", "emulate", "emulate_async", "certify", "Result", "Scenario",
           "ScenarioError", "RunError", "reference"]


@dataclass(frozen=True)
class Result:
    """One run. ``summary`` is the dict summary.json holds; ``trace`` the
    signals on a time grid (``t``; ``z``, ``zhat``, ``s``, ``ehat``: one row
    per follower, in ``ids`` order; ``z0``, ``zhat0``: the leader): the
    reference's uniform grid, or an emulation's telemetry grid (the
    monitor's). ``broadcasts`` and ``updates`` are the run's events;
    ``paths`` the files written (empty without ``out=``); ``reference`` the
    raw trace of a simulation (integration steps, deliveries), else None;
    ``network`` the network-aware constants (network_certificate) the
    summary's second verdict used, None without one; ``certificate`` the
    theorem's constants (certify) the run was audited against."""

    summary: dict
    trace: Samples
    scenario: Scenario
    broadcasts: Sequence[Broadcast] = field(default_factory=list, repr=False)  # records.Broadcasts
    updates: Sequence[Update] = field(default_factory=list, repr=False)
    paths: dict = field(default_factory=dict)
    reference: Trace | None = field(default=None, repr=False)
    network: object = field(default=None, repr=False)    # the network-aware constants audited
    certificate: Certificate | None = field(default=None, repr=False)

    @property
    def ids(self) -> tuple[int, ...]:
        """The follower ids, the rows of ``trace.z``."""
        return self.scenario.graph.ids

    def __repr__(self) -> str:
        s = self.summary
        return (f"Result({s.get('mode')!r}, scenario {self.scenario.name!r}, "
                f"{s.get('transmissions', {}).get('total')} transmissions, "
                f"{self.trace.t.size} grid instants)")


# -- arguments: checked by the command line's own type functions, same messages -----------------

def _as_error(exc: Exception) -> ScenarioError:
    """A UsageError's one line as a ScenarioError with the same text."""
    head, _, tail = str(exc).partition(": ")
    return ScenarioError(head, "", tail) if tail else ScenarioError("ppcnet", "", head)


def _checked(parse, value):
    from .cli.args import UsageError
    try:
        return parse(value)
    except UsageError as exc:
        raise _as_error(exc) from None


def _number_text(value, option: str | None = None) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        what = f"{option} must be a number" if option else "expected a number"
        raise ScenarioError("ppcnet", "", f"{what} (got {value!r})")
    return repr(value) if isinstance(value, float) else str(value)


def _shown(value) -> str:
    return f"{value:g}" if isinstance(value, (int, float)) else repr(value)


def _model_text(value) -> str:
    """A link model as the command line writes it: 'D[,J[,L]]'."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return repr(float(value))
    if isinstance(value, Sequence) and not isinstance(value, str):
        return ",".join(_number_text(v) for v in value)
    return str(value)


def _link(value):
    """A LinkModel from 'D[,J[,L]]', a number (a delay), a (D, J, L)
    sequence, a LinkModel or None."""
    from .cli.args import _latency
    from .transport.latency import LinkModel
    if value is None or isinstance(value, LinkModel):
        return value
    return _checked(_latency, _model_text(value))


def _injected(sc: Scenario, latency, seed, edge_latency) -> Injected:
    from .cli.args import _count, _edge_latency
    from .transport.latency import LinkModel
    seed = _checked(_count("--seed"), _number_text(seed, "--seed"))
    edges = {}
    if edge_latency is not None and not isinstance(edge_latency, Mapping):
        raise ScenarioError("ppcnet", "", "--edge-latency must be a mapping {'FROM-TO': "
                            f"DELAY[,JITTER[,LOSS]]}} (got {edge_latency!r})")
    for key, model in (edge_latency or {}).items():
        if isinstance(key, str):         # the command line's own rule, its own message
            (q, i), _ = _checked(_edge_latency, f"{key}={_model_text(model)}"
                                 if not isinstance(model, LinkModel) else f"{key}=0")
        elif (isinstance(key, Sequence) and len(key) == 2
              and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in key)):
            q, i = key
        else:
            raise ScenarioError("ppcnet", "", "--edge-latency must be FROM-TO=DELAY[,JITTER[,LOSS]]"
                                f", e.g. 0-1=0.05 (got {key!r}={_model_text(model)!r})")
        if (q, i) not in {(a, b) for a, b, _ in sc.graph.edges}:
            raise ScenarioError("ppcnet", "", f"--edge-latency {q}-{i}: no such edge in {sc.source}")
        edges[q, i] = _link(model)
    return Injected.of(_link(latency), edges, seed)


def _budget(budget):
    from .cli.args import _budget as parse
    if budget is None or not isinstance(budget, (str, Sequence)):
        return budget                   # None or a NetworkBudget
    if not isinstance(budget, str):
        budget = ",".join(_number_text(v) for v in budget)
    return _checked(parse, budget)


def _positive(option: str, value) -> float:
    from .cli.args import _positive as rule
    return _checked(rule(option), _number_text(value, option))


def _grid(option: str, value: float, period: float, sc: Scenario) -> None:
    from .cli.args import UsageError, grid_limit
    try:
        grid_limit(option, value, period, sc)
    except UsageError as exc:
        raise _as_error(exc) from None


# -- the calls ----------------------------------------------------------------------------------

def load(path: str | os.PathLike, overrides: Mapping[str, object] | Sequence[str] | None = None
         ) -> Scenario:
    """Read and validate a scenario file. ``overrides``: a mapping of paths
    to values, ``{"horizon": 10, "followers[0].gain": 2}``, or the
    command line's ``--set`` items, ``["horizon=10"]``."""
    from .scenario import load as load_file
    items = _override_items(overrides)
    sc = load_file(path, items)
    object.__setattr__(sc, "_overrides", tuple(items))   # for the summaries' provenance
    return sc


def _override_items(overrides) -> list[str]:
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        # JSON is YAML: numbers, strings, lists and mappings keep their meaning
        return [f"{k}={_json.dumps(v)}" for k, v in overrides.items()]
    if isinstance(overrides, str):
        return [overrides]
    return list(overrides)


def _overrides_of(sc: Scenario) -> tuple[str, ...]:
    return getattr(sc, "_overrides", ())


def simulate(sc: Scenario, latency=None, seed: int = 0, *, edge_latency=None, budget=None,
             grid: float = 1e-3, rtol: float | None = None, atol: float | None = None,
             baseline: str | None = None, out: str | os.PathLike | None = None) -> Result:
    """The exact reference simulation (``ppcnet simulate``). ``latency``:
    the link model on every edge, 'DELAY[,JITTER[,LOSS]]' (simulated
    seconds, a probability) or a (D, J, L) tuple; ``seed`` its draws;
    ``edge_latency``: {"from-to": model}; ``budget``: the network-aware
    verdict's 'D,J[,L]' (default: the network the run had). ``baseline``:
    'continuous' or 'periodic[:PERIOD]', compared in the summary's
    ``communication`` block (``simulate --baseline``). ``out``: a new
    folder for summary.json, scenario.yaml, trace.npz and recording.rrd."""
    from .cli.args import _baseline, _number
    inj = _injected(sc, latency, seed, edge_latency)
    grid = _positive("--grid", grid)
    _grid("--grid", grid, grid, sc)
    if rtol is not None:                 # --rtol's rule (cli/args), its message
        rtol = _checked(_number("--rtol", "in (0, 1)", lambda x: 0 < x < 1), _number_text(rtol, "--rtol"))
    atol = None if atol is None else _positive("--atol", atol)
    spec = None if baseline is None else _checked(_baseline, baseline)
    return reference(sc, inj, budget=_budget(budget), grid=grid, rtol=rtol, atol=atol,
                     out_dir=None if out is None else Path(out), overrides=_overrides_of(sc), baseline=spec)


def reference(sc: Scenario, inj: Injected, *, budget=None, grid: float = 1e-3,
              rtol: float | None = None, atol: float | None = None, json: str | None = None,
              trace: str | None = None, rrd: str | None = None, out_dir: Path | None = None,
              overrides: Sequence[str] = (), baseline=None, keep_samples: bool = True) -> Result:
    """simulate's one code path (the command's too): the explicit files ``json`` ('-': stdout),
    ``trace`` and ``rrd``, or those of ``out_dir``, checked before the simulation and made after
    it (RunError: one line, nothing left behind). ``baseline`` (baseline.Spec): the same controller
    communicating another way, in the ``communication`` block. ``keep_samples``: the Result's trace
    holds every signal on the grid (the command prints the summary only: stream.streams)."""
    from .flow import DEFAULT_ATOL, DEFAULT_RTOL, StepError
    from .metrics import signals, summarize
    from .reference import simulate as run_reference
    from .stream import StreamedAudit, streams
    from .trace import ReferenceSamples, keeps_whole, sample_reference, save_npz

    latency = inj.latency_model()
    network = not latency.is_zero            # a zero link model: the ideal run, unchanged
    if network and baseline is not None:
        raise RunError(f"ppcnet: --baseline compares over the ideal network, not with --latency "
                       f"or --edge-latency (got --baseline {baseline})")
    if out_dir is not None:
        outputs = Outputs((json, trace, rrd, None), out_dir,
                          ("summary.json", "trace.npz", "recording.rrd", "scenario.yaml"))
    else:
        outputs = Outputs((json, trace, rrd))
    outputs.check()                 # checked before the simulation, made after it
    json, trace, rrd, *more = outputs.paths
    wall0 = time.perf_counter()
    whole = keeps_whole(trace, rrd, baseline, keep_samples)
    streamed = streams(whole, network, budget) and StreamedAudit(sc, None, grid, network, budget)
    cert = None if streamed else certify(sc)     # streamed: at its first block, W's SVD meanwhile
    try:
        rtol = DEFAULT_RTOL if rtol is None else rtol    # None: the default (0 is no default)
        atol = DEFAULT_ATOL if atol is None else atol
        raw = run_reference(sc, rtol, atol, latency if network else None, grid=grid,
                            **(streamed.options if streamed else {}))
    except StepError as exc:
        raise RunError(f"{sc.source}: {exc}") from None
    cert = cert or streamed.cert
    smp = (streamed.samples if streamed else     # streamed: the grid t only, made on demand
           sample_reference(raw, grid) if whole else ReferenceSamples(raw, grid))
    net = None
    if network or budget is not None:     # the network-aware verdict too
        from .network_measure import evaluate
        applied = [(d.sender, d.receiver, d.seq, d.t_sent, d.release) for d in raw.deliveries
                   if d.release is not None and d.release <= sc.horizon]
        net, net_info = evaluate(sc, cert, applied, budget)
    summary = (streamed.summary(raw, time.perf_counter() - wall0) if streamed else
               summarize(sc, cert, smp, raw.broadcasts, raw.updates, "reference",
                         time.perf_counter() - wall0, network=net))
    if network:
        summary.update(network_summary(inj, raw))
    if net is not None:
        summary["network"] = net_info
    if baseline is not None:               # the same controller, another way to communicate
        from .baseline import run as run_baseline
        try:
            summary["communication"] = run_baseline(sc, baseline, (smp, summary), grid, rtol,
                                                    atol, cert=cert)["communication"]
        except StepError as exc:
            raise RunError(f"{sc.source}: baseline {baseline}: {exc}") from None
    summary["provenance"] = provenance(sc, overrides, inj.summary(), "reference")
    paths = {}
    try:
        outputs.make()
        if json and json != "-":
            Path(json).write_text(_json_text(summary))
        if trace:
            save_npz(trace, raw, smp, signals(sc, smp))
        if rrd:
            _write_rrd(sc, cert, rrd, raw, smp, net, net_info if net is not None else None)
        if more and more[0]:
            Path(more[0]).write_text(scenario_yaml(sc))
        paths = {k: p for k, p in zip(("summary", "trace", "rrd", "scenario"), (json, trace, rrd,
                                                                             *more)) if p}
        if json == "-":                    # last: nothing printed for a run whose files failed
            sys.stdout.write(_json_text(summary))
    except (RunError, OSError) as exc:
        outputs.discard()
        if isinstance(exc, OSError):
            raise RunError(f"{exc.filename or 'output'}: cannot write: "
                           f"{exc.strerror or exc}") from None
        raise
    return Result(summary, smp, sc, raw.broadcasts, raw.updates, paths, raw, net, cert)


def _json_text(summary: dict) -> str:
    from .report import json_text
    return json_text(summary)


def _write_rrd(sc: Scenario, cert: Certificate, rrd: str, raw: Trace, smp: Samples, net,
               net_info) -> None:
    from .viewer import RerunSink, log_reference
    try:
        sink = RerunSink(sc, cert, rrd=rrd, recording_id=f"{sc.name}-reference", mode="reference")
    except RuntimeError as exc:
        raise RunError(f"{rrd}: cannot write: {exc}") from None
    log_reference(sink, raw, smp)
    if net is not None:
        sink.network(net, net_info["source"])
    sink.close()


def network_summary(inj: Injected, trace: Trace) -> dict:
    """simulate's keys for an injected network: "injected" (as in run,
    options.Injected.summary()) and what became of the samples after t = 0,
    over all edges: lost by the injected loss, applied by the horizon, held
    past it."""
    horizon = trace.scenario.horizon
    lost = sum(d.release is None for d in trace.deliveries)
    late = sum(d.release is not None and d.release > horizon for d in trace.deliveries)
    return {"injected": inj.summary(), "lost_injected": lost,
            "delivered": len(trace.deliveries) - lost - late, "in_flight": late}


def _run_options(sc: Scenario, clock: str, time_scale, latency, seed, edge_latency, budget,
                 telemetry_rate, out, lookahead) -> RunOptions:
    if clock not in ("virtual", "wall"):
        raise ScenarioError("ppcnet", "", f"--clock must be virtual or wall (got {clock!r})")
    if clock == "virtual" and time_scale is not None:
        raise ScenarioError("ppcnet", "", "--time-scale applies to the wall clock only; --clock "
                            f"virtual runs as fast as it computes (got --time-scale {_shown(time_scale)})")
    scale = 1.0 if time_scale is None else _positive("--time-scale", time_scale)
    rate = _positive("--telemetry-rate", telemetry_rate)
    _grid("--telemetry-rate", rate, 1.0 / rate, sc)
    outputs = None if out is None else OutputOptions(out_dir=Path(out))
    return RunOptions(sc, clock=clock, time_scale=scale,
                      injected=_injected(sc, latency, seed, edge_latency), telemetry_rate=rate,
                      outputs=outputs, progress=False,
                      lookahead=None if lookahead is None else _positive("--lookahead", lookahead),
                      budget=_budget(budget), overrides=_overrides_of(sc))


def _result(sc: Scenario, summary: dict, monitor) -> Result:
    paths = {k: v for k, v in summary.pop("_paths", {}).items() if v}
    return Result(summary, monitor.samples()[0], sc, list(monitor.broadcasts), monitor.updates(),
                  paths, network=monitor.network, certificate=monitor.cert)


def emulate(sc: Scenario, clock: str = "virtual", time_scale: float | None = None, latency=None,
            seed: int = 0, *, edge_latency=None, budget=None, telemetry_rate: float = 100.0,
            out: str | os.PathLike | None = None, lookahead: float | None = None) -> Result:
    """The emulator (``ppcnet run``): every agent and the monitor in this
    process, on the virtual clock (deterministic, as fast as it computes) or
    on the wall clock over real Zenoh, ``time_scale`` times faster than real
    time. The trace is the monitor's telemetry grid (``telemetry_rate`` per
    simulated second). ``out``: a new folder for summary.json, events.jsonl,
    recording.rrd and scenario.yaml. From a thread with a running event loop
    (Jupyter) the wall clock runs in a worker thread: prefer emulate_async."""
    import asyncio
    import concurrent.futures
    from .runtime.run import emulation
    opts = _run_options(sc, clock, time_scale, latency, seed, edge_latency, budget,
                        telemetry_rate, out, lookahead)
    try:
        asyncio.get_running_loop()
        running = True
    except RuntimeError:
        running = False
    if running and clock == "wall":
        with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="ppcnet") as pool:
            summary, monitor = pool.submit(emulation, opts).result()
    else:
        summary, monitor = emulation(opts)
    return _result(sc, summary, monitor)


async def emulate_async(sc: Scenario, clock: str = "virtual", time_scale: float | None = None,
                        latency=None, seed: int = 0, *, edge_latency=None, budget=None,
                        telemetry_rate: float = 100.0, out: str | os.PathLike | None = None,
                        lookahead: float | None = None) -> Result:
    """emulate() inside a running event loop (a notebook): the wall clock's
    agents run as tasks on that loop (its signal handling left alone), the
    virtual clock in a worker thread; ``await ppcnet.emulate_async(sc,
    clock="wall", time_scale=10)``."""
    from .runtime.run import emulation_async
    opts = _run_options(sc, clock, time_scale, latency, seed, edge_latency, budget,
                        telemetry_rate, out, lookahead)
    summary, monitor = await emulation_async(opts)
    return _result(sc, summary, monitor)

