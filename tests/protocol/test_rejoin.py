"""A follower resuming a run from a reported state (a rejoin), built by
FollowerCore.resume with an explicit ``now`` and no processes: s_i decayed by
eq:s_flow, its sequence numbers continued, its held samples used, and a stale
state that breaks the barrier recovered at the start."""

import math

import pytest

from ppcnet.node import BarrierFault, FollowerCore, Sample, law_of
from ppcnet.performance import recovered_s, rho, s_decay
from ppcnet.scenario import from_dict

SCENARIO = {
    "name": "rejoin",
    "horizon": 20.0,
    "leader": {"trajectory": "sin(0.5*t)", "threshold": 0.01, "bounds": [-1.0, 1.0],
               "max_rate": 0.5},
    "defaults": {"rho_inf": 0.08, "decay": 0.6, "gain": 1.0, "theta": 10.0, "threshold": 0.01},
    "followers": [{"id": 1, "z0": 0.5, "rho0": 2.5},
                  {"id": 2, "z0": -0.5, "rho0": 2.5},
                  {"id": 3, "z0": 0.2, "rho0": 3.0, "theta": 3.0}],
    "edges": [{"from": 0, "to": 1}, {"from": 0, "to": 2},
              {"from": 1, "to": 3, "weight": 1.0}, {"from": 2, "to": 3, "weight": 2.0}],
}


@pytest.fixture(scope="module")
def sc():
    return from_dict(SCENARIO, "rejoin (tests/protocol/test_rejoin.py)")


def test_s_is_decayed_by_eq_s_flow_and_the_sequence_continues(sc):
    now, t_rep, s_rep = 7.25, 6.5, 0.04
    held = {1: 0.31, 2: 0.29}
    core = FollowerCore.resume(sc, 3, 0.33, s_rep, t_rep, held, 41, now, lookahead=0.05)
    s0 = s_rep * math.exp(-3.0 * (now - t_rep))                 # eq:s_flow, theta_3 = 3
    assert core.flow.s_seg == s_decay(s_rep, now - t_rep, 3.0) == pytest.approx(s0, rel=1e-15)
    assert core.flow.s_at(now) == core.flow.s_seg and core.faults == []
    assert (core.t, core.lookahead, core.law) == (now, 0.05, law_of(sc, 3))
    # the held samples: r_3 = 1 * 0.31 + 2 * 0.29, ehat_3 = h_3 z_3 - r_3 with h_3 = 3
    assert core.held == held and core.flow.r == 0.31 + 2 * 0.29
    assert core.telemetry(now)["ehat"] == pytest.approx(3 * 0.33 - 0.89, abs=1e-15)
    [b] = core.start()
    assert (b.t, b.node, b.value, b.seq) == (now, 3, 0.33, 42)
    sent = core.advance(sc.horizon)
    assert sent and [x.seq for x in sent] == list(range(43, 43 + len(sent)))
    assert all(now < x.t <= sc.horizon for x in sent)


def test_a_report_from_the_future_is_not_decayed(sc):
    # clocks of different hosts: the report's t may lie after now; s is kept
    core = FollowerCore.resume(sc, 3, 0.3, 0.04, 7.5, {1: 0.31, 2: 0.29}, 0, 7.25)
    assert core.flow.s_seg == 0.04 and core.start()[0].seq == 1


def test_a_stale_state_breaking_the_barrier_is_one_fault_at_the_start(sc):
    now = 12.0
    law = law_of(sc, 3)
    held = {1: -0.9, 2: -0.95}                       # the network moved on during the outage
    s_rep, t_rep, z = 0.01, 11.0, 0.8
    core = FollowerCore.resume(sc, 3, z, s_rep, t_rep, held, 7, now)
    ehat = 3 * z - (-0.9 + 2 * -0.95)                # 5.2, far beyond rho_3(12) + s
    rho_now = rho(now, law.rho0, law.rho_inf, law.decay)
    s0 = s_decay(s_rep, now - t_rep, law.theta)
    [fault] = core.faults
    assert fault == BarrierFault(now, 3, pytest.approx(ehat / (rho_now + s0), rel=1e-12),
                                 pytest.approx(ehat, rel=1e-15), s0,
                                 recovered_s(fault.ehat, rho_now), "start")
    assert core.flow.s_seg == fault.s_raised == abs(fault.ehat) / 0.9 - rho_now
    assert core.held == held
    assert core.start()[0].seq == 8
    # it goes on: its broadcasts, then a reception, without another fault
    core.advance(now + 1.0)
    core.receive(Sample(1, -0.89, 1, now + 1.0), now + 1.0)
    core.advance(sc.horizon)
    assert len(core.faults) == 1
    tel = core.telemetry(sc.horizon)
    assert abs(tel["ehat"]) < tel["rho"] + tel["s"]


def test_set_lookahead_changes_the_search_not_the_protocol(sc):
    a = FollowerCore.resume(sc, 3, 0.33, 0.04, 6.5, {1: 0.31, 2: 0.29}, 0, 7.25, lookahead=0.0)
    b = FollowerCore.resume(sc, 3, 0.33, 0.04, 6.5, {1: 0.31, 2: 0.29}, 0, 7.25, lookahead=0.0)
    b.set_lookahead(math.inf)
    assert b.lookahead == math.inf
    # a integrates one step per deadline; b searches on to its first trigger
    t_a, t_b = a.next_deadline(), b.next_deadline()
    ta, tb = a.advance(sc.horizon), b.advance(sc.horizon)
    assert t_a < t_b == tb[0].t
    # without receptions the steps do not depend on the look-ahead: the same broadcasts
    assert len(ta) >= 2 and ta == tb
