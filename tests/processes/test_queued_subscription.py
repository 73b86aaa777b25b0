"""ZenohTransport.subscribe_queue: samples wait in Zenoh's queue, in arrival
order, until the consumer takes them (the monitor's data: it must not hold
up the network while it is busy); a full queue loses nothing (Zenoh waits)."""

import threading
import time
from contextlib import contextmanager

from ppcnet.runtime.outputs import free_port
from ppcnet.transport.zenoh import ZenohTransport, make_config


def _until(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


@contextmanager
def _linked(key: str, **kw):
    """(take, producer): a queued subscription to ``key`` in one session and a
    session connected to it, once the producer's puts on ``key`` reach it."""
    port = free_port()
    consumer = ZenohTransport(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    producer = ZenohTransport(make_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        take = consumer.subscribe_queue(key, **kw)
        pub = producer.session.declare_publisher(key.replace("*", "1"))
        assert _until(lambda: pub.matching_status.matching, 10)
        pub.undeclare()
        yield take, producer
    finally:
        producer.close()
        consumer.close()


def test_samples_wait_until_taken_in_order_and_whole():
    with _linked("q/bcast/*", capacity=4096) as (take, producer):
        payloads = [b"%d:" % k + bytes(k % 251 for _ in range(k % 97)) for k in range(3000)]
        for k, p in enumerate(payloads):        # BLOCK (a broadcast's class): none is dropped
            producer.put(f"q/bcast/{k % 5}", p)
        got: list = []
        # at most n at a time, in the order they were put
        assert _until(lambda: got.extend(take(512)) or len(got) >= len(payloads), 20)
        assert [p for _, p in got] == payloads
        assert [k for k, _ in got] == [f"q/bcast/{k % 5}" for k in range(len(payloads))]
        assert take(10) == []
        producer.put("q/bcast/9", b"late")
        assert _until(lambda: got.extend(take(1)) or got[-1] == ("q/bcast/9", b"late"), 10)


def test_take_returns_at_most_n():
    with _linked("r/event/*") as (take, producer):
        for k in range(50):
            producer.put("r/event/1", b"%d" % k)
        batches: list = []
        assert _until(lambda: batches.append(take(7)) or sum(map(len, batches)) >= 50, 20)
        assert all(len(b) <= 7 for b in batches)
        assert [p for b in batches for _, p in b] == [b"%d" % k for k in range(50)]


def test_a_queue_far_smaller_than_the_burst_loses_nothing():
    with _linked("f/bcast/*", capacity=16) as (take, producer):
        sent = threading.Event()

        def publish():
            for k in range(400):                # 25 times the queue (BLOCK: none dropped)
                producer.put("f/bcast/1", b"%d" % k)
            sent.set()
        threading.Thread(target=publish, daemon=True).start()
        got: list = []
        assert _until(lambda: got.extend(take(8)) or len(got) >= 400, 30)
        assert sent.wait(10)
        assert [p for _, p in got] == [b"%d" % k for k in range(400)]
