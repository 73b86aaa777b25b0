"""Every key expression of a run comes from ppcnet.keys.Keys, and is the one
docs/wire.md names."""

from ppcnet.keys import Keys
from ppcnet.security import access_control, own_keys


def test_every_key_of_a_run():
    k = Keys("lab1")
    assert k.base == "ppcnet/lab1"
    assert (k.bcast(3), k.telemetry(3), k.event(3)) == (
        "ppcnet/lab1/bcast/3", "ppcnet/lab1/telemetry/3", "ppcnet/lab1/event/3")
    assert (k.ctl("start"), k.ctl("done/3")) == ("ppcnet/lab1/ctl/start", "ppcnet/lab1/ctl/done/3")
    assert (k.alive("monitor"), k.state("*")) == ("ppcnet/lab1/alive/monitor", "ppcnet/lab1/state/*")
    assert (k.everything(), k.all()) == ("ppcnet/lab1/*/*", "ppcnet/lab1/**")
    assert k.node_of(k.bcast(12)) == 12 and k.node_of(k.alive("monitor")) is None
    assert Keys("lab1", prefix="lab").bcast(0) == "lab/lab1/bcast/0"


def test_the_access_list_is_built_from_the_same_keys():
    k = Keys("lab1")
    assert own_keys("lab1", "agent2") == [k.bcast(2), k.telemetry(2), k.event(2), k.ctl("end/2"),
                                          k.ctl("done/2"), k.alive(2)]
    acl = access_control("lab1", ["monitor", "control", "agent0"])
    answer = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["id"].startswith("answer-")}
    assert answer == {"answer-monitor": [k.state("*")], "answer-control": [k.ctl("start")]}
    assert {tuple(r["key_exprs"]) for r in acl["rules"] if r["id"] in ("receive", "listen")} == {
        (k.all(),)}


def test_a_group_may_publish_on_the_keys_of_each_of_its_nodes():
    k = Keys("lab1")
    groups = {"group0": [0, 1, 2]}
    assert own_keys("lab1", "group0", groups) == [*own_keys("lab1", "agent0"),
                                                  *own_keys("lab1", "agent1"),
                                                  *own_keys("lab1", "agent2")]
    acl = access_control("lab1", ["group0", "monitor"], groups)
    rule = next(r for r in acl["rules"] if r["id"] == "publish-group0")
    assert k.bcast(1) in rule["key_exprs"] and k.bcast(3) not in rule["key_exprs"]


def test_traffic_classes_put_broadcasts_first_and_let_telemetry_yield():
    import zenoh

    from ppcnet.transport.zenoh import traffic_class
    k = Keys("lab1")
    assert traffic_class(k.bcast(3)) == (zenoh.Priority.REAL_TIME, zenoh.CongestionControl.BLOCK, False)
    assert traffic_class(k.telemetry(3)) == (zenoh.Priority.DATA_LOW, zenoh.CongestionControl.DROP,
                                             False)
    for key in (k.event(3), k.ctl("done/3"), k.ctl("start")):
        assert traffic_class(key) == (zenoh.Priority.DATA, zenoh.CongestionControl.BLOCK, True)
