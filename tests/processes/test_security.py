"""TLS, user/password authentication and access control, from config files
written by ``ppcnet secure``, with throwaway certificates made here."""

import json
import shutil
import subprocess

import pytest
import zenoh

from ppcnet.trace import Broadcast
from ppcnet.messages import encode_broadcast
from ppcnet.runtime.session import Presence
from ppcnet.runtime.outputs import free_port
from tests.conftest import CONFIGS
from tests.processes.conftest import PPCNET, stop_processes, wait_for

PAPER = str(CONFIGS / "paper.yaml")
pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is not installed")


def make_certificates(d):
    def ossl(*args):
        subprocess.run(["openssl", *args], check=True, capture_output=True)
    ossl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", str(d / "ca.key"), "-out", str(d / "ca.pem"), "-days", "1",
         "-subj", "/CN=ppcnet throwaway CA")
    ossl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", str(d / "router.key"), "-out", str(d / "router.csr"), "-subj", "/CN=localhost")
    (d / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
                               "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth\n")
    ossl("x509", "-req", "-in", str(d / "router.csr"), "-CA", str(d / "ca.pem"), "-CAkey",
         str(d / "ca.key"), "-CAcreateserial", "-out", str(d / "router.pem"), "-days", "1",
         "-extfile", str(d / "ext.cnf"))
    return d / "ca.pem", d / "router.pem", d / "router.key"


@pytest.fixture
def secure_run(tmp_path):
    ca, cert, key = make_certificates(tmp_path)
    conf = tmp_path / "zenoh"
    port = free_port()
    run = "secure-test"
    subprocess.run([*PPCNET, "secure", PAPER, "--run-name", run, "--out", str(conf), "--port",
                    str(port), "--tls-ca", str(ca), "--tls-cert", str(cert), "--tls-key", str(key)],
                   check=True, capture_output=True)
    procs = []

    def spawn(*args, **kw):
        p = subprocess.Popen([*PPCNET, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, **kw)
        procs.append(p)
        return p
    router = spawn("router", "--listen", f"tls/127.0.0.1:{port}", "--zenoh-config",
                   str(conf / "router.json5"))
    assert "listening" in router.stdout.readline()
    yield conf, run, spawn, tmp_path
    stop_processes(procs)


def test_a_tls_authenticated_run_with_access_control(secure_run):
    conf, run, spawn, tmp = secure_run
    common = [PAPER, "--set", "horizon=5", "--run-name", run]
    monitor = spawn("monitor", *common, "--out", str(tmp / "out"), "--zenoh-config",
                    str(conf / "monitor.json5"))
    agents = [spawn("agent", *common, "--node", str(q), "--zenoh-config", str(conf / f"agent{q}.json5"))
              for q in range(7)]
    # a participant with agent 1's credentials: allowed on its own keys, not on 2's
    forger = zenoh.open(zenoh.Config.from_file(str(conf / "agent1.json5")))
    presence = Presence(forger, run)
    try:
        wait_for(lambda: {"monitor", *map(str, range(7))} <= presence.present, 30, "everyone alive")
        start = subprocess.run([*PPCNET, "start", *common, "--time-scale", "5", "--zenoh-config",
                                str(conf / "control.json5")], capture_output=True, text=True, timeout=60)
        assert start.returncode == 0, start.stderr
        for _ in range(50):
            forger.put(f"ppcnet/{run}/bcast/2", encode_broadcast(Broadcast(0.5, 2, 123.0, 10**9)))
            forger.put(f"ppcnet/{run}/bcast/1", b"x")              # its own key: routed
        out, err = monitor.communicate(timeout=60)
    finally:
        presence.close()
        forger.close()
    assert monitor.returncode == 0, err
    for a in agents:
        assert a.wait(10) == 0
    summary = json.loads((tmp / "out" / "summary.json").read_text())
    assert summary["complete"] is True
    # the garbage on its own key reached followers 3 and 4 and was counted there ...
    assert summary["dropped_packets"] == {"size": 100}
    # ... the forged samples on node 2's key never left the router
    events = [json.loads(line) for line in (tmp / "out" / "events.jsonl").read_text().splitlines()]
    assert not [e for e in events if e["type"] == "broadcast" and e["value"] == 123.0]
    assert summary["transmissions"]["per_node"]["2"] > 100


def test_a_wrong_password_cannot_join(secure_run):
    conf, run, spawn, tmp = secure_run
    cfg = json.loads((conf / "agent3.json5").read_text())
    cfg["transport"]["auth"]["usrpwd"]["password"] = "wrong"
    bad = tmp / "bad.json5"
    bad.write_text(json.dumps(cfg))
    proc = spawn("agent", PAPER, "--node", "3", "--run-name", run, "--zenoh-config", str(bad))
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert err.startswith("ppcnet agent 3: cannot open a Zenoh session: Unable to connect") and err.count("\n") == 1


def test_plain_tcp_is_refused_by_the_tls_router(secure_run):
    conf, run, spawn, tmp = secure_run
    cfg = json.loads((conf / "agent3.json5").read_text())
    endpoint = cfg["connect"]["endpoints"][0].replace("tls/localhost", "tcp/127.0.0.1")
    proc = spawn("agent", PAPER, "--node", "3", "--run-name", run, "--connect", endpoint)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "Unable to connect" in err
