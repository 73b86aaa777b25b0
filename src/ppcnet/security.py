"""Zenoh config files for an authenticated, access-controlled run.

``ppcnet secure`` writes, for one run of one scenario:

* ``users.txt``: one ``user:password`` line per participant (random passwords);
* ``router.json5``: the router, listening on ``tls/...`` (given a certificate
  and key) or ``tcp/...``, checking user/password (``transport.auth.usrpwd``)
  and enforcing an access-control list: every participant may subscribe,
  query and receive everything of the run, but may publish only on its own
  keys (agent q: ``bcast/q``, ``telemetry/q``, ``event/q``, ``ctl/end/q``,
  ``ctl/done/q``, token ``alive/q``; the monitor: token ``alive/monitor``
  and the queryable ``state/*``; ``control``: ``ctl/start``, ``ctl/stop``
  and the queryable ``ctl/start``); ``watcher`` may only listen. A put
  outside them is dropped by the router, and nothing of the run reaches a
  session without credentials (it cannot even connect);
* ``agent<q>.json5``, ``monitor.json5``, ``control.json5``, ``watcher.json5``:
  clients of that router with their credentials (and the CA to check its
  certificate).

A process that runs several nodes (``agent --node 1,2,3``) needs one
participant allowed the keys of all of them: ``--group NAME=1,2,3`` writes
``NAME.json5`` (user NAME, may publish on the keys of nodes 1, 2 and 3)
instead of ``agent1.json5``, ``agent2.json5`` and ``agent3.json5``.

The files are plain Zenoh configuration: pass them with ``--zenoh-config``.
``ppcnet launch`` writes the same files for each run into a private
temporary folder (mode 0700) and deletes them at the end.
"""

from __future__ import annotations

import json
import re
import secrets
from pathlib import Path

from .graph import LEADER
from .keys import Keys
from .scenario import Scenario
from .transport import LEASE_MS

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
LISTENING = ["declare_subscriber", "declare_liveliness_subscriber", "query", "liveliness_query"]


def answers(run: str, who: str) -> list[str]:
    """The keys on which ``who`` may declare a queryable and reply."""
    keys = Keys(run)
    return {"monitor": [keys.state("*")], "control": [keys.ctl("start")]}.get(who, [])


def own_keys(run: str, who: str, groups: dict[str, list[int]] | None = None) -> list[str]:
    """The keys ``who`` may publish on (and declare its token on); a group
    of ``groups`` (one process for several nodes) those of each of its nodes."""
    keys = Keys(run)
    if groups and who in groups:
        return [k for q in groups[who] for k in own_keys(run, f"agent{q}")]
    if who == "monitor":
        return [keys.alive("monitor")]
    if who == "control":
        return [keys.ctl("start"), keys.ctl("stop")]
    if who == "watcher":
        return []
    q = who.removeprefix("agent")
    return [keys.bcast(q), keys.telemetry(q), keys.event(q), keys.ctl(f"end/{q}"),
            keys.ctl(f"done/{q}"), keys.alive(q)]


def access_control(run: str, participants: list[str],
                   groups: dict[str, list[int]] | None = None) -> dict:
    rules = [
        {"id": "receive", "permission": "allow", "flows": ["egress"], "messages": ALL_MESSAGES,
         "key_exprs": [Keys(run).all()]},
        {"id": "listen", "permission": "allow", "flows": ["ingress"], "messages": LISTENING,
         "key_exprs": [Keys(run).all()]},
    ]
    subjects = [{"id": "everyone"}]
    policies = [{"rules": ["receive", "listen"], "subjects": ["everyone"]}]
    for who in participants:
        mine = []
        if own_keys(run, who, groups):
            rules.append({"id": f"publish-{who}", "permission": "allow", "flows": ["ingress"],
                          "messages": ["put", "liveliness_token"],
                          "key_exprs": own_keys(run, who, groups)})
            mine.append(f"publish-{who}")
        if answers(run, who):
            rules.append({"id": f"answer-{who}", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_queryable", "reply"],
                          "key_exprs": answers(run, who)})
            mine.append(f"answer-{who}")
        if mine:
            subjects.append({"id": who, "usernames": [who]})
            policies.append({"rules": mine, "subjects": [who]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


#: The names a group may not take: the other participants' and files'.
RESERVED = re.compile(r"monitor|control|watcher|router|users|agent[0-9]+")
GROUP_RULE = "NAME=ID,ID,... with NAME of [a-z0-9_-]+ and node ids >= 0"


def parse_group(text: str) -> tuple[str, tuple[int, ...]]:
    """``NAME=ID,ID,...``: (name, nodes); ValueError(GROUP_RULE) otherwise."""
    m = re.fullmatch(r"([a-z0-9_-]+)=([0-9]{1,9}(?:,[0-9]{1,9})*)", text)
    if not m:
        raise ValueError(GROUP_RULE)
    return m.group(1), tuple(int(q) for q in m.group(2).split(","))


def check_groups(sc: Scenario, groups: list[tuple[str, tuple[int, ...]]]) -> dict[str, list[int]]:
    """``groups`` (parse_group's, in order) as {name: nodes}: each name new
    and not a participant's, each node the scenario's and in at most one
    group; ValueError naming the offending group otherwise."""
    nodes = {LEADER, *sc.graph.ids}
    out: dict[str, list[int]] = {}
    owner: dict[int, str] = {}
    for name, group in groups:
        given = f"{name}={','.join(map(str, group))}"
        if RESERVED.fullmatch(name):
            raise ValueError(f"NAME must not be another participant's or file's (monitor, control, "
                             f"watcher, router, users, agent<q>) (got {given!r})")
        if name in out:
            raise ValueError(f"must name each group once (got {name!r} twice)")
        for q in group:
            if q not in nodes:
                raise ValueError(f"must list nodes of the scenario, 0 to {max(nodes)} "
                                 f"(got {given!r})")
            if q in owner and owner[q] == name:
                raise ValueError(f"must list each node once (got node {q} twice in {given!r})")
            if q in owner:
                raise ValueError(f"must list each node in at most one group (got node {q} in "
                                 f"{owner[q]!r} and {name!r})")
            owner[q] = name
        out[name] = list(group)
    return out


def write_secure_configs(sc: Scenario, run: str, out: Path, host: str, port: int,
                         tls: tuple[str, str, str] | None = None,
                         groups: dict[str, list[int]] | None = None) -> dict[str, Path]:
    """Write the files described above; ``tls`` is (CA certificate, router
    certificate, router key) paths; ``groups`` ({name: nodes}, the launcher's
    processes of several nodes) replaces those nodes' ``agent<q>`` by one
    participant each, allowed the keys of all its nodes. Returns {name: path}."""
    out.mkdir(parents=True, exist_ok=True)
    grouped = {q for nodes in (groups or {}).values() for q in nodes}
    participants = ([f"agent{q}" for q in [LEADER, *sc.graph.ids] if q not in grouped]
                    + list(groups or {}) + ["monitor", "control", "watcher"])
    passwords = {who: secrets.token_urlsafe(18) for who in participants}
    users = out / "users.txt"
    users.write_text("".join(f"{who}:{pw}\n" for who, pw in passwords.items()))
    users.chmod(0o600)
    proto = "tls" if tls else "tcp"
    files = {"users": users}
    router = {
        "mode": "router",
        "listen": {"endpoints": [f"{proto}/{host}:{port}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(users.resolve())}},
                      "link": {"tx": {"lease": LEASE_MS}}},
        "access_control": access_control(run, participants, groups),
    }
    if tls:
        ca, cert, key = (str(Path(p).resolve()) for p in tls)
        router["transport"]["link"]["tls"] = {"listen_certificate": cert, "listen_private_key": key}
    files["router"] = out / "router.json5"
    files["router"].write_text(json.dumps(router, indent=2) + "\n")
    connect_host = "localhost" if tls and host in ("127.0.0.1", "0.0.0.0") else host
    for who in participants:
        client = {
            "mode": "client",
            "connect": {"endpoints": [f"{proto}/{connect_host}:{port}"]},
            "transport": {"auth": {"usrpwd": {"user": who, "password": passwords[who]}},
                          "link": {"tx": {"lease": LEASE_MS}}},
        }
        if tls:
            client["transport"]["link"]["tls"] = {"root_ca_certificate": ca}
        path = out / f"{who}.json5"
        path.write_text(json.dumps(client, indent=2) + "\n")
        path.chmod(0o600)
        files[who] = path
    return files
