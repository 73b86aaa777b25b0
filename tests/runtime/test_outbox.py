"""The Outbox's cadence (records every 10 rows or 10 telemetry instants,
whatever the telemetry batch) and the memory bus's resolved subscriptions."""

import math

from ppcnet.clock import VirtualClock
from ppcnet.keys import Keys
from ppcnet.messages import (MAX_BATCH, ReceptionRecord, TelemetryRows, decode_reception,
                             decode_telemetry)
from ppcnet.runtime.agent import Outbox
from ppcnet.trace import Broadcast
from ppcnet.transport.memory import MemoryBus


def rows(node, ks):
    r = TelemetryRows(node)
    for k in ks:
        r.add((0.01 * k, float(k), 0.0, 0.0, 0.0, 1.0, 0.0, 0.0))
    return r


def record(k):
    return ReceptionRecord(2, 0.01 * k, 1, k, 0.01 * k, False, 0.0, 0.0, 0.0, 0.0, math.nan, 0.0)


def script():
    """(messages of one wake) x 40: a broadcast now and then, records, telemetry."""
    out = []
    for w in range(40):
        m = []
        if w % 3 == 0:
            m.append(Broadcast(0.01 * w, 2, 0.5, w))
        m += [record(100 * w + j) for j in range(w % 4)]
        m.append(rows(2, range(w * 2, w * 2 + (w % 5))))
        out.append(m)
    return out


def sent(telemetry_batch):
    puts = []
    box = Outbox(lambda k, p: puts.append((k.rsplit("/", 2)[1], p)), Keys("r"), 2,
                 telemetry_batch=telemetry_batch)
    for m in script():
        box.send(m)
    box.flush()
    return puts


def test_a_larger_telemetry_batch_keeps_every_row_and_the_records_cadence():
    small, large = sent(None), sent(64)
    # broadcasts and records go out at the same moments, in the same order
    def without_telemetry(puts):
        return [(k, p) for k, p in puts if k != "telemetry"]
    assert without_telemetry(small) == without_telemetry(large)
    assert sum(k == "event" for k, _ in small) > 3
    # the same telemetry rows, in fewer and larger messages
    def telemetry(puts):
        return [decode_telemetry(p)[1] for k, p in puts if k == "telemetry"]
    t_small, t_large = telemetry(small), telemetry(large)
    assert len(t_large) < len(t_small)
    flat = [r.tolist() for batch in t_small for r in batch]
    assert flat == [r.tolist() for batch in t_large for r in batch]
    assert len(flat) == sum(w % 5 for w in range(40))
    records = [r for k, p in small if k == "event" for r in decode_reception(p)]
    assert [r.seq for r in records] == [100 * w + j for w in range(40) for j in range(w % 4)]


def test_records_go_out_after_ten_telemetry_instants_even_when_few():
    puts = []
    box = Outbox(lambda k, p: puts.append(k), Keys("r"), 2, telemetry_batch=MAX_BATCH)
    box.send([record(1), rows(2, range(9))])
    assert puts == []
    box.send([rows(2, range(9, 10))])
    assert puts == ["ppcnet/r/event/2"]          # the record; telemetry waits for its batch
    box.flush()
    assert puts == ["ppcnet/r/event/2", "ppcnet/r/telemetry/2"]


def test_the_bus_resolves_a_key_again_after_a_new_subscription():
    bus = MemoryBus(VirtualClock())
    got = []
    bus.subscribe("a/b/c", lambda k, p, t: got.append(("exact", p)))
    bus.put("a/b/c", b"1")
    bus.subscribe("a/*/c", lambda k, p, t: got.append(("pattern", p)))
    bus.put("a/b/c", b"2")
    bus.put("a/x/c", b"3")
    bus.put("a/b", b"4")
    assert got == [("exact", b"1"), ("exact", b"2"), ("pattern", b"2"), ("pattern", b"3")]


def test_the_virtual_driver_reports_progress_at_most_every_thousandth_of_the_horizon():
    from ppcnet.runtime.agent import build_agents
    from ppcnet.runtime.virtual import run_virtual
    from ppcnet.scenario import load
    from ppcnet.transport.latency import LatencyModel, LinkModel
    from tests.conftest import CONFIGS

    sc = load(CONFIGS / "paper.yaml", ["horizon=2"])
    agents = build_agents(sc, LatencyModel(LinkModel()), 0.01, lookahead=0.02,
                          telemetry_wake_every=0)
    seen = []
    stats = run_virtual(agents, Keys("p"), progress=seen.append)
    assert seen == sorted(seen) and 100 < len(seen) <= 1001
    assert all(b - a >= 2 / 1000 for a, b in zip(seen, seen[1:]))
    assert seen[-1] > 2 - 2 / 1000 and stats["t_reached"] == 2.0
