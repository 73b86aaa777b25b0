"""A default run is closed to other processes: ``launch`` authenticates every
session and enforces an access-control list (per-run credentials), ``run``
listens nowhere. A watcher with the launch's read-only credentials sees the
run, with the documented encodings, and cannot publish into it."""

import json
import os
import subprocess
import time
from pathlib import Path

import zenoh

from ppcnet.trace import Broadcast
from ppcnet.messages import (ENCODING_BROADCAST, ENCODING_JSON, ENCODING_RECEPTION,
                             ENCODING_TELEMETRY, encode_broadcast)
from ppcnet.runtime.outputs import free_port
from ppcnet.transport.zenoh import make_config
from tests.conftest import CONFIGS
from tests.processes.conftest import PPCNET, stop_processes, wait_for
from tests.runtime.test_wire_doc import json_example

PAPER = str(CONFIGS / "paper.yaml")
FORGED = 5.0


def forge(session, run, n=50):
    """50 well-formed broadcasts of node 1 above its genuine sequence numbers."""
    for k in range(n):
        session.put(f"ppcnet/{run}/bcast/1",
                    encode_broadcast(Broadcast(0.5 + 0.01 * k, 1, FORGED, 10**6 + k)))


def assert_no_forgery_accepted(out: Path):
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is True
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert not [e for e in events if e.get("value") == FORGED]
    # the followers applied exactly the genuine broadcasts
    for edge, row in summary["edges"].items():
        assert row["sent"] == row["received"] + row["in_flight"], edge
    assert summary["dropped_packets"] == {}
    return summary


def test_a_default_launch_refuses_a_client_without_credentials(tmp_path):
    out = tmp_path / "out"
    run = "closed-launch"
    proc = subprocess.Popen([*PPCNET, "launch", PAPER, "--time-scale", "2", "--set", "horizon=8",
                             "--out", str(out), "--run-name", run],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sessions = []
    try:
        line = wait_for(lambda: proc.stdout.readline(), 60, "the launcher's start line")
        endpoint = line.split("via router ")[1].split(";")[0]
        assert endpoint.startswith("tcp/127.0.0.1:")
        watch_line = proc.stdout.readline()
        watcher_cfg = watch_line.split("--zenoh-config ")[1].split(" ")[0]
        assert oct(os.stat(Path(watcher_cfg).parent).st_mode & 0o777) == "0o700"
        assert oct(os.stat(watcher_cfg).st_mode & 0o777) == "0o600"

        # a plain client, no credentials: the router does not let it in
        try:
            sessions.append(zenoh.open(make_config(None, [endpoint], None, mode="client")))
        except zenoh.ZError as exc:
            assert "Unable to connect" in str(exc)
        else:  # pragma: no cover - if it ever got in, it must neither see nor inject anything
            seen = []
            sessions[-1].declare_subscriber("ppcnet/**", lambda s: seen.append(s))
            forge(sessions[-1], run)
            time.sleep(0.5)
            assert seen == []

        # the watcher: sees everything, with its encoding, and cannot publish
        watcher = zenoh.open(zenoh.Config.from_file(watcher_cfg))
        sessions.append(watcher)
        encodings: dict[str, set[str]] = {}
        control: dict[str, list[dict]] = {}

        def on(sample):
            kind = "/".join(str(sample.key_expr).split("/")[2:-1])
            encodings.setdefault(kind, set()).add(str(sample.encoding))
            if kind.startswith("ctl/"):
                control.setdefault(kind, []).append(json.loads(sample.payload.to_bytes()))
        watcher.declare_subscriber(f"ppcnet/{run}/**", on)
        wait_for(lambda: {"bcast", "telemetry", "event"} <= set(encodings), 30, "the run's samples")
        # (from a session of its own: a session delivers its own puts to itself)
        forger = zenoh.open(zenoh.Config.from_file(watcher_cfg))
        sessions.append(forger)
        forge(forger, run)
        def state_reply():
            # an error reply until the monitor holds telemetry of node 3
            replies = list(watcher.get(f"ppcnet/{run}/state/3", timeout=10))
            return replies if replies and replies[0].ok is not None else None
        replies = wait_for(state_reply, 30, "the monitor's state of node 3")
        assert [str(r.ok.encoding) for r in replies] == [ENCODING_JSON]
        state = json.loads(replies[0].ok.payload.to_bytes())
        assert state["t"] >= 0
        assert set(state) == set(json_example("state"))            # as docs/wire.md says
        wait_for(lambda: len(control.get("ctl/done", ())) == 7, 60, "the done messages")
        out_text, err = proc.communicate(timeout=60)
    finally:
        for s in sessions:
            s.close()
        stop_processes([proc])
    assert proc.returncode == 0, err
    assert encodings["bcast"] == {ENCODING_BROADCAST}
    assert encodings["telemetry"] == {ENCODING_TELEMETRY}
    assert encodings["event"] == {ENCODING_RECEPTION}
    assert encodings["ctl/end"] == encodings["ctl/done"] == {ENCODING_JSON}
    # the control messages have the fields docs/wire.md gives
    assert len(control["ctl/done"]) == len(control["ctl/end"]) == 7
    assert all(set(m) == set(json_example("done")) for m in control["ctl/done"])
    assert all(set(m) == set(json_example("end")) for m in control["ctl/end"])
    summary = assert_no_forgery_accepted(out)
    assert summary["transmissions"]["per_node"]["1"] > 100
    # the credentials lived as long as the launcher
    assert not Path(watcher_cfg).parent.exists()


def listening_ports(pid: int) -> set[int]:
    """TCP ports on which process ``pid`` has a listening socket (IPv4 and IPv6)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for table in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:          # TCP_LISTEN
                ports.add(int(f[1].rsplit(":", 1)[1], 16))
    return ports


def ports_while_running(args, out: Path) -> set[int]:
    """Every listening port the run process had, polled until it exited."""
    proc = subprocess.Popen([*PPCNET, "run", PAPER, "--time-scale", "4", "--set", "horizon=6",
                             "--out", str(out), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = set()
    try:
        while proc.poll() is None:
            try:
                seen |= listening_ports(proc.pid)
            except OSError:        # it exited between poll() and the reading
                break
            time.sleep(0.01)
        proc.communicate(timeout=60)
    finally:
        stop_processes([proc])
    assert proc.returncode == 0
    return seen


def test_a_default_run_listens_nowhere(tmp_path):
    # the check itself: asked to listen, the run has that port open
    port = free_port()
    assert port in ports_while_running(["--listen", f"tcp/127.0.0.1:{port}"], tmp_path / "listen")
    # by default nothing listens, so no other process can connect to it
    assert ports_while_running([], tmp_path / "default") == set()
    assert_no_forgery_accepted(tmp_path / "default")


def test_a_session_without_listen_endpoints_still_delivers_to_itself():
    # what `run` opens by default: no listening endpoint, scouting off, yet its own
    # subscribers get its own puts (with the encoding of the key's kind)
    cfg = make_config([], None, None)
    assert json.loads(cfg.get_json("listen/endpoints")) == []
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("scouting/gossip/enabled")) is False
    from ppcnet.transport.zenoh import ZenohTransport
    transport = ZenohTransport(cfg)
    got = []
    try:
        transport.subscribe("ppcnet/self/**", lambda k, p, w: got.append((k, p)))
        encodings = []
        sub = transport.session.declare_subscriber("ppcnet/self/**",
                                                   lambda s: encodings.append(str(s.encoding)))
        transport.put("ppcnet/self/bcast/1", b"b")
        transport.put("ppcnet/self/ctl/done/1", b"{}")
        wait_for(lambda: len(got) == 2 and len(encodings) == 2, 5, "the two samples")
        assert sorted(got) == [("ppcnet/self/bcast/1", b"b"), ("ppcnet/self/ctl/done/1", b"{}")]
        assert sorted(encodings) == sorted([ENCODING_BROADCAST, ENCODING_JSON])
        sub.undeclare()
    finally:
        transport.close()
