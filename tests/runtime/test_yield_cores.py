"""The monitor yields the cores to the agents (runtime/session.yield_cores):
every thread's nice value, and its autogroup's when it leads its own session."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="Linux /proc only")

PROBE = r"""
import json, os, sys, threading
from ppcnet.runtime.session import yield_cores
if len(sys.argv) > 1:
    os.nice(int(sys.argv[1]))
ready, stop = threading.Event(), threading.Event()
early = threading.Thread(target=lambda: (ready.set(), stop.wait()))   # started before the call
early.start()
ready.wait()
took = yield_cores()
late = threading.Thread(target=stop.wait)                              # started after it
late.start()
nice = {t: os.getpriority(os.PRIO_PROCESS, int(t)) for t in os.listdir("/proc/self/task")}
try:                   # (empty in the root autogroup, as under a container's init)
    group = (open("/proc/self/autogroup").read().split() or [None])[-1]
except OSError:
    group = None
stop.set()
print(json.dumps({"took": took, "nice": sorted(nice.values()), "group": group}))
"""


def probe(*argv, new_session: bool) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True,
                         timeout=60, start_new_session=new_session, check=True).stdout
    return json.loads(out)


def group_nice(pid: int | str = "self") -> str | None:
    """The nice value of a process's autogroup; None without autogroups, or in
    the root autogroup (the file reads empty there: a process whose session
    descends from init's without a setsid, as CI's may)."""
    try:
        return (Path(f"/proc/{pid}/autogroup").read_text().split() or [None])[-1]
    except OSError:
        return None


def want() -> int:
    """The nice value a yielding child of this process takes (10, or this process's if higher)."""
    return max(10, os.getpriority(os.PRIO_PROCESS, 0))


def test_a_session_leader_lowers_every_thread_and_its_autogroup():
    got = probe(new_session=True)
    assert got["took"] == want()
    assert len(got["nice"]) >= 3 and set(got["nice"]) == {want()}     # main, early, late
    if got["group"] is not None:
        assert got["group"] == str(want())


def test_outside_its_own_session_nothing_changes():
    before, mine = group_nice(), os.getpriority(os.PRIO_PROCESS, 0)
    got = probe(new_session=False)
    assert got["took"] is None and set(got["nice"]) == {mine}
    assert got["group"] == before and group_nice() == before


def test_a_lower_priority_already_taken_is_kept():
    base = os.getpriority(os.PRIO_PROCESS, 0)
    got = probe("15", new_session=True)
    assert got["took"] == max(min(15 + base, 19), 10) == min(got["nice"])     # (19: the lowest)
    assert set(got["nice"]) == {got["took"]}


def test_ppcnet_monitor_in_its_own_session_runs_every_thread_at_nice_10(tmp_path):
    n = str(want())
    from tests.conftest import CONFIGS
    from tests.processes.conftest import PPCNET, stop_processes, wait_for

    proc = subprocess.Popen([*PPCNET, "monitor", str(CONFIGS / "paper.yaml"), "--run-name",
                             "yield-test", "--out", str(tmp_path / "out")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)

    def niced():           # the Zenoh session's threads started: a dozen or more, all at 10
        try:
            tids = os.listdir(f"/proc/{proc.pid}/task")
            nice = {os.getpriority(os.PRIO_PROCESS, int(t)) for t in tids}
            group = group_nice(proc.pid)        # its own session's: None without autogroups
        except OSError:
            return None
        return len(tids) >= 4 and nice == {int(n)} and group in (n, None) and proc.poll() is None
    try:
        wait_for(niced, 60, "the monitor's threads and autogroup at nice 10")
    finally:
        stop_processes([proc])
