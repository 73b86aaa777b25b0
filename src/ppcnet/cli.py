"""The ``ppcnet`` command: parse arguments, load the scenario, run, report.

Every user error is one line on stderr and exit code 2; no tracebacks.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path

from . import __version__


class UsageError(Exception):
    """A bad command line or output path: reported as one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, like every other error
        raise UsageError(f"{self.prog}: {message}")


def _endpoint(text: str) -> str:
    from .transport.zenoh import TransportError, check_endpoint
    try:
        return check_endpoint(text)
    except TransportError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario YAML file, e.g. configs/paper.yaml")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE",
                   help="override a field before validation, e.g. --set followers[0].gain=2")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ppcnet", description="Prescribed-performance leader-following "
                     "consensus with event-based broadcasting: reference, certificate, emulation.")
    parser.add_argument("--version", action="version", version=f"ppcnet {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("validate", help="check a scenario file; prints one OK line or the error")
    _scenario_args(p)

    p = sub.add_parser("certify", help="the theorem's constants for a scenario")
    _scenario_args(p)
    p.add_argument("--json", metavar="PATH", help="write the constants as JSON ('-' for stdout)")

    p = sub.add_parser("simulate", help="exact reference simulation (instantaneous, lossless network)")
    _scenario_args(p)
    p.add_argument("--json", metavar="PATH", help="write the summary as JSON ('-' for stdout)")
    p.add_argument("--trace", metavar="PATH", help="write trajectories and events as .npz")
    p.add_argument("--rtol", type=float, default=None, help="integrator relative tolerance")
    p.add_argument("--atol", type=float, default=None, help="integrator absolute tolerance")
    p.add_argument("--grid", type=float, default=1e-3, metavar="DT",
                   help="metric grid spacing in simulated seconds (1e-3); jumps are audited at every event")
    p.add_argument("--rrd", metavar="PATH", help="write the run as a Rerun recording (.rrd), "
                   "in the same entity layout as ppcnet run")

    p = sub.add_parser("run", help="every agent as an asyncio task over Zenoh (or the virtual "
                       "clock), the monitor streaming to Rerun")
    _scenario_args(p)
    p.add_argument("--clock", choices=("wall", "virtual"), default="wall",
                   help="wall: scaled wall clock over real Zenoh; virtual: deterministic, "
                   "memory transport (default wall)")
    p.add_argument("--time-scale", type=float, default=1.0, metavar="X",
                   help="simulated seconds per wall second (1 = real time)")
    p.add_argument("--latency", metavar="DELAY[,JITTER[,LOSS]]", default=None,
                   help="injected on every edge, receiving side, in simulated seconds and a "
                   "loss probability, e.g. 0.02,0.005,0.01")
    p.add_argument("--edge-latency", action="append", default=[], metavar="FROM-TO=DELAY[,JITTER[,LOSS]]",
                   help="injected on one edge instead of --latency, e.g. 0-1=0.05 (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="seed of the injected latency model")
    p.add_argument("--telemetry-rate", type=float, default=100.0, metavar="HZ",
                   help="telemetry per simulated second (100)")
    p.add_argument("--out", metavar="DIR", help="folder for the outputs (default runs/<name>-<timestamp>)")
    p.add_argument("--json", metavar="PATH", help="summary JSON (default OUT/summary.json; '-' for stdout)")
    p.add_argument("--log", metavar="PATH", help="every broadcast and reception as JSON lines "
                   "(default OUT/events.jsonl)")
    p.add_argument("--rrd", metavar="PATH", help="Rerun recording (default OUT/recording.rrd)")
    p.add_argument("--serve", type=int, metavar="PORT", default=None,
                   help="serve the recording live on 127.0.0.1:PORT for 'rerun --connect' (0: any free port)")
    p.add_argument("--spawn", action="store_true", help="spawn a Rerun viewer (needs a display)")
    p.add_argument("--run-name", metavar="NAME", help="key scope ppcnet/NAME/... (default <name>-<timestamp>)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", type=_endpoint, help="Zenoh listen endpoint "
                   "(default tcp/127.0.0.1:0)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", type=_endpoint, help="Zenoh endpoint to connect to")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh json5 config file (overrides the defaults)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--lookahead", type=float, default=None, metavar="SECONDS",
                   help="simulated look-ahead of each agent's integrator (default 0.05 s of wall "
                   "time; 0.02 s on the virtual clock)")
    def zenoh_args(p, listen_help="Zenoh listen endpoint"):
        p.add_argument("--listen", action="append", metavar="ENDPOINT", type=_endpoint, help=listen_help)
        p.add_argument("--connect", action="append", metavar="ENDPOINT", type=_endpoint,
                       help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (a router)")
        p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh json5 config file "
                       "(overrides the defaults: auth, TLS, access control...)")

    def injected_args(p):
        p.add_argument("--latency", metavar="DELAY[,JITTER[,LOSS]]", default=None,
                       help="injected on every edge, receiving side, in simulated seconds")
        p.add_argument("--edge-latency", action="append", default=[],
                       metavar="FROM-TO=DELAY[,JITTER[,LOSS]]",
                       help="injected on one edge instead of --latency, e.g. 0-1=0.05 (repeatable)")
        p.add_argument("--seed", type=int, default=0, help="seed of the injected latency model")
        p.add_argument("--telemetry-rate", type=float, default=100.0, metavar="HZ",
                       help="telemetry per simulated second (100)")

    def output_args(p):
        p.add_argument("--json", metavar="PATH", help="summary JSON (default OUT/summary.json)")
        p.add_argument("--log", metavar="PATH", help="events as JSON lines (default OUT/events.jsonl)")
        p.add_argument("--rrd", metavar="PATH", help="Rerun recording (default OUT/recording.rrd)")
        p.add_argument("--serve", type=int, metavar="PORT", default=None,
                       help="serve the recording live on 127.0.0.1:PORT (0: any free port)")

    p = sub.add_parser("agent", help="one node as its own process")
    _scenario_args(p)
    p.add_argument("--node", type=int, required=True, help="node id (0 is the leader)")
    p.add_argument("--run-name", required=True, metavar="NAME", help="the run's key scope")
    zenoh_args(p)
    injected_args(p)
    p.add_argument("--start-timeout", type=float, default=30.0, metavar="S",
                   help="exit if no start arrives within S wall seconds (30)")
    p.add_argument("--rejoin", action="store_true", help="resume a follower from its last "
                   "published telemetry, as kept by the run's monitor")

    p = sub.add_parser("monitor", help="the monitor as its own process")
    _scenario_args(p)
    p.add_argument("--run-name", required=True, metavar="NAME", help="the run's key scope")
    p.add_argument("--out", metavar="DIR", help="folder for the outputs (default runs/NAME)")
    output_args(p)
    p.add_argument("--start-timeout", type=float, default=60.0, metavar="S",
                   help="exit if no start arrives within S wall seconds (60)")
    zenoh_args(p)
    injected_args(p)

    p = sub.add_parser("launch", help="the monitor and one process per node on 127.0.0.1")
    _scenario_args(p)
    p.add_argument("--time-scale", type=float, default=1.0, metavar="X",
                   help="simulated seconds per wall second (1 = real time)")
    p.add_argument("--run-name", metavar="NAME", help="key scope (default <name>-<timestamp>)")
    p.add_argument("--out", metavar="DIR", help="folder for the outputs (default runs/<run>)")
    output_args(p)
    injected_args(p)

    p = sub.add_parser("start", help="wait for a run's monitor and nodes, then start it "
                       "(fleets started by hand or on several hosts)")
    _scenario_args(p)
    p.add_argument("--run-name", required=True, metavar="NAME", help="the run's key scope")
    p.add_argument("--time-scale", type=float, default=1.0, metavar="X",
                   help="simulated seconds per wall second (1 = real time)")
    p.add_argument("--alive-timeout", type=float, default=60.0, metavar="S",
                   help="give up if not everyone is alive within S seconds (60)")
    zenoh_args(p)

    p = sub.add_parser("secure", help="write Zenoh configs for an authenticated, "
                       "access-controlled run (router, one client per participant)")
    _scenario_args(p)
    p.add_argument("--run-name", required=True, metavar="NAME", help="the run's key scope")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the files")
    p.add_argument("--host", default="127.0.0.1", help="the router's listening address (127.0.0.1)")
    p.add_argument("--port", type=int, default=7447, help="the router's port (7447)")
    p.add_argument("--tls-ca", metavar="PEM", help="CA certificate that signed the router's")
    p.add_argument("--tls-cert", metavar="PEM", help="the router's TLS certificate")
    p.add_argument("--tls-key", metavar="PEM", help="the router's TLS private key")

    p = sub.add_parser("router", help="a Zenoh router for agents on several hosts")
    p.add_argument("--listen", action="append", required=True, metavar="ENDPOINT", type=_endpoint,
                   help="e.g. tcp/0.0.0.0:7447 (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh json5 config file")
    return parser


def _link(args):
    from .transport.latency import LinkModel, parse_link
    try:
        return parse_link(args.latency) if args.latency else LinkModel()
    except ValueError as exc:
        raise UsageError(f"ppcnet: --latency {exc} (got {args.latency!r})") from None


def _edge_links(args, sc) -> dict:
    """--edge-latency FROM-TO=DELAY[,JITTER[,LOSS]] items, each an edge of sc."""
    from .transport.latency import parse_link
    edge_links = {}
    for item in args.edge_latency:
        m = re.fullmatch(r"(\d+)-(\d+)=(.+)", item)
        try:
            if not m:
                raise ValueError("must be FROM-TO=DELAY[,JITTER[,LOSS]], e.g. 0-1=0.05")
            edge_links[int(m.group(1)), int(m.group(2))] = parse_link(m.group(3))
        except ValueError as exc:
            raise UsageError(f"ppcnet: --edge-latency {exc} (got {item!r})") from None
    edges = {(q, i) for q, i, _ in sc.graph.edges}
    for q, i in edge_links:
        if (q, i) not in edges:
            raise UsageError(f"ppcnet: --edge-latency {q}-{i}: no such edge in {args.scenario}")
    return edge_links


def _run_name(name):
    if name is not None and not re.fullmatch(r"[A-Za-z0-9_-]+", name):
        raise UsageError(f"ppcnet: --run-name must match [A-Za-z0-9_-]+ (got {name!r})")
    return name


def cmd_agent(args) -> int:
    from .runtime.processes import AgentOptions, ProcessError, agent_main
    from .scenario import load
    _positive("--telemetry-rate", args.telemetry_rate)
    _positive("--start-timeout", args.start_timeout)
    sc = load(args.scenario, args.overrides)
    _telemetry_grid(args.telemetry_rate, sc)
    opts = AgentOptions(sc, args.node, _run_name(args.run_name), args.connect, args.listen,
                        args.zenoh_config, _link(args), args.seed, args.telemetry_rate,
                        args.start_timeout, args.rejoin, edge_links=_edge_links(args, sc))
    try:
        return agent_main(opts)
    except ProcessError as exc:
        raise UsageError(f"ppcnet agent {args.node}: {exc}") from None


def cmd_monitor(args) -> int:
    from .certificate import certify
    from .metrics import format_summary
    from .runtime.processes import MonitorOptions, ProcessError, monitor_main
    from .scenario import load
    _positive("--telemetry-rate", args.telemetry_rate)
    _positive("--start-timeout", args.start_timeout)
    _serve_port(args.serve)
    sc = load(args.scenario, args.overrides)
    _telemetry_grid(args.telemetry_rate, sc)
    run = _run_name(args.run_name)
    opts = MonitorOptions(sc, run, Path(args.out) if args.out else Path("runs") / run,
                          args.json, args.log, args.rrd, args.serve, args.connect, args.listen,
                          args.zenoh_config, args.telemetry_rate, args.start_timeout,
                          link=_link(args), seed=args.seed, edge_links=_edge_links(args, sc))
    try:
        summary = monitor_main(opts)
    except ProcessError as exc:
        raise UsageError(f"ppcnet monitor: {exc}") from None
    print(format_summary(summary, certify(sc)))
    print(format_emulation(summary))
    faults = summary.get("faults") or []
    for f in (f for f in faults if f["kind"] != "barrier"):    # those: in format_summary
        print(f"  fault: node {f['node']} {f['kind']} at t = {f['t_sim']:.4g} s "
              f"(detected {f['detected_after_s'] * 1e3:.1f} ms after its last message)")
    paths = summary["_paths"]
    print(f"  wrote {paths['summary']}, {paths['events']}, {paths['rrd']}", flush=True)
    return 0 if summary["complete"] else 130


def cmd_launch(args) -> int:
    from .runtime.processes import LaunchOptions, ProcessError, launch_main
    from .scenario import load
    _positive("--time-scale", args.time_scale)
    _positive("--telemetry-rate", args.telemetry_rate)
    _serve_port(args.serve)
    _link(args)
    sc = load(args.scenario, args.overrides)
    _telemetry_grid(args.telemetry_rate, sc)
    _edge_links(args, sc)
    child = ["--telemetry-rate", str(args.telemetry_rate), "--seed", str(args.seed)]
    if args.latency:
        child += ["--latency", args.latency]
    for item in args.edge_latency:
        child += ["--edge-latency", item]
    mon = list(child)
    for flag, value in (("--json", args.json), ("--log", args.log), ("--rrd", args.rrd)):
        if value:
            mon += [flag, value]
    opts = LaunchOptions(args.scenario, args.overrides, sc, args.time_scale,
                         _run_name(args.run_name), Path(args.out) if args.out else None,
                         args.serve, child, mon, outputs=(args.json, args.log, args.rrd))
    try:
        return launch_main(opts)
    except ProcessError as exc:
        raise UsageError(f"ppcnet launch: {exc}") from None


def cmd_start(args) -> int:
    from .runtime.processes import ProcessError, start_main
    from .scenario import load
    _positive("--time-scale", args.time_scale)
    _positive("--alive-timeout", args.alive_timeout)
    sc = load(args.scenario, args.overrides)
    try:
        return start_main(sc, _run_name(args.run_name), args.connect, args.zenoh_config,
                          args.time_scale, args.alive_timeout)
    except ProcessError as exc:
        raise UsageError(f"ppcnet start: {exc}") from None


def cmd_secure(args) -> int:
    from .scenario import load
    from .security import write_secure_configs
    sc = load(args.scenario, args.overrides)
    tls_args = (args.tls_ca, args.tls_cert, args.tls_key)
    if any(tls_args) and not all(tls_args):
        raise UsageError("ppcnet secure: TLS needs all of --tls-ca, --tls-cert and --tls-key")
    for flag, path in zip(("--tls-ca", "--tls-cert", "--tls-key"), tls_args):
        if path and not Path(path).is_file():
            raise UsageError(f"{path}: no such file ({flag})")
    if not 1 <= args.port <= 65535:
        raise UsageError(f"ppcnet secure: --port must be 1-65535, got {args.port}")
    if not re.fullmatch(r"[A-Za-z0-9.-]+|\[[0-9A-Fa-f:.]+\]", args.host):
        raise UsageError(f"ppcnet secure: --host must be an address or host name, e.g. 127.0.0.1 "
                         f"or [::1] (got {args.host!r})")
    try:
        files = write_secure_configs(sc, _run_name(args.run_name), Path(args.out), args.host,
                                     args.port, tls_args if all(tls_args) else None)
    except OSError as exc:
        raise UsageError(f"{args.out}: cannot write: {exc.strerror or exc}") from None
    print(f"wrote {files['router']} (router), {files['users']} (credentials) and "
          f"{len(files) - 2} client configs in {args.out}")
    return 0


def cmd_router(args) -> int:
    from .runtime.processes import ProcessError, router_main
    try:
        return router_main(args.listen, args.zenoh_config)
    except ProcessError as exc:
        raise UsageError(f"ppcnet router: {exc}") from None


def _write(path: str, text: str) -> None:
    if path == "-":
        sys.stdout.write(text)
        return
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text)
    except OSError as exc:
        raise UsageError(f"{path}: cannot write: {exc.strerror or exc}") from None


def _json(obj) -> str:
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x
    return json.dumps(clean(obj), indent=2) + "\n"


def _positive(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise UsageError(f"ppcnet: {name} must be > 0, got {value}")


def _serve_port(port: int | None) -> None:
    if port is not None and not 0 <= port <= 65535:
        raise UsageError(f"ppcnet: --serve must be a port 0-65535, got {port}")


MAX_GRID_ROWS = 10_000_000      # rows of a grid, all nodes together (telemetry: 8 float64 each, 0.64 GB)


def _grid_limit(name: str, value: float, period: float, sc) -> None:
    """A grid of step ``period`` (set by option ``name`` = ``value``) over
    the horizon must fit in memory."""
    rows = (sc.horizon / period + 1) * (len(sc.graph.ids) + 1)
    if rows > MAX_GRID_ROWS:
        raise UsageError(f"ppcnet: {name} gives {rows:.3g} grid rows over {sc.horizon:g} s for "
                         f"{len(sc.graph.ids) + 1} nodes, at most {MAX_GRID_ROWS:.0e} (got {value:g})")


def _telemetry_grid(rate: float, sc) -> None:
    _grid_limit("--telemetry-rate", rate, 1.0 / rate, sc)


def cmd_validate(args) -> int:
    from .scenario import load
    sc = load(args.scenario, args.overrides)
    print(f"{args.scenario}: OK: scenario '{sc.name}', {sc.graph.n} followers, "
          f"{len(sc.graph.edges)} edges, horizon {sc.horizon:g} s")
    return 0


def cmd_certify(args) -> int:
    from .certificate import certify, format_table
    from .scenario import load
    cert = certify(load(args.scenario, args.overrides))
    if args.json:
        _write(args.json, _json(cert.to_dict()))
    if args.json != "-":
        print(format_table(cert))
    return 0


def cmd_simulate(args) -> int:
    from .certificate import certify
    from .flow import DEFAULT_ATOL, DEFAULT_RTOL
    from .metrics import format_summary, signals, summarize
    from .reference import simulate
    from .scenario import load
    from .trace import sample_reference, save_npz

    _positive("--rtol", args.rtol)
    _positive("--atol", args.atol)
    _positive("--grid", args.grid)
    sc = load(args.scenario, args.overrides)
    _grid_limit("--grid", args.grid, args.grid, sc)
    from .monitor import OutputError, prepare_outputs
    try:
        prepare_outputs((args.json, args.trace, args.rrd))
    except OutputError as exc:
        raise UsageError(str(exc)) from None
    wall0 = time.perf_counter()
    trace = simulate(sc, args.rtol or DEFAULT_RTOL, args.atol or DEFAULT_ATOL)
    cert = certify(sc)
    smp = sample_reference(trace, args.grid)
    summary = summarize(sc, cert, smp, trace.broadcasts, trace.updates, "reference",
                        time.perf_counter() - wall0)
    if args.json:
        _write(args.json, _json(summary))
    if args.trace:
        try:
            save_npz(args.trace, trace, smp, signals(sc, smp))
        except OSError as exc:
            raise UsageError(f"{args.trace}: cannot write: {exc.strerror or exc}") from None
    if args.rrd:
        from .viewer import RerunSink, log_reference
        try:
            sink = RerunSink(sc, cert, rrd=args.rrd, recording_id=f"{sc.name}-reference")
        except RuntimeError as exc:
            raise UsageError(f"{args.rrd}: cannot write: {exc}") from None
        log_reference(sink, trace, smp)
        sink.close()
    if args.json != "-":
        print(format_summary(summary, cert))
        print(f"  integrator: {trace.stats['steps']} steps ({trace.stats['rejected']} rejected), "
              f"simulation {trace.wall_time:.3f} s")
    return 0


def cmd_run(args) -> int:
    from .certificate import certify
    from .metrics import format_summary
    from .runtime.run import RunError, RunOptions, execute
    from .scenario import load

    _positive("--time-scale", args.time_scale)
    _positive("--telemetry-rate", args.telemetry_rate)
    if args.lookahead is not None and not args.lookahead >= 0:
        raise UsageError(f"ppcnet: --lookahead must be >= 0, got {args.lookahead}")
    _serve_port(args.serve)
    link = _link(args)
    _run_name(args.run_name)
    sc = load(args.scenario, args.overrides)
    _telemetry_grid(args.telemetry_rate, sc)
    edge_links = _edge_links(args, sc)
    opts = RunOptions(sc, clock=args.clock, time_scale=args.time_scale, link=link,
                      edge_links=edge_links, seed=args.seed,
                      telemetry_rate=args.telemetry_rate, out_dir=Path(args.out) if args.out else None,
                      json_path=args.json, log_path=args.log, rrd_path=args.rrd,
                      serve_port=args.serve, spawn=args.spawn, run_name=args.run_name,
                      listen=args.listen, connect=args.connect, zenoh_config=args.zenoh_config,
                      progress=not args.no_progress, lookahead=args.lookahead)
    try:
        summary = execute(opts)
    except RunError as exc:
        raise UsageError(str(exc)) from None
    if args.json != "-":
        cert = certify(sc)
        print(format_summary(summary, cert))
        print(format_emulation(summary))
        paths = summary["_paths"]
        print(f"  wrote {paths['summary']}, {paths['events']}, {paths['rrd']}")
    return 0 if summary["complete"] else 130


def format_emulation(summary: dict) -> str:
    lat, lag = summary["latency"], summary["lag"]
    ms = lambda x: "-" if x is None else f"{x * 1e3:.3f} ms"  # noqa: E731
    edges = summary["edges"]
    short = {k: v for k, v in edges.items() if v["sent"] != v["received"] + v.get("in_flight", 0)}
    inj = summary["injected"]
    per_edge = "".join(f"; {e}: {v}" for e, v in inj.get("edges", {}).items())
    lines = [
        f"  run '{summary['run']}': complete {summary['complete']}, reached t = "
        f"{summary['t_reached']:.6g} s",
        f"  injected per edge: delay {inj['delay']:g} s, jitter {inj['jitter']:g} s, loss "
        f"{inj['loss']:g}{per_edge} (seed {inj['seed']}); {summary['lost_injected']} samples "
        "dropped by it",
        f"  network latency (wall): p50 {ms(lat['p50'])}, p99 {ms(lat['p99'])}, max {ms(lat['max'])}"
        + (f" (simulated p50 {ms(summary['latency_sim']['p50'])}, p99 {ms(summary['latency_sim']['p99'])})"
           if summary.get("latency_sim", {}).get("p50") is not None else "")
        + f";  lag behind the wall clock (worst agent): p99 {ms(lag['p99'])}, max {ms(lag['max'])}",
        "  delivery per edge: " + ("every broadcast received (or held past the horizon)"
                                   if not short else f"MISSING on {short}"),
        f"  dropped packets: {summary['dropped_packets'] or 'none'}",
    ]
    return "\n".join(lines)


COMMANDS = {"validate": cmd_validate, "certify": cmd_certify, "simulate": cmd_simulate,
            "run": cmd_run, "agent": cmd_agent, "monitor": cmd_monitor, "launch": cmd_launch,
            "start": cmd_start, "secure": cmd_secure, "router": cmd_router}


def main(argv: list[str] | None = None) -> int:
    from .scenario import ScenarioError
    try:
        args = build_parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except (ScenarioError, UsageError) as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ppcnet: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
