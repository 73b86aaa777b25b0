"""ZenohTransport.subscribe_queue: samples wait in Zenoh's queue, in arrival
order, until the consumer takes them (the monitor's data: it must never
hold up the network)."""

import time

from ppcnet.runtime.outputs import free_port
from ppcnet.transport.zenoh import ZenohTransport, make_config


def _until(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def test_samples_wait_until_taken_in_order_and_whole():
    port = free_port()
    consumer = ZenohTransport(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    producer = ZenohTransport(make_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        take = consumer.subscribe_queue("q/bcast/*")
        pub = producer.session.declare_publisher("q/bcast/1")
        assert _until(lambda: pub.matching_status.matching, 10)
        pub.undeclare()
        payloads = [b"%d:" % k + bytes(k % 251 for _ in range(k % 97)) for k in range(3000)]
        for k, p in enumerate(payloads):        # BLOCK (the default class): none is dropped
            producer.put(f"q/bcast/{k % 5}", p)
        got: list = []
        # nothing is taken until asked; then at most n at a time, in the order they were put
        assert _until(lambda: got.extend(take(512)) or len(got) >= len(payloads), 20)
        assert [p for _, p in got] == payloads
        assert [k for k, _ in got] == [f"q/bcast/{k % 5}" for k in range(len(payloads))]
        assert take(10) == []
        producer.put("q/bcast/9", b"late")
        assert _until(lambda: got.extend(take(1)) or got[-1] == ("q/bcast/9", b"late"), 10)
    finally:
        producer.close()
        consumer.close()


def test_take_returns_at_most_n():
    port = free_port()
    consumer = ZenohTransport(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    producer = ZenohTransport(make_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        take = consumer.subscribe_queue("r/event/*")
        pub = producer.session.declare_publisher("r/event/1")
        assert _until(lambda: pub.matching_status.matching, 10)
        pub.undeclare()
        for k in range(50):
            producer.put("r/event/1", b"%d" % k)
        batches: list = []
        assert _until(lambda: batches.append(take(7)) or sum(map(len, batches)) >= 50, 20)
        assert all(len(b) <= 7 for b in batches)
        assert [p for b in batches for _, p in b] == [b"%d" % k for k in range(50)]
    finally:
        producer.close()
        consumer.close()
