"""The monitor of a process run reads the broadcasts as their senders'
copies (Monitor.on_sent, batches on sent/<node>): the same broadcasts and
event-log lines as from the wire, and the same checks on each."""

from ppcnet.certificate import certify
from ppcnet.keys import Keys
from ppcnet.messages import BROADCAST_SIZE, MAX_BATCH, encode_broadcast
from ppcnet.monitor import Monitor
from tests.runtime.test_virtual import garbage_mix

KEYS = Keys("r")


class Log:
    def __init__(self):
        self.text = []

    def write_text(self, lines):
        self.text.append(lines)

    def write(self, record):
        self.text.append(record)


def _monitors(paper):
    cert = certify(paper)
    return [Monitor(paper, cert, 0.01, log=Log()) for _ in range(2)]


def _payloads(trace, node):
    return [encode_broadcast(b, 0.0) for b in trace.broadcasts if b.node == node]


def test_copies_give_what_the_wire_gives(paper, paper_trace):
    wire, copies = _monitors(paper)
    for q in (0, 1, 3):
        payloads = _payloads(paper_trace, q)
        assert len(payloads) > 20
        for p in payloads:
            wire.on_payload(KEYS.bcast(q), p)
        for k in range(0, len(payloads), 7):            # batches of 7, as an Outbox sends
            copies.on_payload(KEYS.sent(q), b"".join(payloads[k:k + 7]))
    assert list(copies.broadcasts) == list(wire.broadcasts)
    assert "".join(copies.log.text) == "".join(wire.log.text)
    assert not copies.dropped and not wire.dropped


def test_bad_copies_are_counted_and_change_nothing(paper, paper_trace):
    clean, mon = _monitors(paper)
    good = _payloads(paper_trace, 1)[:50]
    for m in (clean, mon):
        m.on_payload(KEYS.sent(1), b"".join(good))
    mix = garbage_mix(KEYS.sent(1), KEYS.sent(2), 700)
    for _, key, payload, _ in mix:
        mon.on_payload(key, payload)
    on_sent = {"size": "sent_size", "oversized": "sent_size"}     # not whole payloads
    want = {}
    for _, _, _, reason in mix:
        want[on_sent.get(reason, reason)] = want.get(on_sent.get(reason, reason), 0) + 1
    assert dict(mon.dropped) == want
    # a batch that is not whole payloads: empty, cut, or longer than MAX_BATCH payloads
    for bad in (b"", good[0][:-1], good[0] * (MAX_BATCH + 1)):
        mon.on_payload(KEYS.sent(1), bad)
    assert mon.dropped["sent_size"] == want["sent_size"] + 3
    assert list(mon.broadcasts) == list(clean.broadcasts)
    # a forged payload inside a good batch is refused alone
    n = len(mon.broadcasts)
    nxt = [p for p in _payloads(paper_trace, 1)[50:53]]
    forged = encode_broadcast(paper_trace.broadcasts[0].__class__(9.0, 2, 0.0, 10**6), 0.0)
    mon.on_payload(KEYS.sent(1), b"".join([nxt[0], forged, nxt[1], nxt[2]]))
    assert len(mon.broadcasts) == n + 3
    assert mon.dropped["sender_mismatch"] == want["sender_mismatch"] + 1
    assert len(good[0]) == BROADCAST_SIZE
