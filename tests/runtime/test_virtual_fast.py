"""The virtual clock's shortcuts against the paths they stand for.

The virtual driver decodes a broadcast once and hands it to every receiver
(Agent.on_decoded) where each receiver used to decode it (Agent.on_payload);
reception batches are packed in one go (an agent's records row by row as
they are made, ReceptionRows) and their t column checked by one struct (row
by row above 256 rows); ReceptionRecord is a named tuple. Each must give exactly what the
longer way gives.
"""

import dataclasses
import math
import random
import struct

import numpy as np
import pytest

from ppcnet.messages import (_BATCH, _RECEP_ROW, KIND_RECEPTION, VERSION, DecodeError,
                             ReceptionRecord, ReceptionRows, TelemetryRows, decode_broadcast,
                             decode_reception_array, encode_broadcast, encode_reception,
                             encode_reception_rows)
from ppcnet.runtime.agent import build_agents
from ppcnet.trace import Broadcast
from ppcnet.transport.latency import LatencyModel, LinkModel


def stream(seed: int, n: int = 400):
    """(key node, payload, t) of follower 1's broadcasts as follower 3 hears
    them, mixed with garbage of every kind, replays, wrong keys and values
    out of range, in time order."""
    rng = random.Random(seed)
    out, seq, t = [], 0, 0.0
    for _ in range(n):
        t += rng.uniform(0.0, 0.02)
        kind = rng.randrange(8)
        if kind < 3:                                   # a good one
            seq += 1
            out.append((1, encode_broadcast(Broadcast(t, 1, rng.uniform(-2, 2), seq), 0.0), t))
            continue
        good = encode_broadcast(Broadcast(t, 1, 0.5, seq + 1), 0.0)
        bad = {3: good[:-1], 4: good + b"\0", 5: b"\2" + good[1:],
               6: good[:22] + struct.pack("<d", math.nan) + good[30:],
               7: encode_broadcast(Broadcast(t, 1, 0.5, max(0, seq - 1)), 0.0)}[kind]
        out.append((rng.choice((1, 1, 2)), bad, t))     # now and then on a wrong key
        if rng.random() < 0.05:
            out.append((1, encode_broadcast(Broadcast(t, 1, 1e6, seq + 1), 0.0), t))  # out of range
    return out


def state(agent):
    return (dict(agent.dropped), [(t, n, m, repr(lw), inj) for t, n, m, lw, inj in agent._pending],
            dict(agent._last_seq), dict(agent._last_release), agent.lost_injected,
            dict(agent.lost_injected_from))


def outputs(messages):
    """An agent's outputs, comparable (telemetry and reception rows by their
    bytes; broadcasts by their repr)."""
    return [bytes(m.buf) if isinstance(m, (TelemetryRows, ReceptionRows)) else repr(m)
            for m in messages]


@pytest.mark.parametrize("link", [LinkModel(), LinkModel(0.01, 0.005, 0.2)])
@pytest.mark.parametrize("seed", [0, 1])
def test_on_decoded_is_on_payload(paper, link, seed):
    """Every payload of a mixed stream given decoded to one agent and as bytes
    to its twin: the same drops by reason, held samples, sequence state and
    injected losses, then the same outputs when both are woken."""
    latency = LatencyModel(link, seed=seed)
    a = build_agents(paper, latency, 0.01, lookahead=0.02, telemetry_wake_every=0, nodes={3})[3]
    b = build_agents(paper, latency, 0.01, lookahead=0.02, telemetry_wake_every=0, nodes={3})[3]
    a.start(), b.start()
    for node, payload, t in stream(seed):
        try:
            decoded = decode_broadcast(payload)
        except DecodeError as exc:
            decoded = exc
        a.on_decoded(node, decoded, t)
        b.on_payload(node, payload, t)
    assert state(a) == state(b)
    assert sum(a.dropped.values()) > 50 and len(a.dropped) >= 5    # the mix reached every check
    out_a, out_b = outputs(a.wake(9.0)), outputs(b.wake(9.0))
    assert out_a == out_b and len(out_a) > 10
    assert a.records == b.records > 0


def old_encode_reception(rows):
    """encode_reception as it was: one struct.pack per row from its fields."""
    return struct.pack("<BBIH", VERSION, KIND_RECEPTION, rows[0].node, len(rows)) + b"".join(
        _RECEP_ROW.pack(m.t, m.sender, m.seq, m.t_sent, int(m.adverse), m.ehat_before,
                        m.ehat_after, m.s_before, m.s_after, m.latency_wall, m.latency_injected)
        for m in rows)


def records(rng, n, node=4):
    return [ReceptionRecord(node, rng.uniform(0, 30), rng.randrange(5), rng.randrange(2**40),
                            rng.uniform(0, 30), rng.random() < 0.5, rng.gauss(0, 1), rng.gauss(0, 1),
                            rng.random(), rng.random(), rng.choice((math.nan, rng.random())),
                            rng.random()) for _ in range(n)]


@pytest.mark.parametrize("n", [1, 10, 4096])
def test_encode_reception_is_the_row_by_row_encoding(n):
    recs = records(random.Random(n), n)
    assert encode_reception(recs) == old_encode_reception(recs)


@pytest.mark.parametrize("n", [1, 10, 4096])
def test_reception_rows_are_the_row_by_row_encoding(n):
    """Records packed one at a time as an agent makes them (ReceptionRows.add)
    encode as the records themselves do, and read back as them."""
    recs = records(random.Random(n), n)
    rows = ReceptionRows(4)
    for m in recs:
        rows.add(*m[1:])
    assert len(rows) == n
    assert encode_reception_rows(rows) == old_encode_reception(recs) == encode_reception(recs)
    assert repr(rows.records()) == repr(recs)
    with pytest.raises(ValueError):
        encode_reception_rows(ReceptionRows(4))


def test_decode_reception_refuses_a_non_finite_t_in_any_row():
    recs = records(random.Random(7), 12)
    good = encode_reception(recs)
    node, rows = decode_reception_array(good)
    assert node == 4 and rows.size == 12
    assert np.array_equal(rows["t"], [m.t for m in recs])
    for k in (0, 5, 11):
        for bad in (math.nan, math.inf, -math.inf):
            at = _BATCH.size + k * _RECEP_ROW.size
            payload = good[:at] + struct.pack("<d", bad) + good[at + 8:]
            with pytest.raises(DecodeError) as exc:
                decode_reception_array(payload)
            assert exc.value.reason == "non_finite"
    # non-finite values elsewhere in a row are data (a wall latency unknown: nan), as before
    row3 = _BATCH.size + 3 * _RECEP_ROW.size
    odd = bytearray(good)
    odd[row3 + 29:row3 + 37] = struct.pack("<d", math.inf)       # ehat_before
    odd[row3 + 61:row3 + 69] = struct.pack("<d", math.nan)       # latency_wall
    _, rows = decode_reception_array(bytes(odd))
    assert rows.size == 12 and math.isinf(rows["ehat_before"][3])
    assert math.isnan(rows["latency_wall"][3])


def test_large_reception_batches_are_checked_row_by_row_and_cached_structs_stay_few():
    """Above 256 rows the t column is read row by row: the same refusals, and
    no struct kept per count (a sender cycling through counts up to
    MAX_BATCH would otherwise grow the monitor by hundreds of MB)."""
    from ppcnet import messages
    recs = records(random.Random(11), 300)
    good = encode_reception(recs)
    before = set(messages._T_COLUMNS)
    node, rows = decode_reception_array(good)
    assert node == 4 and np.array_equal(rows["t"], [m.t for m in recs])
    for k in (0, 257, 299):
        at = _BATCH.size + k * _RECEP_ROW.size
        with pytest.raises(DecodeError) as exc:
            decode_reception_array(good[:at] + struct.pack("<d", math.nan) + good[at + 8:])
        assert exc.value.reason == "non_finite"
    assert set(messages._T_COLUMNS) == before and max(before, default=0) <= 256


def test_reception_record_is_immutable_and_equal_by_fields():
    rec = records(random.Random(3), 1)[0]
    with pytest.raises(AttributeError):
        rec.t = 1.0
    assert rec == ReceptionRecord(*rec) and rec._replace(seq=rec.seq + 1) != rec
    assert not dataclasses.is_dataclass(rec) and rec._fields[0] == "node"
