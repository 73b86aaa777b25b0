"""A forged sample that breaks the barrier, fed to a fleet of processes, and
a rejoin outside the barrier: the agents recover, report their faults to
the monitor in ctl/done, and the run completes."""

import json
import math
import time

import zenoh

from ppcnet.trace import Broadcast
from ppcnet.messages import encode_broadcast
from ppcnet.performance import rho
from ppcnet.runtime.agent_process import _rejoining_agent
from ppcnet.runtime.faults import parse_done
from ppcnet.transport.latency import LatencyModel, LinkModel
from ppcnet.transport.zenoh import make_config
from tests.processes.conftest import wait_for


def publisher_config(fleet) -> zenoh.Config:
    """The connection of the test's publisher: an authorised client of the
    fleet's router (the one place to adapt when a run needs credentials)."""
    return make_config(None, [fleet.endpoint], None, mode="client")


def test_fifty_forged_samples_on_bcast_1_of_a_fleet(fleet_factory):
    fleet = fleet_factory("barrier-test", overrides=["horizon=8"])
    fleet.start(time_scale=4)
    wait_for(lambda: time.time() >= fleet.sim_to_unix(2.0), 10, "t = 2 s simulated")
    with zenoh.open(publisher_config(fleet)) as session:
        pub = session.declare_publisher(f"ppcnet/{fleet.run}/bcast/1",
                                        congestion_control=zenoh.CongestionControl.BLOCK,
                                        reliability=zenoh.Reliability.RELIABLE)
        for k in range(50):
            pub.put(encode_broadcast(Broadcast(2.0, 1, 5.0, 10**6 + k)))
        pub.undeclare()
    code, out, err, summary = fleet.monitor_result()
    assert code == 0 and summary["complete"] is True and summary["t_reached"] == 8.0, err
    for q in fleet.nodes:
        assert fleet.procs[str(q)].wait(10) == 0
    faults = summary["faults"]
    assert sorted((f["node"], f["kind"]) for f in faults) == [(3, "barrier"), (4, "barrier")]
    assert summary["barrier_faults"] == {"total": 2, "per_node": {"3": 1, "4": 1}}
    for f in faults:
        assert f["at"] == "reception" and abs(f["xi"]) > 1 and 2.0 <= f["t_sim"] < 8.0
        assert f"barrier broken: node {f['node']} at t = {f['t_sim']:.6g} s" in out
    assert "broken barriers -> BOUNDS VIOLATED" in out
    events = [json.loads(line) for line in (fleet.out / "events.jsonl").read_text().splitlines()]
    assert sorted(e["node"] for e in events if e["type"] == "fault") == [3, 4]


def test_a_rejoin_outside_the_barrier_starts_with_the_shared_recovery(paper):
    # node 3 last reported z = -0.95 at t = 10; by t = 12.5 its in-neighbour 1 is at -0.05
    state = {"t": 10.0, "z": -0.95, "s": 0.02, "seq": 400, "held": {"1": -0.05},
             "last_seq": {"1": 700}}
    now = 12.5
    agent, rejoined = _rejoining_agent(paper, 3, LatencyModel(LinkModel(), {}, seed=0), 0.01,
                                       state, now)
    f = paper.follower[3]
    s = 0.02 * math.exp(-f.theta * 2.5)
    rho_now = rho(now, f.rho0, f.rho_inf, f.decay)
    ehat = 1.0 * -0.95 - 1.0 * -0.05                       # h_3 z_3 - a_31 zhat_1
    [fault] = agent.faults()
    assert fault == {"kind": "barrier", "node": 3, "t_sim": now, "xi": ehat / (rho_now + s),
                     "ehat": ehat, "s": s, "s_raised": abs(ehat) / 0.9 - rho_now,
                     "at": "start"}
    assert rejoined["s_raised_for_barrier"] is True and rejoined["s"] == fault["s_raised"]
    # and its final report carries it, as parse_done checks it
    done = {"node": 3, "complete": True, "faults": agent.faults(), "barrier_faults": 1}
    assert parse_done(json.dumps(done).encode(), 3, [0, 3])["faults"] == [fault]


def test_a_final_report_s_barrier_faults_are_checked():
    good = {"kind": "barrier", "node": 3, "t_sim": 5.0, "xi": -24.8, "ehat": -4.36, "s": 0.05,
            "s_raised": 4.72, "at": "reception"}

    def done(faults, count=None):
        msg = {"node": 3, "complete": True, "faults": faults}
        if count is not None:
            msg["barrier_faults"] = count
        return json.dumps(msg).encode()
    parsed = parse_done(done([good], 250), 3, [0, 3])
    assert parsed["faults"] == [good] and parsed["barrier_faults"] == 250
    assert parse_done(done([]), 3, [0, 3])["barrier_faults"] == 0
    for bad in ([{**good, "node": 4}], [{**good, "kind": "lost"}], [{**good, "xi": "big"}],
                [{**good, "t_sim": float("inf")}], [{**good, "at": "later"}], [5], {"a": 1},
                [good] * 101):
        try:
            parse_done(done(bad), 3, [0, 3])
        except (ValueError, KeyError, TypeError):
            continue
        raise AssertionError(f"accepted {bad!r}")
