"""ppcnet secure --group NAME=ID,ID,...: one client config for a process of
several nodes, whose user the router's access list lets publish on the keys
of each of them; bad values one line, exit 2, nothing written."""

from __future__ import annotations

import json

import pytest

from ppcnet.cli import main
from ppcnet.keys import Keys
from ppcnet.security import own_keys
from tests.conftest import CONFIGS

PAPER = str(CONFIGS / "paper.yaml")


def _secure(tmp_path, *flags):
    out = tmp_path / "s"
    return main(["secure", PAPER, "--run-name", "lab", "--out", str(out), *flags]), out


def test_a_group_gets_one_config_allowed_the_keys_of_its_nodes(tmp_path, capsys):
    code, out = _secure(tmp_path, "--group", "trio=1,2,3", "--group", "pair_-9=5,6")
    assert code == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["users.txt", "router.json5", "agent0.json5", "agent4.json5",
                            "trio.json5", "pair_-9.json5", "monitor.json5", "control.json5",
                            "watcher.json5"])
    assert "and 7 client configs" in capsys.readouterr().out
    users = dict(line.split(":", 1) for line in (out / "users.txt").read_text().splitlines())
    assert set(users) == {"agent0", "agent4", "trio", "pair_-9", "monitor", "control", "watcher"}
    trio = json.loads((out / "trio.json5").read_text())
    assert trio["transport"]["auth"]["usrpwd"] == {"user": "trio", "password": users["trio"]}
    acl = json.loads((out / "router.json5").read_text())["access_control"]
    rules = {r["id"]: r for r in acl["rules"]}
    k = Keys("lab")
    trio_keys = rules["publish-trio"]["key_exprs"]
    for q in (1, 2, 3):
        assert set(own_keys("lab", f"agent{q}")) <= set(trio_keys)
        assert f"publish-agent{q}" not in rules
    assert k.bcast(4) not in trio_keys and k.bcast(0) not in trio_keys
    assert set(rules["publish-pair_-9"]["key_exprs"]) == {
        *own_keys("lab", "agent5"), *own_keys("lab", "agent6")}
    assert rules["publish-agent4"]["key_exprs"] == own_keys("lab", "agent4")
    policy = {tuple(p["subjects"]): p["rules"] for p in acl["policies"]}
    assert policy[("trio",)] == ["publish-trio"]
    subjects = {s["id"]: s.get("usernames") for s in acl["subjects"]}
    assert subjects["trio"] == ["trio"]


def test_without_groups_every_node_has_its_own_config(tmp_path, capsys):
    code, out = _secure(tmp_path)
    assert code == 0
    assert {f"agent{q}.json5" for q in range(7)} <= {p.name for p in out.iterdir()}


@pytest.mark.parametrize("flags, message", [
    (["--group", "trio"], "ppcnet: --group must be NAME=ID,ID,... with NAME of [a-z0-9_-]+ "
     "and node ids >= 0 (got 'trio')"),
    (["--group", "Trio=1,2"], "(got 'Trio=1,2')"),
    (["--group", "trio=1,,2"], "(got 'trio=1,,2')"),
    (["--group", "trio=-1"], "(got 'trio=-1')"),
    (["--group", "a b=1"], "(got 'a b=1')"),
    (["--group", "trio=1,2", "--group", "duo=2,3"], "ppcnet: --group must list each node in at "
     "most one group (got node 2 in 'trio' and 'duo')"),
    (["--group", "trio=1,2,1"], "ppcnet: --group must list each node once (got node 1 twice "
     "in 'trio=1,2,1')"),
    (["--group", "trio=1,7"], "ppcnet: --group must list nodes of the scenario, 0 to 6 "
     "(got 'trio=1,7')"),
    (["--group", "g=1", "--group", "g=2"], "ppcnet: --group must name each group once "
     "(got 'g' twice)"),
    (["--group", "monitor=1,2"], "ppcnet: --group NAME must not be another participant's or "
     "file's (monitor, control, watcher, router, users, agent<q>) (got 'monitor=1,2')"),
    (["--group", "agent3=1,2"], "(got 'agent3=1,2')"),
])
def test_bad_groups_are_one_line_exit_2(tmp_path, capsys, flags, message):
    code, out = _secure(tmp_path, *flags)
    cap = capsys.readouterr()
    assert code == 2
    assert message in cap.err and cap.err.count("\n") == 1 and cap.out == ""
    assert "Traceback" not in cap.err
    assert not out.exists()
