"""What every process of a run shares: its Zenoh session, the start
barrier, presence and the stop signals.

Start: every process subscribes to ``ppcnet/<run>/ctl/start`` before it
declares its liveliness token ``ppcnet/<run>/alive/<node>`` (the monitor's is
``alive/monitor``), then asks the ``ctl/start`` queryable (a get with
``?who=<node>``, asked again until answered). The launcher (or ``ppcnet
start``) declares that queryable (StartBarrier), waits for all tokens
(Presence), then fixes the start message: the common epoch as UNIX time, a
little in the future, and the time scale. It answers every held query with
it and publishes it once. Each process maps it onto its own monotonic clock
(epoch_to_monotonic); nobody integrates before it. The keys and payloads
are specified in docs/wire.md.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import threading
import time

import zenoh

from ..keys import Keys
from ..messages import ENCODING_JSON
from ..transport import LEASE_MS
from ..transport.zenoh import TransportError, ZenohTransport, make_config
from .outputs import RunError
from .wall import install_stop, on_loop

#: the start epoch lies this far in the future when announced (s)
START_MARGIN = 0.5


#: a process's get on ctl/start waits this long (s) for an answer, then asks again
FETCH_TIMEOUT = 5.0


#: ... and asks again this soon (s) when no queryable answered at all
FETCH_RETRY = 0.1


#: at the end, the longest wait (wall s) for samples and records still in transit
DRAIN_TIMEOUT = 10.0

#: the selector parameter of a state query that only asks the monitor to confirm that
#: what came before it is there (agent_process.reached_monitor, MonitorProcess.on_query)
ACK = "ack"


#: the nice value the monitor's threads (and, when it leads its own session, as the
#: launcher starts it, its autogroup) take: the agents' wakes and the router's
#: forwarding go first where the cores are contended (yield_cores)
MONITOR_NICE = 10


def yield_cores(nice: int = MONITOR_NICE) -> int | None:
    """Lower this process's CPU priority to ``nice`` (never raise it), if it
    leads its own session, as the launcher starts the monitor
    (start_new_session): every thread's nice value (setpriority per thread:
    Linux keeps one per thread, and the threads started later inherit it)
    and its autogroup's (with autogroups, Linux's default on desktops and
    here, the scheduler first shares the cores between sessions, and a
    thread's nice value only counts inside its own). The monitor only
    observes: a late telemetry row costs nothing, while a late agent misses
    its trigger instant. Where the cores are not contended it changes
    nothing. A process that does not lead its session (a monitor started
    from an interactive shell, a test calling the CLI in its own process)
    keeps its priority, since its autogroup is the whole session's: returns
    None. Else returns the nice value in effect for its threads, read back
    (what the system refuses is left as it was). Linux lets an unprivileged
    process set an autogroup's nice once per 100 ms machine-wide (EAGAIN
    otherwise): tried up to 5 times, 0.11 s apart."""
    if os.getsid(0) != os.getpid():
        return None
    try:
        nice = max(nice, os.getpriority(os.PRIO_PROCESS, 0))
        tasks = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tasks = [0]
    for tid in tasks:
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError:
            pass
    for _ in range(5):
        try:
            with open("/proc/self/autogroup", "r+") as f:
                if int(f.read().split()[-1]) < nice:
                    f.seek(0)
                    f.write(str(nice))
            break
        except BlockingIOError:             # EAGAIN: another autogroup was set < 100 ms ago
            time.sleep(0.11)
        except (OSError, ValueError, IndexError):
            break                           # no autogroups (or not Linux): the threads' nice only
    try:
        return os.getpriority(os.PRIO_PROCESS, 0)
    except OSError:
        return None


class ProcessError(RunError):
    """A process of a fleet that cannot start or go on: one line, exit 2."""


def session_config(connect: list[str] | None, listen: list[str] | None,
                   zenoh_config: str | None, mode: str | None = None) -> zenoh.Config:
    """Client of a router when --connect is given, else a peer on 127.0.0.1;
    from the defaults, the lease is LEASE_MS (1 s, Zenoh's is 10 s) so that
    a stalled process is noticed soon. ProcessError (one line) for a bad
    endpoint or config file."""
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


def control(loop, transport: ZenohTransport, keys: Keys) -> tuple[asyncio.Event, "Start"]:
    """The stop event (SIGINT, SIGTERM or ctl/stop) and the start barrier."""
    stop = asyncio.Event()
    install_stop(loop, stop)
    transport.subscribe(keys.ctl("stop"), on_loop(loop, lambda k, p, w: stop.set()))
    start = Start(loop)
    transport.subscribe(keys.ctl("start"), start.on_sample)
    return stop, start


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
