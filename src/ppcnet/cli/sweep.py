"""``ppcnet sweep SPEC.yaml``: its parser and its command (sweep.py does the work)."""

from __future__ import annotations

from pathlib import Path

from .args import UsageError, _count


def sweep_parser(sub) -> None:
    p = sub.add_parser("sweep", help="many runs of one scenario over a grid and/or random sample "
                       "of parameters (local process pool, or Dask with --scheduler)")
    p.add_argument("spec", metavar="SPEC.yaml", help="the sweep: scenario, mode, grid, random "
                   "(see ppcnet/sweep.py)")
    p.add_argument("--out", metavar="DIR", help="the sweep's folder; a rerun with the same folder "
                   "skips the points done (default: sweeps/<spec name>)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler, e.g. "
                   "tcp://HOST:8786 (default: a local process pool over every core)")
    p.add_argument("--workers", type=_count("--workers"), default=None, metavar="N",
                   help="processes of the local pool (default: the number of cores)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def cmd_sweep(args) -> int:
    from ..report import wrote
    from ..sweep import load_spec, sweep
    try:
        import pyarrow  # noqa: F401
        if args.scheduler is not None:
            import distributed  # noqa: F401
    except ImportError as exc:
        raise UsageError(f"ppcnet sweep: needs the [sweep] extra ({exc.name} is missing): "
                         "pip install 'ppcnet[sweep]'") from None
    if args.workers == 0:
        raise UsageError("ppcnet: --workers must be >= 1 (got 0)")
    if args.scheduler is not None and not args.scheduler.startswith(("tcp://", "tls://", "inproc://")):
        raise UsageError(f"ppcnet: --scheduler must be an address like tcp://HOST:8786 "
                         f"(got {args.scheduler!r})")
    spec = load_spec(args.spec)
    out = Path(args.out) if args.out else Path("sweeps") / Path(args.spec).stem
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out}: cannot write: not a folder (--out)")
    try:
        result = sweep(spec, out, scheduler=args.scheduler, workers=args.workers,
                       progress=not args.no_progress)
    except OSError as exc:
        if exc.filename:
            raise UsageError(f"{exc.filename}: cannot write: {exc.strerror or exc}") from None
        raise UsageError(f"ppcnet sweep: --scheduler {args.scheduler}: {exc}") from None
    print(result["table"], end="")
    print(f"  {len(result['rows'])} points, {result['skipped']} skipped (done before); "
          f"mode {spec.mode}, {'Dask at ' + args.scheduler if args.scheduler else 'local pool'}")
    print(wrote(map(str, result["paths"])))
    failed = sum(r["status"] != "ok" for r in result["rows"])
    return 1 if failed == len(result["rows"]) else 0
