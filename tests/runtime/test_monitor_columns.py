"""The vectorised monitor: reception records kept as columns, grouped into
updates, written to the event log and counted per edge exactly as the
per-row monitor did; malformed telemetry batches counted and dropped."""

import json
import math
import struct
from collections import Counter, defaultdict

import numpy as np
import pytest

from ppcnet.certificate import certify
from ppcnet.messages import ReceptionRecord, Telemetry, encode_reception, encode_telemetry
from ppcnet.monitor import Monitor
from ppcnet.trace import Update
from ppcnet.transport.latency import LinkModel
from tests.runtime.conftest import virtual_run


class Log:
    def __init__(self):
        self.lines = []

    def write(self, record):
        self.lines.append(json.dumps(record) + "\n")

    def write_text(self, text):
        self.lines.append(text)


def per_row_updates(receptions):
    """The grouping of the per-row monitor this one replaced."""
    groups = defaultdict(list)
    for r in receptions:
        groups[r.node, r.t].append(r)
    out = []
    for (node, t), recs in sorted(groups.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        r = recs[0]
        out.append(Update(t, node, tuple(x.sender for x in recs), r.ehat_before, r.ehat_after,
                          r.s_before, r.s_after))
    return out


@pytest.fixture(scope="module")
def jittered(paper):
    """Delays and losses: receptions of several senders at one instant, out of order."""
    return virtual_run(paper, LinkModel(0.01, 0.005, 0.05), seed=3)


def test_updates_and_edges_equal_the_per_row_computation(jittered, paper):
    _, monitor, summary = jittered
    recs = monitor.receptions
    assert len(recs) == monitor.n_receptions > 4000
    for i in paper.graph.ids:
        assert monitor.n_receptions_of(i) == sum(r.node == i for r in recs) > 0
    ups = monitor.updates()
    assert ups == per_row_updates(recs)
    got = Counter((r.sender, r.node) for r in recs)
    for q, i, _ in paper.graph.edges:
        assert summary["edges"][f"{q}->{i}"]["received"] == got[q, i]


def unchecked(mon):
    """``mon`` taking records the scenario rules out (senders node 3 does not hear,
    instants past the horizon): these tests are of formatting and grouping;
    the checks are test_reception_check.py's."""
    mon._rec_check = lambda node, rows: None
    return mon


def test_records_of_one_instant_group_in_arrival_order_across_batches(paper):
    mon = unchecked(Monitor(paper, certify(paper), 0.01))
    def rec(node, t, sender, seq, e):
        return ReceptionRecord(node, t, sender, seq, t - 0.01, False, e, -e, 0.0, 0.0, math.nan, 0.0)
    batches = {3: [rec(3, 0.5, 1, 4, 0.1), rec(3, 0.5, 2, 7, 0.2), rec(3, 0.25, 2, 6, 0.3)],
               4: [rec(4, 0.5, 2, 7, 0.4), rec(4, 0.25, 3, 1, 0.5)]}
    mon.on_payload("ppcnet/r/event/4", encode_reception(batches[4]))
    mon.on_payload("ppcnet/r/event/3", encode_reception(batches[3]))
    mon.on_payload("ppcnet/r/event/3", encode_reception([rec(3, 0.5, 9, 1, 0.9)]))
    ups = mon.updates()
    assert ups == per_row_updates(mon.receptions)
    assert [(u.t, u.node, u.senders, u.ehat_before) for u in ups] == [
        (0.25, 3, (2,), 0.3), (0.25, 4, (3,), 0.5), (0.5, 3, (1, 2, 9), 0.1), (0.5, 4, (2,), 0.4)]


@pytest.mark.parametrize("n", [7, 40])     # a small batch is formatted row by row, a large by columns
def test_reception_lines_are_json_dumps_text(paper, n):
    mon = unchecked(Monitor(paper, certify(paper), 0.01))
    mon.log = Log()
    recs = [ReceptionRecord(3, 0.1 * k + 1 / 3, 1 + k % 5, k, 0.1 * k, k % 2 == 0, 0.1, -0.2,
                            1e-17 * k, 0.05 + k, math.nan if k % 3 else 1e-4 * k, 0.002 * k)
            for k in range(n)]
    mon.on_payload("ppcnet/r/event/3", encode_reception(recs))
    odd = [ReceptionRecord(3, 2.0, 1, 9, 1.9, False, 0.1, -0.2, math.nan, math.inf, 1.0, 0.0)]
    mon.on_payload("ppcnet/r/event/3", encode_reception(odd))
    big = [ReceptionRecord(3, 2.0 + k, 1, 10 + k, 1.9, False, 0.1, -0.2, 0.0, 1.0, math.nan,
                           -math.inf if k == n - 1 else 0.0) for k in range(n)]
    mon.on_payload("ppcnet/r/event/3", encode_reception(big))
    # an infinite wall latency (a forged record: agents make none) is null, as json.dumps makes it
    wild = [ReceptionRecord(3, 50.0 + k, 1, 100 + k, 49.0, False, 0.1, -0.2, 0.0, 1.0,
                            math.inf if k == 0 else 0.5, 0.0) for k in range(n)]
    mon.on_payload("ppcnet/r/event/3", encode_reception(wild))
    want = "".join(json.dumps({
        "type": "reception", "t": m.t, "node": m.node, "sender": m.sender, "seq": m.seq,
        "t_sent": m.t_sent, "adverse": m.adverse, "s_before": m.s_before, "s_after": m.s_after,
        "latency_wall": m.latency_wall if math.isfinite(m.latency_wall) else None,
        "latency_injected": m.latency_injected}) + "\n" for m in recs + odd + big + wild)
    assert "".join(mon.log.lines) == want
    assert "NaN" in want and "null" in want and "Infinity" in want
    assert [r.seq for r in mon.receptions] == [*range(n), 9, *range(10, 10 + n),
                                               *range(100, 100 + n)]


@pytest.mark.parametrize("n", [7, 40])     # a small batch is formatted row by row, a large by columns
def test_reception_lines_that_repeat_broadcast_instants_are_json_dumps_text(paper, n):
    """t and t_sent equal to each other and to the instants of broadcasts the
    monitor has logged (whose text it reuses), also at 0.0 and -0.0, and
    instants it never saw: the text json.dumps gives every line."""
    from ppcnet.messages import encode_broadcast
    from ppcnet.trace import Broadcast
    mon = Monitor(paper, certify(paper), 0.01)
    mon.log = Log()
    times = [0.0, -0.0, *(0.1 * k + 1 / 3 for k in range(n))]
    bs = [Broadcast(t, 1, 0.5, k) for k, t in enumerate(times)]
    for b in bs:
        mon.on_payload("ppcnet/r/bcast/1", encode_broadcast(b))
    pairs = [(t, t) for t in times] + [(0.0, -0.0), (-0.0, 0.0), (times[3], times[2]),
                                      (times[4] + 1e-3, times[4]), (1 / 7, 1 / 7), (2 / 7, 0.0)]
    recs = [ReceptionRecord(3, t, 1, k, ts, False, 0.1, -0.2, 0.0, 1.0, math.nan, 0.0)
            for k, (t, ts) in enumerate(pairs)]
    for a in range(0, len(recs), n):
        mon.on_payload("ppcnet/r/event/3", encode_reception(recs[a:a + n]))
    want = [json.dumps({"type": "broadcast", "t": b.t, "node": b.node, "seq": b.seq,
                        "value": b.value}) + "\n" for b in bs]
    want.append("".join(json.dumps({
        "type": "reception", "t": m.t, "node": m.node, "sender": m.sender, "seq": m.seq,
        "t_sent": m.t_sent, "adverse": m.adverse, "s_before": m.s_before, "s_after": m.s_after,
        "latency_wall": None, "latency_injected": m.latency_injected}) + "\n" for m in recs))
    got = mon.log.lines
    assert got[:len(bs)] == want[:-1] and "".join(got[len(bs):]) == want[-1]
    assert '"t": -0.0' in want[-1] and '"t_sent": -0.0' in want[-1]


def test_broadcast_lines_are_json_dumps_text(paper_virtual):
    from ppcnet.messages import encode_broadcast
    from ppcnet.trace import Broadcast
    sc = paper_virtual[0][1].scenario
    cert = certify(sc)
    mon = Monitor(sc, cert, 0.01)
    mon.log = Log()
    bs = [Broadcast(0.1 + 1 / 3, 2, -1.0 / 7, 1), Broadcast(1e-300, 2, 5e-324, 2),
          Broadcast(12.3456789012345, 2, -0.0, 3), Broadcast(sc.horizon, 2, -1.5e-17, 4),
          Broadcast(sc.horizon, 2, cert.plausible_values[1], 5)]       # (1e16: out of range)
    for b in bs:
        mon.on_payload("ppcnet/r/bcast/2", encode_broadcast(b))
    assert mon.log.lines == [json.dumps({"type": "broadcast", "t": b.t, "node": b.node,
                                         "seq": b.seq, "value": b.value}) + "\n" for b in bs]


def test_telemetry_off_the_grid_is_counted_and_dropped(paper):
    mon = Monitor(paper, certify(paper), 0.01)
    good = [Telemetry(2, 0.01 * k, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0) for k in range(3)]
    mon.on_payload("ppcnet/r/telemetry/2", encode_telemetry(good))
    far = [Telemetry(2, 1e12, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0)]        # would allocate 1e14 instants
    mon.on_payload("ppcnet/r/telemetry/2", encode_telemetry(far))
    past = [Telemetry(2, paper.horizon + 0.01, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0)]
    mon.on_payload("ppcnet/r/telemetry/2", encode_telemetry(past))
    last = [Telemetry(2, paper.horizon, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0)]
    mon.on_payload("ppcnet/r/telemetry/2", encode_telemetry(last))
    bad_kind = bytearray(encode_telemetry(good))
    bad_kind[1] = 2
    mon.on_payload("ppcnet/r/telemetry/2", bytes(bad_kind))
    short = struct.pack("<BBIH", 1, 4, 2, 3) + b"\0" * 64
    mon.on_payload("ppcnet/r/telemetry/2", short)
    assert mon.dropped == {"telemetry_out_of_range": 2, "telemetry_kind": 1, "telemetry_size": 1}
    assert mon.grid.count(2) == 4 and mon.grid.data.shape[1] == round(paper.horizon / 0.01) + 1
    assert np.isclose(mon.grid.last(2).t, paper.horizon)


def test_the_monitor_flushes_its_sink_every_so_many_rows_when_asked(paper):
    class Sink:
        flushes, rows = 0, 0

        def telemetry(self, node, rows):
            self.rows += len(rows)

        def flush(self):
            self.flushes += 1

    def feed(mon, batches):
        for b in range(batches):
            mon.on_payload("ppcnet/r/telemetry/1", encode_telemetry(
                [Telemetry(1, 0.01 * (5 * b + j), 1.0, 1.0, 0.0, 0.0, 1.0, 0.0) for j in range(5)]))

    never, every = Monitor(paper, certify(paper), 0.01, sink=Sink()), Monitor(
        paper, certify(paper), 0.01, sink=Sink())
    every.sink_flush_rows = 12
    feed(never, 10)
    feed(every, 10)
    assert never.sink.flushes == 0 and never.sink.rows == every.sink.rows == 50
    assert every.sink.flushes == 3          # after rows 15, 30, 45


def test_a_broadcast_after_the_horizon_is_dropped_and_its_sequence_number_not_taken(paper):
    import math

    from ppcnet.messages import encode_broadcast
    from ppcnet.trace import Broadcast
    mon = Monitor(paper, certify(paper), 0.01)
    h = paper.horizon
    for b in (Broadcast(h, 2, 0.5, 1), Broadcast(math.nextafter(h, math.inf), 2, 0.5, 10**9),
              Broadcast(h, 2, 0.5, 2)):
        mon.on_payload("ppcnet/r/bcast/2", encode_broadcast(b))
    assert mon.dropped == {"late_instant": 1}
    assert [(b.t, b.seq) for b in mon.broadcasts] == [(h, 1), (h, 2)]


def test_a_broadcast_no_state_can_take_is_dropped_and_its_sequence_number_not_taken(paper):
    # as the agents do (Certificate.plausible_values): before, the monitor took seq 10**9
    # and dropped every later genuine broadcast of that node as a replay
    from ppcnet.messages import encode_broadcast
    from ppcnet.trace import Broadcast
    cert = certify(paper)
    lo, hi = cert.plausible_values
    mon = Monitor(paper, cert, 0.01)
    for b in (Broadcast(1.0, 2, hi, 1), Broadcast(1.5, 2, math.nextafter(hi, math.inf), 10**9),
              Broadcast(1.6, 2, lo - 1.0, 10**9), Broadcast(2.0, 2, lo, 2)):
        mon.on_payload("ppcnet/r/bcast/2", encode_broadcast(b))
    assert mon.dropped == {"out_of_range": 2}
    assert [(b.t, b.seq) for b in mon.broadcasts] == [(1.0, 1), (2.0, 2)]
