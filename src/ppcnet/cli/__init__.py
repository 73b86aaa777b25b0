"""The ``ppcnet`` command: parse arguments (cli/args.py), build the frozen
options once, run the command (cli/commands.py), report (report.py).

Every user error is one line on stderr and exit code 2; no tracebacks.
Exit codes: 0 done, 2 bad input or a run that cannot start, 130
interrupted (or a run stopped before its horizon), 1 a broken pipe.
"""

from __future__ import annotations

import sys

from .args import UsageError, build_parser, version_text
from .commands import (cmd_agent, cmd_certify, cmd_launch, cmd_monitor, cmd_replay, cmd_router,
                       cmd_run, cmd_secure, cmd_simulate, cmd_start, cmd_validate)
from .example import cmd_example
from .generate import cmd_generate
from .sweep import cmd_sweep
from .figures import cmd_compare, cmd_plot

__all__ = ["main", "build_parser", "version_text", "UsageError"]

COMMANDS = {"validate": cmd_validate, "certify": cmd_certify, "simulate": cmd_simulate,
            "run": cmd_run, "agent": cmd_agent, "monitor": cmd_monitor, "launch": cmd_launch,
            "start": cmd_start, "secure": cmd_secure, "router": cmd_router,
            "example": cmd_example, "replay": cmd_replay, "generate": cmd_generate,
            "sweep": cmd_sweep, "plot": cmd_plot, "compare": cmd_compare}


def main(argv: list[str] | None = None) -> int:
    import shlex

    from .. import COMMAND
    from ..scenario import ScenarioError
    # the command line, for the summaries' provenance: for this command only
    token = COMMAND.set(shlex.join(["ppcnet", *(sys.argv[1:] if argv is None else argv)]))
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
    finally:
        COMMAND.reset(token)
