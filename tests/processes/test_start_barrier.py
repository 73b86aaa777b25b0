"""The start barrier: a queryable on ctl/start (StartBarrier) that answers
processes asking before or after the start was announced."""

import asyncio
import json
import threading
import time

import zenoh

from ppcnet.messages import ENCODING_JSON
from ppcnet.runtime.session import START_MARGIN, Start, StartBarrier
from ppcnet.runtime.outputs import free_port
from ppcnet.transport.zenoh import make_config
from tests.runtime.test_wire_doc import json_example


def _wait_start(client: zenoh.Session, run: str, who: str, subscribe: bool, timeout: float = 10):
    """(epoch, scale) as a process gets it: optionally subscribed to ctl/start,
    and asking the queryable (Start.fetch)."""
    key = f"ppcnet/{run}/ctl/start"

    async def main():
        start = Start(asyncio.get_running_loop())
        sub = None
        if subscribe:
            sub = client.declare_subscriber(
                key, lambda s: start.on_sample(key, s.payload.to_bytes(), 0.0))
        start.fetch(client, key, who)
        try:
            return await asyncio.wait_for(start.future, timeout)
        finally:
            start.close()
            if sub is not None:
                sub.undeclare()
    return asyncio.run(main())


def _router_and_client():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(make_config([endpoint], None, None, mode="router"))
    client = zenoh.open(make_config(None, [endpoint], None, mode="client"))
    return router, client


def test_a_process_that_subscribes_after_the_start_still_starts():
    router, client = _router_and_client()
    seen = []
    watcher = client.declare_subscriber("ppcnet/late/ctl/start",
                                        lambda s: seen.append((s.payload.to_bytes(), str(s.encoding))))
    barrier = StartBarrier(router, "late")
    try:
        probe = router.declare_publisher("ppcnet/late/ctl/start")
        deadline = time.monotonic() + 5           # until the watcher's subscription is known
        while not probe.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        probe.undeclare()
        start = barrier.announce(2.0)
        deadline = time.monotonic() + 5
        while not seen and time.monotonic() < deadline:
            time.sleep(0.01)
        # the single publication, for those subscribed in time, JSON-encoded
        assert seen == [(json.dumps(start).encode(), ENCODING_JSON)]
        assert set(start) == set(json_example("start"))            # as docs/wire.md says
        # a process that subscribes only now has missed it; the queryable answers it
        t0 = time.time()
        got = _wait_start(client, "late", "3", subscribe=True)
        assert got == (start["epoch_unix"], 2.0)
        assert time.time() - t0 < START_MARGIN
        assert barrier.answered == {"3"}
    finally:
        watcher.undeclare()
        barrier.close()
        client.close()
        router.close()


def test_a_query_made_before_the_start_is_answered_when_it_is_announced():
    router, client = _router_and_client()
    barrier = StartBarrier(router, "held")
    try:
        result = {}

        def announce_later():
            deadline = time.monotonic() + 5           # until the query is held by the barrier
            while not barrier._held and time.monotonic() < deadline:
                time.sleep(0.01)
            result["start"] = barrier.announce(1.0)

        t = threading.Thread(target=announce_later)
        t.start()
        got = _wait_start(client, "held", "monitor", subscribe=False)
        t.join()
        assert got == (result["start"]["epoch_unix"], 1.0)
        assert barrier.answered == {"monitor"}
    finally:
        barrier.close()
        client.close()
        router.close()


def test_without_a_barrier_the_waiter_gives_up_at_its_timeout():
    router, client = _router_and_client()
    try:
        t0 = time.monotonic()
        try:
            _wait_start(client, "none", "1", subscribe=True, timeout=0.5)
        except TimeoutError:
            pass
        else:
            raise AssertionError("started without a start")
        assert time.monotonic() - t0 < 3
    finally:
        client.close()
        router.close()


def test_a_held_query_is_cancelled_when_the_waiter_gives_up():
    # a barrier that never announces holds the query; the waiter's close() cancels it
    router, client = _router_and_client()
    barrier = StartBarrier(router, "never")
    try:
        t0 = time.monotonic()
        try:
            _wait_start(client, "never", "2", subscribe=False, timeout=0.5)
        except TimeoutError:
            pass
        else:
            raise AssertionError("started without a start")
        assert len(barrier._held) >= 1
        assert time.monotonic() - t0 < 1.5         # not the get's own 5 s timeout
    finally:
        barrier.close()
        client.close()
        router.close()
