"""10,000 malformed, oversized, forged and replayed packets during a process run."""

import time

import zenoh

from tests.processes.conftest import wait_for
from tests.runtime.test_virtual import garbage_mix


def test_ten_thousand_bad_packets_are_counted_and_crash_nothing(fleet_factory):
    fleet = fleet_factory("garbage-test", overrides=["horizon=10"])
    fleet.start(time_scale=5)
    wait_for(lambda: time.time() >= fleet.sim_to_unix(1.0), 10, "t = 1 s simulated")
    run = fleet.run
    mix = garbage_mix(f"ppcnet/{run}/bcast/1", f"ppcnet/{run}/bcast/2", 10_000)
    # RELIABLE + BLOCK, as the agents publish: the default DROP may shed a burst
    pubs = {}
    for _, key, payload, _ in mix:
        if key not in pubs:
            pubs[key] = fleet.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE)
        pubs[key].put(payload)
    for pub in pubs.values():
        pub.undeclare()
    code, out, err, summary = fleet.monitor_result()
    assert code == 0 and summary["complete"] is True, err
    for q in fleet.nodes:
        assert fleet.procs[str(q)].wait(10) == 0
    want = {}
    for _, _, _, reason in mix:
        want[reason] = want.get(reason, 0) + 2        # followers 3, 4 (key 1) or 5, 6 (key 2)
    assert summary["dropped_packets"] == want
    assert sum(summary["monitor_dropped"].values()) == 10_000
    for edge, row in summary["edges"].items():
        assert row["sent"] == row["received"] + row["in_flight"], edge
