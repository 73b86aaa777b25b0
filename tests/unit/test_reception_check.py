"""The monitor's checks of reception batches against the scenario
(reception_store.ReceptionCheck, docs/wire.md): the sender an in-neighbour
of the receiver, the instants within [0, horizon]; row by row for a small
batch, over columns for a large one, with the same verdicts."""

import math

import numpy as np
import pytest

from ppcnet.certificate import certify
from ppcnet.messages import RECEPTION_DTYPE, ReceptionRecord, encode_reception
from ppcnet.monitor import Monitor
from ppcnet.reception_store import ReceptionCheck

H = 10.0


def rows(n, **bad):
    """n genuine rows of receiver 3 (hears 1 and 2) at instants in (0, H), then
    the fields ``bad`` set in row n // 2."""
    a = np.zeros(n, RECEPTION_DTYPE)
    a["t"] = np.linspace(0.5, 9.5, n)
    a["t_sent"] = a["t"] - 0.01
    a["sender"] = [1 + k % 2 for k in range(n)]
    a["seq"] = np.arange(n)
    for field, value in bad.items():
        a[field][n // 2] = value
    return a


CHECK = ReceptionCheck([0, 1, 2, 3], {0: (), 1: (0,), 2: (0,), 3: (1, 2)}.get, H)


@pytest.mark.parametrize("n", [1, 5, 128, 129, 300])         # both ways of checking
@pytest.mark.parametrize("bad, reason", [
    ({}, None),
    ({"sender": 0}, "not_in_neighbour"),          # a node of the run, not heard by 3
    ({"sender": 7}, "not_in_neighbour"),          # not a node at all
    ({"sender": 2**32 - 1}, "not_in_neighbour"),
    ({"t": math.nextafter(H, math.inf)}, "out_of_range"),
    ({"t": 1e10}, "out_of_range"),
    ({"t": -1e-300}, "out_of_range"),
    ({"t_sent": math.nan}, "out_of_range"),
    ({"t_sent": math.inf}, "out_of_range"),
    ({"t_sent": 1e10}, "out_of_range"),
    ({"t": H, "t_sent": H}, None),                # the horizon itself is in the run
    ({"t": 0.0, "t_sent": -0.0}, None),
    ({"ehat_after": math.nan, "s_after": 1e300}, None),    # a node's own word: not checked
])
def test_a_batch_is_refused_for_any_row_the_scenario_rules_out(n, bad, reason):
    assert CHECK(3, rows(n, **bad)) == reason


def test_a_receiver_that_is_not_a_node_and_the_leader_are_refused():
    assert CHECK(9, rows(3)) == "sender_mismatch"
    assert CHECK(0, rows(3)) == "not_in_neighbour"      # the leader hears nobody


def record(**kw):
    base = dict(node=1, t=1.0, sender=0, seq=5, t_sent=1.0, adverse=False, ehat_before=0.1,
                ehat_after=0.1, s_before=0.0, s_after=0.0, latency_wall=math.nan,
                latency_injected=0.0)
    return ReceptionRecord(**{**base, **kw})


def test_the_monitor_drops_such_a_batch_whole_and_keeps_nothing_of_it(paper):
    mon = Monitor(paper, certify(paper), 0.01)
    key = "ppcnet/r/event/1"                            # follower 1 hears the leader only
    mon.on_payload(key, encode_reception([record(), record(seq=6, sender=4)]))
    mon.on_payload(key, encode_reception([record(t=1e10, t_sent=1e10)]))
    mon.on_payload("ppcnet/r/event/99", encode_reception([record(node=99)]))
    assert mon.n_receptions == 0
    assert mon.dropped == {"event_not_in_neighbour": 1, "event_out_of_range": 1,
                           "event_sender_mismatch": 1}
    mon.on_payload(key, encode_reception([record(t=paper.horizon, t_sent=paper.horizon)]))
    assert mon.n_receptions == 1 and sum(mon.dropped.values()) == 3
