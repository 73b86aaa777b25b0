"""The ``ppcnet`` command: parse arguments (cli/args.py), build the frozen
options once, run the command (cli/commands.py), report (report.py).

Every user error is one line on stderr and exit code 2; no tracebacks.
Exit codes: 0 done, 2 bad input or a run that cannot start, 130
interrupted (or a run stopped before its horizon), 1 a broken pipe.
"""

from __future__ import annotations

import os
import sys
from importlib import import_module

#: numpy's BLAS on one thread in the command and the processes it starts (they
#: inherit it), unless the environment already says otherwise; set before
#: numpy is imported. A run's processes share the machine's cores, where
#: BLAS threads spinning for work only take CPU from them (`simulate` of 1000
#: followers: 6.6-8.2 s on one thread against 10.7-11.2 s on two, with the
#: machine loaded), and a result must not depend on how many cores it ran on
#: (the smallest singular value of a 1000-follower W differs in its last bits
#: between one and two threads).
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
for _var in BLAS_THREADS:
    os.environ.setdefault(_var, "1")

from .args import UsageError, build_parser, version_text  # noqa: E402

__all__ = ["main", "console", "build_parser", "version_text", "UsageError"]

#: each command's module (cli/<module>.py) and function, imported when the
#: command runs: a command loads only what it needs (`simulate` neither
#: asyncio nor Zenoh, Rerun or matplotlib)
COMMANDS = {"validate": "commands", "certify": "commands", "simulate": "commands",
            "run": "commands", "agent": "commands", "monitor": "commands", "launch": "commands",
            "start": "commands", "secure": "commands", "router": "commands",
            "example": "example", "replay": "commands", "generate": "generate",
            "sweep": "sweep", "plot": "figures", "compare": "figures"}


def command(name: str):
    """The function of command ``name`` (cmd_NAME of its module)."""
    return getattr(import_module(f"{__name__}.{COMMANDS[name]}"), f"cmd_{name}")


def main(argv: list[str] | None = None) -> int:
    import shlex

    from .. import COMMAND
    from ..scenario_file import ScenarioError
    # the command line, for the summaries' provenance: for this command only
    token = COMMAND.set(shlex.join(["ppcnet", *(sys.argv[1:] if argv is None else argv)]))
    try:
        given = sys.argv[1:] if argv is None else argv
        # `ppcnet COMMAND ...`: only that command's parser is built (the same parse)
        parser = build_parser(given[0] if given and given[0] in COMMANDS else None)
        args = parser.parse_args(argv)
        if args.command is None:        # a bare `ppcnet`: what it can do, as an error (like git)
            parser.print_help(sys.stderr)
            return 2
        return command(args.command)(args)
    except (ScenarioError, UsageError) as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ppcnet: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1
    except MemoryError:             # one line, not a traceback; files are made only at the end
        print("ppcnet: out of memory (a coarser --grid, a lower --telemetry-rate or a shorter "
              "horizon needs less)", file=sys.stderr)
        return 1
    finally:
        COMMAND.reset(token)


#: the commands after which the process exits without the collector's last
#: passes over every object (their files are closed when they return)
QUICK_EXIT = frozenset({"simulate", "validate", "certify"})


#: the commands whose process keeps its freed heap (keep_freed_heap)
KEEP_HEAP = frozenset({"simulate"})

#: glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def keep_freed_heap(mmap_threshold: int = 32 << 20, trim_threshold: int = 256 << 20) -> bool:
    """glibc's malloc told to serve blocks up to ``mmap_threshold`` bytes
    from its heap and to give the heap's free top back to the system only
    past ``trim_threshold``, unless the environment already tunes it (a
    MALLOC_*_ variable, or glibc.malloc in GLIBC_TUNABLES; 32 MB: the most
    glibc up to 2.34 accepts, HEAP_MAX_SIZE / 2). With glibc's adaptive
    defaults the freed top is trimmed and a new array pays its page faults
    again. When the audit was numpy's
    (temporaries of 2 MB a block, metrics.CHUNK), `simulate` of 1000
    followers took about 100,000 page faults, 36,000 with these (64 MB
    then; 0.1-0.3 s of about 2.6 s on this machine). With its passes
    compiled (audit_compiled): 68,000 against 49,000, and the same time
    either way (1.95-2.24 s against 2.00-2.20 s in-process, four pairs),
    while the paper's simulate takes 12.8-16.5 ms in-process against
    13.5-18.9 ms (faster in six of eight pairs). A process's setting, for
    the commands that are the whole process (console, KEEP_HEAP), not for
    the API or main() called in another program. False where it does not
    apply (not glibc) or glibc refuses a value (each is tried on its own)."""
    if (any(k.startswith("MALLOC_") and k.endswith("_") for k in os.environ)
            or "glibc.malloc" in os.environ.get("GLIBC_TUNABLES", "")):
        return False
    import ctypes
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    took = [bool(mallopt(_M_MMAP_THRESHOLD, mmap_threshold)),        # each on its own
            bool(mallopt(_M_TRIM_THRESHOLD, trim_threshold))]
    return all(took)


def console() -> int:
    """The ``ppcnet`` script (and ``python -m ppcnet``): main(), then, for a
    QUICK_EXIT command, every object frozen (gc.freeze) before the
    interpreter's finalization, which would otherwise scan them all again:
    the paper's simulate exited 67 ms after main returned, 24 ms frozen
    (loaded machine). The API and main() leave the collector as they found it.
    A KEEP_HEAP command first tunes the process's malloc (keep_freed_heap)."""
    if sys.argv[1:2] and sys.argv[1] in KEEP_HEAP:
        keep_freed_heap()
    code = main()
    if sys.argv[1:2] and sys.argv[1] in QUICK_EXIT:
        import gc
        gc.freeze()
    return code
