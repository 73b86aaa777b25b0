"""ppcnet generate: a scenario of any size (generate.py), validated, to stdout
or to a new file."""

from __future__ import annotations

import sys
from pathlib import Path

from .args import UsageError
from .commands import _write

#: the most followers of a complete graph (N^2 edges)
MAX_COMPLETE = 1000


def cmd_generate(args) -> int:
    from ..generate import text
    from ..scenario import loads
    if args.topology == "complete" and args.followers > MAX_COMPLETE:
        raise UsageError(f"ppcnet generate: --topology complete has N^2 edges: --followers must be "
                         f"at most {MAX_COMPLETE} (got {args.followers})")
    body = text(args.followers, args.topology, args.seed, args.extra_edges, args.horizon,
                args.name)
    sc = loads(body, args.out or "<generated>")     # what is written validates
    if args.out in (None, "-"):
        sys.stdout.write(body)
        return 0
    out = Path(args.out)
    if out.exists() or out.is_symlink():
        raise UsageError(f"ppcnet generate: {out}: already exists; not overwritten "
                         "(remove it or choose another --out)")
    _write(str(out), body, exclusive=True)
    print(f"wrote {out} (scenario '{sc.name}': {sc.graph.n} followers, {len(sc.graph.edges)} "
          f"edges); next: ppcnet validate {out}")
    return 0
