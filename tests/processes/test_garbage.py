"""10,000 malformed, oversized, forged and replayed packets during a process run."""

import asyncio
import json
import time

import pytest
import zenoh

from ppcnet.runtime.faults import parse_done
from ppcnet.runtime.session import Start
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


def test_a_malformed_start_message_is_ignored_until_a_valid_one():
    async def main():
        start = Start(asyncio.get_running_loop())
        for bad in (b"\xff\xfe", b"[]", b'{"epoch_unix": 1}', b'{"epoch_unix": NaN, "time_scale": 1}',
                    b'{"epoch_unix": 5, "time_scale": 0}', b'{"epoch_unix": 5, "time_scale": -1}',
                    b'{"epoch_unix": 5, "time_scale": Infinity}', b'{"epoch_unix": "x", "time_scale": 1}'):
            start.on_sample("k", bad, 0.0)
        await asyncio.sleep(0)         # run what the calls scheduled on the loop (nothing)
        assert not start.future.done()
        start.on_sample("k", b'{"epoch_unix": 5.5, "time_scale": 2}', 0.0)
        return await asyncio.wait_for(start.future, 5)

    assert asyncio.run(main()) == (5.5, 2.0)


def test_a_final_report_is_checked_field_by_field():
    good = {"node": 3, "complete": True, "sent": 900, "telemetry": 3001, "records": 950,
            "dropped": {"size": 2}, "lost_injected": 0, "in_flight": {"1": 0},
            "lag": {"p99": 0.002, "max": 0.004}, "rejoined": None,
            "faults": [{"kind": "barrier", "node": 3, "t_sim": 5.0, "xi": -24.8, "ehat": -4.36,
                        "s": 0.05, "s_raised": 4.72, "at": "reception"}], "barrier_faults": 1}
    nodes = [0, 1, 2, 3]
    assert parse_done(json.dumps(good).encode(), 3, nodes) == good
    bad = [b"\xff", b"[]", b"{}",
           *(json.dumps({**good, **change}).encode() for change in (
               {"node": 2},                      # not the node of the key
               {"node": 9}, {"complete": "yes"}, {"sent": -1}, {"sent": 1.5}, {"records": True},
               {"dropped": {"size": "many"}}, {"dropped": "x"}, {"in_flight": {"a": 1}},
               {"lag": {"p99": "slow"}}, {"lag": [1, 2]}, {"rejoined": 5}, {"faults": "x"},
               {"faults": [{"kind": "barrier", "node": 2}]}, {"barrier_faults": -1}))]
    for payload in bad:
        with pytest.raises((ValueError, KeyError, TypeError)):
            parse_done(payload, 3, nodes)
    nan = json.dumps({**good, "lag": {"p99": float("nan"), "max": 1.0}}).encode()
    with pytest.raises(ValueError):
        parse_done(nan, 3, nodes)
