"""``ppcnet run``: all agents plus the monitor in one process, over Zenoh on
the scaled wall clock (runtime/wall.py), or over the memory transport on the
virtual clock (runtime/virtual.py)."""

from __future__ import annotations

import asyncio
import sys
import time
from collections import Counter

from ..certificate import certify
from ..flow import StepError
from ..keys import Keys
from ..options import RunOptions
from .agent import build_agents
from .outputs import RunError, RunOutputs, event_log_header
from .wall import SWITCH_INTERVAL, install_stop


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
    # every check before anything is made: outputs, --serve, the Zenoh session
    outputs = RunOutputs(sc, cert, opts.run_name, opts.outputs, opts.telemetry_rate)
    transport = None
    if opts.clock != "virtual":
        from ..transport.zenoh import TransportError, ZenohTransport, make_config
        z = opts.zenoh
        try:
            # one process needs no listening endpoint: nothing outside can connect
            # unless --listen (or a config file) asks for it
            listen = z.listen if z.listen is not None or z.config else []
            transport = ZenohTransport(make_config(listen, z.connect, z.config))
        except TransportError as exc:
            raise RunError(str(exc)) from None
    try:
        monitor = outputs.open(event_log_header(sc, opts.overrides, opts.injected,
                                                opts.telemetry_rate, opts.clock))
    except BaseException:
        if transport is not None:
            transport.close()
        raise
    run_name = outputs.run_name
    period = 1.0 / opts.telemetry_rate
    latency = opts.injected.latency_model()
    keys = Keys(run_name)
    progress = Progress(sc.horizon, opts.progress)
    extra: dict = {"run": run_name, "injected": opts.injected.summary()}
    failed = None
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
            from .wall import run_precise
            # simulated look-ahead worth about 50 ms of wall time
            lookahead = opts.lookahead or 0.05 * opts.time_scale
            # telemetry goes out in batches of 10 instants (0.1 simulated s at 100 Hz)
            agents = build_agents(sc, latency, period, lookahead=lookahead,
                                  telemetry_wake_every=10)
            old_interval = sys.getswitchinterval()
            sys.setswitchinterval(SWITCH_INTERVAL)
            try:
                stats = run_precise(_run_wall(agents, keys, transport, opts.time_scale, monitor,
                                              progress))
            finally:
                sys.setswitchinterval(old_interval)
            mode = "inprocess"
        progress.done()
        summary = _summary(mode, agents, monitor, stats, extra, opts.time_scale, opts.budget)
        outputs.record_network(summary)
    except StepError as exc:
        failed = exc
    finally:
        if transport is not None:
            transport.close()
        outputs.close()
    if failed is not None:      # nothing to audit: the run could not be computed
        outputs.discard()
        raise RunError(f"{sc.source}: {failed}") from None
    return outputs.finish(summary)


def _summary(mode: str, agents: dict, monitor, stats: dict, extra: dict, time_scale: float,
             budget=None) -> dict:
    """The monitor's summary of the run, with what only the agents know:
    dropped packets, samples in flight and lost by the injected loss per
    edge, broken barriers, and (wall clock) the lag."""
    dropped = Counter()
    for a in agents.values():
        dropped.update(a.dropped)
    in_flight = {q: a.in_flight() for q, a in agents.items()}
    for q, a in agents.items():          # broken barriers the agents recovered from
        monitor.add_faults(q, a.faults())
    extra.update({"complete": stats["complete"], "t_reached": stats["t_reached"],
                  "dropped_packets": dict(dropped),
                  "lost_injected": sum(a.lost_injected for a in agents.values())})
    summary = monitor.summary(mode, stats["wall_time"], extra, in_flight=in_flight, budget=budget)
    for key, row in summary["edges"].items():      # injected loss, apart from what is missing
        q, i = map(int, key.split("->"))
        row["lost_injected"] = int(agents[i].lost_injected_from.get(q, 0))
    if "lag" in stats:
        summary["lag"] = stats["lag"]
        summary["latency_sim"] = {k: None if v is None else v * time_scale
                                  for k, v in summary["latency"].items()}
    if mode == "virtual":
        summary["latency"] = {"p50": None, "p99": None, "max": None}
        summary["lag"] = {"p99": None, "max": None}
    return summary


async def _run_wall(agents, keys, transport, scale, monitor, progress):
    from .wall import run_inprocess
    stop = asyncio.Event()
    install_stop(asyncio.get_running_loop(), stop)
    monitor.sink.start_background()
    return await run_inprocess(agents, keys, transport, scale, monitor, progress=progress,
                               stop=stop)
