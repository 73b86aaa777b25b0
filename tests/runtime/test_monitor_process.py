"""The monitor process's handlers, driven by hand: no Zenoh, no processes."""

import asyncio
import json
import math
import time

import zenoh

from ppcnet.certificate import certify
from ppcnet.keys import Keys
from ppcnet.messages import Telemetry, encode_broadcast, encode_telemetry
from ppcnet.monitor import Monitor
from ppcnet.options import MonitorOptions
from ppcnet.runtime.monitor_process import MonitorProcess
from ppcnet.trace import Broadcast


class Sink:
    def __init__(self):
        self.faults = []

    def fault(self, node, t_sim, what):
        self.faults.append((node, what))

    def broadcast(self, node, t):
        pass

    def telemetry(self, node, rows):
        pass


class Timers:
    """schedule(delay, fn, *args) run by hand."""

    def __init__(self):
        self.due = []

    def __call__(self, delay, fn, *args):
        timer = [fn, args, False]
        self.due.append(timer)

        class Handle:
            def cancel(self):
                timer[2] = True
        return Handle()

    def fire(self):
        for fn, args, cancelled in self.due:
            if not cancelled:
                fn(*args)
        self.due = []


def monitor_process(sc):
    timers = Timers()
    monitor = Monitor(sc, certify(sc), 0.01, sink=Sink())
    return MonitorProcess(MonitorOptions(sc, "r"), None, monitor, schedule=timers), timers


def done(node, **kw):
    msg = {"node": node, "complete": True, "sent": 0, "telemetry": 0, "records": 0,
           "lost_injected": 0, "dropped": {}, "in_flight": {}, "lag": {"p99": None, "max": None},
           "faults": [], "barrier_faults": 0, **kw}
    return json.dumps(msg).encode()


def test_a_done_message_is_kept_and_a_malformed_one_counted(paper):
    mp, _ = monitor_process(paper)
    keys = Keys("r")
    mp.on_done(keys.ctl("done/2"), done(2, sent=5), 0.0)
    mp.on_done(keys.ctl("done/3"), done(4), 0.0)             # node 4's report on node 3's key
    mp.on_done(keys.ctl("done/1"), b"{not json", 0.0)
    assert list(mp.done_msgs) == [2] and mp.done_msgs[2]["sent"] == 5
    assert mp.monitor.dropped["ctl_malformed"] == 2
    assert mp.changed.is_set()


def test_a_rejoin_gets_the_state_once_the_run_has_started_and_reported(paper):
    mp, _ = monitor_process(paper)
    keys = Keys("r")
    assert mp.state_of(3) is None                             # nothing yet
    mp.on_data(keys.bcast(1), encode_broadcast(Broadcast(0.5, 1, 1.25, 7)), 10.0)
    mp.on_data(keys.telemetry(3), encode_telemetry(
        [Telemetry(3, 0.01 * k, 2.0 + k, 2.0, 0.1, 0.05, 1.0, 0.0) for k in range(3)]), 11.0)
    assert mp.state_of(3) is None                             # no start known
    mp.started(time.time() - 1.0, 2.0)
    state = mp.state_of(3)
    assert (state["t"], state["z"], state["s"]) == (0.02, 4.0, 0.05)
    assert state["held"] == {"1": 1.25} and state["last_seq"] == {"1": 7} and state["seq"] == 0
    assert state["time_scale"] == 2.0 and math.isclose(mp.clock.now(), 2.0, abs_tol=0.5)
    assert mp.last_wall == {1: 10.0, 3: 11.0}


def test_a_vanished_token_is_a_fault_unless_the_node_had_finished(paper):
    async def main():
        mp, timers = monitor_process(paper)
        keys = Keys("r")
        mp.on_done(keys.ctl("done/2"), done(2), 0.0)
        wall = time.monotonic()
        mp.on_alive_change(keys.alive(2), zenoh.SampleKind.DELETE, wall)   # after its done
        mp.on_alive_change(keys.alive(3), zenoh.SampleKind.DELETE, wall)
        mp.on_alive_change(keys.alive("monitor"), zenoh.SampleKind.DELETE, wall)
        assert mp.book.faults == []                           # node 3: not yet settled
        timers.fire()                                          # LOSS_SETTLE passed, no done
        assert [(f["node"], f["kind"]) for f in mp.book.faults] == [(3, "lost")]
        mp.on_alive_change(keys.alive(3), zenoh.SampleKind.PUT, wall)
        assert [(f["node"], f["kind"]) for f in mp.book.faults] == [(3, "lost"), (3, "rejoined")]
        assert mp.monitor.sink.faults == [(3, "lost liveliness"), (3, "rejoined")]
    asyncio.run(main())


def test_telemetry_shed_on_the_way_is_given_up_after_a_quiet_spell(paper):
    # telemetry travels with congestion control DROP: rows announced in a done
    # message may never come; the monitor waits for them only while rows still
    # arrive (TELEMETRY_QUIET), not the whole drain deadline
    from ppcnet.runtime.monitor_process import TELEMETRY_QUIET
    from ppcnet.runtime.session import DRAIN_TIMEOUT

    async def main():
        mp, _ = monitor_process(paper)
        keys = Keys("r")
        mp.started(time.time() - 1.0, 1.0)
        mp.on_data(keys.telemetry(3), encode_telemetry(
            [Telemetry(3, 0.01 * k, 2.0, 2.0, 0.1, 0.05, 1.0, 0.0) for k in range(3)]), 11.0)
        mp.done_msgs[3] = json.loads(done(3, telemetry=5))
        assert mp.arrived(3, mp.done_msgs[3], telemetry=False)
        assert not mp.arrived(3, mp.done_msgs[3])
        t0 = time.monotonic()
        await mp._drain()
        return time.monotonic() - t0
    waited = asyncio.run(main())
    assert TELEMETRY_QUIET <= waited < DRAIN_TIMEOUT / 2


def test_telemetry_that_never_arrived_is_reported_and_nothing_when_all_did():
    import ppcnet
    from ppcnet.report import format_emulation
    from tests.conftest import CONFIGS
    summary = ppcnet.emulate(ppcnet.load(CONFIGS / "paper.yaml", overrides={"horizon": 1}),
                             clock="virtual").summary
    assert "telemetry:" not in format_emulation(summary)          # nothing missing, no line
    summary["telemetry"].update(rows_announced=707, rows_received=700, rows_missing=7,
                                incomplete_instants=3)
    line = format_emulation(summary).splitlines()[-1]
    assert line == ("  telemetry: 7 of 707 rows announced never arrived (low priority, congestion "
                    "control DROP: shed under load, or still on the way when the monitor stopped "
                    "waiting); the audit left out 3 grid instants that some node did not report")


def test_refused_telemetry_is_rejected_not_missing():
    """Rows of a node that arrive off the grid are refused and counted as
    rejected, not as rows that never arrived (the monitor's own count, which
    monitor_process subtracts; the report says both)."""
    import ppcnet
    from ppcnet.certificate import certify
    from ppcnet.keys import Keys
    from ppcnet.messages import Telemetry, encode_telemetry
    from ppcnet.monitor import Monitor
    from ppcnet.report import format_emulation
    from tests.conftest import CONFIGS
    sc = ppcnet.load(CONFIGS / "paper.yaml", overrides={"horizon": 1})
    mon = Monitor(sc, certify(sc), 0.01)
    keys = Keys("r")
    off = [Telemetry(3, 5.0 + 0.01 * k, 2.0, 2.0, 0.1, 0.05, 1.0, 0.0) for k in range(4)]
    mon.on_payload(keys.telemetry(3), encode_telemetry(off))          # past the 1 s horizon
    assert mon.rows_rejected[3] == 4 and mon.dropped["telemetry_out_of_range"] == 1
    assert mon.grid.count(3) == 0
    summary = ppcnet.emulate(sc, clock="virtual").summary
    summary["telemetry"].update(rows_announced=100, rows_received=96, rows_rejected=4,
                                rows_missing=0)
    line = format_emulation(summary).splitlines()[-1]
    assert "4 rows arrived off the grid and were refused" in line and "never arrived" not in line


def test_the_pump_hands_the_queues_over_in_batches_and_survives_a_bad_handler(paper):
    """MonitorProcess._take: at most PUMP_BATCH samples of each queue per
    call, in order, whether a queue had more; a handler's exception goes to
    the loop's exception handler and the other samples are still handled."""
    from ppcnet.runtime.monitor_process import PUMP_BATCH
    mp, _ = monitor_process(paper)
    keys = Keys("r")
    queued = [(keys.bcast(1), encode_broadcast(Broadcast(t=0.01 * (k + 1), node=1, value=0.5, seq=k + 1)))
              for k in range(PUMP_BATCH + 3)]

    def queue(items):
        def take(n):
            batch, items[:] = items[:n], items[n:]
            return batch
        return take
    seen, reported = [], []
    original = mp.on_data

    def on_data(key, payload, wall):
        if payload == b"boom":
            raise RuntimeError("a handler failed")
        seen.append(key)
        original(key, payload, wall)
    mp.on_data = on_data

    async def drive():
        asyncio.get_running_loop().set_exception_handler(lambda loop, ctx: reported.append(ctx))
        queues = [queue(list(queued)), queue([(keys.event(2), b"boom"), (keys.telemetry(9), b"x")])]
        assert mp._take(queues) is True          # the first queue had more than a batch
        assert mp._take(queues) is False
    asyncio.run(drive())
    assert len(mp.monitor.broadcasts) == PUMP_BATCH + 3
    assert [b.seq for b in mp.monitor.broadcasts] == list(range(1, PUMP_BATCH + 4))
    assert [c["exception"].args[0] for c in reported] == ["a handler failed"]
    assert keys.telemetry(9) in seen            # handled after the failure (a malformed batch)
    assert sum(v for k, v in mp.monitor.dropped.items() if k.startswith("telemetry_")) == 1
