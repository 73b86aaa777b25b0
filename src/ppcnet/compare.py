"""``ppcnet compare A.rrd B.rrd ...``: one recording holding the runs' max
normalized errors, leader errors and cumulative broadcasts side by side
(each run a series named after it), with its own blueprint; and the table
of their figures. Two recordings opened together in a viewer stay two
sources (you switch between them): this puts them in one view."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .recording import read_rrd, recording_name
from .viewer_layout import INSET, PALETTE, TIMELINE


class CompareError(Exception):
    """A recording that cannot be compared: one line."""


KINDS = (("continuous_max", "/normalized/continuous_max", "max_i |e_i|/(rho_i+Delta_i+s_i)"),
         ("sampled_max", "/normalized/sampled_max", "max_i |ehat_i|/(rho_i+s_i)"),
         ("leader_error", "/leader_error/norm", "||z - 1 z0||"))


def _read(path: str) -> tuple[str, dict]:
    p = Path(path)
    if not p.is_file():
        raise CompareError(f"{p}: no such file")
    try:
        series = read_rrd(p)
        name = recording_name(p)
    except Exception as exc:            # noqa: BLE001 - rerun raises its own types
        raise CompareError(f"{p}: cannot read the recording ({exc})") from None
    missing = [e for _, e, _ in KINDS if e not in series]
    if missing:
        raise CompareError(f"{p}: not a ppcnet recording (no {missing[0]})")
    return name or p.stem, series


def compare(paths: list[str], out: str, names: list[str] | None = None) -> list[dict]:
    import rerun as rr
    import rerun.blueprint as rrb
    runs = [_read(p) for p in paths]
    labels = names or [n for n, _ in runs]
    if len(set(labels)) < len(labels):        # two runs of one mode: tell them apart
        labels = [f"{n} [{k + 1}]" for k, n in enumerate(labels)]
    horizon = max(s["/states/leader"][0][-1] for _, s in runs)
    rec = rr.RecordingStream("ppcnet-compare", recording_id=None)
    views = []
    for kind, _, title in KINDS:
        full = rrb.TimeSeriesView(origin=f"/compare/{kind}", name=title,
                                  plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop))
        inset = rrb.TimeSeriesView(
            origin=f"/compare/{kind}", name=f"final {INSET:g} s: {title}",
            plot_legend=rrb.PlotLegend(visible=False),
            time_ranges=[rrb.VisibleTimeRange(
                TIMELINE, start=rrb.TimeRangeBoundary.absolute(seconds=max(0.0, horizon - INSET)),
                end=rrb.TimeRangeBoundary.absolute(seconds=horizon))])
        views.append(rrb.Horizontal(full, inset, column_shares=[2, 1]))
    views.append(rrb.TimeSeriesView(origin="/compare/broadcasts",
                                    name="Broadcasts after t = 0, cumulative (all nodes)",
                                    plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftTop)))
    bp = rrb.Blueprint(rrb.Vertical(*views), rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
                       rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))
    try:
        rec.set_sinks(rr.FileSink(str(out)), default_blueprint=bp)
    except Exception as exc:            # noqa: BLE001
        raise CompareError(f"{out}: cannot write ({exc})") from None
    rec.send_recording_name("compare · " + " vs ".join(labels))
    rows = []
    for k, ((_, series), label) in enumerate(zip(runs, labels)):
        c = PALETTE[k % len(PALETTE)]
        key = re.sub(r"[^A-Za-z0-9_-]+", "_", label).strip("_") or f"run_{k + 1}"
        row = {"name": label}
        for kind, entity, _ in KINDS:
            t, v = series[entity]
            _send(rec, f"compare/{kind}/{key}", t, v, c, label)
            if kind == "leader_error":
                late = t >= t[-1] - INSET
                row["leader_error_final"] = float(np.nanmax(v[late])) if late.any() else float("nan")
            else:
                row[kind] = float(np.nanmax(v))
        bt = np.sort(np.concatenate([tv[0] for e, tv in series.items()
                                     if e.startswith("/events/node_")] or [np.array([])]))
        bt = bt[bt > 0]
        _send(rec, f"compare/broadcasts/{key}", bt, np.arange(1, bt.size + 1, dtype=float), c, label)
        row["broadcasts"] = int(bt.size)
        rows.append(row)
    for kind in ("continuous_max", "sampled_max"):
        t = np.array([0.0, horizon])
        _send(rec, f"compare/{kind}/bound", t, np.ones(2), (0, 0, 0), "bound 1")
    rec.flush()
    rec.disconnect()
    return rows


def _send(rec, entity, t, v, color, name):
    import rerun as rr
    rec.log(entity, rr.SeriesLines(colors=[color], names=[name]), static=True)
    if t.size:
        ns = np.round(np.asarray(t) * 1e9).astype(np.int64).astype("timedelta64[ns]")
        rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=ns)],
                         columns=rr.Scalars.columns(scalars=np.asarray(v, float)))
