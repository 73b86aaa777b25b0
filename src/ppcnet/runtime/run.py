"""``ppcnet run``: all agents plus the monitor in one process, over Zenoh on
the scaled wall clock, or over the memory transport on the virtual clock."""

from __future__ import annotations

import asyncio
import json
import math
import os
import secrets
import signal
import socket
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from ..certificate import certify
from ..flow import StepError
from ..monitor import LineWriter, Monitor
from ..scenario import Scenario
from ..transport.latency import LatencyModel, LinkModel
from ..keys import Keys
from .agent import build_agents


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


def default_run_name(scenario_name: str) -> str:
    """<scenario>-<timestamp>-<4 hex digits>: two runs of one scenario started
    in the same second get different names (and folders, and key scopes)."""
    return f"{scenario_name}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(2)}"


class Outputs:
    """The output files of one command.

    ``check()`` makes sure each can be written without creating anything;
    ``make()``, called once every other check has passed, creates the run's
    folder and claims the files that default into it (created exclusively:
    an earlier run's outputs are refused, never overwritten); ``discard()``
    removes what ``make()`` and the command made (never a file or folder that
    existed before ``check()``), for a command that fails before its results
    exist. A file named explicitly (--json, --log, --rrd, --trace) is
    overwritten, as asked.

    With ``name`` (a generated run name, see default_run_name) and no
    ``out_dir``, the folder is runs/<name>, created with
    mkdir(exist_ok=False); on a collision the name is drawn again.
    """

    def __init__(self, explicit: tuple[str | None, ...], out_dir: Path | None = None,
                 defaults: tuple[str, ...] = (), name: str | None = None,
                 new_name=None):
        self.explicit = explicit
        self.fixed_dir = out_dir
        self.defaults = defaults
        self.name = name
        self._new_name = new_name       # draws another name on a collision (generated names)
        self._existed: dict[str, bool] = {}
        self._made_dirs: list[Path] = []
        self._made_files: list[str] = []

    @property
    def out_dir(self) -> Path | None:
        if self.fixed_dir is not None:
            return self.fixed_dir
        return None if self.name is None else Path("runs") / self.name

    @property
    def paths(self) -> tuple[str | None, ...]:
        """Each output: the explicit path, else its default file in out_dir."""
        out = self.out_dir
        return tuple(p if p is not None or out is None else str(out / d)
                     for p, d in zip(self.explicit, self.defaults + (None,) * len(self.explicit)))

    def _claimed(self) -> list[str]:
        return [p for p, e in zip(self.paths, self.explicit) if e is None and p is not None]

    def check(self) -> "Outputs":
        """RunError (one line naming the path) for an output that cannot be
        written or that would overwrite an earlier run's; creates nothing."""
        claimed = set(self._claimed())
        redraw = self._new_name is not None and self.fixed_dir is None
        for p in self.paths:
            if p in (None, "-"):
                continue
            self._existed[p] = os.path.lexists(p)
            if p in claimed and self._existed[p] and redraw:
                continue            # a generated name that is taken: make() draws another
            if p in claimed and self._existed[p]:
                raise _taken(p)
            _check_writable(p)
        return self

    def make(self) -> tuple[str | None, ...]:
        """Create the folder(s) and claim the default files; the paths."""
        if self._new_name is not None and self.fixed_dir is None:
            while True:                 # runs/<name>, new: another name if taken meanwhile
                try:
                    self._mkdirs(self.out_dir, exclusive=True)
                    break
                except _Collision:
                    self.name = self._new_name()
        for folder in dict.fromkeys(Path(p).parent for p in self.paths if p not in (None, "-")):
            self._mkdirs(folder, exclusive=False)
        for p in self._claimed():
            try:
                with open(p, "x"):
                    pass
            except FileExistsError:
                self.discard()
                raise _taken(p) from None
            except OSError as exc:
                self.discard()
                raise RunError(f"{p}: cannot write: {exc.strerror or exc}") from None
            self._made_files.append(p)
        return self.paths

    def _mkdirs(self, folder: Path, exclusive: bool) -> None:
        """Make ``folder`` and its missing parents, remembering which were
        made here; exclusive: _Collision if ``folder`` exists already."""
        missing = []
        d = folder
        while str(d) not in ("", ".") and not d.exists():
            missing.append(d)
            d = d.parent
        if exclusive and not missing:
            raise _Collision()
        for d in reversed(missing):
            try:
                d.mkdir()
            except FileExistsError:
                if exclusive and d == folder:
                    raise _Collision() from None
                continue            # made meanwhile by someone else: not ours
            except OSError as exc:
                self.discard()
                raise RunError(f"{folder}: cannot create: {exc.strerror or exc}") from None
            self._made_dirs.append(d)

    def discard(self) -> None:
        """Remove what this command made: the files that did not exist at
        check() and the folders make() created (when empty)."""
        for p in self.paths:
            if p in (None, "-") or self._existed.get(p, True) and p not in self._made_files:
                continue
            try:
                os.remove(p)
            except OSError:
                pass
        for d in reversed(self._made_dirs):
            try:
                d.rmdir()
            except OSError:
                pass
        self._made_dirs.clear()
        self._made_files.clear()


class _Collision(Exception):
    pass


def _taken(p: str) -> RunError:
    """The error for a default output file that an earlier run left."""
    return RunError(f"{os.path.dirname(p) or '.'}: already holds a run's outputs "
                    f"({os.path.basename(p)}); choose another --out or --run-name")


def _check_writable(p: str) -> None:
    """RunError unless ``p`` can be created or overwritten (its nearest
    existing ancestor a writable folder); nothing is created."""
    if os.path.isdir(p):
        raise RunError(f"{p}: cannot write: is a folder")
    d = os.path.dirname(os.path.abspath(p))
    while not os.path.lexists(d):
        d = os.path.dirname(d)
    if not os.path.isdir(d):
        raise RunError(f"{p}: cannot write: {_shown(p, d)} is not a folder")
    if d != os.path.dirname(os.path.abspath(p)):     # its folder is still to be made
        if not os.access(d, os.W_OK | os.X_OK):
            raise RunError(f"{p}: cannot write: Permission denied")
        return
    try:                      # its folder exists: try it (a new file is removed again)
        existed = os.path.lexists(p)
        with open(p, "a"):
            pass
        if not existed:
            os.remove(p)
    except OSError as exc:
        raise RunError(f"{p}: cannot write: {exc.strerror or exc}") from None


def _shown(p: str, ancestor: str) -> str:
    """``ancestor`` (absolute) as a prefix of ``p`` as the user wrote it."""
    rel = p
    while rel and os.path.abspath(rel) != ancestor:
        rel = os.path.dirname(rel)
    return rel or ancestor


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


def run_outputs(scenario_name: str, run_name: str | None, out_dir: Path | None,
                explicit: tuple[str | None, str | None, str | None]) -> Outputs:
    """The summary, event log and recording of a run (explicit paths, else
    OUTPUT_FILES in out_dir, default runs/<run name>), checked (RunError)
    but not made yet: see Outputs."""
    if run_name is None:
        def draw() -> str:
            return default_run_name(scenario_name)
        outputs = Outputs(explicit, out_dir, OUTPUT_FILES, name=draw(), new_name=draw)
    else:
        outputs = Outputs(explicit, out_dir, OUTPUT_FILES, name=run_name)
    return outputs.check()


def execute(opts: RunOptions) -> dict:
    sc = opts.scenario
    cert = certify(sc)
    # every check before anything is made: outputs, --serve, the Zenoh session
    outputs = run_outputs(sc.name, opts.run_name, opts.out_dir,
                          (opts.json_path, opts.log_path, opts.rrd_path))
    opts.serve_port = serve_port(opts.serve_port)
    transport = None
    if opts.clock != "virtual":
        from ..transport.zenoh import TransportError, ZenohTransport, make_config
        try:
            # one process needs no listening endpoint: nothing outside can connect
            # unless --listen (or a config file) asks for it
            listen = opts.listen if opts.listen is not None or opts.zenoh_config else []
            transport = ZenohTransport(make_config(listen, opts.connect, opts.zenoh_config))
        except TransportError as exc:
            raise RunError(str(exc)) from None

    from ..viewer import RerunSink
    log = None
    try:
        json_path, log_path, rrd_path = outputs.make()
        run_name = opts.run_name or outputs.name
        try:
            log = LineWriter(log_path)
        except OSError as exc:
            raise RunError(f"{log_path}: cannot write: {exc.strerror}") from None
        try:
            sink = RerunSink(sc, cert, rrd=rrd_path, serve_port=opts.serve_port, spawn=opts.spawn,
                             recording_id=run_name, telemetry_rate=opts.telemetry_rate)
        except (RuntimeError, ValueError) as exc:
            raise RunError(str(exc)) from None
    except BaseException:
        if log is not None:
            log.close()
        if transport is not None:
            transport.close()
        outputs.discard()
        raise
    if sink.url:
        print(f"live viewer: rerun --connect {sink.url}", flush=True)
    period = 1.0 / opts.telemetry_rate
    latency = LatencyModel(opts.link, dict(opts.edge_links), seed=opts.seed)
    monitor = Monitor(sc, cert, period, sink=sink, log=log)
    keys = Keys(run_name)
    progress = Progress(sc.horizon, opts.progress)
    extra: dict = {"run": run_name,
                   "injected": injected_summary(opts.link, opts.edge_links, opts.seed)}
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
            from .inprocess import run_precise
            # simulated look-ahead worth about 50 ms of wall time
            lookahead = opts.lookahead or 0.05 * opts.time_scale
            # telemetry goes out in batches of 10 instants (0.1 simulated s at 100 Hz)
            agents = build_agents(sc, latency, period, lookahead=lookahead,
                                  telemetry_wake_every=10)
            # Zenoh callbacks need the GIL promptly: ask the busy loop to yield it sooner
            old_interval = sys.getswitchinterval()
            sys.setswitchinterval(5e-4)
            try:
                stats = run_precise(_run_wall(agents, keys, transport, opts.time_scale, monitor,
                                              progress, sink))
            finally:
                sys.setswitchinterval(old_interval)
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
        for key, row in summary["edges"].items():      # injected loss, apart from what is missing
            q, i = map(int, key.split("->"))
            row["lost_injected"] = int(agents[i].lost_injected_from.get(q, 0))
        if "lag" in stats:
            summary["lag"] = stats["lag"]
            summary["latency_sim"] = {k: None if v is None else v * opts.time_scale
                                      for k, v in summary["latency"].items()}
        if mode == "virtual":
            summary["latency"] = {"p50": None, "p99": None, "max": None}
            summary["lag"] = {"p99": None, "max": None}
    except StepError as exc:
        failed = exc
    finally:
        if transport is not None:
            transport.close()
        sink.close()
        log.close()
    if failed is not None:      # nothing to audit: the run could not be computed
        outputs.discard()
        raise RunError(f"{sc.source}: {failed}") from None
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
