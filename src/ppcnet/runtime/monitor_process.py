"""``ppcnet monitor``: the monitor as its own process.

A ``MonitorProcess`` subscribes to every broadcast, telemetry batch and
reception record of the run and feeds them to the Monitor (monitor.py),
watches the liveliness tokens (a vanished token is a fault: FaultBook,
runtime/faults.py), collects each agent's final report (``ctl/done/<node>``,
checked by parse_done) and answers rejoin queries on ``ppcnet/<run>/state/<node>``.
Its handlers are methods taking what Zenoh delivers, so they are tested
without processes. It finishes when every node is done, or lost once the
horizon and a grace period have passed.

Faults: the liveliness subscriber sees a token vanish (a killed process:
within milliseconds; a stopped one: at lease expiry, 1 s) and records the
outage; the others go on holding the lost node's last sample.
SIGINT/SIGTERM stop it cleanly; its outputs then say ``"complete": false``.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from collections import Counter

import zenoh

from ..certificate import certify
from ..clock import ScaledWallClock
from ..keys import Keys
from ..messages import ENCODING_JSON
from ..monitor import Monitor
from ..options import MonitorOptions
from ..transport.zenoh import QUEUE_CAPACITY, ZenohTransport
from .faults import LOSS_SETTLE, FaultBook, parse_done
from ..provenance import event_log_header
from .outputs import RunError, RunOutputs
from .session import ACK, DRAIN_TIMEOUT, ProcessError, control, epoch_to_monotonic, open_transport, session_config
from .wall import lag_summary, on_loop

#: at the end, telemetry still missing is given up for dropped after this many
#: wall seconds without a new row
TELEMETRY_QUIET = 0.5
#: the data (broadcasts, reception records, telemetry) waits in Zenoh's queues
#: (ZenohTransport.subscribe_queue) until the monitor takes it: at most PUMP_BATCH
#: samples of each queue at a time, and a look every PUMP_PERIOD wall seconds
#: once they are empty
PUMP_BATCH = 512
PUMP_PERIOD = 0.002


def monitor_main(opts: MonitorOptions) -> dict:
    sc = opts.scenario
    cert = certify(sc)
    # every check (outputs, --serve, the Zenoh session) before the folder is made
    try:
        outputs = RunOutputs(sc, cert, opts.run, opts.outputs, opts.telemetry_rate)
    except RunError as exc:
        raise ProcessError(str(exc)) from None
    z = opts.zenoh
    transport = open_transport(session_config(z.connect, z.listen, z.config))
    try:
        monitor = outputs.open(event_log_header(sc, opts.overrides, opts.injected,
                                                opts.telemetry_rate, "processes"))
    except RunError as exc:
        transport.close()
        raise ProcessError(str(exc)) from None
    except BaseException:
        transport.close()
        raise
    try:
        summary = asyncio.run(MonitorProcess(opts, transport, monitor).run())
        outputs.record_network(summary)
    except ProcessError:
        outputs.close()
        outputs.discard()       # no summary (nothing arrived): no run to keep
        raise
    finally:
        transport.close()
        outputs.close()
    return outputs.finish(summary)


def _call_later(delay: float, fn, *args):
    return asyncio.get_running_loop().call_later(delay, fn, *args)


class MonitorProcess:
    """The monitor of run ``opts.run`` on ``transport``: ``run()`` declares
    its subscriptions, token and queryable, waits for the start and then for
    every node's end, and returns the summary."""

    def __init__(self, opts: MonitorOptions, transport: ZenohTransport | None, monitor: Monitor,
                 schedule=None):
        """``schedule(delay, fn, *args)``: a wall-clock timer for the FaultBook
        (default: the running loop's call_later)."""
        self.opts, self.transport, self.monitor = opts, transport, monitor
        self.sc = opts.scenario
        self.keys = Keys(opts.run)
        self.nodes = [0, *self.sc.graph.ids]
        self.clock: ScaledWallClock | None = None     # once the start is known
        self.epoch_unix: float | None = None
        self.last_wall: dict[int, float] = {}         # each node's last message (monotonic)
        self.done_msgs: dict[int, dict] = {}
        self.changed = asyncio.Event()                # a done message or a token changed
        self._counted = 0                             # broadcasts counted so far, per node:
        self._sent: Counter = Counter()
        self.book = FaultBook(monitor.sink, self.sc.horizon, self.done_msgs,
                              schedule or _call_later)

    def started(self, epoch_unix: float, time_scale: float) -> None:
        """The run's start is known: its epoch (UNIX time) and time scale."""
        # the clock first: state_of (on a Zenoh thread) reads it once epoch_unix is set
        self.clock = self.monitor.clock = ScaledWallClock(time_scale, epoch_to_monotonic(epoch_unix))
        self.epoch_unix = epoch_unix

    # -- handlers (on the loop's thread, but on_alive and on_query) -------------------------
    def on_data(self, key: str, payload: bytes, wall: float) -> None:
        node = self.keys.node_of(key)
        if node is not None:
            self.last_wall[node] = wall
        self.monitor.on_payload(key, payload)

    def on_done(self, key: str, payload: bytes, wall: float) -> None:
        try:
            msg = parse_done(payload, self.keys.node_of(key), self.nodes)
            self.done_msgs[msg["node"]] = msg
            self.book.done(msg["node"])
        except (ValueError, KeyError, TypeError):
            self.monitor.dropped["ctl_malformed"] += 1
        self.changed.set()

    def on_alive_change(self, key: str, kind: zenoh.SampleKind, wall: float) -> None:
        """A liveliness token of ``key`` appeared (PUT) or vanished (DELETE) at ``wall``."""
        who = key.rsplit("/", 1)[-1]
        if not who.isdigit():
            return
        node = int(who)
        t_sim = self.clock.now() if self.clock is not None else 0.0
        at_unix = time.time() - (time.monotonic() - wall)
        if kind == zenoh.SampleKind.DELETE:
            # (a node's last message is stamped when the monitor took it from its queue:
            # up to PUMP_PERIOD plus any backlog after it arrived; the gap is at least 0)
            self.book.token_lost(node, t_sim, max(0.0, wall - self.last_wall.get(node, wall)),
                                 at_unix)
        elif kind == zenoh.SampleKind.PUT:
            self.book.token_back(node, t_sim, at_unix)
        self.changed.set()

    def state_of(self, node: int | None) -> dict | None:
        """What a rejoining agent needs (``ppcnet agent --rejoin``): the run's
        epoch and time scale, the node's last telemetry, every node's last
        broadcast and sequence number; None before any telemetry of it."""
        monitor = self.monitor
        last = monitor.grid.last(node) if node in monitor.grid.row_of else None
        if last is None or self.epoch_unix is None:
            return None
        held = {}
        last_seq = {}
        for b in monitor.broadcasts:
            held[b.node] = b.value
            last_seq[b.node] = b.seq
        return {"epoch_unix": self.epoch_unix, "time_scale": self.clock.time_scale, "t": last.t,
                "z": last.z, "s": last.s, "seq": last_seq.get(node, 0),
                "held": {str(q): v for q, v in held.items()},
                "last_seq": {str(q): v for q, v in last_seq.items()}}

    def on_query(self, query: zenoh.Query) -> None:
        """A rejoin query (on a Zenoh thread), answered with state_of; the
        query is finalized at once (drop), as StartBarrier does, rather than
        whenever the object is collected: the asker's get ends only then.
        ``?ack`` (an agent process confirming that its done messages are
        here, agent_process.reached_monitor) is answered at once."""
        try:
            if str(query.parameters) == ACK:
                query.reply_err(b"ack")
                return
            state = self.state_of(self.keys.node_of(str(query.key_expr)))
            if state is None:
                query.reply_err(b"no telemetry for that node yet")
            else:
                query.reply(query.key_expr, json.dumps(state).encode(),
                            encoding=zenoh.Encoding(ENCODING_JSON))
        finally:
            query.drop()

    def arrived(self, q: int, msg: dict, telemetry: bool = True) -> bool:
        """Has everything node q announced in its done message arrived? (a
        rejoined node's counts cover its second life only, hence >=)"""
        monitor = self.monitor
        m = len(monitor.broadcasts)       # counted once each, as they come
        for b in monitor.broadcasts[self._counted:m]:
            self._sent[b.node] += 1
        self._counted = m
        return ((not telemetry or monitor.grid.count(q) >= msg.get("telemetry", 0))
                and monitor.n_receptions_of(q) >= msg.get("records", 0)
                and self._sent[q] >= msg.get("sent", 0))

    async def _drain(self) -> None:
        """Wait for what each node announced in its done message: broadcasts
        and reception records (BLOCK: they arrive) until the drain deadline;
        telemetry (DROP: it may not, transport/zenoh.py) until it is complete
        or TELEMETRY_QUIET wall seconds bring no new row."""
        clock, done_msgs, grid = self.clock, self.done_msgs, self.monitor.grid
        deadline = clock.wall() + DRAIN_TIMEOUT
        while (not all(self.arrived(q, m, telemetry=False) for q, m in done_msgs.items())
               and clock.wall() < deadline):
            await asyncio.sleep(0.01)
        rows, quiet_from = grid.total(), clock.wall()
        while (not all(self.arrived(q, m) for q, m in done_msgs.items())
               and clock.wall() < min(deadline, quiet_from + TELEMETRY_QUIET)):
            await asyncio.sleep(0.01)
            if grid.total() != rows:
                rows, quiet_from = grid.total(), clock.wall()

    # -- the run -------------------------------------------------------------------------
    async def run(self) -> dict:
        opts, transport, keys, monitor = self.opts, self.transport, self.keys, self.monitor
        loop = asyncio.get_running_loop()
        stop, start = control(loop, transport, keys)
        # the data in queues the loop empties (not a callback per sample: a busy monitor
        # would slow Zenoh's reading of its link, and through it the agents' broadcasts)
        queues = [transport.subscribe_queue(key)
                  for key in (keys.bcast("*"), keys.event("*"), keys.telemetry("*"))]
        pump = asyncio.ensure_future(self._pump(queues))
        transport.subscribe(keys.ctl("done/*"), on_loop(loop, self.on_done))

        def on_alive(sample: zenoh.Sample) -> None:
            loop.call_soon_threadsafe(self.on_alive_change, str(sample.key_expr), sample.kind,
                                      time.monotonic())
        session = transport.session
        live_sub = session.liveliness().declare_subscriber(keys.alive("*"), on_alive)
        queryable = session.declare_queryable(keys.state("*"), self.on_query)
        token = session.liveliness().declare_token(keys.alive("monitor"))
        start.fetch(session, keys.ctl("start"), "monitor")
        monitor.sink.start_background()
        wall0 = time.perf_counter()
        complete = False
        try:
            waiter = asyncio.ensure_future(stop.wait())
            done, _ = await asyncio.wait({start.future, waiter}, timeout=opts.start_timeout,
                                         return_when=asyncio.FIRST_COMPLETED)
            waiter.cancel()
            if start.future in done:
                self.started(*start.future.result())
                wall0 = time.perf_counter()
                complete = await self._until_the_end(stop)
            elif not stop.is_set():
                print(f"ppcnet monitor: no start message for run '{opts.run}' within "
                      f"{opts.start_timeout:g} s; the summary has what arrived", file=sys.stderr)
        finally:
            pump.cancel()
            start.close()
            token.undeclare()
            queryable.undeclare()
            live_sub.undeclare()
        # what is still queued belongs to the run too (at most what the queues held: a
        # monitor stopped alone would otherwise take what running agents still send)
        for _ in range(QUEUE_CAPACITY // PUMP_BATCH + 1):
            if not self._take(queues):
                break
        return self.summary(complete, time.perf_counter() - wall0)

    def _take(self, queues: list) -> bool:
        """Hand what the queues hold (at most PUMP_BATCH of each) to on_data,
        stamped with the present (a node's last message, for its outages);
        whether a queue had more. A handler's exception is reported as the
        loop reports a callback's, and the rest go on."""
        wall = time.monotonic()
        more = False
        for take in queues:
            batch = take(PUMP_BATCH)
            for key, payload in batch:
                try:
                    self.on_data(key, payload, wall)
                except Exception as exc:  # noqa: BLE001 - as _Inbox does (runtime/wall.py)
                    asyncio.get_running_loop().call_exception_handler(
                        {"message": f"exception handling a sample on {key}", "exception": exc})
            more = more or len(batch) == PUMP_BATCH
        return more

    async def _pump(self, queues: list) -> None:
        """Empty the queues as long as the run lasts: at once again while they
        have more, else after PUMP_PERIOD."""
        while True:
            await asyncio.sleep(0.0 if self._take(queues) else PUMP_PERIOD)

    async def _until_the_end(self, stop: asyncio.Event) -> bool:
        """Wait until every node is done (or lost, past the horizon and the
        grace period), then for what each announced; whether the run completed."""
        nodes, done_msgs, lost, changed = self.nodes, self.done_msgs, self.book.lost, self.changed
        clock = self.clock
        end_wall = clock.to_wall(self.sc.horizon) + self.opts.grace
        settled = None          # when the nodes gone without a done message count as lost
        while not stop.is_set():
            if all(q in done_msgs for q in nodes):
                break
            if clock.wall() > end_wall and all(q in done_msgs or q in lost for q in nodes):
                # a token's DELETE can overtake the done message sent before it (a
                # process of many nodes sends many): give them LOSS_SETTLE to arrive
                if settled is None:
                    settled = clock.wall() + LOSS_SETTLE
                elif clock.wall() >= settled:
                    break
            else:
                settled = None
            changed.clear()
            try:
                await asyncio.wait_for(changed.wait(), timeout=0.2)
            except asyncio.TimeoutError:
                pass
        complete = (not stop.is_set() and all(q in done_msgs and done_msgs[q]["complete"]
                                              for q in nodes))
        # an agent's last batches travel ahead of its done message, but on other
        # keys, whose callbacks may run later here: wait for what each announced
        await self._drain()
        return complete

    def summary(self, complete: bool, wall_time: float) -> dict:
        opts, monitor, done_msgs, sc = self.opts, self.monitor, self.done_msgs, self.sc
        self.book.finish()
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
                 "faults": self.book.faults, "dropped_packets": dict(dropped),
                 "lost_injected": sum(m.get("lost_injected", 0) for m in done_msgs.values()),
                 "injected": opts.injected.summary(),
                 "rejoins": {str(q): m["rejoined"] for q, m in done_msgs.items() if m.get("rejoined")}}
        if monitor.grid.count(0) == 0:
            raise ProcessError(f"no telemetry arrived for run '{opts.run}'")
        summary = monitor.summary("processes", wall_time, extra,
                                  in_flight=in_flight if len(in_flight) == len(self.nodes) else None,
                                  budget=opts.budget)
        summary["lag"] = lag_summary(lags)
        # telemetry travels with congestion control DROP: what the agents sent and never came
        # (rows that came but were refused, off the grid, are counted apart: rows_rejected)
        announced = {q: int(m.get("telemetry", 0)) for q, m in done_msgs.items()}
        rejected = monitor.rows_rejected
        summary["telemetry"].update(
            rows_announced=sum(announced.values()), rows_received=monitor.grid.total(),
            rows_rejected=sum(rejected.values()),
            rows_missing=sum(max(0, n - monitor.grid.count(q) - rejected[q])
                             for q, n in announced.items()))
        scale = self.clock.time_scale if self.clock is not None else 1.0
        summary["latency_sim"] = {k: None if v is None else v * scale
                                  for k, v in summary["latency"].items()}
        return summary
