"""The ``ppcnet`` commands: each builds its frozen options from the parsed
arguments (cli/args.py), runs, and prints its report (report.py)."""

from __future__ import annotations

import json
import re
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from .args import (UsageError, grid_limit, injected, no_stdout_json, outputs, telemetry_grid,
                   zenoh)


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
    with one_line(f"ppcnet agent {args.node}: "):
        return agent_main(opts)


def cmd_monitor(args) -> int:
    from ..certificate import certify
    from ..options import MonitorOptions
    from ..report import wrote
    from ..runtime.monitor_process import monitor_main
    from ..scenario import load
    no_stdout_json(args)
    sc = load(args.scenario, args.overrides)
    telemetry_grid(args.telemetry_rate, sc)
    opts = MonitorOptions(sc, args.run_name, outputs=outputs(args, Path("runs") / args.run_name),
                          zenoh=zenoh(args), injected=injected(args, sc),
                          telemetry_rate=args.telemetry_rate, start_timeout=args.start_timeout,
                          budget=args.budget, overrides=tuple(args.overrides))
    with one_line("ppcnet monitor: "):
        summary = monitor_main(opts)
    _report(summary, certify(sc))
    faults = summary.get("faults") or []
    for f in (f for f in faults if f["kind"] != "barrier"):    # those: in format_summary
        print(f"  fault: node {f['node']} {f['kind']} at t = {f['t_sim']:.4g} s "
              f"(detected {f['detected_after_s'] * 1e3:.1f} ms after its last message)")
    print(wrote(summary["_paths"].values()), flush=True)
    return _exit(args, summary, 0 if summary["complete"] else 130)


def cmd_launch(args) -> int:
    from ..options import LaunchOptions
    from ..runtime.launcher import launch_main
    from ..scenario import load
    no_stdout_json(args)
    sc = load(args.scenario, args.overrides)
    telemetry_grid(args.telemetry_rate, sc)
    opts = LaunchOptions(args.scenario, tuple(args.overrides), sc, time_scale=args.time_scale,
                         run=args.run_name, outputs=outputs(args), injected=injected(args, sc),
                         telemetry_rate=args.telemetry_rate, budget=args.budget, strict=args.strict)
    with one_line("ppcnet launch: "):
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
    from ..certificate import certify
    from ..options import RunOptions
    from ..report import wrote
    from ..runtime.run import execute
    from ..scenario import load

    if args.clock == "virtual" and args.time_scale is not None:
        raise UsageError(f"ppcnet: --time-scale applies to the wall clock only; --clock virtual "
                         f"runs as fast as it computes (got --time-scale {args.time_scale:g})")
    sc = load(args.scenario, args.overrides)
    telemetry_grid(args.telemetry_rate, sc)
    opts = RunOptions(sc, clock=args.clock, time_scale=args.time_scale or 1.0,
                      injected=injected(args, sc), telemetry_rate=args.telemetry_rate,
                      outputs=outputs(args), run_name=args.run_name, zenoh=zenoh(args),
                      progress=not args.no_progress, lookahead=args.lookahead, budget=args.budget,
                      overrides=tuple(args.overrides))
    with one_line():
        summary = execute(opts)
    if args.json != "-":
        _report(summary, certify(sc))
        print(wrote(summary["_paths"].values()))
    return _exit(args, summary, 0 if summary["complete"] else 130)


def _examples() -> dict:
    """The bundled scenarios (package data ppcnet/configs/*.yaml) by name."""
    from importlib.resources import files
    folder = files("ppcnet") / "configs"
    return {f.name[:-5]: f for f in sorted(folder.iterdir(), key=lambda f: f.name)
            if f.name.endswith(".yaml")}


def _first_sentence(text: str, width: int = 88) -> str:
    """The opening comment of a scenario file, up to its first sentence."""
    words = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        words += line.lstrip("#").split()
    out = ""
    for w in words:
        if len(out) + len(w) + 1 > width:
            return out + " ..."
        out = f"{out} {w}".strip()
        if w.endswith((".", ";")) and w not in ("Fig.", "e.g.", "i.e."):
            return out.rstrip(".;")
    return out


def cmd_example(args) -> int:
    examples = _examples()
    name = args.name[:-5] if args.name and args.name.endswith(".yaml") else args.name
    if name is None:
        print("bundled scenarios ('ppcnet example NAME' writes NAME.yaml here):")
        for n, f in examples.items():
            print(f"  {n:<16} {_first_sentence(f.read_text())}")
        return 0
    if name not in examples:
        raise UsageError(f"ppcnet example: no example {name!r}; the examples are "
                         f"{', '.join(examples)}")
    text = examples[name].read_text()
    if args.out == "-":
        sys.stdout.write(text)
        return 0
    out = Path(args.out) if args.out else Path(f"{name}.yaml")
    if out.is_dir():
        out = out / f"{name}.yaml"
    if out.exists() or out.is_symlink():
        raise UsageError(f"ppcnet example: {out}: already exists; not overwritten "
                         "(remove it or choose another --out)")
    _write(str(out), text, exclusive=True)
    print(f"wrote {out} (scenario '{name}'); next: ppcnet validate {out}")
    return 0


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


def network_summary(inj, trace) -> dict:
    """simulate's keys for an injected network: "injected" (as in run,
    options.Injected.summary()) and what became of the samples after t = 0,
    over all edges: lost by the injected loss, applied by the horizon, held
    past it."""
    horizon = trace.scenario.horizon
    lost = sum(d.release is None for d in trace.deliveries)
    late = sum(d.release is not None and d.release > horizon for d in trace.deliveries)
    return {"injected": inj.summary(), "lost_injected": lost,
            "delivered": len(trace.deliveries) - lost - late, "in_flight": late}


def cmd_simulate(args) -> int:
    from ..certificate import certify
    from ..flow import DEFAULT_ATOL, DEFAULT_RTOL, StepError
    from ..metrics import signals, summarize
    from ..reference import simulate
    from ..report import format_injected, format_summary, json_text, wrote
    from ..runtime.outputs import Outputs, RunError
    from ..scenario import load
    from ..trace import sample_reference, save_npz

    sc = load(args.scenario, args.overrides)
    grid_limit("--grid", args.grid, args.grid, sc)
    inj = injected(args, sc)
    latency = inj.latency_model()
    network = not latency.is_zero            # a zero link model: the ideal run, unchanged
    outputs = Outputs((args.json, args.trace, args.rrd))
    try:                      # checked before the simulation, made after it
        outputs.check()
    except RunError as exc:
        raise UsageError(str(exc)) from None
    wall0 = time.perf_counter()
    try:
        trace = simulate(sc, args.rtol or DEFAULT_RTOL, args.atol or DEFAULT_ATOL,
                         latency if network else None)
    except StepError as exc:
        raise UsageError(f"{sc.source}: {exc}") from None
    cert = certify(sc)
    smp = sample_reference(trace, args.grid)
    net = None
    if network or args.budget is not None:     # the network-aware verdict too
        from ..network_measure import evaluate
        applied = [(d.sender, d.receiver, d.seq, d.t_sent, d.release) for d in trace.deliveries
                   if d.release is not None and d.release <= sc.horizon]
        net, net_info = evaluate(sc, cert, applied, args.budget)
    summary = summarize(sc, cert, smp, trace.broadcasts, trace.updates, "reference",
                        time.perf_counter() - wall0, network=net)
    if network:
        summary.update(network_summary(inj, trace))
    if net is not None:
        summary["network"] = net_info
    try:
        outputs.make()
        if args.json == "-":
            sys.stdout.write(json_text(summary))
        elif args.json:
            Path(args.json).write_text(json_text(summary))
        if args.trace:
            save_npz(args.trace, trace, smp, signals(sc, smp))
        if args.rrd:
            from ..viewer import RerunSink, log_reference
            try:
                sink = RerunSink(sc, cert, rrd=args.rrd, recording_id=f"{sc.name}-reference",
                                 mode="reference")
            except RuntimeError as exc:
                raise RunError(f"{args.rrd}: cannot write: {exc}") from None
            log_reference(sink, trace, smp)
            if net is not None:
                sink.network(net, net_info["source"])
            sink.close()
    except (RunError, OSError) as exc:
        outputs.discard()
        if isinstance(exc, OSError):
            raise UsageError(f"{exc.filename or 'output'}: cannot write: "
                             f"{exc.strerror or exc}") from None
        raise UsageError(str(exc)) from None
    if args.json != "-":
        print(format_summary(summary, cert))
        if network:
            print(format_injected(summary))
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
    from ..security import write_secure_configs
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
        files = write_secure_configs(sc, args.run_name, Path(args.out), args.host,
                                     args.port, tls_args if all(tls_args) else None)
    except OSError as exc:
        raise UsageError(f"{args.out}: cannot write: {exc.strerror or exc}") from None
    print(f"wrote {files['router']} (router), {files['users']} (credentials) and "
          f"{len(files) - 2} client configs in {args.out}")
    return 0
