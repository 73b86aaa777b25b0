"""Two hosts on one machine: network namespaces joined by a veth pair, made
and removed by this test. The router and the monitor live on host A, the
leader and half the followers on host B, the rest on A; all connect through
the router by --connect tcp/10.231.x.1:PORT."""

import json
import os
import secrets
import subprocess
import sys

import pytest

from tests.conftest import CONFIGS
from tests.processes.conftest import stop_processes

PAPER = str(CONFIGS / "paper.yaml")


def sh(*args):
    return subprocess.run(args, capture_output=True, text=True)


@pytest.fixture
def two_hosts():
    tag = secrets.token_hex(3)
    a, b = f"ppcA{tag}", f"ppcB{tag}"
    subnet = 1 + int(tag, 16) % 250
    probe = sh("ip", "netns", "add", a)
    if probe.returncode != 0:
        pytest.skip(f"network namespaces unavailable here: {probe.stderr.strip()}")
    try:
        steps = [
            ("ip", "netns", "add", b),
            ("ip", "link", "add", f"va{tag}", "type", "veth", "peer", "name", f"vb{tag}"),
            ("ip", "link", "set", f"va{tag}", "netns", a),
            ("ip", "link", "set", f"vb{tag}", "netns", b),
            ("ip", "-n", a, "addr", "add", f"10.231.{subnet}.1/24", "dev", f"va{tag}"),
            ("ip", "-n", b, "addr", "add", f"10.231.{subnet}.2/24", "dev", f"vb{tag}"),
            ("ip", "-n", a, "link", "set", f"va{tag}", "up"),
            ("ip", "-n", b, "link", "set", f"vb{tag}", "up"),
            ("ip", "-n", a, "link", "set", "lo", "up"),
            ("ip", "-n", b, "link", "set", "lo", "up"),
        ]
        for step in steps:
            r = sh(*step)
            if r.returncode != 0:
                pytest.skip(f"cannot build the test network ({' '.join(step)}): {r.stderr.strip()}")
        yield a, b, f"10.231.{subnet}.1"
    finally:
        sh("ip", "netns", "del", a)
        sh("ip", "netns", "del", b)


def test_a_run_across_two_network_namespaces(two_hosts, tmp_path):
    ns_a, ns_b, ip_a = two_hosts
    port = 7447
    endpoint = f"tcp/{ip_a}:{port}"
    run = "multihost-test"
    common = [PAPER, "--set", "horizon=5", "--run-name", run, "--connect", endpoint]
    env = dict(os.environ)
    procs = []

    def spawn(ns, *args):
        p = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "ppcnet", *args],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        procs.append(p)
        return p
    try:
        router = spawn(ns_a, "router", "--listen", endpoint)
        assert "listening" in router.stdout.readline()
        monitor = spawn(ns_a, "monitor", *common, "--out", str(tmp_path / "out"))
        agents = [spawn(ns_b if q in (0, 1, 3, 4) else ns_a, "agent", *common, "--node", str(q))
                  for q in range(7)]
        start = subprocess.run(["ip", "netns", "exec", ns_b, sys.executable, "-m", "ppcnet",
                                "start", *common, "--time-scale", "5"],
                               capture_output=True, text=True, timeout=60)
        assert start.returncode == 0, start.stderr
        out, err = monitor.communicate(timeout=60)
        assert monitor.returncode == 0, err
        for a in agents:
            assert a.wait(10) == 0
    finally:
        stop_processes(procs)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["complete"] is True
    assert summary["faults"] == [] and summary["dropped_packets"] == {}
    for edge, row in summary["edges"].items():
        assert row["sent"] == row["received"] + row["in_flight"], edge
    # every sample goes through the router on host A; 0 -> 2 also crosses from B to A
    assert summary["edges"]["0->2"]["received"] > 100
