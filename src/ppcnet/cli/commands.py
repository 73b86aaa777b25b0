"""The ``ppcnet`` commands: each builds its frozen options from the parsed
arguments (cli/args.py), runs, and prints its report (report.py)."""

from __future__ import annotations

import json
import re
import sys
from contextlib import contextmanager
from pathlib import Path

from .args import (MAX_GRID_INSTANTS, MAX_GRID_ROWS, MAX_STATE_ROWS, UsageError, grid_limit, injected,
                   no_stdout_json, outputs, telemetry_grid, zenoh)


@contextmanager
def one_line(prefix: str = ""):
    """A run that cannot go on (RunError, and ProcessError, one of them;
    StepError) as one UsageError line: ``prefix`` and the message."""
    from ..flow import StepError
    from ..runtime.outputs import RunError
    try:
        yield
    except (RunError, StepError) as exc:
        raise UsageError(f"{prefix}{exc}") from None


#: the exit code of --strict when the verdict it gates on was violated
EXIT_VIOLATED = 3


def _exit(args, summary: dict, code: int = 0) -> int:
    """``code``, or EXIT_VIOLATED with --strict when the network-aware verdict
    (the ideal-network one for a run without a network verdict) was violated
    in a run that completed."""
    from ..report import verdicts
    if code == 0 and getattr(args, "strict", False):
        ideal, network = verdicts(summary)
        if not (ideal if network is None else network):
            return EXIT_VIOLATED
    return code


def _report(summary: dict, cert) -> None:
    """An emulation's report: the audit table and its own lines."""
    from ..report import format_emulation, format_summary
    print(format_summary(summary, cert))
    print(format_emulation(summary))


def cmd_agent(args) -> int:
    from ..options import AgentOptions
    from ..runtime.agent_process import agent_main
    from ..scenario import load
    sc = load(args.scenario, args.overrides)
    telemetry_grid(args.telemetry_rate, sc)
    opts = AgentOptions(sc, args.node, args.run_name, zenoh=zenoh(args),
                        injected=injected(args, sc), telemetry_rate=args.telemetry_rate,
                        start_timeout=args.start_timeout, rejoin=args.rejoin)
    with one_line(f"ppcnet agent {','.join(map(str, args.node))}: "):
        return agent_main(opts)


def cmd_monitor(args) -> int:
    from ..certificate import certify
    from ..options import MonitorOptions
    from ..report import wrote
    from ..runtime.monitor_process import monitor_main
    from ..runtime.session import yield_cores
    from ..scenario import load
    no_stdout_json(args)
    sc = load(args.scenario, args.overrides)
    telemetry_grid(args.telemetry_rate, sc)
    opts = MonitorOptions(sc, args.run_name, outputs=outputs(args, Path("runs") / args.run_name),
                          zenoh=zenoh(args), injected=injected(args, sc),
                          telemetry_rate=args.telemetry_rate, start_timeout=args.start_timeout,
                          budget=args.budget, overrides=tuple(args.overrides))
    with one_line("ppcnet monitor: "):
        yield_cores()        # before its threads (Zenoh's, the sink's) start: they inherit it
        summary = monitor_main(opts)
    _report(summary, certify(sc))
    faults = summary.get("faults") or []
    for f in (f for f in faults if f["kind"] != "barrier"):    # those: in format_summary
        print(f"  fault: node {f['node']} {f['kind']} at t = {f['t_sim']:.4g} s "
              f"(detected {f['detected_after_s'] * 1e3:.1f} ms after its last message)")
    print(wrote(summary["_paths"].values()), flush=True)
    return _exit(args, summary, 0 if summary["complete"] else 130)


def cmd_launch(args, workers: int | None = None) -> int:
    """``ppcnet launch``; ``run --workers K`` too (``workers``: the nodes split into K processes)."""
    from ..options import LaunchOptions
    from ..runtime.launcher import launch_main
    from ..scenario import load
    no_stdout_json(args)
    sc = load(args.scenario, args.overrides)
    telemetry_grid(args.telemetry_rate, sc)
    opts = LaunchOptions(args.scenario, tuple(args.overrides), sc, time_scale=args.time_scale or 1.0,
                         run=args.run_name, outputs=outputs(args), injected=injected(args, sc),
                         telemetry_rate=args.telemetry_rate, budget=args.budget, strict=args.strict,
                         agents_per_process=1 if workers else args.agents_per_process,
                         agent_processes=workers)
    with one_line("ppcnet launch: " if workers is None else "ppcnet run: "):
        return launch_main(opts)


def cmd_start(args) -> int:
    from ..runtime.launcher import start_main
    from ..scenario import load
    sc = load(args.scenario, args.overrides)
    with one_line("ppcnet start: "):
        return start_main(sc, args.run_name, args.connect, args.zenoh_config,
                          args.time_scale, args.alive_timeout)


def cmd_router(args) -> int:
    from ..runtime.launcher import router_main
    with one_line("ppcnet router: "):
        return router_main(args.listen, args.zenoh_config)


def cmd_run(args) -> int:
    from ..options import RunOptions
    from ..report import wrote
    from ..runtime.run import emulation
    from ..scenario import load

    if args.clock == "virtual" and args.time_scale is not None:
        raise UsageError(f"ppcnet: --time-scale applies to the wall clock only; --clock virtual "
                         f"runs as fast as it computes (got --time-scale {args.time_scale:g})")
    if args.workers > 1:
        return _run_sharded(args)
    sc = load(args.scenario, args.overrides)
    telemetry_grid(args.telemetry_rate, sc)
    opts = RunOptions(sc, clock=args.clock, time_scale=args.time_scale or 1.0,
                      injected=injected(args, sc), telemetry_rate=args.telemetry_rate,
                      outputs=outputs(args), run_name=args.run_name, zenoh=zenoh(args),
                      progress=not args.no_progress, lookahead=args.lookahead, budget=args.budget,
                      overrides=tuple(args.overrides))
    with one_line():
        summary, monitor = emulation(opts)
    if args.json != "-":
        _report(summary, monitor.cert)       # the run's own certificate (certify(sc))
        print(wrote(summary["_paths"].values()))
    return _exit(args, summary, 0 if summary["complete"] else 130)


def _run_sharded(args) -> int:
    """``run --workers K``: the agents in K processes and the monitor in its
    own, over a router in this process: launch's code path."""
    given = [flag for flag, on in (("--clock virtual", args.clock == "virtual"),
                                   ("--spawn", args.spawn), ("--listen", args.listen),
                                   ("--connect", args.connect), ("--zenoh-config", args.zenoh_config),
                                   ("--lookahead", args.lookahead is not None),
                                   ("--json -", args.json == "-")) if on]
    if given:
        raise UsageError(f"ppcnet run: --workers {args.workers} runs the agents in their own "
                         f"processes over the run's own router; it does not take {given[0]}")
    return cmd_launch(args, workers=args.workers)


def _write(path: str, text: str, exclusive: bool = False) -> None:
    """Write text to path ('-': stdout), making missing folders; on failure,
    one line and nothing left behind."""
    if path == "-":
        sys.stdout.write(text)
        return
    from ..runtime.outputs import Outputs, RunError
    outputs = Outputs((path,))
    try:
        outputs.check().make()
        with open(path, "x" if exclusive else "w") as f:
            f.write(text)
    except RunError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        outputs.discard()
        raise UsageError(f"{path}: cannot write: {exc.strerror or exc}") from None


def cmd_validate(args) -> int:
    from ..scenario import load
    sc = load(args.scenario, args.overrides)
    print(f"{args.scenario}: OK: scenario '{sc.name}', {sc.graph.n} followers, "
          f"{len(sc.graph.edges)} edges, horizon {sc.horizon:g} s")
    return 0


def cmd_certify(args) -> int:
    from ..certificate import certify
    from ..report import format_table, json_text, wrote
    from ..scenario import load
    from .args import network_budget
    budget = network_budget(args)
    cert = certify(load(args.scenario, args.overrides), network=budget)
    if args.json:
        _write(args.json, json_text(cert.to_dict()))
    if args.json != "-":
        print(format_table(cert))
        if args.json:
            print(wrote([args.json]))
    return 0


@contextmanager
def fewer_collections(young: int = 100_000):
    """The cyclic collector's youngest generation collected after ``young``
    new objects instead of 700, put back after: the modules a command loads
    and the reference's short-lived records are otherwise scanned again and
    again (the paper's simulate: 95 collections, 4 % of its CPU time)."""
    import gc
    threshold = gc.get_threshold()
    if threshold[0]:                    # 0: the caller turned collection off; so it stays
        gc.set_threshold(max(young, threshold[0]), *threshold[1:])
    try:
        yield
    finally:
        gc.set_threshold(*threshold)


def cmd_simulate(args) -> int:
    with fewer_collections():
        return _simulate(args)


def _simulate(args) -> int:
    from ..api import reference
    from ..stream import streams
    from ..trace import keeps_whole
    from ..report import format_communication, format_injected, format_summary, wrote
    from ..scenario import load

    sc = load(args.scenario, args.overrides)
    whole = keeps_whole(args.trace, args.rrd, args.baseline, keep_samples=False)
    inj = injected(args, sc)
    if streams(whole, not inj.latency_model().is_zero, args.budget):   # a window of the grid
        grid_limit("--grid", args.grid, args.grid, sc, MAX_GRID_INSTANTS, per_node=False)
    else:
        grid_limit("--grid", args.grid, args.grid, sc, MAX_GRID_ROWS if whole else MAX_STATE_ROWS)
    with one_line():          # the API's one code path: files checked first, made after
        result = reference(sc, inj, budget=args.budget, grid=args.grid, rtol=args.rtol,
                           atol=args.atol, json=args.json, trace=args.trace, rrd=args.rrd,
                           overrides=args.overrides, baseline=args.baseline,
                           keep_samples=False)
    summary, trace = result.summary, result.reference
    if args.json != "-":
        print(format_summary(summary, result.certificate))
        if not inj.latency_model().is_zero:
            print(format_injected(summary))
        if "communication" in summary:
            print(format_communication(summary["communication"]))
        print(f"  integrator: {trace.stats['steps']} steps ({trace.stats['rejected']} rejected), "
              f"simulation {trace.wall_time:.3f} s")
        line = wrote([args.json, args.trace, args.rrd])
        if line:
            print(line)
    return _exit(args, summary)


def cmd_replay(args) -> int:
    from ..network_measure import measure, summary as network_summary_of
    from ..replay import ReplayError, read_log, read_states, replay, scenario_of
    from ..report import format_replay, json_text
    path = Path(args.run_dir)
    log = path / "events.jsonl" if path.is_dir() else path
    try:
        header, broadcasts, receptions = read_log(log)
    except ReplayError as exc:
        raise UsageError(str(exc)) from None
    sc = scenario_of(header)
    rejoined: set[int] = set()
    summary_file = log.parent / "summary.json"
    if summary_file.is_file():
        try:
            rejoined = {int(q) for q in json.loads(summary_file.read_text()).get("rejoins") or {}}
        except (ValueError, TypeError, AttributeError):
            rejoined = set()
    period = 1.0 / float(header.get("telemetry_rate") or 100.0)
    rrd = log.parent / "recording.rrd"
    states = read_states(rrd, period) if rrd.is_file() else None
    out = replay(sc, broadcasts, receptions, rejoined, states, period)
    out["recording"] = str(rrd) if states is not None else None
    out["network"] = network_summary_of(measure(
        (r["sender"], r["node"], r["seq"], r["t_sent"], r["t"]) for r in receptions))
    out["log"] = str(log)
    if args.json:
        _write(args.json, json_text(out))
    if args.json != "-":
        print(format_replay(out))
    return 0


def cmd_secure(args) -> int:
    from ..scenario import load
    from ..security import check_groups, write_secure_configs
    sc = load(args.scenario, args.overrides)
    tls_args = (args.tls_ca, args.tls_cert, args.tls_key)
    if any(tls_args) and not all(tls_args):
        raise UsageError("ppcnet secure: TLS needs all of --tls-ca, --tls-cert and --tls-key")
    for flag, path in zip(("--tls-ca", "--tls-cert", "--tls-key"), tls_args):
        if path and not Path(path).is_file():
            raise UsageError(f"{path}: no such file ({flag})")
    if not re.fullmatch(r"[A-Za-z0-9.-]+|\[[0-9A-Fa-f:.]+\]", args.host):
        raise UsageError(f"ppcnet secure: --host must be an address or host name, e.g. 127.0.0.1 "
                         f"or [::1] (got {args.host!r})")
    try:
        groups = check_groups(sc, args.group)
    except ValueError as exc:
        raise UsageError(f"ppcnet: --group {exc}") from None
    try:
        files = write_secure_configs(sc, args.run_name, Path(args.out), args.host,
                                     args.port, tls_args if all(tls_args) else None, groups)
    except OSError as exc:
        raise UsageError(f"{args.out}: cannot write: {exc.strerror or exc}") from None
    print(f"wrote {files['router']} (router), {files['users']} (credentials) and "
          f"{len(files) - 2} client configs in {args.out}")
    return 0
