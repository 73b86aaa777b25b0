"""The ``ppcnet`` command: parse arguments, load the scenario, run, report.

Every user error is one line on stderr and exit code 2; no tracebacks.
Numeric options are checked as they are parsed (the type functions below),
so every command rejects NaN, infinities and out-of-range values the same
way, with one message format: ``ppcnet: --OPTION must be RULE (got VALUE)``.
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
    """A bad command line or output path: reported as one line, exit 2.

    Not a ValueError: raised from an argparse type function, it passes
    through argparse unchanged (argparse rewrites ValueError)."""


class _Help(argparse.HelpFormatter):
    """Each option's default at the end of its help, where it has one."""

    def _get_help_string(self, action):
        text = action.help or ""
        d = action.default
        if (not action.option_strings or "default" in text or d is None or d is False
                or d == [] or d is argparse.SUPPRESS):
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message):  # one line, exit 2, like every other error
        raise UsageError(f"{self.prog}: {message}")

    def _get_values(self, action, arg_strings):
        # Python 3.11's argparse drops a '--' given as an option's value (--grid=--) and
        # hands the option [] instead of a number: check '--' as the value it is
        if action.nargs is None and action.option_strings and arg_strings == ["--"]:
            value = self._get_value(action, "--")
            self._check_value(action, value)
            return value
        return super()._get_values(action, arg_strings)


def _number(option: str, rule: str, ok, integer: bool = False):
    """An argparse type: a finite number (an integer) for which ok() holds,
    else UsageError ``ppcnet: OPTION must be RULE (got VALUE)``."""
    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except (ValueError, OverflowError):
            raise UsageError(f"ppcnet: {option} must be {'an integer' if integer else 'a number'} "
                             f"(got {text!r})") from None
        if not integer and not math.isfinite(value):
            raise UsageError(f"ppcnet: {option} must be a finite number (got {text.strip()})")
        if not ok(value):
            raise UsageError(f"ppcnet: {option} must be {rule} (got {text.strip()})")
        return value
    return parse


def _positive(option: str):
    return _number(option, "> 0", lambda x: x > 0)


def _port(option: str, low: int):
    return _number(option, f"a port {low}-65535", lambda x: low <= x <= 65535, integer=True)


def _count(option: str):
    return _number(option, "an integer >= 0", lambda x: x >= 0, integer=True)


def _latency(text: str):
    """--latency DELAY[,JITTER[,LOSS]]: a LinkModel."""
    from .transport.latency import parse_link
    try:
        return parse_link(text)
    except ValueError as exc:
        raise UsageError(f"ppcnet: --latency {exc} (got {text!r})") from None


def _edge_latency(text: str):
    """--edge-latency FROM-TO=DELAY[,JITTER[,LOSS]]: ((from, to), LinkModel)."""
    from .transport.latency import parse_link
    m = re.fullmatch(r"([0-9]{1,9})-([0-9]{1,9})=(.+)", text)
    try:
        if not m:
            raise ValueError("must be FROM-TO=DELAY[,JITTER[,LOSS]], e.g. 0-1=0.05")
        return (int(m.group(1)), int(m.group(2))), parse_link(m.group(3))
    except ValueError as exc:
        raise UsageError(f"ppcnet: --edge-latency {exc} (got {text!r})") from None


def _link_text(model) -> str:
    """A LinkModel as --latency text (exact: repr round-trips floats)."""
    return f"{model.delay!r},{model.jitter!r},{model.loss!r}"


def _endpoint(text: str) -> str:
    from .transport.zenoh import TransportError, check_endpoint
    try:
        return check_endpoint(text)
    except TransportError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def version_text() -> str:
    """``ppcnet --version``: the version and whether flow.py runs the C kernel."""
    from . import flow
    if flow._c_step is not None:
        kernel = "C kernel ppcnet._flowc in use"
    else:
        kernel = "C kernel ppcnet._flowc not built: pure-Python flow (same results, slower)"
    return f"ppcnet {__version__} ({kernel}; Python {sys.version.split()[0]})"


class _Version(argparse.Action):
    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="print the version and whether the C kernel is in use, and exit"):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text())
        parser.exit()


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario YAML file, e.g. configs/paper.yaml "
                   "('ppcnet example' lists the bundled ones)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE",
                   help="override a field before validation, e.g. --set followers[0].gain=2")


def _zenoh_args(p, listen_help="Zenoh listen endpoint (repeatable)"):
    p.add_argument("--listen", action="append", metavar="ENDPOINT", type=_endpoint, help=listen_help)
    p.add_argument("--connect", action="append", metavar="ENDPOINT", type=_endpoint,
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (a router)")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh json5 config file "
                   "(overrides the defaults: auth, TLS, access control...)")


def _injected_args(p):
    p.add_argument("--latency", metavar="DELAY[,JITTER[,LOSS]]", type=_latency, default=None,
                   help="injected on every edge, receiving side: a delay and a jitter in "
                   "simulated seconds and a loss probability, e.g. 0.02,0.005,0.01 (default: none)")
    p.add_argument("--edge-latency", action="append", default=[], type=_edge_latency,
                   metavar="FROM-TO=DELAY[,JITTER[,LOSS]]",
                   help="injected on one edge instead of --latency, e.g. 0-1=0.05 (repeatable)")
    p.add_argument("--seed", type=_count("--seed"), default=0, help="seed of the injected latency model")
    p.add_argument("--telemetry-rate", type=_positive("--telemetry-rate"), default=100.0,
                   metavar="HZ", help="telemetry per simulated second")


def _output_args(p, json_help="summary JSON (default: OUT/summary.json)"):
    p.add_argument("--json", metavar="PATH", help=json_help)
    p.add_argument("--log", metavar="PATH", help="every broadcast and reception as JSON lines "
                   "(default: OUT/events.jsonl)")
    p.add_argument("--rrd", metavar="PATH", help="Rerun recording (default: OUT/recording.rrd)")
    p.add_argument("--serve", type=_port("--serve", 0), metavar="PORT", default=None,
                   help="serve the recording live on 127.0.0.1:PORT for 'rerun --connect' "
                   "(0: any free port)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ppcnet", description="Prescribed-performance leader-following "
                     "consensus with event-based broadcasting: reference, certificate, emulation.",
                     epilog="'ppcnet COMMAND --help' describes a command. Errors are one line "
                     "on stderr with exit code 2.")
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("validate", help="check a scenario file; prints one OK line or the error")
    _scenario_args(p)

    p = sub.add_parser("certify", help="the theorem's constants for a scenario")
    _scenario_args(p)
    p.add_argument("--json", metavar="PATH", help="write the constants as JSON ('-' for stdout)")

    p = sub.add_parser("simulate", help="exact reference simulation (instantaneous, lossless network)")
    _scenario_args(p)
    p.add_argument("--json", metavar="PATH", help="write the summary as JSON ('-' for stdout)")
    p.add_argument("--trace", metavar="PATH", help="write trajectories and events as .npz")
    p.add_argument("--rtol", type=_number("--rtol", "in (0, 1)", lambda x: 0 < x < 1), default=None,
                   help="integrator relative tolerance (default: 1e-9)")
    p.add_argument("--atol", type=_positive("--atol"), default=None,
                   help="integrator absolute tolerance (default: 1e-11)")
    p.add_argument("--grid", type=_positive("--grid"), default=1e-3, metavar="DT",
                   help="metric grid spacing in simulated seconds; jumps are audited at every event")
    p.add_argument("--rrd", metavar="PATH", help="write the run as a Rerun recording (.rrd), "
                   "in the same entity layout as ppcnet run")

    p = sub.add_parser("run", help="every agent as an asyncio task over Zenoh (or the virtual "
                       "clock), the monitor streaming to Rerun")
    _scenario_args(p)
    p.add_argument("--clock", choices=("wall", "virtual"), default="wall",
                   help="wall: scaled wall clock over real Zenoh; virtual: deterministic, "
                   "memory transport, as fast as it computes")
    p.add_argument("--time-scale", type=_positive("--time-scale"), default=None, metavar="X",
                   help="simulated seconds per wall second (default: 1, real time; the wall "
                   "clock only)")
    _injected_args(p)
    p.add_argument("--out", metavar="DIR", help="folder for the outputs (default: "
                   "runs/<name>-<timestamp>-<4 hex digits>, new); refused if it holds a run's outputs")
    _output_args(p, "summary JSON (default: OUT/summary.json; '-' for stdout)")
    p.add_argument("--spawn", action="store_true", help="spawn a Rerun viewer (needs a display)")
    p.add_argument("--run-name", metavar="NAME", help="key scope ppcnet/NAME/... (default: the "
                   "folder's name)")
    _zenoh_args(p, "Zenoh listen endpoint, e.g. tcp/127.0.0.1:0 (default: none, so no other process can connect)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--lookahead", type=_positive("--lookahead"), default=None, metavar="SECONDS",
                   help="simulated look-ahead of each agent's integrator (default: 0.05 s of wall "
                   "time; 0.02 s on the virtual clock)")

    p = sub.add_parser("agent", help="one node as its own process")
    _scenario_args(p)
    p.add_argument("--node", type=_count("--node"), required=True, help="node id (0 is the leader)")
    p.add_argument("--run-name", required=True, metavar="NAME", help="the run's key scope")
    _zenoh_args(p)
    _injected_args(p)
    p.add_argument("--start-timeout", type=_positive("--start-timeout"), default=30.0, metavar="S",
                   help="exit if no start arrives within S wall seconds")
    p.add_argument("--rejoin", action="store_true", help="resume a follower from its last "
                   "published telemetry, as kept by the run's monitor")

    p = sub.add_parser("monitor", help="the monitor as its own process")
    _scenario_args(p)
    p.add_argument("--run-name", required=True, metavar="NAME", help="the run's key scope")
    p.add_argument("--out", metavar="DIR", help="folder for the outputs (default: runs/NAME); "
                   "refused if it holds a run's outputs")
    _output_args(p)
    p.add_argument("--start-timeout", type=_positive("--start-timeout"), default=60.0, metavar="S",
                   help="exit if no start arrives within S wall seconds")
    _zenoh_args(p)
    _injected_args(p)

    p = sub.add_parser("launch", help="the monitor and one process per node on 127.0.0.1")
    _scenario_args(p)
    p.add_argument("--time-scale", type=_positive("--time-scale"), default=1.0, metavar="X",
                   help="simulated seconds per wall second (1 = real time)")
    p.add_argument("--run-name", metavar="NAME", help="key scope (default: the folder's name, "
                   "<name>-<timestamp>-<4 hex digits>)")
    p.add_argument("--out", metavar="DIR", help="folder for the outputs (default: runs/<run>, new); "
                   "refused if it holds a run's outputs")
    _output_args(p)
    _injected_args(p)

    p = sub.add_parser("start", help="wait for a run's monitor and nodes, then start it "
                       "(fleets started by hand or on several hosts)")
    _scenario_args(p)
    p.add_argument("--run-name", required=True, metavar="NAME", help="the run's key scope")
    p.add_argument("--time-scale", type=_positive("--time-scale"), default=1.0, metavar="X",
                   help="simulated seconds per wall second (1 = real time)")
    p.add_argument("--alive-timeout", type=_positive("--alive-timeout"), default=60.0, metavar="S",
                   help="give up if not everyone is alive within S seconds")
    _zenoh_args(p)

    p = sub.add_parser("secure", help="write Zenoh configs for an authenticated, "
                       "access-controlled run (router, one client per participant)")
    _scenario_args(p)
    p.add_argument("--run-name", required=True, metavar="NAME", help="the run's key scope")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the files")
    p.add_argument("--host", default="127.0.0.1", help="the router's listening address")
    p.add_argument("--port", type=_port("--port", 1), default=7447, help="the router's port")
    p.add_argument("--tls-ca", metavar="PEM", help="CA certificate that signed the router's")
    p.add_argument("--tls-cert", metavar="PEM", help="the router's TLS certificate")
    p.add_argument("--tls-key", metavar="PEM", help="the router's TLS private key")

    p = sub.add_parser("router", help="a Zenoh router for agents on several hosts")
    p.add_argument("--listen", action="append", required=True, metavar="ENDPOINT", type=_endpoint,
                   help="e.g. tcp/0.0.0.0:7447 (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh json5 config file")

    p = sub.add_parser("example", help="copy a bundled scenario to a file (no NAME: list them)")
    p.add_argument("name", nargs="?", metavar="NAME", help="e.g. paper")
    p.add_argument("--out", metavar="FILE", help="where to write it (default: ./NAME.yaml; "
                   "'-' for stdout); never overwritten")
    return parser


def _link(args):
    from .transport.latency import LinkModel
    return args.latency or LinkModel()


def _edge_links(args, sc) -> dict:
    """--edge-latency items (parsed by _edge_latency), each an edge of sc."""
    edge_links = dict(args.edge_latency)
    edges = {(q, i) for q, i, _ in sc.graph.edges}
    for q, i in edge_links:
        if (q, i) not in edges:
            raise UsageError(f"ppcnet: --edge-latency {q}-{i}: no such edge in {args.scenario}")
    return edge_links


def _no_stdout_json(args) -> None:
    """monitor and launch write their summary to a file (stdout has the table)."""
    if args.json == "-":
        raise UsageError(f"ppcnet {args.command}: --json must be a file here; '-' (stdout) is for "
                         "run and simulate (got '-')")


def _run_name(name):
    if name is not None and not re.fullmatch(r"[A-Za-z0-9_-]+", name):
        raise UsageError(f"ppcnet: --run-name must match [A-Za-z0-9_-]+ (got {name!r})")
    return name


def cmd_agent(args) -> int:
    from .runtime.processes import AgentOptions, ProcessError, agent_main
    from .scenario import load
    run = _run_name(args.run_name)
    sc = load(args.scenario, args.overrides)
    _telemetry_grid(args.telemetry_rate, sc)
    opts = AgentOptions(sc, args.node, run, args.connect, args.listen,
                        args.zenoh_config, _link(args), args.seed, args.telemetry_rate,
                        args.start_timeout, args.rejoin, edge_links=_edge_links(args, sc))
    from .flow import StepError
    try:
        return agent_main(opts)
    except (ProcessError, StepError) as exc:
        raise UsageError(f"ppcnet agent {args.node}: {exc}") from None


def cmd_monitor(args) -> int:
    from .certificate import certify
    from .metrics import format_summary
    from .runtime.processes import MonitorOptions, ProcessError, monitor_main
    from .scenario import load
    run = _run_name(args.run_name)
    _no_stdout_json(args)
    sc = load(args.scenario, args.overrides)
    _telemetry_grid(args.telemetry_rate, sc)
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
    print(_wrote(summary["_paths"].values()), flush=True)
    return 0 if summary["complete"] else 130


def cmd_launch(args) -> int:
    from .runtime.processes import LaunchOptions, ProcessError, launch_main
    from .scenario import load
    run = _run_name(args.run_name)
    _no_stdout_json(args)
    sc = load(args.scenario, args.overrides)
    _telemetry_grid(args.telemetry_rate, sc)
    edge_links = _edge_links(args, sc)
    child = ["--telemetry-rate", repr(args.telemetry_rate), "--seed", str(args.seed)]
    if args.latency:
        child += ["--latency", _link_text(args.latency)]
    for (q, i), model in edge_links.items():
        child += ["--edge-latency", f"{q}-{i}={_link_text(model)}"]
    opts = LaunchOptions(args.scenario, args.overrides, sc, args.time_scale,
                         run, Path(args.out) if args.out else None,
                         args.serve, child, list(child), outputs=(args.json, args.log, args.rrd))
    try:
        return launch_main(opts)
    except ProcessError as exc:
        raise UsageError(f"ppcnet launch: {exc}") from None


def cmd_start(args) -> int:
    from .runtime.processes import ProcessError, start_main
    from .scenario import load
    run = _run_name(args.run_name)
    sc = load(args.scenario, args.overrides)
    try:
        return start_main(sc, run, args.connect, args.zenoh_config,
                          args.time_scale, args.alive_timeout)
    except ProcessError as exc:
        raise UsageError(f"ppcnet start: {exc}") from None


def cmd_secure(args) -> int:
    from .scenario import load
    from .security import write_secure_configs
    run = _run_name(args.run_name)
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
        files = write_secure_configs(sc, run, Path(args.out), args.host,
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
    from .runtime.run import Outputs, RunError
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


def _wrote(paths) -> str:
    """The 'wrote ...' line after a command's output files (stdout ones left out)."""
    files = [str(p) for p in paths if p not in (None, "-")]
    return f"  wrote {', '.join(files)}" if files else ""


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
        if args.json:
            print(_wrote([args.json]))
    return 0


def cmd_simulate(args) -> int:
    from .certificate import certify
    from .flow import DEFAULT_ATOL, DEFAULT_RTOL, StepError
    from .metrics import format_summary, signals, summarize
    from .reference import simulate
    from .runtime.run import Outputs, RunError
    from .scenario import load
    from .trace import sample_reference, save_npz

    sc = load(args.scenario, args.overrides)
    _grid_limit("--grid", args.grid, args.grid, sc)
    outputs = Outputs((args.json, args.trace, args.rrd))
    try:                      # checked before the simulation, made after it
        outputs.check()
    except RunError as exc:
        raise UsageError(str(exc)) from None
    wall0 = time.perf_counter()
    try:
        trace = simulate(sc, args.rtol or DEFAULT_RTOL, args.atol or DEFAULT_ATOL)
    except StepError as exc:
        raise UsageError(f"{sc.source}: {exc}") from None
    cert = certify(sc)
    smp = sample_reference(trace, args.grid)
    summary = summarize(sc, cert, smp, trace.broadcasts, trace.updates, "reference",
                        time.perf_counter() - wall0)
    try:
        outputs.make()
        if args.json == "-":
            sys.stdout.write(_json(summary))
        elif args.json:
            Path(args.json).write_text(_json(summary))
        if args.trace:
            save_npz(args.trace, trace, smp, signals(sc, smp))
        if args.rrd:
            from .viewer import RerunSink, log_reference
            try:
                sink = RerunSink(sc, cert, rrd=args.rrd, recording_id=f"{sc.name}-reference")
            except RuntimeError as exc:
                raise RunError(f"{args.rrd}: cannot write: {exc}") from None
            log_reference(sink, trace, smp)
            sink.close()
    except (RunError, OSError) as exc:
        outputs.discard()
        if isinstance(exc, OSError):
            raise UsageError(f"{exc.filename or 'output'}: cannot write: "
                             f"{exc.strerror or exc}") from None
        raise UsageError(str(exc)) from None
    if args.json != "-":
        print(format_summary(summary, cert))
        print(f"  integrator: {trace.stats['steps']} steps ({trace.stats['rejected']} rejected), "
              f"simulation {trace.wall_time:.3f} s")
        wrote = _wrote([args.json, args.trace, args.rrd])
        if wrote:
            print(wrote)
    return 0


def cmd_run(args) -> int:
    from .certificate import certify
    from .metrics import format_summary
    from .runtime.run import RunError, RunOptions, execute
    from .scenario import load

    if args.clock == "virtual" and args.time_scale is not None:
        raise UsageError(f"ppcnet: --time-scale applies to the wall clock only; --clock virtual "
                         f"runs as fast as it computes (got --time-scale {args.time_scale:g})")
    _run_name(args.run_name)
    sc = load(args.scenario, args.overrides)
    _telemetry_grid(args.telemetry_rate, sc)
    edge_links = _edge_links(args, sc)
    opts = RunOptions(sc, clock=args.clock, time_scale=args.time_scale or 1.0, link=_link(args),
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
        print(_wrote(summary["_paths"].values()))
    return 0 if summary["complete"] else 130


def _ms(x) -> str:
    return "-" if x is None else f"{x * 1e3:.3f} ms"


def format_emulation(summary: dict) -> str:
    """The emulation's own lines under the summary table: the run, the
    injected model and what it lost, the measured latency (wall clock only),
    per-edge delivery and the packets dropped as malformed.

    Words used in one sense only: *lost* samples were drawn away by the
    injected loss model; *missing* ones were sent but neither received, nor
    held past the horizon, nor lost; *dropped* packets were rejected on
    arrival (malformed, forged, replayed)."""
    lat, lag = summary["latency"], summary["lag"]
    inj = summary["injected"]
    edges = summary["edges"]
    lost = summary.get("lost_injected", 0)
    per_edge_loss = all("lost_injected" in v for v in edges.values())
    missing = {}
    for e, v in edges.items():
        n = v["sent"] - v["received"] - v.get("in_flight", 0) - v.get("lost_injected", 0)
        if n:
            missing[e] = n
    held = sum(v.get("in_flight", 0) for v in edges.values())
    received = sum(v["received"] for v in edges.values())
    model = (f"delay {inj['delay']:g} s, jitter {inj['jitter']:g} s, loss {inj['loss']:g}"
             + "".join(f"; {e}: delay {d:g} s, jitter {j:g} s, loss {p:g}"
                       for e, (d, j, p) in inj.get("edges", {}).items()))
    lines = [
        f"  run '{summary['run']}': complete {summary['complete']}, reached t = "
        f"{summary['t_reached']:.6g} s",
        f"  injected per edge: {model} (seed {inj['seed']}); {lost} samples lost by it",
    ]
    if summary.get("mode") != "virtual":     # on the virtual clock nothing is measured
        sim = summary.get("latency_sim", {})
        lines.append(
            f"  network latency (wall): p50 {_ms(lat['p50'])}, p99 {_ms(lat['p99'])}, "
            f"max {_ms(lat['max'])}"
            + (f" (simulated p50 {_ms(sim['p50'])}, p99 {_ms(sim['p99'])})"
               if sim.get("p50") is not None else "")
            + f";  lag behind the wall clock (worst agent): p99 {_ms(lag['p99'])}, "
            f"max {_ms(lag['max'])}")
    if not missing:
        delivery = f"every broadcast received ({received}), held past the horizon ({held})"
        delivery += f" or lost by the injected loss ({lost})"
    elif not per_edge_loss and lost and sum(missing.values()) == lost:
        delivery = (f"every broadcast received ({received}) or held past the horizon ({held}), "
                    f"but for {lost} lost by the injected loss (counted per receiver, not per edge)")
    else:
        beyond = "" if per_edge_loss else f", {lost} of them possibly lost by the injected loss"
        delivery = (f"{sum(missing.values())} MISSING (sent, but neither received, held past the "
                    f"horizon nor lost by the injected loss{beyond}): "
                    + ", ".join(f"{e} {n}" for e, n in missing.items()))
    dropped = summary["dropped_packets"]
    lines += [
        f"  delivery per edge: {delivery}",
        "  dropped packets (malformed, forged or replayed, rejected on arrival): "
        + (", ".join(f"{k} {n}" for k, n in sorted(dropped.items())) if dropped else "none"),
    ]
    return "\n".join(lines)


COMMANDS = {"validate": cmd_validate, "certify": cmd_certify, "simulate": cmd_simulate,
            "run": cmd_run, "agent": cmd_agent, "monitor": cmd_monitor, "launch": cmd_launch,
            "start": cmd_start, "secure": cmd_secure, "router": cmd_router,
            "example": cmd_example}


def main(argv: list[str] | None = None) -> int:
    from .scenario import ScenarioError
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.command is None:        # a bare `ppcnet`: what it can do, as an error (like git)
            parser.print_help(sys.stderr)
            return 2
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
