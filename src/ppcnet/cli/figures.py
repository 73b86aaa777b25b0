"""``ppcnet plot`` and ``ppcnet compare``: their parsers and commands (kept
apart from args.py and commands.py so that they merge on their own)."""

from __future__ import annotations

from pathlib import Path

from .args import UsageError, _count


def add_plot_parser(sub) -> None:
    p = sub.add_parser("plot", help="the paper's five figures as PNG (and a broadcast raster; "
                       "the latency for emulations) from a run folder, a trace .npz or an .rrd")
    p.add_argument("source", metavar="RUN_DIR|TRACE.npz|REC.rrd",
                   help="a run's folder (its trace.npz, else its recording.rrd), a "
                   "'simulate --trace' file or a recording")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="folder for the PNGs (default: the run folder, or the file's folder)")
    p.add_argument("--follower", type=_count("--follower"), default=None, metavar="I",
                   help="the follower of fig:prescribed_error_follower_4 (default: 4, else the last)")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="the scenario of a trace written without Delta_i (older traces)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE",
                   help="the --set overrides the trace was made with (with --scenario)")


def add_compare_parser(sub) -> None:
    p = sub.add_parser("compare", help="two or more recordings in one: their max normalized "
                       "errors, leader errors and broadcasts in shared views")
    p.add_argument("recordings", nargs="+", metavar="REC.rrd", help="recordings (.rrd) to compare")
    p.add_argument("--out", metavar="PATH", default="compare.rrd",
                   help="the comparison recording to write")
    p.add_argument("--names", metavar="A,B,...", default=None,
                   help="a name per recording (default: each recording's own name)")


def cmd_plot(args) -> int:
    from ..plot import PlotError, figures, load
    sc = None
    if args.scenario:
        from ..scenario import load as load_scenario
        sc = load_scenario(args.scenario, args.overrides)
    elif args.overrides:
        raise UsageError("ppcnet plot: --set needs --scenario (got --set without it)")
    src = Path(args.source)
    out = Path(args.out) if args.out else (src if src.is_dir() else src.parent)
    try:
        paths = figures(load(src, sc), out, args.follower)
    except PlotError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {len(paths)} figures in {out}: " + ", ".join(p.name for p in paths))
    return 0


def cmd_compare(args) -> int:
    from ..compare import CompareError, compare
    names = args.names.split(",") if args.names else None
    if names is not None and len(names) != len(args.recordings):
        raise UsageError(f"ppcnet: --names must give one name per recording, "
                         f"{len(args.recordings)} (got {args.names!r})")
    if len(args.recordings) < 2:
        raise UsageError(f"ppcnet compare: needs two recordings or more (got {len(args.recordings)})")
    try:
        rows = compare(args.recordings, args.out, names)
    except CompareError as exc:
        raise UsageError(str(exc)) from None
    width = max(len(r["name"]) for r in rows)
    print(f"{'recording':<{width}}  broadcasts  max |ehat|/(rho+s)  max |e|/(rho+Delta+s)  "
          "max ||z - 1 z0||, final 5 s")
    for r in rows:
        print(f"{r['name']:<{width}}  {r['broadcasts']:>10}  {r['sampled_max']:>18.4g}  "
              f"{r['continuous_max']:>21.4g}  {r['leader_error_final']:>10.4g}")
    print(f"wrote {args.out}")
    return 0


__all__ = ["add_plot_parser", "add_compare_parser", "cmd_plot", "cmd_compare"]
