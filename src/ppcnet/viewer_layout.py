"""The Rerun recording's looks: the default blueprint, the series' colours
and names, the scenario and graph entities (viewer.py logs the data).

Two layouts, chosen by fleet size:

* up to ``FLEET`` followers, the paper's figures in the paper's order, each
  beside an inset view with a fixed visible range of the final 5 s (inputs,
  normalized errors, follower 4's envelope, correction terms), the broadcast
  raster, the graph, ||z - 1 z_0|| and eq:leader_result's bound in two views
  (the bound is some 1e4 times the error: one linear axis flattens the error);
* above it, the fleet's questions: the distribution over followers (max,
  p95, median) of the normalized errors and of s_i / sbar_i, broadcasts per
  second per node as a heat map and a bar chart, and the worst few followers
  by name, each with its envelope. The per-follower series stay in the
  recording (add them to a view by hand), hidden from the default views.

Views whose data a mode does not have (wall latency, per-edge delay,
faults) are left out until the data arrives: the sink sends the blueprint
again when it changes (``Layout``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .certificate import Certificate
from .scenario import Scenario

TIMELINE = "sim_time"
WALL_TIMELINE = "wall_time"       # emulations: when the monitor had the row (UNIX time)
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
BLACK, RED, GREY = (0, 0, 0), (200, 0, 0), (150, 150, 150)
ENVELOPE = RED                    # both envelope edges; e_i itself is blue
FLEET = 20                        # above this many followers: the fleet layout
FLEET_SERIES_RATE = 10.0          # above FLEET: an emulation's per-follower series, Hz at most
WORST = 3                         # worst followers shown by name in the fleet layout
INSET = 5.0                       # the insets' final seconds, as in the paper's figures
STATS = ("max", "p95", "median")
STAT_COLORS = {"max": RED, "p95": PALETTE[1], "median": PALETTE[0]}
# legends on the right: the transients are on the left, and the final seconds they may
# cover are in the inset beside
RIGHT = rrb.PlotLegend(corner=rrb.Corner2D.RightTop)
RIGHT_LOW = rrb.PlotLegend(corner=rrb.Corner2D.RightBottom)


def color(k: int):
    return PALETTE[k % len(PALETTE)]


def highlighted_follower(sc: Scenario) -> int:
    """The follower whose envelope gets its own view: 4 as in the paper's
    figure when it exists, else the last follower."""
    return 4 if 4 in sc.graph.ids else sc.graph.ids[-1]


def is_fleet(sc: Scenario) -> bool:
    return len(sc.graph.ids) > FLEET


def node_name(q: int) -> str:
    return "leader 0" if q == 0 else f"follower {q}"


@dataclass
class Layout:
    """What the default blueprint shows; ``changed`` when a view must be
    added (data of a new kind arrived) or the worst followers changed."""

    latency: bool = False
    delay: bool = False
    faults: bool = False
    worst: tuple[int, ...] = ()
    worst_values: dict[int, float] = field(default_factory=dict)

    def key(self) -> tuple:
        return self.latency, self.delay, self.faults, self.worst


def _time_axis(sc: Scenario):
    """The full range with 3 % to spare on the right, so the last tick's
    label (30 s for the paper) is not clipped."""
    return rrb.TimeAxis(view_range=rrb.TimeRange(
        start=rrb.TimeRangeBoundary.absolute(seconds=-0.01 * sc.horizon),
        end=rrb.TimeRangeBoundary.absolute(seconds=1.03 * sc.horizon)))


def _last(sc: Scenario):
    """A fixed visible range: the final INSET seconds (the paper's insets)."""
    start = max(0.0, sc.horizon - INSET)
    return dict(time_ranges=[rrb.VisibleTimeRange(
        TIMELINE, start=rrb.TimeRangeBoundary.absolute(seconds=start),
        end=rrb.TimeRangeBoundary.absolute(seconds=sc.horizon))],
        axis_x=rrb.TimeAxis(view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seconds=start),
            end=rrb.TimeRangeBoundary.absolute(seconds=sc.horizon + 0.03 * INSET))))


def _series(sc, origin: str, name: str, inset: bool = False, contents=None, legend=RIGHT):
    kw = dict(origin=origin, name=name, plot_legend=legend)
    if contents is not None:
        kw["contents"] = contents
    if inset:
        kw.update(_last(sc))
        kw["name"] = f"final {INSET:g} s: {name}"
    else:
        kw["axis_x"] = _time_axis(sc)
    return rrb.TimeSeriesView(**kw)


def _pair(sc, origin: str, name: str, contents=None, legend=RIGHT):
    """A full-range view and its inset, 2:1."""
    return rrb.Horizontal(_series(sc, origin, name, contents=contents, legend=legend),
                          _series(sc, origin, name, True, contents, rrb.PlotLegend(visible=False)),
                          column_shares=[2, 1])


def _texts():
    return rrb.Tabs(rrb.TextDocumentView(origin="/certificate", name="Certificate"),
                    rrb.TextDocumentView(origin="/scenario", name="Scenario"))


def _network_views(sc, lay: Layout) -> list:
    views = []
    if lay.delay:
        views.append(_series(sc, "/delay", "Delay per edge [ms simulated]"))
    if lay.latency:
        views.append(_series(sc, "/latency", "Reception latency [ms wall]"))
    if lay.faults:
        views.append(rrb.TextLogView(origin="/faults", name="Faults"))
    return views


def _leader_views(sc):
    return [_series(sc, "/leader_error", "||z - 1 z0||", contents=["+ /leader_error/norm"]),
            _series(sc, "/leader_error", "eq:leader_result bound (own axis)",
                    contents=["+ /leader_error/**", "- /leader_error/norm"])]


def blueprint(sc: Scenario, lay: Layout | None = None) -> rrb.Blueprint:
    lay = lay or Layout()
    rows = _fleet_rows(sc, lay) if is_fleet(sc) else _paper_rows(sc, lay)
    # the side panels collapsed (a click opens them): the figures get the width
    return rrb.Blueprint(rrb.Vertical(*rows), rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))


def _paper_rows(sc: Scenario, lay: Layout) -> list:
    f = highlighted_follower(sc)
    return [
        # no legend over the states: their colours are the raster's rows, named beside
        rrb.Horizontal(_series(sc, "/states", "States z_0 (black), z_i in the raster's colours",
                               legend=rrb.PlotLegend(visible=False)),
                       _series(sc, "/events", "Broadcasts per node (row q: node q)"),
                       rrb.GraphView(origin="/graph", name="Graph (leader 0)"),
                       column_shares=[2, 2, 1]),
        rrb.Horizontal(_pair(sc, "/inputs", "Inputs u_i"),
                       _pair(sc, "/normalized", "Max normalized errors, bound 1")),
        rrb.Horizontal(_pair(sc, f"/envelope/follower_{f}", f"e_{f} and +-(rho+Delta+s)"),
                       _pair(sc, "/correction", "Correction terms s_i")),
        rrb.Horizontal(*_leader_views(sc), *_network_views(sc, lay), _texts()),
    ]


def _fleet_rows(sc: Scenario, lay: Layout) -> list:
    n = len(sc.graph.ids)
    worst = [_series(sc, f"/envelope/follower_{i}",
                     f"Worst {k + 1}: follower {i}, max |e|/(rho+Delta+s) = "
                     f"{lay.worst_values.get(i, float('nan')):.3g}")
             for k, i in enumerate(lay.worst)]
    if not worst:
        worst = [rrb.TextDocumentView(origin="/fleet/worst", name="Worst followers")]
    return [
        rrb.Horizontal(_pair(sc, "/fleet/continuous_norm",
                             f"|e_i|/(rho_i+Delta_i+s_i) over {n} followers", legend=RIGHT_LOW),
                       _pair(sc, "/fleet/sampled_norm", "|ehat_i|/(rho_i+s_i) over followers",
                             legend=RIGHT_LOW)),
        rrb.Horizontal(_series(sc, "/fleet/s_ratio", "s_i / sbar_i over followers", legend=RIGHT_LOW),
                       rrb.TensorView(origin="/fleet/broadcast_heatmap", view_fit="fill",
                                      name=f"Broadcasts per second: node (row) x time ({sc.horizon / 100:g} s bins)"),
                       rrb.BarChartView(origin="/fleet/broadcast_rate",
                                        name="Broadcasts per second per node (x: node id)"),
                       *_leader_views(sc)),
        rrb.Horizontal(*worst),
        rrb.Horizontal(*_network_views(sc, lay), _texts(),
                       _series(sc, "/states/leader", "Leader state z_0")),
    ]


# -- static styles: colours and legend names, logged once ---------------------------------

def style_rows(sc: Scenario) -> list[tuple[str, type, dict]]:
    """The series' static styles: (entity, archetype, {field: its one value})
    for viewer.log_static."""
    rows: list[tuple[str, type, dict]] = []

    def add(entity: str, archetype: type, **fields) -> None:
        rows.append((entity, archetype, fields))
    lines, points = rr.SeriesLines, rr.SeriesPoints
    ids = sc.graph.ids
    fleet = is_fleet(sc)
    add("states/leader", lines, colors=BLACK, names="z_0 (leader)", widths=2.0)
    add("normalized/sampled_max", lines, colors=color(0), names="max_i |ehat_i|/(rho_i+s_i)")
    add("normalized/continuous_max", lines, colors=color(1),
        names="max_i |e_i|/(rho_i+Delta_i+s_i)")
    add("normalized/bound", lines, colors=RED, names="bound 1")
    add("leader_error/norm", lines, colors=color(0), names="||z - 1 z0||")
    add("leader_error/bound", lines, colors=RED, names="eq:leader_result bound")
    add("latency/reception_ms", points, colors=color(2), names="latency [ms wall]",
        marker_sizes=1.5)
    for k, i in enumerate(ids):
        c = color(k)
        add(f"states/follower_{i}", lines, colors=c, names=f"z_{i}")
        add(f"inputs/follower_{i}", lines, colors=c, names=f"u_{i}")
        add(f"correction/follower_{i}", lines, colors=c, names=f"s_{i}")
        add(f"envelope/follower_{i}/e", lines, colors=PALETTE[0], names=f"e_{i}", widths=1.5)
        add(f"envelope/follower_{i}/ehat", lines, colors=GREY, names=f"ehat_{i}")
        add(f"envelope/follower_{i}/upper", lines, colors=ENVELOPE,
            names=f"+(rho_{i}+Delta_{i}+s_{i})")
        add(f"envelope/follower_{i}/lower", lines, colors=ENVELOPE,
            names=f"-(rho_{i}+Delta_{i}+s_{i})")
        add(f"events/node_{i}", points, colors=c, names=f"row {i}: follower {i}",
            marker_sizes=1.0 if fleet else 2.0)
    add("events/node_0", points, colors=BLACK, names="row 0: leader", marker_sizes=2.0)
    for k, (q, i, _) in enumerate(sc.graph.edges):
        add(delay_entity(q, i), points, colors=color(k), names=f"{q}->{i}", marker_sizes=1.5)
    if fleet:
        for kind in ("continuous_norm", "sampled_norm", "s_ratio"):
            for stat in STATS:
                add(f"fleet/{kind}/{stat}", lines, colors=STAT_COLORS[stat],
                    names=f"{stat} over followers")
        for kind in ("continuous_norm", "sampled_norm"):
            add(f"fleet/{kind}/bound", lines, colors=BLACK, names="bound 1")
        add("fleet/s_ratio/bound", lines, colors=BLACK, names="thm:main: 1")
    return rows


def fleet_stats(x):
    """Max, p95 and median over followers (axis 0) of an (N, T) array, NaN
    left out (np.nanpercentile works column by column: only the columns
    with a NaN go through it)."""
    x = np.asarray(x, float)
    p95, med = np.percentile(x, [95, 50], axis=0)
    nan = np.isnan(x).any(axis=0)
    if nan.any():
        p95[nan], med[nan] = np.nanpercentile(x[:, nan], [95, 50], axis=0)
    return np.nanmax(x, axis=0), p95, med


def log_rates(rec, bins, width: float, horizon: float) -> None:
    """Broadcasts per second: ``bins`` (node x time bin counts, bins of
    ``width`` s) as a heat map, and per node over the run as a bar chart."""
    rec.log("fleet/broadcast_heatmap", rr.Tensor(bins / width, dim_names=["node", "time bin"]),
            static=True)
    rec.log("fleet/broadcast_rate", rr.BarChart(bins.sum(axis=1) / horizon), static=True)


def worst_text(worst: list[tuple[int, float]]) -> str:
    """/fleet/worst: the worst followers and their largest normalized error."""
    return "\n".join(["| follower | max_t abs(e_i)/(rho_i+Delta_i+s_i) |", "|---|---|",
                      *(f"| {i} | {v:.6g} |" for i, v in worst)])


def delay_entity(q: int, i: int) -> str:
    return f"delay/edge_{q}_{i}"


# -- the scenario: a text document and the graph -------------------------------------------

def log_scenario(rec: rr.RecordingStream, sc: Scenario, cert: Certificate) -> None:
    rec.log("scenario", rr.TextDocument(scenario_text(sc, cert), media_type=rr.MediaType.MARKDOWN),
            static=True)
    ids = [0, *sc.graph.ids]
    pos = graph_positions(sc)
    rec.log("graph", rr.GraphNodes([str(q) for q in ids], labels=[str(q) for q in ids],
                                   positions=[pos[q] for q in ids],
                                   colors=[BLACK, *(color(k) for k in range(len(sc.graph.ids)))]),
            rr.GraphEdges([(str(q), str(i)) for q, i, _ in sc.graph.edges], graph_type="directed"),
            static=True)


def graph_positions(sc: Scenario) -> dict[int, tuple[float, float]]:
    """Nodes by depth from the leader (rows, as the paper's figure draws the
    tree), spread evenly along each row."""
    depth = {0: 0}
    frontier = [0]
    while frontier:
        nxt = []
        for q in frontier:
            for i in sc.graph.out_neighbours(q):
                if i not in depth:
                    depth[i] = depth[q] + 1
                    nxt.append(i)
        frontier = nxt
    rows: dict[int, list[int]] = {}
    for q in [0, *sc.graph.ids]:
        rows.setdefault(depth.get(q, max(depth.values()) + 1), []).append(q)
    width = max(len(r) for r in rows.values())
    pos = {}
    for d, row in rows.items():
        for k, q in enumerate(row):
            pos[q] = ((k + 0.5) * width / len(row) * 60.0, d * 80.0)
    return pos


def _g(x: float) -> str:
    return f"{x:.6g}"


def scenario_text(sc: Scenario, cert: Certificate) -> str:
    """/scenario: the resolved scenario (after --set) and its certificate's
    ideal constants, as markdown."""
    lead = sc.leader
    lines = [f"# Scenario `{sc.name}`", "", f"File: `{sc.source}`. Horizon {_g(sc.horizon)} s, "
             f"{len(sc.graph.ids)} followers, {len(sc.graph.edges)} edges.", "",
             f"Leader: z_0(t) = `{lead.text}`, c_0 = {_g(sc.leader_threshold)}, bounds "
             f"[{_g(lead.z_min)}, {_g(lead.z_max)}], rate bound {_g(lead.max_rate)}.", "",
             "| follower | z_i(0) | rho_i(0) | rho_inf | decay | gain | theta | c_i | in-neighbours "
             "(weight) | Delta_i | sbar_i |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    sbar = {f.id: f.sbar for f in cert.followers}
    for f in sc.followers:
        nb = ", ".join(f"{q} ({_g(w)})" for q, w in sc.graph.in_weights(f.id).items())
        lines.append(f"| {f.id} | {_g(f.z0)} | {_g(f.rho0)} | {_g(f.rho_inf)} | {_g(f.decay)} | "
                     f"{_g(f.gain)} | {_g(f.theta)} | {_g(f.threshold)} | {nb} | "
                     f"{_g(sc.delta[f.id])} | {_g(sbar.get(f.id, float('nan')))} |")
    return "\n".join(lines) + "\n"


def certificate_text(sc: Scenario, cert: Certificate, nets: dict) -> str:
    """/certificate: the constants the envelopes use (markdown)."""
    kind = "network-aware (" + ", ".join(nets) + ")" if nets else "ideal network"
    lines = [f"# Certificate: {kind}", "",
             f"Scenario `{sc.name}`. Ideal envelope +-(rho_i + Delta_i + s_i), "
             "s_i <= sbar_i (thm:main, instantaneous lossless network)."]
    ideal = ["", "| follower | Delta_i | sbar_i |", "|---|---|---|",
             *(f"| {f.id} | {_g(f.delta)} | {_g(f.sbar)} |" for f in cert.followers)]
    if not nets:
        lines += ["", "No network budget: the envelopes are the ideal ones.", *ideal]
        return "\n".join(lines) + "\n"
    for source, net in nets.items():
        if net is None:
            lines += ["", f"## Network-aware: {source} network", "",
                      "No delay, jitter or loss after t = 0 (a zero budget): the network-aware "
                      "constants are the ideal ones.", *ideal]
            continue
        b = net.budget
        lines += ["", f"## Network-aware: {source} network (docs/network.md)", "",
                  f"Envelope +-(rho_i + Delta_i^net + s_i). Budget per edge (D = {_g(b.delay)} s, "
                  f"J = {_g(b.jitter)} s, L = {b.losses} where none is given for the edge):", "",
                  "| edge | D [s] | J [s] | L |", "|---|---|---|---|"]
        on = dict(reversed(b.edges))              # b.on(q, i) by lookup (it scans every edge)
        for q, i, _ in sc.graph.edges:
            e = on.get((q, i), b)
            lines.append(f"| {q}->{i} | {_g(e.delay)} | {_g(e.jitter)} | {e.losses} |")
        lines += ["", "| follower | Delta_i | Delta_i^net | sbar_i | sbar_i^net "
                  "| rho_i^inf+Delta_i^net+sbar_i^net | h_i D_z |", "|---|---|---|---|---|---|---|"]
        for f, n in zip(cert.followers, net.followers):
            lines.append(f"| {f.id} | {_g(f.delta)} | {_g(n.delta_net)} | {_g(f.sbar)} | "
                         f"{_g(n.sbar_net)} | {_g(n.envelope_inf)} | {_g(n.ebar)} |")
        lines += ["", "Where rho_i^inf + Delta_i^net + sbar_i^net >= h_i D_z the network-aware "
                  "bound says no more than eq:ehat_bound (|e_i| <= h_i D_z) already does."]
        margin = "none" if net.delay_margin is None else _g(net.delay_margin) + " s"
        lines += ["", f"Delay margin: {margin}."]
    return "\n".join(lines) + "\n"


def views(bp: rrb.Blueprint) -> list:
    """Every view of a blueprint, depth first (containers opened)."""
    out, stack = [], [bp.root_container]
    while stack:
        c = stack.pop(0)
        if isinstance(c, rrb.Container):
            stack[:0] = c.contents
        else:
            out.append(c)
    return out
