"""Eclipse Zenoh transport (see ../shared/notes/zenoh_rerun.md).

Default: peer mode listening on 127.0.0.1 only, multicast scouting and gossip
off, so nothing outside the run's explicit endpoints is found (``listen=[]``:
no listening endpoint at all, as ``ppcnet run`` does unless ``--listen``; the
session still delivers its own puts to its own subscribers). A user json5
config file, or ``--connect``/``--listen`` endpoints, override it.
Traffic classes (``traffic_class``, by the key's kind): broadcasts, the
protocol's own traffic, go at priority REAL_TIME with congestion control
BLOCK (the default DROP loses samples under load), not express: Zenoh
batches only what queues up behind a link that is busy (alone, a broadcast
leaves as soon as it is put: the same latency at 3 k/s), so under load
several broadcasts share a write and a read (200 followers on two cores,
alternately: lag p99 69-72 ms against 118-177 ms express; docs/performance.md);
telemetry batches, which only the monitor reads, at DATA_LOW with DROP and
batching, so that under load they yield to the broadcasts and are dropped
rather than delay them (the monitor counts the rows announced against the
rows received and reports the difference); reception records and control
messages, which the audit and the run's end need whole, at DATA with BLOCK.
All are RELIABLE. Subscriber callbacks run on Zenoh's threads: the payload
is copied to bytes there and handed on with the monotonic reception time.

Every put carries an encoding (docs/wire.md): the binary messages
``zenoh/bytes`` with a schema naming the struct and its version
(``ppcnet.bcast.v1``...), control messages and replies ``application/json``.
``put`` picks it from the key's kind unless given one.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable

import zenoh

from ..messages import encoding_of_key


class TransportError(RuntimeError):
    pass


def _clean(exc: Exception) -> str:
    """Zenoh's message on one line, without its Rust source locations."""
    text = " ".join(str(exc).split())
    return re.sub(r"\s*at /\S+?\.rs:\d+\.?", "", text).strip()


def check_endpoint(endpoint: str) -> str:
    """``endpoint`` if Zenoh accepts it as one (``tcp/127.0.0.1:7447``...),
    else TransportError naming it."""
    try:
        zenoh.Config().insert_json5("connect/endpoints", json.dumps([endpoint]))
    except Exception:  # zenoh raises its own ZError
        raise TransportError("not a Zenoh endpoint; expected <protocol>/<address>, "
                             f"e.g. tcp/127.0.0.1:7447 (got {endpoint!r})") from None
    return endpoint


def make_config(listen: list[str] | None = None, connect: list[str] | None = None,
                config_file: str | None = None, mode: str = "peer") -> zenoh.Config:
    """The defaults above, or ``config_file`` as written (its mode, auth, TLS,
    ACL...); explicit ``listen``/``connect`` endpoints override either."""
    if config_file:
        try:
            cfg = zenoh.Config.from_file(config_file)
        except Exception as exc:  # zenoh raises its own ZError
            raise TransportError(f"{config_file}: invalid Zenoh config: {_clean(exc)}") from None
        if mode == "router":             # ppcnet router: a router whatever the file says
            cfg.insert_json5("mode", json.dumps(mode))
    else:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(mode))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("scouting/gossip/enabled", "false")
        if listen is None and mode != "client":
            listen = ["tcp/127.0.0.1:0"]
    for option, endpoints in (("--listen", listen), ("--connect", connect)):
        for endpoint in endpoints or ():
            try:
                check_endpoint(endpoint)
            except TransportError as exc:
                raise TransportError(f"{option}: {exc}") from None
    if listen is not None:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


#: (priority, congestion control, express) per key kind; anything else: DATA, BLOCK, express
TRAFFIC_CLASSES = {
    "bcast": (zenoh.Priority.REAL_TIME, zenoh.CongestionControl.BLOCK, False),     # (batched: above)
    "telemetry": (zenoh.Priority.DATA_LOW, zenoh.CongestionControl.DROP, False),
}
_DEFAULT_CLASS = (zenoh.Priority.DATA, zenoh.CongestionControl.BLOCK, True)


def traffic_class(key: str) -> tuple:
    """(priority, congestion control, express) of what is published on ``key``
    (``.../<kind>/<node>``)."""
    chunks = key.split("/")
    return TRAFFIC_CLASSES.get(chunks[-2], _DEFAULT_CLASS) if len(chunks) >= 2 else _DEFAULT_CLASS


#: samples a queued subscription (ZenohTransport.subscribe_queue) holds before Zenoh waits:
#: a queued sample keeps the whole batch it came in (up to 64 KB) alive, so a consumer that
#: falls behind holds that much per sample (1024: a 200-follower monitor's peak RSS 433 MB,
#: against 1126 MB with 2^20 and 321 MB with a callback per sample)
QUEUE_CAPACITY = 1024


class ZenohTransport:
    """One Zenoh session; ``put`` on declared publishers, ``subscribe`` with a
    callback(key, payload, t_wall_received) run on a Zenoh thread."""

    def __init__(self, config: zenoh.Config):
        try:
            self.session = zenoh.open(config)
        except Exception as exc:
            raise TransportError(f"cannot open a Zenoh session: {_clean(exc)}") from None
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._subs: list = []

    def put(self, key: str, payload: bytes, encoding: str | None = None) -> None:
        """Publish ``payload`` on ``key`` with ``encoding`` (a Zenoh encoding
        string; default: the one of the key's kind, messages.encoding_of_key)."""
        pub = self._pubs.get(key)
        if pub is None:
            priority, congestion, express = traffic_class(key)
            pub = self._pubs[key] = self.session.declare_publisher(
                key, encoding=zenoh.Encoding(encoding or encoding_of_key(key)),
                priority=priority, congestion_control=congestion,
                reliability=zenoh.Reliability.RELIABLE, express=express)
        if encoding is None:
            pub.put(payload)
        else:
            pub.put(payload, encoding=zenoh.Encoding(encoding))

    def subscribe(self, key: str, callback: Callable[[str, bytes, float], None],
                  remote_only: bool = False) -> None:
        """``callback`` on Zenoh's thread for each sample on ``key``; with
        ``remote_only``, not for this session's own puts (Zenoh's
        allowed_origin=REMOTE: a driver delivers those itself)."""
        def on_sample(sample: zenoh.Sample) -> None:
            t = time.monotonic()
            callback(str(sample.key_expr), sample.payload.to_bytes(), t)
        origin = zenoh.Locality.REMOTE if remote_only else None
        self._subs.append(self.session.declare_subscriber(key, on_sample, allowed_origin=origin))

    def subscribe_queue(self, key: str, capacity: int = QUEUE_CAPACITY) -> Callable[[int], list]:
        """A subscription whose samples Zenoh's thread puts in a FIFO channel
        (Zenoh's FifoChannel: without the interpreter lock; when it holds
        ``capacity`` samples Zenoh waits, and nothing is dropped); returns
        ``take(n)``, which takes at most ``n`` of them, in arrival order, as
        (key, payload) pairs. For a consumer that polls in batches and should
        not hold up the network while it is busy (the monitor): a callback
        needs the lock once per sample, and a busy consumer then slows Zenoh's
        reading of its link, which backs up to every publisher (congestion
        control BLOCK). A consumer ``capacity`` samples behind holds it up
        again (QUEUE_CAPACITY: the memory a queued sample keeps)."""
        sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
        self._subs.append(sub)
        try_recv = sub.handler.try_recv        # (not sub.try_recv: notes/zenoh_rerun.md)

        def take(n: int) -> list:
            out = []
            for _ in range(n):
                sample = try_recv()
                if sample is None:
                    break
                out.append((str(sample.key_expr), sample.payload.to_bytes()))
            return out
        return take

    def close(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001 - already closed
                pass
        self._subs.clear()
        for pub in self._pubs.values():
            try:
                pub.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._pubs.clear()
        self.session.close()
