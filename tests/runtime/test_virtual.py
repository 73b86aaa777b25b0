"""The agents on the virtual clock over the memory transport."""

import math
import struct

import numpy as np
import pytest

from ppcnet.certificate import certify
from ppcnet.messages import encode_broadcast
from ppcnet.metrics import summarize
from ppcnet.trace import Broadcast, sample_reference
from ppcnet.transport.latency import LinkModel
from tests.runtime.conftest import virtual_run


@pytest.fixture(scope="module")
def reference_summary(paper, paper_trace):
    return summarize(paper, certify(paper), sample_reference(paper_trace), paper_trace.broadcasts,
                     paper_trace.updates, "reference", 0.0)


def log_of(monitor):
    return ([(b.t, b.node, b.seq, b.value) for b in monitor.broadcasts],
            [(r.t, r.node, r.sender, r.seq, r.adverse, r.s_after) for r in monitor.receptions])


def test_zero_latency_matches_the_reference(paper_virtual, reference_summary):
    _, _, summary = paper_virtual
    ref = reference_summary
    n, m = summary["transmissions"]["total"], ref["transmissions"]["total"]
    assert abs(n - m) <= 0.005 * m
    for q, count in ref["transmissions"]["per_node"].items():
        assert abs(summary["transmissions"]["per_node"][q] - count) <= max(2, 0.01 * count)
    for key in ("sampled", "continuous"):
        assert abs(summary["max_normalized"][key] - ref["max_normalized"][key]) < 1e-3
    assert summary["violations"] == {"sampled": 0, "continuous": 0, "s_bound": 0, "leader_bound": 0}
    assert summary["telemetry"]["instants"] == 3001 and summary["telemetry"]["incomplete_instants"] == 0


def test_every_broadcast_reaches_every_out_neighbour(paper_virtual):
    _, _, summary = paper_virtual
    for edge, row in summary["edges"].items():
        assert row["sent"] == row["received"] + row["in_flight"], edge
        assert row["sent"] > 900


def test_same_seed_same_event_log(paper):
    link = LinkModel(0.01, 0.005, 0.05)
    _, a, _ = virtual_run(paper, link, seed=3)
    _, b, _ = virtual_run(paper, link, seed=3)
    _, c, _ = virtual_run(paper, link, seed=4)
    assert log_of(a) == log_of(b)
    assert log_of(a) != log_of(c)


def test_injected_loss_is_counted_and_not_a_drop(paper):
    agents, _, summary = virtual_run(paper, LinkModel(0.0, 0.0, 0.1), seed=1)
    lost = sum(a.lost_injected for a in agents.values())
    assert 0.07 * 6000 < lost < 0.13 * 6000
    assert all(not a.dropped for a in agents.values())
    for row in summary["edges"].values():
        assert row["received"] < row["sent"]


def test_twenty_ms_delay_is_audited_truthfully(paper):
    """With 20 ms injected delay the run completes, and the monitor's counts
    equal an independent recount from the raw telemetry and records."""
    _, mon, summary = virtual_run(paper, LinkModel(0.02))
    assert summary["t_reached"] == pytest.approx(30.0)
    sc = paper
    smp, _ = mon.samples()
    ids = sc.graph.ids
    rho = np.array([[(sc.follower[i].rho0 - sc.follower[i].rho_inf) * math.exp(-sc.follower[i].decay * t)
                     + sc.follower[i].rho_inf for t in smp.t] for i in ids])
    W = sc.graph.W
    e = W @ (smp.z - smp.z0)
    delta = np.array([[sc.delta[i]] for i in ids])
    cont = int(np.sum(~(np.abs(e) / (rho + delta + smp.s) < 1)))
    grid_sampled = int(np.sum(~(np.abs(smp.ehat) / (rho + smp.s) < 1)))
    jumps = 0
    for r in {(r.node, r.t): r for r in mon.receptions}.values():
        f = sc.follower[r.node]
        rt = (f.rho0 - f.rho_inf) * math.exp(-f.decay * r.t) + f.rho_inf
        jumps += (abs(r.ehat_before) >= rt + r.s_before) + (abs(r.ehat_after) >= rt + r.s_after)
    assert summary["violations"]["continuous"] == cont
    assert summary["violations"]["sampled"] == grid_sampled + jumps
    # the 20 ms of delay is visible in the records
    assert summary["latency_injected_sim"]["p50"] == pytest.approx(0.02)


def garbage_mix(key1, key2, n, t0=0.05, dt=0.0025):
    """n payloads of nine kinds: malformed, oversized, forged, replayed, past the horizon,
    a value no state takes (with a sequence number far ahead: taking it would make every
    genuine later one a replay)."""
    good = encode_broadcast(Broadcast(5.0, 1, 123.0, 10**9))     # a plausible forged sample
    kinds = [
        (key1, b"garbage", "size"),
        (key1, good + b"\0" * 100, "oversized"),
        (key1, b"\x09" + good[1:], "version"),
        (key1, good[:1] + b"\x07" + good[2:], "kind"),
        (key1, good[:22] + struct.pack("<d", math.inf) + good[30:], "non_finite"),
        (key2, good, "sender_mismatch"),
        (key1, encode_broadcast(Broadcast(0.0, 1, 9.0, 0)), "replayed"),
        (key1, encode_broadcast(Broadcast(1e10, 1, 0.5, 10**8)), "late_instant"),    # after the end
        (key1, encode_broadcast(Broadcast(0.04, 1, 1e6, 10**9)), "out_of_range"),
    ]
    out = []
    for k in range(n):
        key, payload, reason = kinds[k % len(kinds)]
        out.append((t0 + dt * (k // len(kinds)), key, payload, reason))
    return out


def test_ten_thousand_garbage_and_forged_payloads_change_nothing(paper, paper_virtual):
    _, clean, _ = paper_virtual
    mix = garbage_mix("ppcnet/test/bcast/1", "ppcnet/test/bcast/2", 10_000)
    agents, mon, summary = virtual_run(paper, injections=[(t, k, p) for t, k, p, _ in mix])
    dropped = {}
    for a in agents.values():
        for reason, n in a.dropped.items():
            dropped[reason] = dropped.get(reason, 0) + n
    want = {}
    for _, _, _, reason in mix:               # each payload reaches two followers
        want[reason] = want.get(reason, 0) + 2
    assert dropped == want
    assert sum(dropped.values()) == 20_000
    assert sum(mon.dropped.values()) == 10_000
    assert log_of(mon) == log_of(clean)


def test_forged_reception_records_change_nothing_in_the_summary(paper, paper_virtual):
    # records the scenario rules out (ReceptionCheck): before, each was audited and measured
    # (a fake sampled violation, an edge 4->1 with 999999999 losses in the network budget)
    from ppcnet.messages import ReceptionRecord, encode_reception
    _, clean, clean_summary = paper_virtual

    def record(**kw):
        base = dict(node=1, t=1.0, sender=0, seq=5, t_sent=1.0, adverse=False, ehat_before=0.1,
                    ehat_after=0.1, s_before=0.0, s_after=0.0, latency_wall=math.nan,
                    latency_injected=0.0)
        return encode_reception([ReceptionRecord(**{**base, **kw})])
    forged = [record(t=1e10, t_sent=1e10), record(t=-5.0, t_sent=-5.0),
              record(sender=4, seq=10**9), record(t_sent=math.nan)]
    injections = [(0.05 + 0.01 * k, "ppcnet/test/event/1", forged[k % 4]) for k in range(40)]
    _, mon, summary = virtual_run(paper, injections=injections)
    assert mon.dropped == {"event_out_of_range": 30, "event_not_in_neighbour": 10}
    assert log_of(mon) == log_of(clean)
    for key in ("transmissions", "network", "edges", "violations", "violations_network",
                "max_normalized", "max_s", "adverse_receptions", "latency"):
        assert summary[key] == clean_summary[key], key
    assert summary["monitor_dropped"] == {"event_out_of_range": 30, "event_not_in_neighbour": 10}


def test_a_sample_released_just_past_the_horizon_stays_in_flight():
    # helper-40's case: a delay that releases one broadcast of node 1 in (H, H + 1e-12], where
    # the agents' last telemetry instant may lie; the agent applied it after its horizon, and the
    # monitor (which refuses records past the horizon) then dropped that genuine batch whole
    from ppcnet.scenario import load
    from tests.conftest import CONFIGS
    sc = load(str(CONFIGS / "paper.yaml"), ["horizon=1.0"])
    h = sc.horizon
    _, m0, _ = virtual_run(sc, LinkModel(0.59, 0.0, 0.0))
    tb = next(b.t for b in m0.broadcasts if b.node == 1 and 0.3 < b.t < 0.4)
    d = h - tb
    while tb + d <= h:
        d = math.nextafter(d, math.inf)
    assert h < tb + d <= h + 1e-12
    agents, mon, summary = virtual_run(sc, LinkModel(d, 0.0, 0.0))
    assert mon.dropped == {}
    assert mon.n_receptions == sum(a.records for a in agents.values())
    for q, a in agents.items():
        assert all(u.t <= h for u in getattr(a.core, "receptions", [])), q
    for edge, row in summary["edges"].items():
        assert row["sent"] == row["received"] + row["in_flight"], edge
    assert sum(row["in_flight"] for row in summary["edges"].values()) >= 1
