"""``ppcnet run``: all agents plus the monitor in one process, over Zenoh on
the scaled wall clock, or over the memory transport on the virtual clock."""

from __future__ import annotations

import asyncio
import json
import math
import signal
import socket
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from ..certificate import certify
from ..monitor import LineWriter, Monitor, OutputError, prepare_outputs
from ..scenario import Scenario
from ..transport.latency import LatencyModel, LinkModel
from .agent import Keys, build_agents


@dataclass
class RunOptions:
    scenario: Scenario
    clock: str = "wall"                 # "wall" or "virtual"
    time_scale: float = 1.0
    link: LinkModel = field(default_factory=LinkModel)
    edge_links: dict = field(default_factory=dict)    # (from, to) -> LinkModel
    seed: int = 0
    telemetry_rate: float = 100.0       # per simulated second
    out_dir: Path | None = None         # default runs/<name>-<timestamp>
    json_path: str | None = None
    log_path: str | None = None
    rrd_path: str | None = None
    serve_port: int | None = None
    spawn: bool = False
    run_name: str | None = None
    listen: list[str] | None = None
    connect: list[str] | None = None
    zenoh_config: str | None = None
    progress: bool = True
    lookahead: float | None = None      # simulated seconds of look-ahead integration
    injections: list = field(default_factory=list)   # virtual clock only: (t, key, payload)


class RunError(RuntimeError):
    """A run that cannot start: one line, exit 2."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def check_port(port: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            raise RunError(f"--serve {port}: port already in use on 127.0.0.1") from None


OUTPUT_FILES = ("summary.json", "events.jsonl", "recording.rrd")


def output_paths(out_dir: Path, json_path: str | None, log_path: str | None,
                 rrd_path: str | None) -> tuple[str, str, str]:
    """The summary, event log and recording of a run (the given paths, else
    OUTPUT_FILES in out_dir), each checked writable before anything starts."""
    paths = tuple(p or str(out_dir / name)
                  for p, name in zip((json_path, log_path, rrd_path), OUTPUT_FILES))
    try:
        prepare_outputs(paths)
    except OutputError as exc:
        raise RunError(str(exc)) from None
    return paths


def serve_port(port: int | None) -> int | None:
    """--serve: None (no live server), 0 (a free port, chosen here) or a port
    that must be free on 127.0.0.1 (RunError otherwise)."""
    if port == 0:
        return free_port()
    if port is not None:
        check_port(port)
    return port


class Progress:
    """A progress bar on simulated time, on stderr when it is a terminal."""

    def __init__(self, horizon: float, enabled: bool):
        self.horizon = horizon
        self.enabled = enabled and sys.stderr.isatty()
        self._last = 0.0

    def __call__(self, t: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.1 and t < self.horizon:
            return
        self._last = now
        frac = min(1.0, t / self.horizon)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r  [{bar:<30}] {t:7.2f} / {self.horizon:g} s simulated")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def execute(opts: RunOptions) -> dict:
    sc = opts.scenario
    cert = certify(sc)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_name = opts.run_name or f"{sc.name}-{stamp}"
    out_dir = opts.out_dir or Path("runs") / run_name
    json_path, log_path, rrd_path = output_paths(out_dir, opts.json_path, opts.log_path,
                                                 opts.rrd_path)
    opts.serve_port = serve_port(opts.serve_port)

    from ..viewer import RerunSink
    try:
        log = LineWriter(log_path)
    except OSError as exc:
        raise RunError(f"{log_path}: cannot write: {exc.strerror}") from None
    try:
        sink = RerunSink(sc, cert, rrd=rrd_path, serve_port=opts.serve_port, spawn=opts.spawn,
                         recording_id=run_name, telemetry_rate=opts.telemetry_rate)
    except (RuntimeError, ValueError) as exc:
        log.close()
        raise RunError(str(exc)) from None
    if sink.url:
        print(f"live viewer: rerun --connect {sink.url}", flush=True)
    period = 1.0 / opts.telemetry_rate
    latency = LatencyModel(opts.link, dict(opts.edge_links), seed=opts.seed)
    monitor = Monitor(sc, cert, period, sink=sink, log=log)
    keys = Keys(run_name)
    progress = Progress(sc.horizon, opts.progress)
    extra: dict = {"run": run_name,
                   "injected": injected_summary(opts.link, opts.edge_links, opts.seed)}
    try:
        if opts.clock == "virtual":
            from .virtual import run_virtual
            agents = build_agents(sc, latency, period, lookahead=opts.lookahead or 0.02,
                                  telemetry_wake_every=0)
            stats = run_virtual(agents, keys, monitor, injections=opts.injections,
                                progress=progress)
            stats["complete"] = True
            mode = "virtual"
        else:
            from ..transport.zenoh import TransportError, ZenohTransport, make_config
            from .inprocess import run_precise
            # simulated look-ahead worth about 50 ms of wall time
            lookahead = opts.lookahead or 0.05 * opts.time_scale
            # telemetry goes out in batches of 10 instants (0.1 simulated s at 100 Hz)
            agents = build_agents(sc, latency, period, lookahead=lookahead,
                                  telemetry_wake_every=10)
            try:
                transport = ZenohTransport(make_config(opts.listen, opts.connect, opts.zenoh_config))
            except TransportError as exc:
                raise RunError(str(exc)) from None
            # Zenoh callbacks need the GIL promptly: ask the busy loop to yield it sooner
            old_interval = sys.getswitchinterval()
            sys.setswitchinterval(5e-4)
            try:
                stats = run_precise(_run_wall(agents, keys, transport, opts.time_scale, monitor,
                                              progress, sink))
            finally:
                sys.setswitchinterval(old_interval)
                transport.close()
            mode = "inprocess"
        progress.done()
        dropped = Counter()
        for a in agents.values():
            dropped.update(a.dropped)
        in_flight = {q: a.in_flight() for q, a in agents.items()}
        for q, a in agents.items():          # broken barriers the agents recovered from
            monitor.add_faults(q, a.faults())
        extra.update({"complete": stats["complete"], "t_reached": stats["t_reached"],
                      "dropped_packets": dict(dropped),
                      "lost_injected": sum(a.lost_injected for a in agents.values())})
        summary = monitor.summary(mode, stats["wall_time"], extra, in_flight=in_flight)
        if "lag" in stats:
            summary["lag"] = stats["lag"]
            summary["latency_sim"] = {k: None if v is None else v * opts.time_scale
                                      for k, v in summary["latency"].items()}
        if mode == "virtual":
            summary["latency"] = {"p50": None, "p99": None, "max": None}
            summary["lag"] = {"p99": None, "max": None}
    finally:
        sink.close()
        log.close()
    text = json.dumps(_clean(summary), indent=2) + "\n"
    if json_path == "-":
        sys.stdout.write(text)
    else:
        Path(json_path).write_text(text)
    summary["_paths"] = {"summary": json_path, "events": log_path, "rrd": rrd_path}
    return summary


async def _run_wall(agents, keys, transport, scale, monitor, progress, sink):
    from .inprocess import run_inprocess
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):  # pragma: no cover - not main thread
            pass

    sink.start_background()
    return await run_inprocess(agents, keys, transport, scale, monitor, progress=progress,
                               stop=stop)


def injected_summary(link, edge_links: dict, seed: int) -> dict:
    """The summary's "injected": the global link model, the seed and, when
    there are any, the per-edge models as "from->to": [delay, jitter, loss]."""
    out = {"delay": link.delay, "jitter": link.jitter, "loss": link.loss, "seed": seed}
    if edge_links:
        out["edges"] = {f"{q}->{i}": [m.delay, m.jitter, m.loss]
                        for (q, i), m in sorted(edge_links.items())}
    return out


def _clean(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x
