"""``ppcnet plot``: the paper's five figures as PNG, from a trace (.npz),
a recording (.rrd) or a run's folder, plus a broadcast raster and, for
emulations, the reception latency. matplotlib is the optional extra
``ppcnet[plot]``, imported only here and only when plotting.

Figures (file names are the paper's labels):
  fig_follower_states.png              z_0 and z_i (fig:follower_states)
  fig_agent_inputs.png                 u_i, inset: the final 5 s (fig:agent_inputs)
  fig_normalized_performance.png       max_i |ehat_i|/(rho_i+s_i), max_i |e_i|/(rho_i+Delta_i+s_i),
                                       the bound 1; inset (fig:normalized_performance)
  fig_prescribed_error_follower_<i>.png  e_i and +-(rho_i+Delta_i+s_i); inset
                                       (fig:prescribed_error_follower_4)
  fig_correction_states.png            s_i; inset (fig:correction_states)
  broadcasts.png                       one row per node, a tick per broadcast (a heat map of
                                       broadcasts per second above 40 nodes)
  latency.png                          emulations with wall latency: per reception [ms wall]

``save_run_trace(path, monitor, mode)`` writes an emulation's telemetry grid
as the same .npz as ``simulate --trace`` (for ``run``/``launch --trace``).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

INSET = 5.0
MANY = 20          # above this many followers: no per-follower legend, thin lines
RASTER_MAX = 40    # above this many nodes: the raster becomes a heat map


class PlotError(Exception):
    """A bad input to plot: one line."""


@dataclass
class Figures:
    """What the figures need, on one time grid (rows follow ``ids``)."""

    name: str
    mode: str
    t: np.ndarray
    ids: list[int]
    z0: np.ndarray
    z: np.ndarray
    u: np.ndarray
    e: np.ndarray
    envelope: np.ndarray            # rho_i + Delta_i + s_i
    s: np.ndarray
    sampled_max: np.ndarray
    continuous_max: np.ndarray
    bcast_t: np.ndarray
    bcast_node: np.ndarray
    latency: tuple[np.ndarray, np.ndarray] | None = None      # (t sim, ms wall)


# -- inputs ---------------------------------------------------------------------------------

def load(path: str | Path, scenario=None) -> Figures:
    """A run folder (its trace.npz, else its recording.rrd), an .npz or an
    .rrd. ``scenario`` (a Scenario) gives Delta_i to an .npz that lacks it."""
    p = Path(path)
    if p.is_dir():
        for name in ("trace.npz", "recording.rrd"):
            if (p / name).is_file():
                return load(p / name, scenario)
        raise PlotError(f"{p}: no trace.npz or recording.rrd in this folder")
    if not p.is_file():
        raise PlotError(f"{p}: no such file or folder")
    if p.suffix == ".npz":
        return _from_npz(p, scenario)
    if p.suffix == ".rrd":
        return _from_rrd(p)
    raise PlotError(f"{p}: must be a run folder, a .npz trace or a .rrd recording")


def _from_npz(p: Path, scenario) -> Figures:
    try:
        d = np.load(p, allow_pickle=False)
        keys = set(d.files)
    except (OSError, ValueError) as exc:
        raise PlotError(f"{p}: not a ppcnet trace ({exc})") from None
    need = {"t", "ids", "z0", "z", "s", "ehat", "e", "u", "rho", "bcast_t", "bcast_node"}
    if not need <= keys:
        raise PlotError(f"{p}: not a ppcnet trace (missing {', '.join(sorted(need - keys))})")
    ids = [int(i) for i in d["ids"]]
    if "delta" in keys:
        delta = d["delta"]
    elif scenario is not None:
        if list(scenario.graph.ids) != ids:
            raise PlotError(f"{p}: the trace's followers {ids} are not the scenario's")
        delta = np.array([scenario.delta[i] for i in ids])
    else:
        raise PlotError(f"{p}: the trace has no Delta_i; give the scenario it was made from "
                        "(--scenario FILE, with its --set overrides)")
    rho, s = d["rho"], d["s"]
    delta = np.asarray(delta, float)[:, None]
    env = rho + delta + s
    lat = (d["recv_t"], d["recv_latency_ms"]) if "recv_t" in keys and d["recv_t"].size else None
    return Figures(str(d["scenario"]) if "scenario" in keys else p.stem,
                   str(d["mode"]) if "mode" in keys else "", d["t"], ids, d["z0"], d["z"], d["u"],
                   d["e"], env, s, np.max(np.abs(d["ehat"]) / (rho + s), axis=0),
                   np.max(np.abs(d["e"]) / env, axis=0), d["bcast_t"], d["bcast_node"], lat)


def _from_rrd(p: Path) -> Figures:
    from .recording import read_rrd, recording_name
    try:
        series = read_rrd(p)
        name = recording_name(p) or p.stem
    except Exception as exc:            # noqa: BLE001 - rerun raises its own types
        raise PlotError(f"{p}: cannot read the recording ({exc})") from None
    if "/states/leader" not in series:
        raise PlotError(f"{p}: not a ppcnet recording (no /states/leader)")
    t, z0 = series["/states/leader"]
    ids = sorted(int(e.rsplit("_", 1)[1]) for e in series if e.startswith("/states/follower_"))

    def rows(fmt):
        out = np.full((len(ids), t.size), np.nan)
        for k, i in enumerate(ids):
            ti, v = series.get(fmt.format(i), (np.array([]), np.array([])))
            # a recording holds each grid instant once: place by time
            idx = np.searchsorted(t, ti)
            ok = (idx < t.size) & np.isclose(t[np.minimum(idx, t.size - 1)], ti, rtol=0, atol=1e-9)
            out[k, idx[ok]] = v[ok]
        return out

    bt, bn = [], []
    for e, (ti, _) in series.items():
        if e.startswith("/events/node_"):
            bt.append(ti)
            bn.append(np.full(ti.size, int(e.rsplit("_", 1)[1])))
    lat = series.get("/latency/reception_ms")
    mode, _, scen = name.partition(" · ")
    return Figures(scen or name, mode if scen else "", t, ids, z0, rows("/states/follower_{}"),
                   rows("/inputs/follower_{}"), rows("/envelope/follower_{}/e"),
                   rows("/envelope/follower_{}/upper"), rows("/correction/follower_{}"),
                   _on(t, series.get("/normalized/sampled_max")),
                   _on(t, series.get("/normalized/continuous_max")),
                   np.concatenate(bt) if bt else np.array([]),
                   np.concatenate(bn) if bn else np.array([], int), lat)


def _on(t, tv):
    if tv is None:
        return np.full(t.size, np.nan)
    out = np.full(t.size, np.nan)
    idx = np.clip(np.searchsorted(t, tv[0]), 0, t.size - 1)
    out[idx] = tv[1]
    return out


def save_run_trace(path, monitor, mode: str) -> None:
    """An emulation's trace: the monitor's telemetry grid (the instants every
    node reported), its broadcasts and aggregate updates, with the arrays of
    ``simulate --trace`` (trace.save_npz), plus delta and sbar per follower
    and the receptions' wall latency (recv_t, recv_latency_ms)."""
    from .metrics import signals
    from .trace import Trace, save_npz
    smp, _ = monitor.samples()
    trace = Trace(monitor.sc, mode, broadcasts=list(monitor.broadcasts), updates=monitor.updates())
    buf = io.BytesIO()
    save_npz(buf, trace, smp, signals(monitor.sc, smp))
    buf.seek(0)
    arrays = dict(np.load(buf, allow_pickle=False))
    recs = [r for r in monitor.receptions if np.isfinite(r.latency_wall)]
    arrays.update(delta=np.array([monitor.sc.delta[i] for i in monitor.sc.graph.ids]),
                  sbar=np.array([f.sbar for f in monitor.cert.followers]),
                  recv_t=np.array([r.t for r in recs], float),
                  recv_latency_ms=np.array([r.latency_wall * 1e3 for r in recs], float))
    with open(path, "wb") as f:            # this name (numpy would append .npz to another)
        np.savez_compressed(f, **arrays)


# -- figures ----------------------------------------------------------------------------------

def _plt():
    try:
        import matplotlib
    except ImportError:
        raise PlotError("ppcnet plot needs matplotlib: install ppcnet[plot] "
                        "(pip install 'ppcnet[plot]')") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _colors(n):
    import matplotlib as mpl
    cyc = mpl.rcParams["axes.prop_cycle"].by_key()["color"]
    return [cyc[k % len(cyc)] for k in range(n)]


def _inset(ax, t, lines, horizon, loc="upper right", ylim=None):
    """The final INSET s of ``lines`` [(y, kwargs)] in an inset axes."""
    sel = t >= horizon - INSET
    if sel.sum() < 2:
        return None
    ins = ax.inset_axes([0.55, 0.5, 0.42, 0.42] if loc == "upper right" else [0.55, 0.08, 0.42, 0.42])
    for y, kw in lines:
        ins.plot(t[sel], y[sel], **{**kw, "label": None})
    ins.set_xlim(t[sel][0], t[sel][-1])
    if ylim is not None:
        ins.set_ylim(*ylim)
    ins.tick_params(labelsize=7)
    ins.set_title(f"final {INSET:g} s", fontsize=8, pad=2)
    ins.grid(alpha=0.3)
    ax.indicate_inset_zoom(ins, edgecolor="0.5", alpha=0.6)
    return ins


def _legend(ax, n):
    if n <= MANY:
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)


def _finish(fig, ax, fd: Figures, title: str, ylabel: str, out: Path) -> Path:
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_xlim(fd.t[0], fd.t[-1])
    ax.grid(alpha=0.3)
    ax.set_title(f"{title}\n{fd.name}{' (' + fd.mode + ')' if fd.mode else ''}", fontsize=10)
    fig.savefig(out, dpi=130, bbox_inches="tight")
    import matplotlib.pyplot as plt
    plt.close(fig)
    return out


def _per_follower(fd: Figures, y: np.ndarray, sym: str, lead=None):
    n = len(fd.ids)
    lw = 1.0 if n <= MANY else 0.4
    alpha = 1.0 if n <= MANY else 0.5
    lines = []
    if lead is not None:
        lines.append((lead, dict(color="k", lw=1.8, label=f"{sym}_0 (leader)")))
    for k, (i, c) in enumerate(zip(fd.ids, _colors(n))):
        lines.append((y[k], dict(color=c, lw=lw, alpha=alpha, label=f"{sym}_{i}")))
    return lines


def figures(fd: Figures, out_dir: str | Path, follower: int | None = None) -> list[Path]:
    """Write every figure into ``out_dir``; returns the paths."""
    plt = _plt()
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PlotError(f"{out}: cannot create the folder ({exc.strerror or exc})") from None
    f = follower if follower is not None else (4 if 4 in fd.ids else fd.ids[-1])
    if f not in fd.ids:
        raise PlotError(f"ppcnet: --follower must be a follower of {fd.name}, "
                        f"{fd.ids[0]}..{fd.ids[-1]} (got {f})")
    horizon, t, n = fd.t[-1], fd.t, len(fd.ids)
    paths = []

    def new():
        return plt.subplots(figsize=(7.5, 3.6))

    # fig:follower_states
    fig, ax = new()
    for y, kw in _per_follower(fd, fd.z, "z", fd.z0)[1:] + _per_follower(fd, fd.z, "z", fd.z0)[:1]:
        ax.plot(t, y, **kw)
    _legend(ax, n)
    paths.append(_finish(fig, ax, fd, "Leader and follower states (fig:follower_states)", "z",
                         out / "fig_follower_states.png"))
    # fig:agent_inputs
    fig, ax = new()
    lines = _per_follower(fd, fd.u, "u")
    for y, kw in lines:
        ax.plot(t, y, **kw)
    _inset(ax, t, lines, horizon)
    _legend(ax, n)
    paths.append(_finish(fig, ax, fd, "Follower inputs u_i (fig:agent_inputs)", "u_i",
                         out / "fig_agent_inputs.png"))
    # fig:normalized_performance
    fig, ax = new()
    lines = [(fd.sampled_max, dict(color="C0", lw=1.0,
                                   label=r"$\max_i |\hat e_i|/(\rho_i+s_i)$")),
             (fd.continuous_max, dict(color="C1", lw=1.0,
                                      label=r"$\max_i |e_i|/(\rho_i+\Delta_i+s_i)$")),
             (np.ones(t.size), dict(color="r", lw=1.2, ls="--", label="bound 1"))]
    for y, kw in lines:
        ax.plot(t, y, **kw)
    top = float(np.nanmax([np.nanmax(fd.sampled_max), np.nanmax(fd.continuous_max), 0.0]))
    ax.set_ylim(0, 1.1 if top <= 1.05 else 1.05 * top)     # a violation is shown, not clipped
    _inset(ax, t, lines, horizon)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
    paths.append(_finish(fig, ax, fd, "Max normalized errors (fig:normalized_performance)",
                         "normalized error", out / "fig_normalized_performance.png"))
    # fig:prescribed_error_follower_4
    k = fd.ids.index(f)
    fig, ax = new()
    lines = [(fd.e[k], dict(color="C0", lw=1.2, label=f"$e_{{{f}}}$")),
             (fd.envelope[k], dict(color="C3", lw=0.8,
                                   label=rf"$\pm(\rho_{{{f}}}+\Delta_{{{f}}}+s_{{{f}}})$")),
             (-fd.envelope[k], dict(color="C3", lw=0.8, label=None))]
    for y, kw in lines:
        ax.plot(t, y, **kw)
    _inset(ax, t, lines, horizon, loc="lower right" if fd.e[k][0] > 0 else "upper right")
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
    paths.append(_finish(fig, ax, fd, f"Neighbourhood error of follower {f} and its envelope "
                         "(fig:prescribed_error_follower_4)", f"e_{f}",
                         out / f"fig_prescribed_error_follower_{f}.png"))
    # fig:correction_states
    fig, ax = new()
    lines = _per_follower(fd, fd.s, "s")
    for y, kw in lines:
        ax.plot(t, y, **kw)
    _inset(ax, t, lines, horizon)
    _legend(ax, n)
    paths.append(_finish(fig, ax, fd, "Correction terms s_i (fig:correction_states)", "s_i",
                         out / "fig_correction_states.png"))
    paths.append(_raster(plt, fd, out))
    if fd.latency is not None:
        paths.append(_latency(plt, fd, out))
    return paths


def _raster(plt, fd: Figures, out: Path) -> Path:
    nodes = [0, *fd.ids]
    row = {q: r for r, q in enumerate(nodes)}
    if len(nodes) <= RASTER_MAX:
        fig, ax = plt.subplots(figsize=(7.5, 0.6 + 0.28 * len(nodes)))
        cols = ["k", *_colors(len(fd.ids))]
        ax.eventplot([fd.bcast_t[fd.bcast_node == q] for q in nodes], lineoffsets=range(len(nodes)),
                     linelengths=0.7, linewidths=0.5, colors=cols)
        ax.set_yticks(range(len(nodes)), ["leader 0", *(f"follower {i}" for i in fd.ids)])
        ax.invert_yaxis()
        counts = [int(np.sum((fd.bcast_node == q) & (fd.bcast_t > 0))) for q in nodes]
        ax2 = ax.twinx()
        ax2.set_ylim(ax.get_ylim())
        ax2.set_yticks(range(len(nodes)), [str(c) for c in counts], fontsize=7)
        ax2.set_ylabel("broadcasts after t = 0", fontsize=8)
        ylabel = ""
    else:
        bins = np.arange(0.0, fd.t[-1] + 1.0, 1.0 if fd.t[-1] <= 100 else fd.t[-1] / 100)
        img = np.zeros((len(nodes), bins.size - 1))
        for q in nodes:
            img[row[q]] = np.histogram(fd.bcast_t[fd.bcast_node == q], bins)[0] / np.diff(bins)
        fig, ax = plt.subplots(figsize=(7.5, 4.5))
        im = ax.imshow(img, aspect="auto", interpolation="nearest", cmap="viridis",
                       extent=(bins[0], bins[-1], len(nodes) - 0.5, -0.5))
        fig.colorbar(im, ax=ax, label="broadcasts per second")
        ylabel = "node (0: leader)"
    return _finish(fig, ax, fd, "Broadcasts per node", ylabel, out / "broadcasts.png")


def _latency(plt, fd: Figures, out: Path) -> Path:
    t, ms = fd.latency
    fig, (ax, axh) = plt.subplots(1, 2, figsize=(9, 3.4), gridspec_kw={"width_ratios": [3, 1]})
    ax.plot(t, ms, ".", ms=1.5, color="C2")
    p50, p99 = np.percentile(ms, [50, 99])
    axh.hist(ms, bins=60, orientation="horizontal", color="C2")
    for v, lab in ((p50, "p50"), (p99, "p99")):
        axh.axhline(v, color="k", lw=0.8, ls="--")
        axh.text(axh.get_xlim()[1], v, f" {lab} {v:.3g} ms", fontsize=7, va="bottom", ha="right")
    axh.set_xlabel("receptions")
    axh.set_ylim(ax.get_ylim())
    return _finish(fig, ax, fd, "Reception latency [ms wall]", "latency [ms wall]",
                   out / "latency.png")
