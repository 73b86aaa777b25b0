"""Separate processes on 127.0.0.1: launch, faults, Ctrl-C, parallel runs."""

import json
import os
import signal
import subprocess
import time

import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from tests.conftest import CONFIGS
from tests.processes.conftest import PPCNET, pids_of, wait_for

PAPER = str(CONFIGS / "paper.yaml")


def fault_rows(rrd) -> list[tuple[str, str, float]]:
    """(entity, text, sim_time s) of every row logged under /faults."""
    rows = []
    for chunk in RrdReader(str(rrd)).stream():
        if not chunk.entity_path.startswith("/faults"):
            continue
        batch = chunk.to_record_batch()
        times = batch.column("sim_time").cast(pa.int64()).to_pylist()
        for text, t in zip(batch.column("TextLog:text").to_pylist(), times):
            rows.append((chunk.entity_path, text[0], t / 1e9))
    return sorted(rows, key=lambda r: r[2])


def faults_as_logged(summary) -> list[tuple[str, str]]:
    """The summary's faults as the sink logs them."""
    def text(f):
        if f["kind"] == "barrier":
            return (f"barrier broken, xi = {f['xi']:.6g}; s raised to {f['s_raised']:.6g} "
                    "(|xi| = 0.9)")
        return {"lost": "lost liveliness", "rejoined": "rejoined"}[f["kind"]]
    return [(f"/faults/node_{f['node']}", f"node {f['node']}: {text(f)}") for f in summary["faults"]]


@pytest.fixture(scope="module")
def launched(tmp_path_factory, paper_trace):
    out = tmp_path_factory.mktemp("launch")
    proc = subprocess.run([*PPCNET, "launch", PAPER, "--time-scale", "5", "--out", str(out),
                           "--run-name", "launch-test"], capture_output=True, text=True, timeout=120)
    return proc, json.loads((out / "summary.json").read_text()), out


def test_launch_matches_the_reference(launched, paper_trace):
    proc, summary, _ = launched
    assert proc.returncode == 0, proc.stderr
    ref = sum(1 for b in paper_trace.broadcasts if b.t > 0)
    assert summary["mode"] == "processes" and summary["complete"] is True
    assert abs(summary["transmissions"]["total"] - ref) <= 0.02 * ref
    assert summary["faults"] == []
    assert summary["dropped_packets"] == {}
    # every agent reported its own lag; the run's is the worst agent's
    per_node = summary["lag"]["per_node"]
    assert set(per_node) == {str(q) for q in range(7)}
    assert summary["lag"]["max"] == max(v["max"] for v in per_node.values()) > 0


def test_launch_delivers_every_broadcast(launched):
    _, summary, _ = launched
    for edge, row in summary["edges"].items():
        assert row["sent"] == row["received"] + row["in_flight"], edge


def test_launch_leaves_no_process_and_readable_files(launched):
    proc, summary, out = launched
    assert "ppcnet launch: run 'launch-test'" in proc.stdout
    assert pids_of("launch-test") == []
    lines = (out / "events.jsonl").read_text().splitlines()
    assert len(lines) > 10000
    assert sum(1 for _ in RrdReader(str(out / "recording.rrd")).stream()) > 0


def test_a_clean_launch_records_no_fault(launched):
    # the tokens vanish at the end of a clean run, after each node's done message
    # or before it (other keys, other threads): neither is a fault, in the
    # summary or in the recording
    _, summary, out = launched
    assert summary["faults"] == []
    assert fault_rows(out / "recording.rrd") == []


def test_a_killed_follower_is_detected_and_the_run_completes(fleet_factory):
    fleet = fleet_factory("kill-test")
    fleet.start(time_scale=5)
    wait_for(lambda: time.time() >= fleet.sim_to_unix(10.0), 10, "t = 10 s simulated")
    killed_at = time.time()
    os.kill(fleet.procs["3"].pid, signal.SIGKILL)
    code, out, err, summary = fleet.monitor_result()
    assert len(summary["faults"]) == 1, summary["faults"]
    [fault] = summary["faults"]
    assert fault["node"] == 3 and fault["kind"] == "lost"
    assert fault["detected_at_unix"] - killed_at < 0.1
    assert 9.9 < fault["t_sim"] < 10.6
    assert "fault: node 3 lost" in out
    # the others went on to the horizon, holding 3's last sample (3 is a leaf)
    assert summary["t_reached"] == 30.0
    others = {q: n for q, n in summary["transmissions"]["per_node"].items() if q != "3"}
    assert all(n > 900 for n in others.values())
    assert summary["transmissions"]["per_node"]["3"] < 400
    assert summary["complete"] is False and code == 130
    # the recording shows the same fault, at the same simulated time, and no other
    [(entity, text, t)] = fault_rows(fleet.out / "recording.rrd")
    assert (entity, text) == ("/faults/node_3", "node 3: lost liveliness")
    assert abs(t - fault["t_sim"]) < 1e-6


def test_a_killed_follower_rejoins(fleet_factory):
    fleet = fleet_factory("rejoin-test")
    fleet.start(time_scale=5)
    wait_for(lambda: time.time() >= fleet.sim_to_unix(10.0), 10, "t = 10 s simulated")
    os.kill(fleet.procs["3"].pid, signal.SIGKILL)
    fleet.procs["3"].wait()
    wait_for(lambda: "3" not in fleet.presence.present, 2, "3's token to vanish")
    wait_for(lambda: time.time() >= fleet.sim_to_unix(12.0), 10, "t = 12 s simulated")
    fleet.procs["3b"] = fleet.agent(3, "--rejoin")
    code, out, err, summary = fleet.monitor_result()
    kinds = [(f["node"], f["kind"]) for f in summary["faults"] if f["kind"] != "barrier"]
    assert kinds == [(3, "lost"), (3, "rejoined")]
    assert [r[:2] for r in fault_rows(fleet.out / "recording.rrd")] == faults_as_logged(summary)
    rejoin = summary["rejoins"]["3"]
    # the new process needs a moment to start: 0.4-0.5 s wall (2 s simulated at time
    # scale 5) in the runs here; allow up to 1.6 s wall on a slower machine
    assert 12.0 <= rejoin["t"] < 20.0
    # it resumes from the last telemetry 3 published before the kill: telemetry
    # leaves in batches of 10 rows at 100 Hz, so up to 0.1 s simulated (plus
    # 3's own lag) can still have been unsent when it died
    assert 9.8 <= rejoin["from_t"] <= 10.6
    # the leader moved on during the outage: 3 restarts outside its barrier (at
    # 12 <= t < 20, z_3 = z_0(10) is far from z_1(t)), with the recovery of every
    # broken barrier (s_3 raised until |xi| = 0.9), and says so. (Samples node 1
    # sent between the monitor's answer and 3's subscription are lost to 3: the
    # next one it gets can jump by more than Delta_3, and break it again, at a
    # reception.)
    barrier = [f for f in summary["faults"] if f["kind"] == "barrier"]
    assert barrier and barrier[0]["node"] == 3 and barrier[0]["at"] == "start", barrier
    assert barrier[0]["t_sim"] == rejoin["t"]
    assert all(f["node"] == 3 and f["at"] == "reception" for f in barrier[1:]), barrier
    assert rejoin["s_raised_for_barrier"] is True and rejoin["s"] == barrier[0]["s_raised"]
    assert summary["barrier_faults"] == {"total": len(barrier), "per_node": {"3": len(barrier)}}
    assert summary["complete"] is True and code == 0
    # after the rejoin, follower 3 broadcasts again and its samples are applied
    ups = [json.loads(line) for line in (fleet.out / "events.jsonl").read_text().splitlines()]
    late = [e for e in ups if e["type"] == "broadcast" and e["node"] == 3 and e["t"] > rejoin["t"]]
    assert len(late) > 100
    assert summary["violations"]["sampled"] == 0


def test_sigint_stops_everything_within_two_seconds(tmp_path):
    out = tmp_path / "sigint"
    proc = subprocess.Popen([*PPCNET, "launch", PAPER, "--time-scale", "2", "--set", "horizon=10",
                             "--out", str(out), "--run-name", "sigint-test"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = wait_for(lambda: proc.stdout.readline(), 60, "the launcher's start line")
    assert "started at UNIX time" in line
    epoch = float(line.split("UNIX time ")[1].split(",")[0])
    pids = [int(kv.split("=")[1]) for kv in line.split("pids ")[1].split()]
    wait_for(lambda: time.time() >= epoch + 2.5, 10, "halfway (5 s simulated)")
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    proc.wait(10)
    elapsed = time.monotonic() - t0
    assert elapsed < 2.0, elapsed
    assert proc.returncode == 130
    for pid in pids:
        assert not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z"
    assert pids_of("sigint-test") == []
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False
    assert 3.0 < summary["t_reached"] < 8.0
    proc.stdout.close()
    proc.stderr.close()
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert events[0]["type"] == "header" and events[0]["mode"] == "processes"
    assert len(events) > 1 and max(e["t"] for e in events[1:]) < 8.0
    assert sum(1 for _ in RrdReader(str(out / "recording.rrd")).stream()) > 0


def test_two_runs_at_once_do_not_mix(tmp_path):
    procs = [subprocess.Popen([*PPCNET, "launch", PAPER, "--time-scale", "2", "--set", "horizon=6",
                               "--out", str(tmp_path / name), "--run-name", name],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for name in ("twin-a", "twin-b")]
    for p in procs:
        p.wait(120)
        err = p.stderr.read()
        p.stderr.close()
        assert p.returncode == 0, err
    for name in ("twin-a", "twin-b"):
        s = json.loads((tmp_path / name / "summary.json").read_text())
        assert s["run"] == name and s["complete"] is True
        assert s["dropped_packets"] == {} and s["monitor_dropped"] == {}
        for edge, row in s["edges"].items():
            assert row["sent"] == row["received"] + row["in_flight"], (name, edge)
        # each monitor saw one t = 0 broadcast per node: nothing of the twin
        events = [json.loads(line) for line in (tmp_path / name / "events.jsonl").read_text().splitlines()]
        assert sum(1 for e in events if e["type"] == "broadcast" and e["t"] == 0.0) == 7


def test_a_stalled_agent_is_noticed_within_the_lease(fleet_factory):
    """SIGSTOP: the process keeps its connection but stops answering; the
    router drops it at lease expiry (LEASE_MS = 1000 ms, set by ppcnet) and
    the monitor records the outage."""
    from ppcnet.transport import LEASE_MS
    fleet = fleet_factory("stall-test")
    fleet.start(time_scale=5)
    wait_for(lambda: time.time() >= fleet.sim_to_unix(5.0), 10, "t = 5 s simulated")
    stopped_at = time.time()
    os.kill(fleet.procs["5"].pid, signal.SIGSTOP)
    try:
        wait_for(lambda: "5" not in fleet.presence.present, 5 * LEASE_MS / 1000, "5's token to expire")
    finally:
        os.kill(fleet.procs["5"].pid, signal.SIGKILL)
    code, out, err, summary = fleet.monitor_result()
    [fault] = summary["faults"]
    assert fault["node"] == 5 and fault["kind"] == "lost"
    noticed = fault["detected_at_unix"] - stopped_at
    assert 0.5 * LEASE_MS / 1000 < noticed < 2.5 * LEASE_MS / 1000, noticed
    assert summary["t_reached"] == 30.0


def _last_event_t(path) -> float:
    """Simulated time of the last complete line of an event log (-1: none yet)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return -1.0
    lines = data[:data.rfind(b"\n")].rsplit(b"\n", 1)
    return json.loads(lines[-1])["t"] if lines[-1] else -1.0


def _interrupt_midway(cmd, out, sig, t_sim):
    """Start cmd, signal it once its event log has reached t_sim simulated."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(lambda: _last_event_t(out / "events.jsonl") >= t_sim or proc.poll() is not None, 60,
             f"the run's events to reach t = {t_sim} s")
    assert proc.poll() is None, "the run ended before it could be interrupted"
    t0 = time.monotonic()
    proc.send_signal(sig)
    proc.wait(10)
    elapsed = time.monotonic() - t0
    proc.stdout.close()
    proc.stderr.close()
    return proc.returncode, elapsed


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_run_stops_cleanly_on_a_signal(tmp_path, sig):
    out = tmp_path / "run"
    code, elapsed = _interrupt_midway(
        [*PPCNET, "run", PAPER, "--time-scale", "2", "--set", "horizon=10", "--out", str(out),
         "--no-progress", "--run-name", f"sig-run-{int(sig)}"], out, sig, 3.0)
    assert code == 130 and elapsed < 2.0, (code, elapsed)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and 3.0 <= summary["t_reached"] < 9.5
    assert sum(1 for _ in RrdReader(str(out / "recording.rrd")).stream()) > 0
    assert pids_of(f"sig-run-{int(sig)}") == []


def test_monitor_stops_cleanly_on_sigterm(fleet_factory):
    fleet = fleet_factory("sigterm-monitor")
    fleet.start(time_scale=5)
    wait_for(lambda: time.time() >= fleet.sim_to_unix(10.0), 10, "t = 10 s simulated")
    t0 = time.monotonic()
    fleet.procs["monitor"].send_signal(signal.SIGTERM)
    code, out, err, summary = fleet.monitor_result(timeout=10)
    assert time.monotonic() - t0 < 2.0
    assert code == 130 and summary["complete"] is False
    assert 9.0 < summary["t_reached"] < 15.0
    lines = (fleet.out / "events.jsonl").read_text().splitlines()
    assert all(json.loads(line) for line in lines)
    assert sum(1 for _ in RrdReader(str(fleet.out / "recording.rrd")).stream()) > 0


def test_launch_injects_latency_on_one_edge(tmp_path):
    out = tmp_path / "edge"
    proc = subprocess.run([*PPCNET, "launch", PAPER, "--time-scale", "5", "--set", "horizon=4",
                           "--edge-latency", "0-1=0.05,0.01", "--out", str(out),
                           "--run-name", "edge-latency-test"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["injected"]["edges"] == {"0->1": [0.05, 0.01, 0.0]}
    recs = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    recs = [r for r in recs if r["type"] == "reception" and r["seq"] > 0]
    on_edge = [r["latency_injected"] for r in recs if (r["sender"], r["node"]) == (0, 1)]
    elsewhere = {r["latency_injected"] for r in recs if (r["sender"], r["node"]) != (0, 1)}
    assert len(on_edge) > 50 and all(0.05 <= x <= 0.06 for x in on_edge)
    assert elsewhere == {0.0}
    # the delay is in the simulated reception instants too
    assert min(r["t"] - r["t_sent"] for r in recs if (r["sender"], r["node"]) == (0, 1)) >= 0.05
