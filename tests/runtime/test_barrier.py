"""A forged sample that breaks the barrier, fed through each in-process driver:
the run goes on to the horizon, the fault is listed and counted, and the
summary says complete. (tests/processes/test_barrier.py: the process fleet.)"""

import json
import threading

import zenoh

from ppcnet.trace import Broadcast
from ppcnet.messages import encode_broadcast
from ppcnet.performance import RECOVERY_XI, rho
from ppcnet.options import OutputOptions, RunOptions, ZenohOptions
from ppcnet.runtime.outputs import free_port
from ppcnet.runtime.run import execute
from ppcnet.scenario import load
from ppcnet.transport.zenoh import make_config
from tests.conftest import CONFIGS
from tests.runtime.test_rrd import rows_per_entity


def forged(seq: int, t: float = 5.0, value: float = 5.0) -> bytes:
    """The finding's broadcast: well formed, sender 1, a sequence number
    above the genuine ones, value 5.0."""
    return encode_broadcast(Broadcast(t, 1, value, seq))


def check_barrier_faults(sc, summary, t_first=None):
    """Followers 3 and 4 (node 1's out-neighbours) each broke their barrier
    once, when the first forged sample arrived, and recovered; nobody else."""
    faults = [f for f in summary["faults"] if f["kind"] == "barrier"]
    assert sorted(f["node"] for f in faults) == [3, 4]
    assert summary["barrier_faults"] == {"total": 2, "per_node": {"3": 1, "4": 1}}
    for f in faults:
        fc = sc.follower[f["node"]]
        rho_t = rho(f["t_sim"], fc.rho0, fc.rho_inf, fc.decay)
        assert f["at"] == "reception" and abs(f["xi"]) > 1.0
        assert f["xi"] == f["ehat"] / (rho_t + f["s"])
        assert f["s_raised"] == abs(f["ehat"]) / RECOVERY_XI - rho_t
        if t_first is not None:
            assert f["t_sim"] == t_first
    assert summary["complete"] is True and summary["t_reached"] == sc.horizon
    return faults


def test_fifty_forged_samples_on_the_virtual_clock(paper, tmp_path):
    inj = [(5.0 + 0.01 * k, "ppcnet/bc/bcast/1", forged(10**6 + k)) for k in range(50)]
    summary = execute(RunOptions(paper, clock="virtual", run_name="bc", outputs=OutputOptions(tmp_path),
                                 injections=tuple(inj), progress=False))
    faults = check_barrier_faults(paper, summary, t_first=5.0)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["complete"] is True and saved["faults"] == faults
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert [e for e in events if e["type"] == "fault"] == [{"type": "fault", **f} for f in faults]
    # on the recording's /faults timeline, at t = 5 s simulated
    _, times = rows_per_entity(tmp_path / "recording.rrd")
    assert times["/faults/node_3"] == times["/faults/node_4"] == [5 * 10**9]
    # the raised s_i is what the records and the telemetry report from then on
    assert summary["max_s"]["3"] == faults[0]["s_raised"]
    assert summary["max_s"]["4"] == faults[1]["s_raised"]


def test_a_forged_sample_over_real_zenoh_in_one_process(tmp_path):
    """`ppcnet run` on the wall clock, listening (explicitly) on 127.0.0.1;
    a client of it publishes forged samples once the run has started."""
    sc = load(CONFIGS / "paper.yaml", ["horizon=6"])
    port = free_port()
    run = "bz"
    stop = threading.Event()

    def forge():
        with zenoh.open(make_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"])) as session:
            pub = session.declare_publisher(f"ppcnet/{run}/bcast/1",
                                            congestion_control=zenoh.CongestionControl.BLOCK)
            # once the leader's first broadcast is here, every subscriber of the run
            # is declared (it declares them all first; one session's declarations and
            # samples arrive in order): both receivers of bcast/1 get the forgeries
            started = threading.Event()
            sub = session.declare_subscriber(f"ppcnet/{run}/bcast/0", lambda s: started.set())
            started.wait(20)
            sub.undeclare()
            for k in range(50):
                pub.put(forged(10**6 + k))
            stop.wait(30)

    thread = threading.Thread(target=forge, daemon=True)
    thread.start()
    try:
        summary = execute(RunOptions(sc, time_scale=5.0, outputs=OutputOptions(tmp_path), run_name=run,
                                     zenoh=ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",)),
                                     progress=False))
    finally:
        stop.set()
        thread.join(10)
    faults = check_barrier_faults(sc, summary)
    # both applied the first forged sample when it arrived, during the run
    assert abs(faults[0]["t_sim"] - faults[1]["t_sim"]) < 0.25
    assert 0.0 < faults[0]["t_sim"] < sc.horizon
    assert json.loads((tmp_path / "summary.json").read_text())["complete"] is True


def test_implausible_forged_values_are_dropped_before_they_break_anything(tmp_path):
    # the paper's states stay in [-2, 2] (D = 4): values beyond [-7, 7] are dropped;
    # 7.0 itself is a barrier fault, recovered from like 5.0
    sc = load(CONFIGS / "paper.yaml", ["horizon=8"])
    inj = [(5.0, "ppcnet/bc/bcast/1", forged(10**6 + k, value=v))
           for k, v in enumerate([1e6, -7.000001, 1e300, 7.0])]
    summary = execute(RunOptions(sc, clock="virtual", run_name="bc", outputs=OutputOptions(tmp_path),
                                 injections=tuple(inj), progress=False))
    # 3 values x 2 followers; (node 1's genuine samples after the forged 7.0 count as replayed)
    assert summary["dropped_packets"]["out_of_range"] == 6
    faults = check_barrier_faults(sc, summary, t_first=5.0)
    assert all(abs(f["ehat"]) > 5 for f in faults)        # 7.0's, not a dropped one's


def test_sixty_percent_loss_breaks_no_barrier_with_the_sequence_aware_reset(tmp_path):
    """60 % injected loss: a sample that arrives after k - 1 lost ones jumps by
    up to k c_j; the sequence-aware eq:s_reset raises s_i by k Delta_i
    (node.sequence_steps), so no barrier breaks and eq:sampled_local holds
    (15 broken barriers with the paper's reset, next test)."""
    from ppcnet.cli import main
    assert main(["run", str(CONFIGS / "paper.yaml"), "--clock", "virtual", "--latency", "0,0,0.6",
                 "--seed", "1", "--out", str(tmp_path), "--no-progress"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["faults"] == [] and summary["barrier_faults"]["total"] == 0
    assert summary["violations"]["sampled"] == 0
    assert summary["lost_injected"] > 1000


def test_losses_beyond_any_budget_break_barriers_and_the_run_goes_on(paper, tmp_path, capsys,
                                                                     monkeypatch):
    """60 % injected loss under the paper's reset (m = 1 always: sequence gaps
    ignored): a sample that arrives after lost ones jumps by several c_j, more
    than the Delta_i that eq:s_reset adds (this crashed the run before)."""
    import ppcnet.node
    from ppcnet.cli import main
    monkeypatch.setattr(ppcnet.node, "MAX_SEQUENCE_STEPS", 1)
    assert main(["run", str(CONFIGS / "paper.yaml"), "--clock", "virtual", "--latency", "0,0,0.6",
                 "--seed", "1", "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    faults = summary["faults"]
    n = summary["barrier_faults"]["total"]
    assert n == len(faults) > 0 and {f["kind"] for f in faults} == {"barrier"}
    assert sum(summary["barrier_faults"]["per_node"].values()) == n
    for f in faults:
        fc = paper.follower[f["node"]]
        rho_t = rho(f["t_sim"], fc.rho0, fc.rho_inf, fc.decay)
        assert f["at"] == "reception" and abs(f["xi"]) >= 1.0
        assert f["s_raised"] == abs(f["ehat"]) / RECOVERY_XI - rho_t
    assert summary["complete"] is True and summary["t_reached"] == 30.0
    assert f"{n} broken barriers -> BOUNDS VIOLATED" in out
    f = faults[0]
    assert (f"barrier broken: node {f['node']} at t = {f['t_sim']:.6g} s, xi = {f['xi']:.6g} "
            f"(reception); s_i raised to {f['s_raised']:.6g} (|xi| = 0.9)") in out
