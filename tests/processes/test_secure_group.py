"""secure --group: a process of several nodes (agent --node 1,2,3) runs
with one credential under the router's access control, and every node of
it gets its broadcasts through."""

import json
import subprocess

from ppcnet.runtime.outputs import free_port
from ppcnet.runtime.session import Presence
from tests.conftest import CONFIGS
from tests.processes.conftest import PPCNET, stop_processes, wait_for

PAPER = str(CONFIGS / "paper.yaml")


def test_a_grouped_process_publishes_for_each_of_its_nodes(tmp_path):
    import zenoh
    conf, port, run = tmp_path / "zenoh", free_port(), "secure-group"
    subprocess.run([*PPCNET, "secure", PAPER, "--run-name", run, "--out", str(conf), "--port",
                    str(port), "--group", "trio=1,2,3"], check=True, capture_output=True)
    assert not (conf / "agent2.json5").exists()
    procs = []

    def spawn(*args):
        procs.append(subprocess.Popen([*PPCNET, *args], stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True))
        return procs[-1]
    common = [PAPER, "--set", "horizon=3", "--run-name", run]
    watcher = None
    try:
        router = spawn("router", "--listen", f"tcp/127.0.0.1:{port}", "--zenoh-config",
                       str(conf / "router.json5"))
        assert "listening" in router.stdout.readline()
        monitor = spawn("monitor", *common, "--out", str(tmp_path / "out"), "--zenoh-config",
                        str(conf / "monitor.json5"))
        agents = [spawn("agent", *common, "--node", "1,2,3", "--zenoh-config",
                        str(conf / "trio.json5"))]
        agents += [spawn("agent", *common, "--node", str(q), "--zenoh-config",
                         str(conf / f"agent{q}.json5")) for q in (0, 4, 5, 6)]
        watcher = zenoh.open(zenoh.Config.from_file(str(conf / "watcher.json5")))
        presence = Presence(watcher, run)
        wait_for(lambda: {"monitor", *map(str, range(7))} <= presence.present, 30, "everyone alive")
        presence.close()
        start = subprocess.run([*PPCNET, "start", *common, "--time-scale", "5", "--zenoh-config",
                                str(conf / "control.json5")], capture_output=True, text=True,
                               timeout=60)
        assert start.returncode == 0, start.stderr
        _, err = monitor.communicate(timeout=60)
        assert monitor.returncode == 0, err
        for a in agents:
            assert a.wait(10) == 0
    finally:
        if watcher is not None:
            watcher.close()
        stop_processes(procs)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["complete"] is True
    per_node = summary["transmissions"]["per_node"]
    assert all(per_node[str(q)] > 10 for q in (1, 2, 3))
