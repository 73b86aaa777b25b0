"""What ``ppcnet sweep`` shows of its rows: each point's figures (flat, from
its summary), the summary table (one line per point) and the trade-off plots as PNG (matplotlib, Agg backend: the [plot]
extra), transmissions against each threshold axis and the max normalized
errors against the injected delay."""

from __future__ import annotations

import os
from pathlib import Path

from .sweep import Spec


TABLE_FIGURES = (("transmissions", "tx", "d"), ("max_normalized_sampled", "max|ehat|/(rho+s)", ".4f"),
                 ("max_normalized_continuous", "max|e|/(rho+D+s)", ".4f"),
                 ("verdict_ideal", "ideal", ""), ("verdict_network", "network", ""))


def summary_table(spec: Spec, rows: list[dict]) -> str:
    """One line per point: its parameters, transmissions, max normalized
    errors, both verdicts (or its error)."""
    heads = [a for a in spec.axes] + [h for _, h, _ in TABLE_FIGURES]
    body = []
    for row in rows:
        cells = [_show(row.get(f"param:{a}")) for a in spec.axes]
        if row["status"] == "ok":
            for key, _, fmt in TABLE_FIGURES:
                v = row.get(key)
                cells.append("-" if v is None else ("held" if v else "VIOLATED") if fmt == ""
                             else format(v, fmt))
        else:
            cells.append(f"failed: {row['error']}")
        body.append(cells)
    widths = [max([len(h), *(len(c[k]) for c in body if k < len(c))]) for k, h in enumerate(heads)]
    line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    out = [line(heads)] + [line(c) if len(c) == len(heads) else
                           line(c[:-1]) + "  " + c[-1] for c in body]
    ok = [r for r in rows if r["status"] == "ok"]
    out.append(f"{len(rows)} points: {len(ok)} done, {len(rows) - len(ok)} failed; ideal verdict "
               f"held in {sum(bool(r['verdict_ideal']) for r in ok)}, network-aware in "
               f"{sum(bool(r['verdict_network']) for r in ok if r['verdict_network'] is not None)}")
    return "\n".join(out) + "\n"


def _show(v) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def plots(spec: Spec, rows: list[dict], out: Path) -> list[Path]:
    """The trade-off PNGs (matplotlib, Agg): transmissions against each
    threshold axis; max normalized error against the link delay, when it
    varies. Nothing without matplotlib (the [plot] extra)."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    ok = [r for r in rows if r["status"] == "ok"]
    made = []
    for axis in (a for a in spec.axes if a.endswith("threshold")):
        pts = [(float(r[f"param:{axis}"]), r["transmissions"]) for r in ok
               if isinstance(r.get(f"param:{axis}"), (int, float))]
        if len({x for x, _ in pts}) < 2:
            continue
        fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
        ax.scatter(*zip(*pts), s=18, alpha=0.6, label="points (seeds, other axes)")
        xs = sorted({x for x, _ in pts})
        mean = [sum(y for x, y in pts if x == xv) / sum(1 for x, _ in pts if x == xv) for xv in xs]
        ax.plot(xs, mean, "o-", color="C3", label="mean")
        ax.set(xscale="log", xlabel=f"{axis} c (state units)",
               ylabel="transmissions after t = 0 (all nodes)",
               title=f"{Path(spec.scenario).stem}: communication against threshold ({spec.mode})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="upper right")
        fig.tight_layout()
        path = out / f"transmissions_vs_{_slug(axis)}.png"
        fig.savefig(path)
        plt.close(fig)
        made.append(path)
    delays = {r["delay"] for r in ok}
    if len(delays) >= 2:
        fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
        pts = [(r["delay"] * 1e3, r["max_normalized_continuous"]) for r in ok]
        ax.scatter(*zip(*pts), s=18, alpha=0.6, label="max |e_i| / (rho_i + Delta_i + s_i)")
        pts = [(r["delay"] * 1e3, r["max_normalized_sampled"]) for r in ok]
        ax.scatter(*zip(*pts), s=18, alpha=0.6, marker="x", label="max |ehat_i| / (rho_i + s_i)")
        ax.axhline(1.0, color="k", lw=0.8, ls="--", label="bound (eq:sampled_local, eq:actual_local)")
        ax.set(xlabel="injected delay per edge (simulated ms)", ylabel="max normalized error",
               title=f"{Path(spec.scenario).stem}: performance against delay ({spec.mode})")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="center")
        fig.tight_layout()
        path = out / "max_normalized_vs_delay.png"
        fig.savefig(path)
        plt.close(fig)
        made.append(path)
    return made


def _slug(axis: str) -> str:
    import re
    return re.sub(r"[^A-Za-z0-9]+", "_", axis).strip("_")


def figures(summary: dict) -> dict:
    """A summary's figures, flat: transmissions, the smallest inter-event
    time, max normalized errors, violations and both verdicts."""
    from .report import verdicts
    v = summary["violations"]
    vn = summary.get("violations_network")
    inj = summary.get("injected") or summary.get("provenance", {}).get("link") or {}
    ideal, network = verdicts(summary)
    out = {"transmissions": summary["transmissions"]["total"],
           "min_inter_event": summary["min_inter_event"]["overall"],
           "max_normalized_sampled": summary["max_normalized"]["sampled"],
           "max_normalized_continuous": summary["max_normalized"]["continuous"],
           "leader_error_max": summary["leader_error"]["max"],
           "delay": float(inj.get("delay", 0.0)), "jitter": float(inj.get("jitter", 0.0)),
           "loss": float(inj.get("loss", 0.0)),
           "verdict_ideal": bool(ideal), "verdict_network": None if network is None else bool(network)}
    for k, n in v.items():
        out[f"violations_{k}"] = int(n)
    mn = summary.get("max_normalized_network") or {}
    out["max_normalized_network_continuous"] = mn.get("continuous")
    for k in v:
        out[f"violations_network_{k}"] = None if vn is None else int(vn[k])
    comm = summary.get("communication")
    if comm is not None:              # a baseline point: what event-triggering saved, and cost
        base = comm[comm["baseline"]]
        out.update(baseline_transmissions=base["transmissions"],
                   transmissions_saved=comm["transmissions_saved"],
                   baseline_max_normalized_sampled=base["max_normalized"]["sampled"],
                   rms_error_over_rho=comm["event_triggered"]["rms_error_over_rho"],
                   baseline_rms_error_over_rho=base["rms_error_over_rho"])
    return out


def write_parquet(rows: list[dict], path: Path) -> None:
    """results.parquet: one row per point; a column holding any string is all
    strings (an axis may mix numbers and strings: latency [0, "0.005,0.002"])."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    columns: dict[str, list] = {}
    for row in rows:
        for k in row:
            columns.setdefault(k, [])
    for k in columns:
        values = [row.get(k) for row in rows]
        if any(isinstance(v, str) for v in values):     # one type a column: an axis that
            values = [None if v is None else str(v) for v in values]   # mixes them is text
        columns[k] = values
    table = pa.table({k: pa.array(v) for k, v in columns.items()})
    tmp = path.with_name(path.name + ".tmp")        # written whole, then moved
    pq.write_table(table, tmp)
    os.replace(tmp, path)
