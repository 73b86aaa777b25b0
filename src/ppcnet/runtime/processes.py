"""One OS process per node, a monitor process, and the launcher.

Topology (``ppcnet launch``): the launcher opens a Zenoh session in router
mode on ``tcp/127.0.0.1:<free port>``; the monitor and every agent are
clients of it (clients are routed by a router; peers would need gossip).
The launcher writes per-run credentials and an access-control list
(security.write_secure_configs, as ``ppcnet secure`` does) into a private
temporary folder, deleted at the end: a session without credentials cannot
connect, and each participant may publish only on its own keys; a read-only
``watcher`` credential is printed for observers. Across hosts the same works
with ``ppcnet router`` (or any zenohd) and ``--connect tcp/HOST:PORT`` or
``ppcnet secure``'s files.

Start: every process subscribes to ``ppcnet/<run>/ctl/start`` before it
declares its liveliness token ``ppcnet/<run>/alive/<node>`` (the monitor's is
``alive/monitor``), then asks the ``ctl/start`` queryable (a get with
``?who=<node>``, asked again until answered). The launcher (or ``ppcnet
start``) declares that queryable (StartBarrier), waits for all tokens, then
fixes the start message: the common epoch as UNIX time, a little in the
future, and the time scale. It answers every held query with it and
publishes it once. Each process maps it onto its own monotonic clock; nobody
integrates before it. Agents that see no start within ``start_timeout`` exit
with a message. At the horizon each agent publishes ``ctl/done/<node>`` with
its counters (sent, dropped per reason, samples held past the horizon, lag)
and exits; the monitor finishes when every node is done or lost. The keys
and payloads are specified in docs/wire.md.

Faults: the monitor's liveliness subscriber sees a token vanish (a killed
process: within milliseconds; a stopped one: at lease expiry, 1 s with the
lease set here) and records the outage; the others go on holding the lost
node's last sample. ``ppcnet agent --rejoin`` asks the monitor (queryable
``ppcnet/<run>/state/<node>``) for the node's last telemetry and restarts
from it. SIGINT/SIGTERM stop every process cleanly; the monitor then writes
its outputs with ``"complete": false``.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from ..certificate import certify
from ..clock import ScaledWallClock
from ..messages import ENCODING_JSON
from ..monitor import MAX_LISTED_FAULTS, LineWriter, Monitor
from ..node import FollowerCore
from ..reference import law_of
from ..scenario import Scenario
from ..security import write_secure_configs
from ..transport.latency import LatencyModel, LinkModel
from ..transport.zenoh import TransportError, ZenohTransport, make_config
from ..keys import Keys
from .agent import Agent, build_agents
from .inprocess import AgentTask, lag_stats, lag_summary, on_loop, run_precise
from .run import RunError, _clean, free_port, injected_summary, run_outputs, serve_port

#: liveliness lease (ms): how soon a stopped process is noticed
LEASE_MS = 1000
#: the start epoch lies this far in the future when announced (s)
START_MARGIN = 0.5
#: a process's get on ctl/start waits this long (s) for an answer, then asks again
FETCH_TIMEOUT = 5.0
#: ... and asks again this soon (s) when no queryable answered at all
FETCH_RETRY = 0.1
#: a vanished token becomes a fault when no done message of its node follows
#: within this many wall seconds (the two travel on different keys)
LOSS_SETTLE = 0.3
#: at the end, the longest wait (wall s) for samples and records still in transit
DRAIN_TIMEOUT = 10.0
#: the interpreter's GIL switch interval in agent processes (default 5 ms)
SWITCH_INTERVAL = 5e-4


class ProcessError(RuntimeError):
    """One line, exit 2."""


def session_config(connect: list[str] | None, listen: list[str] | None,
                   zenoh_config: str | None, mode: str | None = None) -> zenoh.Config:
    """Client of a router when --connect is given, else a peer on 127.0.0.1;
    the lease is shortened so that a stalled process is noticed in ~1 s."""
    if mode is None:
        mode = "client" if connect and not zenoh_config else "peer"
    try:
        cfg = make_config(listen, connect, zenoh_config, mode=mode)
    except TransportError as exc:
        raise ProcessError(str(exc)) from None
    if not zenoh_config:
        cfg.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    return cfg


def open_transport(cfg: zenoh.Config) -> ZenohTransport:
    try:
        return ZenohTransport(cfg)
    except TransportError as exc:
        raise ProcessError(str(exc).splitlines()[0]) from None


def epoch_to_monotonic(epoch_unix: float) -> float:
    return time.monotonic() + (epoch_unix - time.time())


class Start:
    """Waits for the start message (thread-safe: set from a Zenoh thread).

    Two ways in, the first one wins: the message published on ``ctl/start``
    (subscribed to before the liveliness token), and ``fetch``, a get on the
    queryable that the launcher or ``ppcnet start`` declares on ``ctl/start``
    (a StartBarrier), asked again until answered: a process whose
    subscription reached the router too late for the publication is
    answered by the queryable, which holds a query made before the start is
    known and answers it when it is."""

    def __init__(self, loop: asyncio.AbstractEventLoop):
        self.loop = loop
        self.future: asyncio.Future = loop.create_future()
        self._have = threading.Event()
        self._cancel = zenoh.CancellationToken()
        self._thread: threading.Thread | None = None

    def on_sample(self, key: str, payload: bytes, wall: float) -> None:
        try:
            msg = json.loads(payload)
            epoch, scale = float(msg["epoch_unix"]), float(msg["time_scale"])
        except (ValueError, KeyError, TypeError):
            return
        if not (math.isfinite(epoch) and math.isfinite(scale) and scale > 0):
            return                 # a malformed start message: wait for a valid one
        self._have.set()
        self.loop.call_soon_threadsafe(self._set, (epoch, scale))

    def _set(self, value) -> None:
        if not self.future.done():
            self.future.set_result(value)

    def fetch(self, session: zenoh.Session, key: str, who) -> None:
        """Ask the ``ctl/start`` queryable (``?who=<who>``) from a thread until
        it answers, the message arrives, or close()."""
        def ask() -> None:
            while not (self._have.is_set() or self._cancel.is_cancelled):
                try:
                    for reply in session.get(f"{key}?who={who}", timeout=FETCH_TIMEOUT,
                                             cancellation_token=self._cancel):
                        if reply.ok is not None:
                            self.on_sample(key, reply.ok.payload.to_bytes(), 0.0)
                except Exception:  # noqa: BLE001 - the session is closing
                    return
                # no queryable yet (the get ends at once) or no answer in time: ask again
                self._have.wait(FETCH_RETRY)
        self._thread = threading.Thread(target=ask, name="ppcnet-start-fetch", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._cancel.cancel()
        if self._thread is not None:
            self._thread.join(2.0)


def _control(loop, transport: ZenohTransport, keys: Keys) -> tuple[asyncio.Event, "Start"]:
    """The stop event (SIGINT, SIGTERM or ctl/stop) and the start barrier."""
    stop = asyncio.Event()
    _install_stop(loop, stop)
    transport.subscribe(keys.ctl("stop"), on_loop(loop, lambda k, p, w: stop.set()))
    start = Start(loop)
    transport.subscribe(keys.ctl("start"), start.on_sample)
    return stop, start


def _install_stop(loop, stop: asyncio.Event) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):  # pragma: no cover
            pass


# -- one agent ------------------------------------------------------------------------

@dataclass
class AgentOptions:
    scenario: Scenario
    node: int
    run: str
    connect: list[str] | None = None
    listen: list[str] | None = None
    zenoh_config: str | None = None
    link: LinkModel = field(default_factory=LinkModel)
    seed: int = 0
    telemetry_rate: float = 100.0
    start_timeout: float = 30.0
    rejoin: bool = False
    edge_links: dict = field(default_factory=dict)     # (from, to) -> LinkModel, over `link`


def agent_main(opts: AgentOptions) -> int:
    sc = opts.scenario
    if opts.node != 0 and opts.node not in sc.follower:
        raise ProcessError(f"--node {opts.node}: no such node in {sc.source} "
                           f"(nodes: 0, {', '.join(map(str, sc.graph.ids))})")
    if opts.rejoin and opts.node == 0:
        raise ProcessError("--rejoin: only a follower can rejoin (the leader's state is z_0(t))")
    transport = open_transport(session_config(opts.connect, opts.listen, opts.zenoh_config))
    # Zenoh callbacks need the GIL promptly: ask a busy loop to yield it sooner
    sys.setswitchinterval(SWITCH_INTERVAL)
    try:
        return run_precise(_agent(opts, transport))
    finally:
        transport.close()


async def _agent(opts: AgentOptions, transport: ZenohTransport) -> int:
    sc, node = opts.scenario, opts.node
    keys = Keys(opts.run)
    loop = asyncio.get_running_loop()
    stop, start = _control(loop, transport, keys)
    period = 1.0 / opts.telemetry_rate
    latency = LatencyModel(opts.link, dict(opts.edge_links), seed=opts.seed)
    rejoined = None
    if opts.rejoin:
        state = _query_state(transport, keys, node, opts.start_timeout)
        try:
            epoch, scale = float(state["epoch_unix"]), float(state["time_scale"])
            if not (math.isfinite(epoch) and math.isfinite(scale) and scale > 0):
                raise ValueError("epoch or time scale")
            agent, rejoined = _rejoining_agent(
                sc, node, latency, period, state, ScaledWallClock(scale, epoch_to_monotonic(epoch)).now())
        except (KeyError, ValueError, TypeError, ArithmeticError) as exc:
            raise ProcessError(f"--rejoin: the state the monitor of run '{keys.run}' gave for node "
                               f"{node} is malformed ({type(exc).__name__}: {exc})") from None
    else:
        agent = build_agents(sc, latency, period, lookahead=0.05, nodes={node},
                             telemetry_wake_every=10)[node]
    clock = ScaledWallClock(1.0, epoch=math.inf)
    task = AgentTask(agent, keys, transport.put, clock)

    for q in agent.in_neighbours:
        transport.subscribe(keys.bcast(q), on_loop(loop, task.on_sample))
    # in-neighbours announce the end of their broadcasts with their last sequence
    # number (ctl/end/<q>); once each one's last sample is here, nothing is in
    # flight. (The marker may overtake the sample: another subscriber, another thread.)
    last_seq_of: dict[int, int] = {}

    def on_end(key, payload, wall):
        try:
            last_seq_of[keys.node_of(key)] = int(json.loads(payload)["seq"])
        except (ValueError, KeyError, TypeError):
            pass
    transport.subscribe(keys.ctl("end/*"), on_loop(loop, on_end))

    def all_in() -> bool:
        return all(q in last_seq_of and agent.last_seq(q) >= last_seq_of[q]
                   for q in agent.in_neighbours)
    token = transport.session.liveliness().declare_token(keys.alive(node))
    try:
        if opts.rejoin:
            clock.time_scale, clock.epoch = scale, epoch_to_monotonic(epoch)
        else:
            start.fetch(transport.session, keys.ctl("start"), node)
            waiter = asyncio.ensure_future(stop.wait())
            done, _ = await asyncio.wait({start.future, waiter}, timeout=opts.start_timeout,
                                         return_when=asyncio.FIRST_COMPLETED)
            waiter.cancel()
            if stop.is_set():
                return 130
            if start.future not in done:
                print(f"ppcnet agent {node}: no start from the launcher within "
                      f"{opts.start_timeout:g} s (run '{opts.run}'); is everyone connected?",
                      file=sys.stderr)
                return 2
            epoch, scale = start.future.result()
            clock.time_scale, clock.epoch = scale, epoch_to_monotonic(epoch)
        _set_lookahead(agent, 0.05 * clock.time_scale)
        runner = asyncio.ensure_future(task.run())
        stopper = asyncio.ensure_future(stop.wait())
        await asyncio.wait({runner, stopper}, return_when=asyncio.FIRST_COMPLETED)
        complete = runner.done() and not stop.is_set()
        runner.cancel()
        stopper.cancel()
        if runner.done() and not runner.cancelled() and runner.exception():
            raise runner.exception()
        transport.put(keys.ctl(f"end/{node}"), json.dumps({"seq": agent.core.seq}).encode())
        if complete:
            # samples still arriving from in-neighbours are counted as held past the horizon
            # (a condition; the deadline only bounds a wait for a crashed in-neighbour)
            deadline = time.monotonic() + DRAIN_TIMEOUT
            while not all_in() and time.monotonic() < deadline:
                await asyncio.sleep(0.005)
        task.outbox.flush()
        done_msg = {"node": node, "complete": complete, "sent": agent.sent,
                    "telemetry": agent.telemetry_rows, "records": agent.records,
                    "dropped": dict(agent.dropped),
                    "lost_injected": agent.lost_injected,
                    "in_flight": {str(q): n for q, n in agent.in_flight().items()},
                    "lag": lag_stats(np.array(task.lags)), "rejoined": rejoined,
                    "faults": agent.faults()[:MAX_LISTED_FAULTS],
                    "barrier_faults": len(agent.faults())}
        transport.put(keys.ctl(f"done/{node}"), json.dumps(_clean(done_msg)).encode())
        return 0 if complete else 130
    finally:
        start.close()
        token.undeclare()


def _set_lookahead(agent: Agent, lookahead: float) -> None:
    core = agent.core
    if isinstance(core, FollowerCore):
        core.lookahead = lookahead


def _query_state(transport: ZenohTransport, keys: Keys, node: int, timeout: float) -> dict:
    """Ask the monitor for ``node``'s last telemetry until it answers or
    ``timeout`` wall seconds pass. Each get waits 0.25 s at first, then twice
    as long each time up to 2 s: a query that goes unanswered (a session just
    opened) costs a quarter of a second, not the whole 2 s, while a monitor
    slow to answer is still given time."""
    deadline = time.monotonic() + timeout
    wait = 0.25
    while time.monotonic() < deadline:
        for reply in transport.session.get(keys.state(node), timeout=wait):
            try:
                return json.loads(reply.ok.payload.to_bytes())
            except Exception:  # noqa: BLE001 - an error reply; ask again
                continue
        wait = min(2.0, 2 * wait)
        time.sleep(0.1)
    raise ProcessError(f"--rejoin: no monitor of run '{keys.run}' answered for node {node} "
                       f"within {timeout:g} s")


def _rejoining_agent(sc: Scenario, node: int, latency, period, state: dict, now: float):
    """A follower resuming from its last published telemetry at simulated
    time ``now``: z as last reported, s decayed from it by eq:s_flow, the
    in-neighbours' last broadcasts as its held samples. If the barrier no
    longer holds there (the network moved on during the outage), the core
    starts with s raised until |xi| = 0.9 (performance.recovered_s, the
    recovery of every broken barrier), records the barrier fault, and the
    summary says so."""
    f = sc.follower[node]
    weights = sc.graph.in_weights(node)
    held = {q: float(state["held"][str(q)]) for q in weights}
    z, t_last = float(state["z"]), float(state["t"])
    s = float(state["s"]) * math.exp(-f.theta * max(0.0, now - t_last))
    core = FollowerCore(node, law_of(sc, node), f.threshold, sc.delta[node], weights, z, held,
                        sc.horizon, lookahead=0.05, t0=now, s0=s, seq0=int(state["seq"]) + 1)
    agent = Agent(sc, node, core, latency, period, telemetry_wake_every=10)
    agent.resume(now, {int(q): int(v) for q, v in state.get("last_seq", {}).items()})
    return agent, {"t": now, "from_t": t_last, "z": z, "s": core.flow.s_seg,
                   "s_raised_for_barrier": bool(core.faults)}


# -- the monitor ------------------------------------------------------------------------

def parse_done(payload: bytes, key_node: int | None, nodes) -> dict:
    """An agent's final report (ctl/done/<node>), checked field by field
    (raises ValueError, KeyError or TypeError): the monitor's summary is
    built from it, so a malformed or forged one must not reach it."""
    msg = json.loads(payload)
    if not isinstance(msg, dict):
        raise TypeError("not an object")

    def count(x) -> int:
        if isinstance(x, bool) or not isinstance(x, int) or x < 0:
            raise ValueError(f"not a count: {x!r}")
        return x

    def seconds(x) -> float | None:
        if x is None:
            return None
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ValueError(f"not a number: {x!r}")
        return float(x)

    node = count(msg["node"])
    if node != key_node or node not in nodes:
        raise ValueError(f"node {node} on the key of {key_node}")
    if not isinstance(msg["complete"], bool):
        raise TypeError("complete")
    lag = msg.get("lag") or {}
    if not isinstance(lag, dict):
        raise TypeError("lag")
    rejoined = msg.get("rejoined") or None
    if rejoined is not None and not isinstance(rejoined, dict):
        raise TypeError("rejoined")
    faults = msg.get("faults") or []
    if not isinstance(faults, list) or len(faults) > MAX_LISTED_FAULTS:
        raise TypeError("faults")
    faults = [barrier_fault(f, node) for f in faults]
    return {"node": node, "complete": msg["complete"],
            **{k: count(msg.get(k, 0)) for k in ("sent", "telemetry", "records", "lost_injected")},
            "faults": faults, "barrier_faults": max(count(msg.get("barrier_faults", 0)), len(faults)),
            "dropped": {str(r): count(n) for r, n in dict(msg.get("dropped", {})).items()},
            "in_flight": {str(int(q)): count(n) for q, n in dict(msg.get("in_flight", {})).items()},
            "lag": {"p99": seconds(lag.get("p99")), "max": seconds(lag.get("max"))},
            "rejoined": rejoined}


def barrier_fault(f, node: int) -> dict:
    """One barrier fault of a final report (node.BarrierFault.to_dict), checked."""
    if not isinstance(f, dict) or f.get("kind") != "barrier" or f.get("node") != node:
        raise ValueError(f"not a barrier fault of node {node}: {f!r}")
    if f.get("at") not in ("reception", "start"):
        raise ValueError(f"at: {f.get('at')!r}")
    out = {"kind": "barrier", "node": node}
    for k in ("t_sim", "xi", "ehat", "s", "s_raised"):
        x = f.get(k)
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ValueError(f"{k}: not a number: {x!r}")
        out[k] = float(x)
    out["at"] = f["at"]
    return out


class FaultBook:
    """The monitor's faults: lost and rejoined nodes, for the summary and the
    sink's ``/faults`` alike.

    A vanished liveliness token is a fault unless its node has finished: a
    token deleted after the node's done message is a normal end. The done
    message and the DELETE travel on different keys (other threads in the
    monitor) and may arrive in either order, so a loss is recorded only once
    it is known: when LOSS_SETTLE wall seconds pass without a done message
    (``schedule(delay, fn)``, e.g. loop.call_later), at ``finish()`` for a
    loss at or after the horizon, or when the node's token comes back."""

    def __init__(self, sink, horizon: float, done_msgs: dict, schedule):
        self.sink, self.horizon, self.done_msgs, self.schedule = sink, horizon, done_msgs, schedule
        self.faults: list[dict] = []
        self.lost: set[int] = set()           # gone and not (yet) back or done
        self._pending: dict[int, tuple[dict, object]] = {}

    def token_lost(self, node: int, t_sim: float, after_s: float, at_unix: float) -> None:
        if node in self.done_msgs:
            return                             # after its done message: a normal end
        self.lost.add(node)
        entry = {"node": node, "kind": "lost", "t_sim": t_sim, "detected_after_s": after_s,
                 "detected_at_unix": at_unix}
        at_end = t_sim >= self.horizon - 1e-9
        timer = None if at_end else self.schedule(LOSS_SETTLE, self._confirm, node)
        self._pending[node] = (entry, timer)

    def token_back(self, node: int, t_sim: float, at_unix: float) -> None:
        if node not in self.lost:
            return
        self._confirm(node)                    # back before the settle time: lost all the same
        self.lost.discard(node)
        self.faults.append({"node": node, "kind": "rejoined", "t_sim": t_sim,
                            "detected_after_s": 0.0, "detected_at_unix": at_unix})
        self.sink.fault(node, t_sim, "rejoined")

    def done(self, node: int) -> None:
        """Its done message arrived: a loss still pending was the node's end."""
        entry, timer = self._pending.pop(node, (None, None))
        if timer is not None:
            timer.cancel()

    def _confirm(self, node: int) -> None:
        entry, timer = self._pending.pop(node, (None, None))
        if timer is not None:
            timer.cancel()
        if entry is not None and node not in self.done_msgs:
            self.faults.append(entry)
            self.sink.fault(node, entry["t_sim"], "lost liveliness")

    def finish(self) -> None:
        """At the end: a loss still pending had no done message, a fault."""
        for node in sorted(self._pending):
            self._confirm(node)
        self.faults.sort(key=lambda f: (f["detected_at_unix"], f["node"]))


@dataclass
class MonitorOptions:
    scenario: Scenario
    run: str
    out_dir: Path
    json_path: str | None = None
    log_path: str | None = None
    rrd_path: str | None = None
    serve_port: int | None = None
    connect: list[str] | None = None
    listen: list[str] | None = None
    zenoh_config: str | None = None
    telemetry_rate: float = 100.0
    start_timeout: float = 60.0
    grace: float = 2.0          # wall seconds past the horizon to wait for lost nodes
    link: LinkModel = field(default_factory=LinkModel)   # what the agents inject (reported)
    seed: int = 0
    edge_links: dict = field(default_factory=dict)       # the same, per edge (reported)


def monitor_main(opts: MonitorOptions) -> dict:
    from ..viewer import RerunSink
    sc = opts.scenario
    cert = certify(sc)
    # every check (outputs, --serve, the Zenoh session) before the folder is made
    try:
        outputs = run_outputs(sc.name, opts.run, opts.out_dir,
                              (opts.json_path, opts.log_path, opts.rrd_path))
        opts.serve_port = serve_port(opts.serve_port)
    except RunError as exc:
        raise ProcessError(str(exc)) from None
    transport = open_transport(session_config(opts.connect, opts.listen, opts.zenoh_config))
    log = None
    try:
        json_path, log_path, rrd_path = outputs.make()
        log = LineWriter(log_path)
        sink = RerunSink(sc, cert, rrd=rrd_path, serve_port=opts.serve_port, recording_id=opts.run,
                         telemetry_rate=opts.telemetry_rate)
    except (RunError, OSError, RuntimeError, ValueError) as exc:
        if log is not None:
            log.close()
        transport.close()
        outputs.discard()
        if isinstance(exc, OSError):
            raise ProcessError(f"{log_path}: cannot write: {exc.strerror or exc}") from None
        raise ProcessError(str(exc)) from None
    if sink.url:
        print(f"live viewer: rerun --connect {sink.url}", flush=True)
    monitor = Monitor(sc, cert, 1.0 / opts.telemetry_rate, sink=sink, log=log)
    failed = False
    try:
        summary = asyncio.run(_monitor(opts, transport, monitor, sink))
    except ProcessError:
        failed = True
        raise
    finally:
        transport.close()
        sink.close()
        log.close()
        if failed:
            outputs.discard()       # no summary (nothing arrived): no run to keep
    Path(json_path).write_text(json.dumps(_clean(summary), indent=2) + "\n")
    summary["_paths"] = {"summary": json_path, "events": log_path, "rrd": rrd_path}
    return summary


async def _monitor(opts: MonitorOptions, transport: ZenohTransport, monitor: Monitor, sink) -> dict:
    sc = opts.scenario
    keys = Keys(opts.run)
    nodes = [0, *sc.graph.ids]
    loop = asyncio.get_running_loop()
    stop, start = _control(loop, transport, keys)
    clock = ScaledWallClock(1.0, epoch=math.inf)
    epoch_unix = [None]
    last_wall: dict[int, float] = {}
    done_msgs: dict[int, dict] = {}
    changed = asyncio.Event()

    def on_data(key, payload, wall):
        node = keys.node_of(key)
        if node is not None:
            last_wall[node] = wall
        monitor.on_payload(key, payload)

    for key in (keys.bcast("*"), keys.telemetry("*"), keys.event("*")):
        transport.subscribe(key, on_loop(loop, on_data))

    book = FaultBook(sink, sc.horizon, done_msgs, loop.call_later)
    faults, lost = book.faults, book.lost

    def on_done(key, payload, wall):
        try:
            msg = parse_done(payload, keys.node_of(key), nodes)
            done_msgs[msg["node"]] = msg
            book.done(msg["node"])
        except (ValueError, KeyError, TypeError):
            monitor.dropped["ctl_malformed"] += 1
        changed.set()
    transport.subscribe(keys.ctl("done/*"), on_loop(loop, on_done))

    def on_alive(sample: zenoh.Sample):
        wall = time.monotonic()
        loop.call_soon_threadsafe(_alive, str(sample.key_expr), sample.kind, wall)

    def _alive(key, kind, wall):
        who = key.rsplit("/", 1)[-1]
        if not who.isdigit():
            return
        node = int(who)
        t_sim = clock.now() if math.isfinite(clock.epoch) else 0.0
        at_unix = time.time() - (time.monotonic() - wall)
        if kind == zenoh.SampleKind.DELETE:
            book.token_lost(node, t_sim, wall - last_wall.get(node, wall), at_unix)
        elif kind == zenoh.SampleKind.PUT:
            book.token_back(node, t_sim, at_unix)
        changed.set()

    live_sub = transport.session.liveliness().declare_subscriber(keys.alive("*"), on_alive)

    def on_query(query: zenoh.Query):
        """The last telemetry of a node, for ``ppcnet agent --rejoin``; the
        query is finalized at once (drop), as StartBarrier does, rather than
        whenever the object is collected: the asker's get ends only then."""
        try:
            _answer_state(query)
        finally:
            query.drop()

    def _answer_state(query: zenoh.Query):
        node = keys.node_of(str(query.key_expr))
        last = monitor.grid.last(node) if node in monitor.grid.row_of else None
        if last is None or epoch_unix[0] is None:
            query.reply_err(b"no telemetry for that node yet")
            return
        held = {}
        last_seq = {}
        for b in monitor.broadcasts:
            held[b.node] = b.value
            last_seq[b.node] = b.seq
        state = {"epoch_unix": epoch_unix[0], "time_scale": clock.time_scale, "t": last.t,
                 "z": last.z, "s": last.s, "seq": last_seq.get(node, 0),
                 "held": {str(q): v for q, v in held.items()},
                 "last_seq": {str(q): v for q, v in last_seq.items()}}
        query.reply(query.key_expr, json.dumps(state).encode(), encoding=zenoh.Encoding(ENCODING_JSON))
    queryable = transport.session.declare_queryable(keys.state("*"), on_query)
    token = transport.session.liveliness().declare_token(keys.alive("monitor"))
    start.fetch(transport.session, keys.ctl("start"), "monitor")
    sink.start_background()
    wall0 = time.perf_counter()
    complete = False
    try:
        waiter = asyncio.ensure_future(stop.wait())
        done, _ = await asyncio.wait({start.future, waiter}, timeout=opts.start_timeout,
                                     return_when=asyncio.FIRST_COMPLETED)
        waiter.cancel()
        if start.future in done:
            epoch_unix[0], scale = start.future.result()
            clock.time_scale, clock.epoch = scale, epoch_to_monotonic(epoch_unix[0])
            monitor.clock = clock
            wall0 = time.perf_counter()
            end_wall = clock.to_wall(sc.horizon) + opts.grace
            while not stop.is_set():
                finished = all(q in done_msgs for q in nodes)
                if finished:
                    break
                if time.monotonic() > end_wall and all(q in done_msgs or q in lost for q in nodes):
                    break
                changed.clear()
                try:
                    await asyncio.wait_for(changed.wait(), timeout=0.2)
                except asyncio.TimeoutError:
                    pass
            complete = (not stop.is_set() and all(q in done_msgs and done_msgs[q]["complete"]
                                                   for q in nodes))
            # an agent's last batches travel ahead of its done message, but on other
            # keys, whose callbacks may run later here: wait for what each announced
            # (a rejoined node's counts cover its second life only, hence >=)
            def arrived(q, msg):
                records = sum(1 for r in monitor.receptions if r.node == q)
                sent = sum(1 for b in monitor.broadcasts if b.node == q)
                return (monitor.grid.count(q) >= msg.get("telemetry", 0)
                        and records >= msg.get("records", 0) and sent >= msg.get("sent", 0))
            deadline = time.monotonic() + DRAIN_TIMEOUT
            while (not all(arrived(q, m) for q, m in done_msgs.items())
                   and time.monotonic() < deadline):
                await asyncio.sleep(0.01)
        elif not stop.is_set():
            print(f"ppcnet monitor: no start message for run '{opts.run}' within "
                  f"{opts.start_timeout:g} s; the summary has what arrived", file=sys.stderr)
    finally:
        start.close()
        token.undeclare()
        queryable.undeclare()
        live_sub.undeclare()
    wall_time = time.perf_counter() - wall0
    book.finish()
    dropped = Counter()
    in_flight: dict[int, Counter] = {}
    lags: dict[int, dict] = {}
    for q, msg in done_msgs.items():
        monitor.add_faults(q, msg["faults"], msg["barrier_faults"])
        dropped.update(msg.get("dropped", {}))
        in_flight[q] = Counter({int(k): v for k, v in msg.get("in_flight", {}).items()})
        lags[q] = msg["lag"]
    extra = {"run": opts.run, "complete": complete,
             "t_reached": sc.horizon if complete else monitor.t_reached,
             "faults": faults, "dropped_packets": dict(dropped),
             "lost_injected": sum(m.get("lost_injected", 0) for m in done_msgs.values()),
             "injected": injected_summary(opts.link, opts.edge_links, opts.seed),
             "rejoins": {str(q): m["rejoined"] for q, m in done_msgs.items() if m.get("rejoined")}}
    if monitor.grid.count(0) == 0:
        raise ProcessError(f"no telemetry arrived for run '{opts.run}'")
    summary = monitor.summary("processes", wall_time, extra,
                              in_flight=in_flight if len(in_flight) == len(nodes) else None)
    summary["lag"] = lag_summary(lags)
    summary["latency_sim"] = {k: None if v is None else v * clock.time_scale
                              for k, v in summary["latency"].items()}
    return summary


# -- the launcher -----------------------------------------------------------------------

class Presence:
    """The liveliness tokens present under ``ppcnet/<run>/alive/*``."""

    def __init__(self, session: zenoh.Session, run: str):
        self.present: set[str] = set()

        def on(sample: zenoh.Sample) -> None:
            who = str(sample.key_expr).rsplit("/", 1)[-1]
            if sample.kind == zenoh.SampleKind.PUT:
                self.present.add(who)
            else:
                self.present.discard(who)
        self._sub = session.liveliness().declare_subscriber(Keys(run).alive("*"), on,
                                                            history=True)

    def close(self) -> None:
        self._sub.undeclare()


class StartBarrier:
    """The start barrier's owner (the launcher, ``ppcnet start``, a test): a
    queryable on ``ppcnet/<run>/ctl/start``. A query that arrives before the
    start is known is held and answered by ``announce``; later ones are
    answered at once. ``answered`` holds the ``who`` of every process answered
    (agents ask with their node id, the monitor with ``monitor``)."""

    def __init__(self, session: zenoh.Session, run: str):
        self.session, self.key = session, Keys(run).ctl("start")
        self.payload: bytes | None = None
        self.answered: set[str] = set()
        self._held: list[zenoh.Query] = []
        self._lock = threading.Lock()
        self._queryable = session.declare_queryable(self.key, self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            if self.payload is None:
                self._held.append(query)
                return
        self._reply(query)

    def _reply(self, query: zenoh.Query) -> None:
        try:
            query.reply(self.key, self.payload, encoding=zenoh.Encoding(ENCODING_JSON))
            who = query.parameters.get("who")
            if who:
                self.answered.add(who)
        except Exception:  # noqa: BLE001 - the asker gave up (timeout) or left
            pass
        finally:
            query.drop()

    def announce(self, time_scale: float) -> dict:
        """Fix the start, START_MARGIN from now, answer every held query and
        publish it once on ctl/start for the subscribers."""
        start = {"epoch_unix": time.time() + START_MARGIN, "time_scale": time_scale}
        with self._lock:
            self.payload = json.dumps(start).encode()
            held, self._held = self._held, []
        for query in held:
            self._reply(query)
        self.session.put(self.key, self.payload, encoding=zenoh.Encoding(ENCODING_JSON))
        return start

    def close(self) -> None:
        try:
            self._queryable.undeclare()
        except Exception:  # noqa: BLE001 - the session is already closed
            pass
        with self._lock:
            held, self._held = self._held, []
        for query in held:
            query.drop()


@dataclass
class LaunchOptions:
    scenario_path: str
    overrides: list[str]
    scenario: Scenario
    time_scale: float = 1.0
    run: str | None = None
    out_dir: Path | None = None
    serve_port: int | None = None
    child_args: list[str] = field(default_factory=list)    # forwarded to agents (latency, seed...)
    monitor_args: list[str] = field(default_factory=list)  # forwarded to the monitor
    alive_timeout: float = 30.0
    outputs: tuple = (None, None, None)   # the monitor's --json, --log, --rrd (None: in out_dir)


def launch_main(opts: LaunchOptions) -> int:
    sc = opts.scenario
    # checked here, before anything starts, as the monitor would (its error would come late)
    try:
        outputs = run_outputs(sc.name, opts.run, opts.out_dir, opts.outputs)
        if opts.serve_port:          # 0 is left to the monitor to choose
            serve_port(opts.serve_port)
    except RunError as exc:
        raise ProcessError(str(exc)) from None
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    try:
        # the folder (a new runs/<run> unless --out) and the monitor's files, claimed here;
        # the monitor is handed all three paths
        json_path, log_path, rrd_path = outputs.make()
    except RunError as exc:
        raise ProcessError(str(exc)) from None
    run = opts.run or outputs.name
    out = outputs.out_dir
    monitor_outputs = ["--json", json_path, "--log", log_path, "--rrd", rrd_path]
    # per-run credentials and access control (as `ppcnet secure` writes them), in a
    # private folder (mode 0700) that lives as long as the launcher
    secret = Path(tempfile.mkdtemp(prefix="ppcnet-launch-"))
    try:
        creds = write_secure_configs(sc, run, secret, "127.0.0.1", port)
        router = open_transport(make_config(None, None, str(creds["router"]), mode="router"))
    except BaseException:
        shutil.rmtree(secret, ignore_errors=True)
        outputs.discard()
        raise
    base = [sys.executable, "-m", "ppcnet"]
    common = [opts.scenario_path, *sum((["--set", o] for o in opts.overrides), []),
              "--run-name", run]

    def creds_of(who: str) -> list[str]:
        return ["--zenoh-config", str(creds[who])]
    procs: dict[str, subprocess.Popen] = {}
    stop_requested = [False]

    def on_signal(signum, frame):
        stop_requested[0] = True
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    presence = Presence(router.session, run)
    present = presence.present
    barrier = StartBarrier(router.session, run)
    code = 2                        # until the monitor says otherwise: a launch that failed
    try:
        procs["monitor"] = subprocess.Popen(
            [*base, "monitor", *common, *creds_of("monitor"), "--out", str(out), *opts.monitor_args,
             *monitor_outputs,
             *(["--serve", str(opts.serve_port)] if opts.serve_port is not None else [])],
            start_new_session=True)
        for q in [0, *sc.graph.ids]:
            procs[str(q)] = subprocess.Popen([*base, "agent", *common, *creds_of(f"agent{q}"),
                                              "--node", str(q), *opts.child_args],
                                             stdout=subprocess.DEVNULL, start_new_session=True)
        want = set(procs)
        deadline = time.monotonic() + opts.alive_timeout
        while not want <= present:
            if stop_requested[0]:
                break
            dead = [k for k, p in procs.items() if p.poll() is not None]
            if dead:
                raise ProcessError(f"{', '.join(dead)} exited before the start "
                                   f"(exit codes {[procs[k].returncode for k in dead]})")
            if time.monotonic() > deadline:
                raise ProcessError(f"not alive after {opts.alive_timeout:g} s: "
                                   f"{', '.join(sorted(want - present))}")
            time.sleep(0.01)
        if not stop_requested[0]:
            start = barrier.announce(opts.time_scale)
            pids = " ".join(f"{k}={p.pid}" for k, p in procs.items())
            print(f"ppcnet launch: run '{run}' via router {endpoint}; started at UNIX time "
                  f"{start['epoch_unix']:.3f}, time scale {opts.time_scale:g}; pids {pids}",
                  flush=True)
            print(f"ppcnet launch: to watch from another process: --zenoh-config "
                  f"{creds['watcher']} (read-only, deleted at the end of the run)", flush=True)
        monitor = procs["monitor"]
        while monitor.poll() is None:
            if stop_requested[0]:
                _stop_all(router, run, procs)
                break
            time.sleep(0.02)
        code = monitor.wait()
        # agents finish at the horizon; give stragglers a moment, then stop them
        deadline = time.monotonic() + 2.0
        while any(p.poll() is None for p in procs.values()) and time.monotonic() < deadline:
            time.sleep(0.02)
        _stop_all(router, run, procs)
        return 130 if stop_requested[0] and code == 0 else code
    finally:
        _stop_all(router, run, procs)
        barrier.close()
        presence.close()
        router.close()
        shutil.rmtree(secret, ignore_errors=True)
        for s, h in old.items():
            signal.signal(s, h)
        if code == 2:
            outputs.discard()       # the monitor wrote no summary: no run to keep


def _stop_all(router, run: str, procs: dict, timeout: float = 1.2) -> None:
    """Ask everyone to stop (ctl/stop and SIGTERM), then SIGKILL after timeout."""
    alive_procs = [p for p in procs.values() if p.poll() is None]
    if not alive_procs:
        return
    try:
        router.put(Keys(run).ctl("stop"), b"{}")
    except Exception:  # noqa: BLE001 - the router may be closing
        pass
    for p in alive_procs:
        try:
            os.kill(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + timeout
    for p in alive_procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def router_main(listen: list[str], zenoh_config: str | None) -> int:
    try:
        cfg = make_config(listen, None, zenoh_config, mode="router")
    except TransportError as exc:
        raise ProcessError(str(exc)) from None
    if not zenoh_config:
        cfg.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    transport = open_transport(cfg)
    print(f"ppcnet router: listening on {', '.join(listen)}", flush=True)
    stop = [False]

    def on_signal(signum, frame):
        stop[0] = True
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    try:
        while not stop[0]:
            time.sleep(0.1)
    finally:
        transport.close()
    return 0


def start_main(sc: Scenario, run: str, connect: list[str] | None, zenoh_config: str | None,
               time_scale: float, alive_timeout: float) -> int:
    """``ppcnet start``: wait for the monitor and every node of ``sc`` to be
    alive in run ``run``, then publish the start barrier (as the launcher
    does, for fleets started by hand or on several hosts)."""
    transport = open_transport(session_config(connect, None, zenoh_config))
    presence = Presence(transport.session, run)
    barrier = StartBarrier(transport.session, run)
    want = {"monitor", *map(str, [0, *sc.graph.ids])}
    try:
        deadline = time.monotonic() + alive_timeout
        while not want <= presence.present:
            if time.monotonic() > deadline:
                raise ProcessError(f"not alive after {alive_timeout:g} s in run '{run}': "
                                   f"{', '.join(sorted(want - presence.present))}")
            time.sleep(0.01)
        start = barrier.announce(time_scale)
        # answer late askers until the epoch (a process whose subscription missed the
        # publication asks again every FETCH_RETRY s); a process that had the
        # publication may not ask at all, so `answered` cannot tell when all have it
        while time.time() < start["epoch_unix"]:
            time.sleep(0.01)
        print(f"ppcnet start: run '{run}' started at UNIX time {start['epoch_unix']:.3f}, "
              f"time scale {time_scale:g}", flush=True)
        return 0
    finally:
        barrier.close()
        presence.close()
        transport.close()
