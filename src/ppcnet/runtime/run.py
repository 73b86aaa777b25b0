"""``ppcnet run``: all agents plus the monitor in one process, over Zenoh on
the scaled wall clock (runtime/wall.py), or over the memory transport on the
virtual clock (runtime/virtual.py)."""

from __future__ import annotations

import asyncio
import gc
import signal
import sys
import threading
import time
from collections import Counter
from contextlib import contextmanager

from ..certificate import certify
from ..flow import StepError
from ..keys import Keys
from ..options import RunOptions
from .agent import build_agents
from ..monitor import Monitor
from ..provenance import event_log_header
from .outputs import MemoryOutputs, RunError, RunOutputs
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
    """Run ``opts`` (checked first: RunError, nothing made) to its summary."""
    return emulation(opts)[0]


def emulation(opts: RunOptions) -> tuple[dict, Monitor]:
    """Run ``opts``: its summary and the Monitor that holds the run's signals.
    A wall-clock run needs a thread without a running event loop (see
    emulation_async)."""
    run = _Run(opts)
    with run.guard():
        stats = run.virtual() if opts.clock == "virtual" else run.wall_blocking()
        summary = run.summarize(stats)
    return run.outputs.finish(summary), run.monitor


async def emulation_async(opts: RunOptions) -> tuple[dict, Monitor]:
    """emulation() from inside a running event loop (Jupyter's): the wall
    clock runs on that loop (its own SIGINT handling left alone), the
    virtual clock in a worker thread."""
    run = _Run(opts)
    with run.guard():
        if opts.clock == "virtual":
            stats = await asyncio.to_thread(run.virtual)
        else:
            stats = await run.wall(signals=False)
        summary = run.summarize(stats)
    return run.outputs.finish(summary), run.monitor


class _Run:
    """One run of ``ppcnet run`` (or of the Python API): constructed once every
    check has passed (outputs, --serve, the Zenoh session) with its outputs
    open; then a driver (virtual, wall), summarize, and the outputs' finish."""

    def __init__(self, opts: RunOptions):
        sc = self.sc = opts.scenario
        self.opts = opts
        cert = self.cert = certify(sc)
        # every check before anything is made: outputs, --serve, the Zenoh session
        if opts.outputs is None:          # in memory (the Python API without out=)
            outputs = self.outputs = MemoryOutputs(sc, cert, opts.run_name, opts.telemetry_rate)
        else:
            outputs = self.outputs = RunOutputs(sc, cert, opts.run_name, opts.outputs,
                                                opts.telemetry_rate)
        self.transport = None
        if opts.clock != "virtual":
            from ..transport.zenoh import TransportError, ZenohTransport, make_config
            z = opts.zenoh
            try:
                # one process needs no listening endpoint: nothing outside can connect
                # unless --listen (or a config file) asks for it
                listen = z.listen if z.listen is not None or z.config else []
                self.transport = ZenohTransport(make_config(listen, z.connect, z.config))
            except TransportError as exc:
                raise RunError(str(exc)) from None
        try:
            self.monitor = outputs.open(event_log_header(sc, opts.overrides, opts.injected,
                                                         opts.telemetry_rate, opts.clock))
        except BaseException:
            if self.transport is not None:
                self.transport.close()
            raise
        self.run_name = outputs.run_name
        self.period = 1.0 / opts.telemetry_rate
        self.latency = opts.injected.latency_model()
        self.keys = Keys(self.run_name)
        self.progress = Progress(sc.horizon, opts.progress)
        self.agents: dict = {}
        self.mode = "virtual" if opts.clock == "virtual" else "inprocess"

    @contextmanager
    def guard(self):
        """Around the driver: the transport and the outputs closed whatever
        happens; a run that could not be computed (StepError) leaves nothing."""
        failed = None
        try:
            yield
        except StepError as exc:
            failed = exc
        finally:
            if self.transport is not None:
                self.transport.close()
            self.outputs.close()
        if failed is not None:      # nothing to audit: the run could not be computed
            self.outputs.discard()
            raise RunError(f"{self.sc.source}: {failed}") from None

    def virtual(self) -> dict:
        from .virtual import run_virtual
        opts = self.opts
        self.agents = build_agents(self.sc, self.latency, self.period,
                                   lookahead=opts.lookahead or 0.02, telemetry_wake_every=0,
                                   cert=self.cert)
        stats = run_virtual(self.agents, self.keys, self.monitor, injections=opts.injections,
                            progress=self.progress)
        stats["complete"] = True
        return stats

    def wall_blocking(self) -> dict:
        """The wall clock on a loop of its own (run_precise); the collector's
        freeze it makes is undone after (a caller's own freeze is kept)."""
        from .wall import run_precise
        frozen = gc.get_freeze_count()
        # asyncio's remove_signal_handler leaves SIGINT at default_int_handler, whatever it
        # was before (SIG_IGN in a background job, say): put back what the caller had
        handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return run_precise(self.wall(signals=True, freeze=True))
        finally:
            if not frozen:
                gc.unfreeze()
            if threading.current_thread() is threading.main_thread():
                for s, h in handlers.items():
                    if h is not None:
                        signal.signal(s, h)

    async def wall(self, signals: bool, freeze: bool = False) -> dict:
        """The wall-clock run on the running loop; ``freeze``: the agents,
        once built, go to the collector's permanent generation too
        (wall.freeze_heap; wall_blocking undoes it after)."""
        from .scheduler import telemetry_batch
        from .wall import freeze_heap, run_inprocess
        opts = self.opts
        # simulated look-ahead worth about 50 ms of wall time
        lookahead = opts.lookahead or 0.05 * opts.time_scale
        # telemetry goes out in batches of 10 instants (0.1 simulated s at 100 Hz), more
        # in a large fleet (scheduler.telemetry_batch)
        self.agents = build_agents(self.sc, self.latency, self.period, lookahead=lookahead,
                                   telemetry_wake_every=telemetry_batch(len(self.sc.graph.ids) + 1),
                                   cert=self.cert)
        if freeze:
            freeze_heap()
        old_interval = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL)
        try:
            stop = asyncio.Event()
            if signals:
                install_stop(asyncio.get_running_loop(), stop)
            if self.monitor.sink is not None:
                self.monitor.sink.start_background()
            return await run_inprocess(self.agents, self.keys, self.transport, opts.time_scale,
                                       self.monitor, progress=self.progress, stop=stop)
        finally:
            sys.setswitchinterval(old_interval)

    def summarize(self, stats: dict) -> dict:
        self.progress.done()
        extra: dict = {"run": self.run_name, "injected": self.opts.injected.summary()}
        summary = _summary(self.mode, self.agents, self.monitor, stats, extra,
                           self.opts.time_scale, self.opts.budget)
        self.outputs.record_network(summary)
        return summary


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
