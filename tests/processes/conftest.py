"""A fleet of real processes on 127.0.0.1, started and torn down by the test."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from ppcnet.runtime.session import Presence, StartBarrier
from ppcnet.runtime.outputs import free_port
from ppcnet.transport.zenoh import make_config
from tests.conftest import CONFIGS

PPCNET = [sys.executable, "-m", "ppcnet"]


def wait_for(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def stop_processes(procs) -> None:
    """SIGTERM whatever still runs, SIGKILL after 5 s, close the pipes."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        for stream in (p.stdout, p.stderr):
            if stream:
                stream.close()


class Fleet:
    """ppcnet router, monitor and one agent per node, as separate processes."""

    def __init__(self, out: Path, run: str, scenario=CONFIGS / "paper.yaml", overrides=(),
                 agent_args=(), monitor_args=()):
        self.out, self.run, self.scenario = out, run, str(scenario)
        self.overrides = [a for o in overrides for a in ("--set", o)]
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.procs: dict[str, subprocess.Popen] = {}
        self.procs["router"] = subprocess.Popen([*PPCNET, "router", "--listen", self.endpoint],
                                                stdout=subprocess.PIPE, text=True)
        assert "listening" in self.procs["router"].stdout.readline()
        self.session = zenoh.open(make_config(None, [self.endpoint], None, mode="client"))
        self.presence = Presence(self.session, run)
        self.barrier = StartBarrier(self.session, run)
        common = [self.scenario, *self.overrides, "--run-name", run, "--connect", self.endpoint]
        self.common = common
        self.procs["monitor"] = subprocess.Popen(
            [*PPCNET, "monitor", *common, "--out", str(out), *monitor_args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.nodes = [0, 1, 2, 3, 4, 5, 6]
        for q in self.nodes:
            self.procs[str(q)] = self.agent(q, *agent_args)
        self.epoch = None

    def agent(self, q, *args):
        return subprocess.Popen([*PPCNET, "agent", *self.common, "--node", str(q), *args],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def start(self, time_scale: float):
        wait_for(lambda: {"monitor", *map(str, self.nodes)} <= self.presence.present, 30,
                 "every process to be alive")
        start = self.barrier.announce(time_scale)
        self.epoch, self.scale = start["epoch_unix"], time_scale
        return start

    def sim_to_unix(self, t_sim: float) -> float:
        return self.epoch + t_sim / self.scale

    def monitor_result(self, timeout=60):
        mon = self.procs["monitor"]
        out, err = mon.communicate(timeout=timeout)
        summary = json.loads((self.out / "summary.json").read_text())
        return mon.returncode, out, err, summary

    def close(self):
        stop_processes(self.procs.values())
        self.barrier.close()
        self.presence.close()
        self.session.close()


@pytest.fixture
def fleet_factory(tmp_path):
    fleets = []

    def make(run, **kw):
        fleet = Fleet(tmp_path / run, run, **kw)
        fleets.append(fleet)
        return fleet
    yield make
    for f in fleets:
        f.close()


def pids_of(run: str) -> list[int]:
    """Processes of this run still alive (by their command line)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"ppcnet" in b" ".join(cmd) and run.encode() in cmd:
                out.append(int(d.name))
    return [p for p in out if p != os.getpid()]
