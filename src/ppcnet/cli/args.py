"""The command line's grammar: every flag defined once, each checked as it
is parsed, and the frozen option groups (options.py) built from it.

Numeric options are checked by the type functions below, so every command
rejects NaN, infinities and out-of-range values the same way, with one
message format: ``ppcnet: --OPTION must be RULE (got VALUE)``.

It is longer than 400 lines because it holds every flag of every command,
each defined once; splitting it by command would define the shared groups
twice again.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

from .. import __version__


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


def _nodes(text: str) -> tuple[int, ...]:
    """``--node``: a node id, or several separated by commas (one process for a group)."""
    one = _count("--node")
    nodes = tuple(one(part) for part in text.split(","))
    if len(set(nodes)) != len(nodes):
        raise UsageError(f"ppcnet: --node must list each node once (got {text})")
    return nodes


def _group(text: str):
    """secure --group NAME=ID,ID,...: (name, nodes)."""
    from ..security import parse_group
    try:
        return parse_group(text)
    except ValueError as exc:
        raise UsageError(f"ppcnet: --group must be {exc} (got {text!r})") from None


def _trace_path(text: str) -> str:
    """--trace PATH: a file (an .npz is binary: no '-' for stdout)."""
    if text == "-":
        raise UsageError("ppcnet: --trace must be a file; '-' (stdout) is not one for binary .npz "
                         "data (got '-')")
    return text


def _latency(text: str):
    """--latency DELAY[,JITTER[,LOSS]]: a LinkModel."""
    from ..transport.latency import parse_link
    try:
        return parse_link(text)
    except ValueError as exc:
        raise UsageError(f"ppcnet: --latency {exc} (got {text!r})") from None


def _budget(text: str):
    """--budget D,J[,L]: a network_certificate.NetworkBudget."""
    from ..network_measure import parse_budget
    try:
        return parse_budget(text)
    except ValueError as exc:
        raise UsageError(f"ppcnet: --budget {exc} (got {text!r})") from None


def _baseline(text: str):
    """--baseline continuous|periodic[:PERIOD]: a baseline.Spec."""
    from ..baseline import parse
    try:
        return parse(text)
    except ValueError as exc:
        raise UsageError(f"ppcnet: --baseline must be {exc} (got {text!r})") from None


def _edge_latency(text: str):
    """--edge-latency FROM-TO=DELAY[,JITTER[,LOSS]]: ((from, to), LinkModel)."""
    from ..transport.latency import parse_link
    m = re.fullmatch(r"([0-9]{1,9})-([0-9]{1,9})=(.+)", text)
    try:
        if not m:
            raise ValueError("must be FROM-TO=DELAY[,JITTER[,LOSS]], e.g. 0-1=0.05")
        return (int(m.group(1)), int(m.group(2))), parse_link(m.group(3))
    except ValueError as exc:
        raise UsageError(f"ppcnet: --edge-latency {exc} (got {text!r})") from None


def _endpoint(text: str) -> str:
    from ..transport.zenoh import TransportError, check_endpoint
    try:
        return check_endpoint(text)
    except TransportError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def version_text() -> str:
    """``ppcnet --version``: the version and whether flow.py runs the C kernel
    (and the reference its compiled event loop, ppcnet._netc, the agents
    their compiled follower cores, ppcnet._corec, the event log its
    compiled reception lines, ppcnet._textc, and the audit its compiled
    block passes, ppcnet._auditc)."""
    from .. import audit_compiled, event_log, flow, node_compiled, reference_compiled
    if flow._c_step is not None:
        kernel = "C kernel ppcnet._flowc in use"
        if reference_compiled.available():
            kernel += ", the reference's event loop ppcnet._netc too"
        if node_compiled.available():
            kernel += ", the agents' follower cores ppcnet._corec too"
        if event_log._c_lines is not None:
            kernel += ", the event log's reception lines ppcnet._textc too"
        if audit_compiled.available():
            kernel += ", the audit's block passes ppcnet._auditc too"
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


def _run_name(text: str) -> str:
    """--run-name: a key chunk and a folder name."""
    if not re.fullmatch(r"[A-Za-z0-9_-]+", text):
        raise UsageError(f"ppcnet: --run-name must match [A-Za-z0-9_-]+ (got {text!r})")
    return text


# -- flag groups, each defined once --------------------------------------------------------

def scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario YAML file, e.g. configs/paper.yaml "
                   "('ppcnet example' lists the bundled ones)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE",
                   help="override a field before validation, e.g. --set followers[0].gain=2")


def run_name_arg(p, required: bool = True, text: str = "the run's key scope") -> None:
    p.add_argument("--run-name", required=required, metavar="NAME", type=_run_name, help=text)


def time_scale_arg(p, default: float | None = 1.0,
                   text: str = "simulated seconds per wall second (1 = real time)") -> None:
    p.add_argument("--time-scale", type=_positive("--time-scale"), default=default, metavar="X",
                   help=text)


def timeout_arg(p, flag: str, default: float, text: str) -> None:
    p.add_argument(flag, type=_positive(flag), default=default, metavar="S", help=text)


def json_arg(p, text: str) -> None:
    p.add_argument("--json", metavar="PATH", help=text)


def out_arg(p, text: str, required: bool = False) -> None:
    p.add_argument("--out", metavar="DIR", required=required, help=text)


def zenoh_args(p, listen_help="Zenoh listen endpoint (repeatable)"):
    p.add_argument("--listen", action="append", metavar="ENDPOINT", type=_endpoint, help=listen_help)
    p.add_argument("--connect", action="append", metavar="ENDPOINT", type=_endpoint,
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (a router)")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh json5 config file "
                   "(overrides the defaults: auth, TLS, access control...)")


def injected_args(p, telemetry: bool = True):
    """--latency, --edge-latency, --seed and (``telemetry``: the commands that
    emit telemetry) --telemetry-rate."""
    p.add_argument("--latency", metavar="DELAY[,JITTER[,LOSS]]", type=_latency, default=None,
                   help="injected on every edge, receiving side: a delay and a jitter in "
                   "simulated seconds and a loss probability, e.g. 0.02,0.005,0.01 (default: none)")
    p.add_argument("--edge-latency", action="append", default=[], type=_edge_latency,
                   metavar="FROM-TO=DELAY[,JITTER[,LOSS]]",
                   help="injected on one edge instead of --latency, e.g. 0-1=0.05 (repeatable)")
    p.add_argument("--seed", type=_count("--seed"), default=0, help="seed of the injected latency model")
    if not telemetry:
        return
    p.add_argument("--telemetry-rate", type=_positive("--telemetry-rate"), default=100.0,
                   metavar="HZ", help="telemetry per simulated second")


def verdict_args(p):
    p.add_argument("--budget", type=_budget, default=None, metavar="D,J[,L]",
                   help="audit the network-aware certificate under this budget: every sample "
                   "applied within [d_min, d_min + J] inside [0, D] simulated seconds of its "
                   "broadcast, at most L consecutive losses per edge (default: the network the "
                   "run measured)")
    p.add_argument("--strict", action="store_true", help="exit 3 when the network-aware verdict "
                   "is violated (the ideal-network one when the run has none), for CI")


def output_args(p, json_help="summary JSON (default: OUT/summary.json)"):
    json_arg(p, json_help)
    p.add_argument("--log", metavar="PATH", help="every broadcast and reception as JSON lines "
                   "(default: OUT/events.jsonl)")
    p.add_argument("--rrd", metavar="PATH", help="Rerun recording (default: OUT/recording.rrd)")
    p.add_argument("--trace", metavar="PATH", type=_trace_path,
                   help="the monitor's telemetry grid, broadcasts and "
                   "updates as .npz, with the arrays of simulate --trace (for ppcnet plot)")
    p.add_argument("--serve", type=_port("--serve", 0), metavar="PORT", default=None,
                   help="serve the recording live on 127.0.0.1:PORT for 'rerun --connect' "
                   "(0: any free port)")


class _Skipped:
    """A command's parser that build_parser(only=...) does not build: every
    call on it (add_argument, groups, set_defaults) does nothing."""

    def __getattr__(self, name):
        return lambda *args, **kwargs: self


class _Commands(argparse._SubParsersAction):
    """The commands' subparsers; with ``only`` a command's name, the other
    commands' parsers are not built (_Skipped)."""

    only: str | None = None

    def add_parser(self, name, **kwargs):
        if self.only is not None and name != self.only:
            return _Skipped()
        return super().add_parser(name, **kwargs)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with ``only`` (a command's name, the first
    argument) just that command's parser under the top one: the same
    parse of ``ppcnet ONLY ...``, without building the other commands'
    (about 17 ms of a 0.3 s simulate)."""
    parser = _Parser(prog="ppcnet", description="Prescribed-performance leader-following "
                     "consensus with event-based broadcasting: reference, certificate, emulation.",
                     epilog="'ppcnet COMMAND --help' describes a command. Errors are one line "
                     "on stderr with exit code 2.")
    parser.add_argument("--version", action=_Version)
    parser.register("action", "parsers", _Commands)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.only = only

    p = sub.add_parser("validate", help="check a scenario file; prints one OK line or the error")
    scenario_args(p)

    p = sub.add_parser("certify", help="the theorem's constants for a scenario (with "
                       "--delay-bound: also the network-aware ones, docs/network.md)")
    scenario_args(p)
    json_arg(p, "write the constants as JSON ('-' for stdout)")
    nonneg = lambda flag: _number(flag, ">= 0", lambda x: x >= 0)  # noqa: E731
    p.add_argument("--delay-bound", type=nonneg("--delay-bound"), default=None, metavar="D",
                   help="every sample reaches its receivers within D simulated seconds "
                   "(default: 0, the ideal network)")
    p.add_argument("--jitter", type=nonneg("--jitter"), default=None, metavar="J",
                   help="the delays of one edge lie in a window [d_min, d_min + J] inside [0, D] "
                   "(default: 0)")
    p.add_argument("--max-losses", type=_count("--max-losses"), default=None, metavar="L",
                   help="at most L consecutive samples lost per edge (default: 0)")

    p = sub.add_parser("simulate", help="exact reference simulation (instantaneous, lossless network; "
                       "with --latency/--edge-latency, over that injected network)")
    scenario_args(p)
    injected_args(p, telemetry=False)
    verdict_args(p)
    json_arg(p, "write the summary as JSON ('-' for stdout)")
    p.add_argument("--trace", metavar="PATH", type=_trace_path,
                   help="write trajectories and events as .npz")
    p.add_argument("--rtol", type=_number("--rtol", "in (0, 1)", lambda x: 0 < x < 1), default=None,
                   help="integrator relative tolerance (default: 1e-9)")
    p.add_argument("--atol", type=_positive("--atol"), default=None,
                   help="integrator absolute tolerance (default: 1e-11)")
    p.add_argument("--grid", type=_positive("--grid"), default=1e-3, metavar="DT",
                   help="metric grid spacing in simulated seconds; jumps are audited at every event")
    p.add_argument("--rrd", metavar="PATH", help="write the run as a Rerun recording (.rrd), "
                   "in the same entity layout as ppcnet run")
    p.add_argument("--baseline", type=_baseline, default=None, metavar="continuous|periodic[:PERIOD]",
                   help="also run the same controller with continuous communication, or with "
                   "every node broadcasting every PERIOD s (default: node q every horizon / tx_q, "
                   "its event-triggered run's mean inter-event time, so each node sends as many), "
                   "and compare: the summary's 'communication' block")

    p = sub.add_parser("run", help="every agent on one asyncio loop over Zenoh (or the virtual "
                       "clock), the monitor streaming to Rerun")
    scenario_args(p)
    p.add_argument("--clock", choices=("wall", "virtual"), default="wall",
                   help="wall: scaled wall clock over real Zenoh; virtual: deterministic, "
                   "memory transport, as fast as it computes")
    time_scale_arg(p, None, "simulated seconds per wall second (default: 1, real time; the wall "
                   "clock only)")
    injected_args(p)
    verdict_args(p)
    out_arg(p, "folder for the outputs (default: runs/<name>-<timestamp>-<4 hex digits>, new); "
            "refused if it holds a run's outputs")
    output_args(p, "summary JSON (default: OUT/summary.json; '-' for stdout)")
    p.add_argument("--spawn", action="store_true", help="spawn a Rerun viewer (needs a display)")
    run_name_arg(p, False, "key scope ppcnet/NAME/... (default: the folder's name)")
    zenoh_args(p, "Zenoh listen endpoint, e.g. tcp/127.0.0.1:0 (default: none, so no other "
               "process can connect)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--lookahead", type=_positive("--lookahead"), default=None, metavar="SECONDS",
                   help="simulated look-ahead of each agent's integrator (default: 0.05 s of wall "
                   "time; 0.02 s on the virtual clock)")
    p.add_argument("--workers", type=_number("--workers", "an integer >= 1", lambda x: x >= 1,
                                             integer=True), default=1, metavar="K",
                   help="shard the agents over K processes (one asyncio loop and one Zenoh session "
                   "each; the monitor in its own process, as ppcnet launch --agents-per-process "
                   "does); raise it for large fleets in real time. 1: everything in this process")

    p = sub.add_parser("replay", help="re-simulate a finished run from its event log: each "
                       "node's exact triggers given the samples it really applied, and the "
                       "network it had")
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run's folder (its events.jsonl), or an "
                   "event log")
    json_arg(p, "write the comparison as JSON ('-' for stdout)")

    p = sub.add_parser("agent", help="one node as its own process")
    scenario_args(p)
    p.add_argument("--node", type=_nodes, required=True, metavar="ID[,ID...]",
                   help="node id (0 is the leader), or several separated by commas: one process "
                   "for the group, as launch --agents-per-process starts them")
    run_name_arg(p)
    zenoh_args(p)
    injected_args(p)
    timeout_arg(p, "--start-timeout", 30.0, "exit if no start arrives within S wall seconds")
    p.add_argument("--rejoin", action="store_true", help="resume a follower from its last "
                   "published telemetry, as kept by the run's monitor")

    p = sub.add_parser("monitor", help="the monitor as its own process")
    scenario_args(p)
    run_name_arg(p)
    out_arg(p, "folder for the outputs (default: runs/NAME); refused if it holds a run's outputs")
    output_args(p)
    timeout_arg(p, "--start-timeout", 60.0, "exit if no start arrives within S wall seconds")
    zenoh_args(p)
    injected_args(p)
    verdict_args(p)

    p = sub.add_parser("launch", help="the monitor and one process per node on 127.0.0.1")
    scenario_args(p)
    time_scale_arg(p)
    run_name_arg(p, False, "key scope (default: the folder's name, "
                 "<name>-<timestamp>-<4 hex digits>)")
    out_arg(p, "folder for the outputs (default: runs/<run>, new); refused if it holds a run's "
            "outputs")
    output_args(p)
    injected_args(p)
    verdict_args(p)
    p.add_argument("--agents-per-process", type=_number("--agents-per-process", "an integer >= 1",
                                                        lambda x: x >= 1, integer=True),
                   default=1, metavar="K", help="nodes hosted by each agent process (one asyncio "
                   "loop, one Zenoh session); raise it when the fleet has more nodes than cores")

    p = sub.add_parser("start", help="wait for a run's monitor and nodes, then start it "
                       "(fleets started by hand or on several hosts)")
    scenario_args(p)
    run_name_arg(p)
    time_scale_arg(p)
    timeout_arg(p, "--alive-timeout", 60.0, "give up if not everyone is alive within S seconds")
    zenoh_args(p)

    p = sub.add_parser("secure", help="write Zenoh configs for an authenticated, "
                       "access-controlled run (router, one client per participant)")
    scenario_args(p)
    run_name_arg(p)
    out_arg(p, "folder for the files", required=True)
    p.add_argument("--host", default="127.0.0.1", help="the router's listening address")
    p.add_argument("--port", type=_port("--port", 1), default=7447, help="the router's port")
    p.add_argument("--tls-ca", metavar="PEM", help="CA certificate that signed the router's")
    p.add_argument("--tls-cert", metavar="PEM", help="the router's TLS certificate")
    p.add_argument("--tls-key", metavar="PEM", help="the router's TLS private key")
    p.add_argument("--group", type=_group, action="append", default=[], metavar="NAME=ID,ID,...",
                   help="one process of several nodes (agent --node ID,ID,...): write NAME.json5, "
                   "allowed the keys of all of them, instead of their agent<q>.json5 (repeatable; "
                   "each node in at most one group)")

    p = sub.add_parser("router", help="a Zenoh router for agents on several hosts")
    p.add_argument("--listen", action="append", required=True, metavar="ENDPOINT", type=_endpoint,
                   help="e.g. tcp/0.0.0.0:7447 (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh json5 config file")

    generate_parser(sub)
    from .figures import add_compare_parser, add_plot_parser
    add_plot_parser(sub)
    add_compare_parser(sub)

    p = sub.add_parser("example", help="copy a bundled scenario to a file (no NAME: list them)")
    p.add_argument("name", nargs="?", metavar="NAME", help="e.g. paper")
    p.add_argument("--out", metavar="FILE", help="where to write it (default: ./NAME.yaml; "
                   "'-' for stdout); never overwritten")

    from .sweep import sweep_parser
    sweep_parser(sub)
    return parser


def _scenario_name(text: str) -> str:
    if not re.fullmatch(r"[a-z0-9_-]+", text):
        raise UsageError(f"ppcnet: --name must match [a-z0-9_-]+ (got {text!r})")
    return text


def generate_parser(sub) -> None:
    """ppcnet generate (generate.py)."""
    p = sub.add_parser("generate", help="write a valid scenario of any size: a leader-rooted "
                       "spanning tree, generic values, deterministic for a seed")
    if isinstance(p, _Skipped):          # (build_parser(only=...) for another command)
        return
    from ..generate import TOPOLOGIES
    p.add_argument("--followers", required=True, metavar="N",
                   type=_number("--followers", "an integer 1-100000", lambda x: 1 <= x <= 100_000,
                                integer=True), help="number of followers")
    p.add_argument("--topology", required=True, choices=TOPOLOGIES,
                   help="tree: each follower hears a random earlier node; random: that, plus "
                   "extra in-neighbours; ring; grid; complete")
    p.add_argument("--seed", type=_count("--seed"), default=0, help="seed of every drawn value")
    p.add_argument("--extra-edges", type=_count("--extra-edges"), default=None, metavar="K",
                   help="0 to K further random in-neighbours per follower (default: 2 for "
                   "random, 0 for the other topologies)")
    p.add_argument("--horizon", type=_positive("--horizon"), default=10.0, metavar="S",
                   help="simulated seconds")
    p.add_argument("--name", type=_scenario_name, default=None, help="the scenario's name "
                   "(default: gen-TOPOLOGY-N-sSEED)")
    p.add_argument("--out", metavar="FILE", help="write the scenario here (default: stdout); "
                   "an existing file is never overwritten")


# -- the frozen options, built once from the arguments -------------------------------------

def injected(args, sc):
    """--latency, --edge-latency (each an edge of sc) and --seed as one Injected."""
    from ..options import Injected
    edge_links = dict(args.edge_latency)
    edges = {(q, i) for q, i, _ in sc.graph.edges}
    for q, i in edge_links:
        if (q, i) not in edges:
            raise UsageError(f"ppcnet: --edge-latency {q}-{i}: no such edge in {args.scenario}")
    return Injected.of(args.latency, edge_links, args.seed)


def network_budget(args):
    """certify's --delay-bound, --jitter and --max-losses as a NetworkBudget
    (None if none is given)."""
    from ..network_certificate import NetworkBudget
    d, j, n = args.delay_bound, args.jitter, args.max_losses
    if d is None and j is None and n is None:
        return None
    d, j = d or 0.0, j or 0.0
    if j > d:
        raise UsageError(f"ppcnet: --jitter must be <= --delay-bound (got {j:g} > {d:g})")
    return NetworkBudget(d, j, n or 0)


def zenoh(args):
    from ..options import ZenohOptions
    return ZenohOptions(None if args.connect is None else tuple(args.connect),
                        None if args.listen is None else tuple(args.listen), args.zenoh_config)


def outputs(args, out_dir: Path | None = None):
    """--out (else ``out_dir``), --json, --log, --rrd, --serve and --spawn."""
    from ..options import OutputOptions
    return OutputOptions(Path(args.out) if args.out else out_dir, args.json, args.log, args.rrd,
                         args.serve, getattr(args, "spawn", False), getattr(args, "trace", None))


def no_stdout_json(args) -> None:
    """monitor and launch write their summary to a file (stdout has the table)."""
    if args.json == "-":
        raise UsageError(f"ppcnet {args.command}: --json must be a file here; '-' (stdout) is for "
                         "run and simulate (got '-')")


MAX_GRID_ROWS = 10_000_000      # rows of a grid, all nodes together (telemetry: 8 float64 each, 0.64 GB)


#: simulate without --trace or --rrd keeps one float64 per follower and grid
#: instant (the states; the audit takes the rest a block at a time): 0.4 GB
MAX_STATE_ROWS = 50_000_000


#: simulate streaming its grid through the audit (stream.streams) keeps the
#: grid instants (one float64 each) and a window of a few blocks: 0.4 GB
MAX_GRID_INSTANTS = 50_000_000


def grid_limit(name: str, value: float, period: float, sc, limit: int = MAX_GRID_ROWS,
               per_node: bool = True) -> None:
    """A grid of step ``period`` (set by option ``name`` = ``value``) over
    the horizon must fit in memory: at most ``limit`` rows (grid instants
    times nodes), or with ``per_node`` False at most ``limit`` instants."""
    instants = sc.horizon / period + 1
    if not per_node:
        if instants > limit:
            raise UsageError(f"ppcnet: {name} gives {instants:.3g} grid instants over "
                             f"{sc.horizon:g} s, at most {limit:.0e} (got {value:g})")
        return
    rows = instants * (len(sc.graph.ids) + 1)
    if rows > limit:
        raise UsageError(f"ppcnet: {name} gives {rows:.3g} grid rows over {sc.horizon:g} s for "
                         f"{len(sc.graph.ids) + 1} nodes, at most {limit:.0e} (got {value:g})")


def telemetry_grid(rate: float, sc) -> None:
    grid_limit("--telemetry-rate", rate, 1.0 / rate, sc)
