"""The Clock interface of both clocks, and the memory transport's callbacks."""

import pytest

from ppcnet.clock import Clock, ScaledWallClock, VirtualClock
from ppcnet.transport.memory import MemoryBus


def test_both_clocks_answer_now_as_a_method():
    clocks: list[Clock] = [VirtualClock(), ScaledWallClock(2.0, epoch=0.0, wall=lambda: 1.5)]
    assert [c.now() for c in clocks] == [0.0, 3.0]


def test_a_wall_clock_is_not_started_until_it_knows_its_epoch():
    wall = [100.0]
    clock = ScaledWallClock(wall=lambda: wall[0])
    assert not clock.started and clock.now() == 0.0
    clock.start(99.0, time_scale=4.0)
    assert clock.started and clock.now() == 4.0
    assert clock.to_wall(8.0) == 101.0 and clock.to_sim(101.0) == 8.0
    with pytest.raises(ValueError):
        clock.start(time_scale=0.0)


def test_the_virtual_clock_runs_equal_instants_in_scheduling_order():
    clock = VirtualClock()
    seen = []
    for name, t in (("b", 2.0), ("a", 1.0), ("c", 2.0)):
        clock.call_at(t, lambda name=name: seen.append((name, clock.now())))
    clock.run()
    assert seen == [("a", 1.0), ("b", 2.0), ("c", 2.0)]
    with pytest.raises(ValueError, match="past"):
        clock.call_at(1.0, lambda: None)


def test_the_memory_bus_calls_back_as_zenoh_does_key_payload_and_time():
    clock = VirtualClock()
    bus = MemoryBus(clock)
    got = []
    bus.subscribe("ppcnet/r/bcast/1", lambda *a: got.append(("exact", *a)))
    bus.subscribe("ppcnet/r/*/1", lambda *a: got.append(("star", *a)))
    bus.subscribe("ppcnet/r/*", lambda *a: got.append(("short", *a)))   # one chunk: no match
    clock.call_at(0.25, lambda: bus.put("ppcnet/r/bcast/1", b"x"))
    clock.run()
    assert got == [("exact", "ppcnet/r/bcast/1", b"x", 0.25), ("star", "ppcnet/r/bcast/1", b"x", 0.25)]
