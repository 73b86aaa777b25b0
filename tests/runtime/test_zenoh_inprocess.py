"""Every agent on one asyncio loop in one process over real Zenoh on
127.0.0.1, at time scale 10, with an outsider publishing garbage."""

import json
import threading

import pytest
import zenoh

from ppcnet.trace import Broadcast
from ppcnet.messages import encode_broadcast
from ppcnet.options import OutputOptions, RunOptions, ZenohOptions
from ppcnet.runtime.outputs import free_port
from ppcnet.runtime.run import execute
from ppcnet.transport.zenoh import make_config

GARBAGE_ROUNDS = 300


def _garbage(port, run, stop):
    cfg = make_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    with zenoh.open(cfg) as session:
        pubs = {k: session.declare_publisher(f"ppcnet/{run}/bcast/{k}",
                                             congestion_control=zenoh.CongestionControl.BLOCK)
                for k in (1, 2)}
        # wait until every subscriber of the run is declared (a condition, with a
        # deadline): the run declares them all before its leader's first broadcast,
        # and Zenoh delivers declarations and samples of one session in order, so
        # once that broadcast is here, bcast/1 and bcast/2 have all their receivers
        # (matching_status alone is true with the first of them: once, the
        # receivers of bcast/2 were not declared yet and all its garbage was lost)
        started = threading.Event()
        sub = session.declare_subscriber(f"ppcnet/{run}/bcast/0", lambda sample: started.set())
        started.wait(10)
        sub.undeclare()
        for _ in range(GARBAGE_ROUNDS):
            pubs[1].put(b"\x00garbage")                                       # size
            pubs[2].put(encode_broadcast(Broadcast(1.0, 1, 5.0, 10**9)))   # sender != key
        stop.wait(30)


@pytest.fixture(scope="module")
def zenoh_run(paper, tmp_path_factory):
    out = tmp_path_factory.mktemp("zrun")
    port = free_port()
    run = "zt"
    stop = threading.Event()
    thread = threading.Thread(target=_garbage, args=(port, run, stop), daemon=True)
    thread.start()
    try:
        summary = execute(RunOptions(paper, time_scale=10.0, outputs=OutputOptions(out), run_name=run,
                                     zenoh=ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",)),
                                     progress=False))
    finally:
        stop.set()
        thread.join(10)
    return summary, out


def test_counts_match_the_reference(zenoh_run, paper_trace):
    summary, _ = zenoh_run
    ref = sum(1 for b in paper_trace.broadcasts if b.t > 0)
    brief = {k: summary[k] for k in ("transmissions", "complete", "t_reached", "lag", "latency")}
    assert abs(summary["transmissions"]["total"] - ref) <= 0.02 * ref, brief
    assert summary["mode"] == "inprocess" and summary["complete"] is True, brief


def test_every_broadcast_is_received_by_every_out_neighbour(zenoh_run):
    summary, _ = zenoh_run
    for edge, row in summary["edges"].items():
        assert row["sent"] == row["received"] + row["in_flight"], edge


def test_lag_and_latency_are_reported(zenoh_run):
    summary, _ = zenoh_run
    lag = summary["lag"]
    assert lag["p99"] is not None and lag["max"] >= lag["p99"] >= 0
    per_node = lag["per_node"]
    assert set(per_node) == {str(q) for q in range(7)}         # measured per agent
    assert lag["p99"] == max(v["p99"] for v in per_node.values())
    assert lag["max"] == max(v["max"] for v in per_node.values())
    lat = summary["latency"]
    assert 0 < lat["p50"] <= lat["p99"] <= lat["max"] < 1.0


def test_garbage_is_counted_and_dropped(zenoh_run):
    summary, _ = zenoh_run
    # bcast/1 feeds followers 3 and 4, bcast/2 feeds 5 and 6
    assert summary["dropped_packets"] == {"size": 2 * GARBAGE_ROUNDS,
                                          "sender_mismatch": 2 * GARBAGE_ROUNDS}
    assert summary["monitor_dropped"] == {"size": GARBAGE_ROUNDS,
                                          "sender_mismatch": GARBAGE_ROUNDS}


def test_outputs_are_written(zenoh_run):
    summary, out = zenoh_run
    saved = json.loads((out / "summary.json").read_text())
    assert saved["transmissions"] == summary["transmissions"]
    lines = (out / "events.jsonl").read_text().splitlines()
    kinds = {json.loads(line)["type"] for line in lines}
    assert kinds == {"header", "broadcast", "reception"}
    assert json.loads(lines[0])["type"] == "header"            # what ppcnet replay needs
    assert sum(1 for line in lines if '"type": "broadcast"' in line) == \
        summary["transmissions"]["total"] + 7
    assert (out / "recording.rrd").stat().st_size > 0
