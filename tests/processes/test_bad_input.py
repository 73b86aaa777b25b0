"""Every CLI error of the process commands is one line and exit code 2."""

import socket
import subprocess

import pytest
import zenoh

from ppcnet.runtime.outputs import free_port
from ppcnet.transport.zenoh import TransportError, make_config
from tests.conftest import CONFIGS
from tests.processes.conftest import PPCNET

PAPER = str(CONFIGS / "paper.yaml")


@pytest.fixture(autouse=True)
def in_tmp_path(tmp_path, monkeypatch):
    """Every command runs in tmp_path: whatever one writes by default (runs/...) lands there."""
    monkeypatch.chdir(tmp_path)
    yield
    leftover = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    made = [p for p in leftover if p.split("/")[0] in ("runs", "x")]
    assert not made, f"a failed command left {made}"


def run(*args, timeout=30):
    return subprocess.run([*PPCNET, *args], capture_output=True, text=True, timeout=timeout)


def one_line(proc, text):
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == text + "\n"
    assert "Traceback" not in proc.stdout + proc.stderr


def test_unknown_node_id():
    one_line(run("agent", PAPER, "--node", "9", "--run-name", "x"),
             f"ppcnet agent 9: --node 9: no such node in {PAPER} (nodes: 0, 1, 2, 3, 4, 5, 6)")


def test_the_leader_cannot_rejoin():
    one_line(run("agent", PAPER, "--node", "0", "--run-name", "x", "--rejoin"),
             "ppcnet agent 0: --rejoin: only a follower can rejoin (the leader's state is z_0(t))")


def test_unreachable_router():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]            # bound, not listening: nobody answers there
        one_line(run("agent", PAPER, "--node", "1", "--run-name", "x", "--connect",
                     f"tcp/127.0.0.1:{port}"),
                 f"ppcnet agent 1: cannot open a Zenoh session: Unable to connect to any of "
                 f"[Single(tcp/127.0.0.1:{port})]!")


def test_router_port_in_use():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = run("router", "--listen", f"tcp/127.0.0.1:{port}")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert proc.stderr.startswith(f"ppcnet router: cannot open a Zenoh session: Can not create a "
                                  f"new TCP listener bound to tcp/127.0.0.1:{port}")
    assert "Address already in use" in proc.stderr


def test_no_start_within_the_timeout():
    one_line(run("agent", PAPER, "--node", "1", "--run-name", "lonely", "--start-timeout", "0.5"),
             "ppcnet agent 1: no start from the launcher within 0.5 s (run 'lonely'); "
             "is everyone connected?")


def test_bad_zenoh_config_file(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 3 ")
    proc = run("agent", PAPER, "--node", "1", "--run-name", "x", "--zenoh-config", str(bad))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert proc.stderr.startswith(f"ppcnet agent 1: {bad}: invalid Zenoh config: ")


def test_yaml_error_in_launch(tmp_path):
    broken = tmp_path / "b.yaml"
    broken.write_text("name: [\n")
    proc = run("launch", str(broken))
    assert proc.returncode == 2 and proc.stderr.startswith(f"{broken}: line 2, column 1: YAML syntax error")


def test_malformed_endpoints():
    expected = ("argument {opt}: not a Zenoh endpoint; expected <protocol>/<address>, "
                "e.g. tcp/127.0.0.1:7447 (got '{ep}')")
    one_line(run("agent", PAPER, "--node", "1", "--run-name", "x", "--connect", "garbage"),
             "ppcnet agent: " + expected.format(opt="--connect", ep="garbage"))
    one_line(run("router", "--listen", "127.0.0.1:7447"),
             "ppcnet router: " + expected.format(opt="--listen", ep="127.0.0.1:7447"))
    one_line(run("run", PAPER, "--clock", "virtual", "--listen", "tcp"),
             "ppcnet run: " + expected.format(opt="--listen", ep="tcp"))


def test_make_config_names_a_malformed_endpoint():
    with pytest.raises(TransportError, match=r"^--connect: not a Zenoh endpoint.*\(got 'x'\)$"):
        make_config(connect=["tcp/127.0.0.1:7447", "x"])


def test_unwritable_outputs_of_monitor_and_launch(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    one_line(run("monitor", PAPER, "--run-name", "x", "--rrd", str(blocker / "r.rrd")),
             f"ppcnet monitor: {blocker / 'r.rrd'}: cannot write: {blocker} is not a folder")
    one_line(run("launch", PAPER, "--json", str(blocker / "s.json")),
             f"ppcnet launch: {blocker / 's.json'}: cannot write: {blocker} is not a folder")
    one_line(run("launch", PAPER, "--out", str(blocker / "o")),
             f"ppcnet launch: {blocker / 'o' / 'summary.json'}: cannot write: {blocker} is not a folder")


@pytest.mark.parametrize("state", [b'{"epoch_unix": 1}', b'{"epoch_unix": 1, "time_scale": 0}',
                                   b'{"epoch_unix": 1, "time_scale": 1, "t": 5, "z": 1, "s": 0}'])
def test_a_malformed_rejoin_state_is_one_line(state):
    port = free_port()
    cfg = make_config(listen=[f"tcp/127.0.0.1:{port}"], mode="router")
    with zenoh.open(cfg) as session:
        queryable = session.declare_queryable("ppcnet/rj/state/3", lambda q: q.reply(q.key_expr, state))
        try:
            proc = run("agent", PAPER, "--node", "3", "--run-name", "rj", "--rejoin",
                       "--connect", f"tcp/127.0.0.1:{port}", "--start-timeout", "5")
        finally:
            queryable.undeclare()
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith("ppcnet agent 3: --rejoin: the state the monitor of run 'rj' "
                                  "gave for node 3 is malformed (")
    assert "Traceback" not in proc.stderr


def test_bad_ports_and_timeouts_of_the_process_commands():
    one_line(run("launch", PAPER, "--serve", "70000"), "ppcnet: --serve must be a port 0-65535 (got 70000)")
    one_line(run("monitor", PAPER, "--run-name", "x", "--serve", "-1"),
             "ppcnet: --serve must be a port 0-65535 (got -1)")
    one_line(run("agent", PAPER, "--node", "1", "--run-name", "x", "--start-timeout", "-1"),
             "ppcnet: --start-timeout must be > 0 (got -1)")
    one_line(run("start", PAPER, "--run-name", "x", "--alive-timeout", "nan"),
             "ppcnet: --alive-timeout must be a finite number (got nan)")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        one_line(run("monitor", PAPER, "--run-name", "x", "--serve", str(port)),
                 f"ppcnet monitor: --serve {port}: port already in use on 127.0.0.1")
        one_line(run("launch", PAPER, "--serve", str(port)),
                 f"ppcnet launch: --serve {port}: port already in use on 127.0.0.1")


def test_bad_edge_latency_of_the_process_commands():
    one_line(run("agent", PAPER, "--node", "1", "--run-name", "x", "--edge-latency", "5-1=0.1"),
             f"ppcnet: --edge-latency 5-1: no such edge in {PAPER}")
    one_line(run("launch", PAPER, "--edge-latency", "0-1"),
             "ppcnet: --edge-latency must be FROM-TO=DELAY[,JITTER[,LOSS]], e.g. 0-1=0.05 (got '0-1')")
