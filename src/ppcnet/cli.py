"""The ``ppcnet`` command: parse arguments, load the scenario, run, report.

Every user error is one line on stderr and exit code 2; no tracebacks.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from . import __version__


class UsageError(Exception):
    """A bad command line or output path: reported as one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, like every other error
        raise UsageError(f"{self.prog}: {message}")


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
                   help="metric grid spacing in simulated seconds, besides every event (1e-3)")
    return parser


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
    if args.json != "-":
        print(format_summary(summary, cert))
        print(f"  integrator: {trace.stats['steps']} steps ({trace.stats['rejected']} rejected), "
              f"simulation {trace.wall_time:.3f} s")
    return 0


COMMANDS = {"validate": cmd_validate, "certify": cmd_certify, "simulate": cmd_simulate}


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
