import math
import struct

from hypothesis import given
from hypothesis import strategies as st

from ppcnet.trace import Broadcast
from ppcnet.messages import (BROADCAST_SIZE, KIND_TELEMETRY, MAX_BATCH, RECEPTION_DTYPE,
                             DecodeError, ReceptionRecord, Telemetry, TelemetryRows,
                             decode_broadcast, decode_reception, decode_reception_array,
                             decode_telemetry, encode_broadcast, encode_reception,
                             encode_telemetry, encode_telemetry_rows, reception_records)
import numpy as np
import pytest

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
times = st.floats(min_value=0, max_value=1e9, allow_nan=False)


@given(st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1), times, finite, finite)
def test_broadcast_roundtrip(sender, seq, t, value, wall):
    b = Broadcast(t, sender, value, seq)
    data = encode_broadcast(b, wall)
    assert len(data) == BROADCAST_SIZE == 39
    assert decode_broadcast(data) == (b, wall)


@given(st.binary(max_size=200))
def test_random_bytes_never_crash_the_decoders(data):
    for decode in (decode_broadcast, decode_telemetry, decode_reception):
        try:
            decode(data)
        except DecodeError as exc:
            assert exc.reason in {"size", "oversized", "version", "kind", "non_finite"}


@pytest.mark.parametrize("mutate, reason", [
    (lambda d: d[:-1], "size"),
    (lambda d: d + b"\0", "oversized"),
    (lambda d: b"\x02" + d[1:], "version"),
    (lambda d: d[:1] + b"\x02" + d[2:], "kind"),
    (lambda d: d[:22] + struct.pack("<d", math.nan) + d[30:], "non_finite"),
    (lambda d: d[:14] + struct.pack("<d", -1.0) + d[22:], "non_finite"),
])
def test_malformed_broadcasts_name_their_reason(mutate, reason):
    data = encode_broadcast(Broadcast(1.5, 3, 0.25, 7), 10.0)
    with pytest.raises(DecodeError) as exc:
        decode_broadcast(mutate(data))
    assert exc.value.reason == reason


def test_telemetry_and_reception_batches_roundtrip():
    rows = [Telemetry(4, 0.01 * k, 1.0 + k, 0.5, -0.1, 0.02, 0.3, -1.5, 1e-4) for k in range(17)]
    node, array = decode_telemetry(encode_telemetry(rows))
    assert node == 4 and array.tolist() == [[m.t, m.z, m.zhat, m.ehat, m.s, m.rho, m.u, m.lag]
                                            for m in rows]
    recs = [ReceptionRecord(2, 1.0 + k, 0, k, 0.9, bool(k % 2), 0.1, -0.2, 0.0, 0.01, 1e-4, 0.02)
            for k in range(5)]
    assert decode_reception(encode_reception(recs)) == recs
    data = encode_telemetry(rows)
    with pytest.raises(DecodeError):
        decode_telemetry(data[:-8])
    bad = [Telemetry(4, 0.01, math.nan, 0.5, -0.1, 0.02, 0.3, -1.5, 0.0)]
    with pytest.raises(DecodeError) as exc:
        decode_telemetry(encode_telemetry(bad))
    assert exc.value.reason == "non_finite"


def test_telemetry_goes_columnar_on_the_wire():
    """After the 8-byte header, column f holds field f of every row: the
    layout docs/wire.md gives to clients in other languages."""
    rows = [Telemetry(7, 0.01 * k, 1.0 + k, 0.5, -0.1, 0.02, 0.3, -1.5, 1e-4 * k) for k in range(5)]
    data = encode_telemetry(rows)
    assert struct.unpack_from("<BBIH", data) == (1, KIND_TELEMETRY, 7, 5) and KIND_TELEMETRY == 4
    fields = [[m.t, m.z, m.zhat, m.ehat, m.s, m.rho, m.u, m.lag] for m in rows]
    for f in range(8):
        column = struct.unpack_from("<5d", data, 8 + 8 * 5 * f)
        assert list(column) == [r[f] for r in fields], f
    # the same rows laid out row after row (the retired kind 2) are refused as such
    row_major = struct.pack("<BBIH", 1, 2, 7, 5) + b"".join(struct.pack("<8d", *r) for r in fields)
    with pytest.raises(DecodeError) as exc:
        decode_telemetry(row_major)
    assert exc.value.reason == "kind"


def test_telemetry_rows_buffer_encodes_in_batches_of_at_most_max_batch():
    buf = TelemetryRows(3)
    for k in range(MAX_BATCH + 5):
        buf.add((0.01 * k, float(k), 0.0, math.nan, 0.0, math.nan, math.nan, 0.0))
    payloads = encode_telemetry_rows(buf)
    assert [len(p) for p in payloads] == [8 + 64 * MAX_BATCH, 8 + 64 * 5]
    got = np.concatenate([decode_telemetry(p)[1] for p in payloads])
    assert np.array_equal(got, buf.array(), equal_nan=True)
    assert got[:, 1].tolist() == [float(k) for k in range(MAX_BATCH + 5)]


def test_a_batch_count_above_max_batch_is_refused():
    row = struct.pack("<8d", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    data = struct.pack("<BBIH", 1, KIND_TELEMETRY, 1, MAX_BATCH + 1) + row * (MAX_BATCH + 1)
    with pytest.raises(DecodeError) as exc:
        decode_telemetry(data)
    assert exc.value.reason == "size"
    rec = ReceptionRecord(2, 1.0, 0, 1, 0.9, True, 0.1, -0.2, 0.0, 0.01, 1e-4, 0.02)
    one = encode_reception([rec])[8:]
    with pytest.raises(DecodeError) as exc:
        decode_reception(struct.pack("<BBIH", 1, 3, 2, MAX_BATCH + 1) + one * (MAX_BATCH + 1))
    assert exc.value.reason == "size"


def test_reception_arrays_hold_the_records_fields():
    recs = [ReceptionRecord(2, 1.0 + k, 5, k, 0.9, bool(k % 2), 0.1 * k, -0.2, 0.0, 0.01, math.nan,
                            0.02) for k in range(6)]
    node, rows = decode_reception_array(encode_reception(recs))
    assert node == 2 and rows.dtype == RECEPTION_DTYPE and rows.size == 6
    assert rows["seq"].tolist() == list(range(6)) and rows["adverse"].tolist() == [0, 1] * 3
    got = reception_records(node, rows)
    assert [(r.t, r.seq, r.adverse, r.ehat_before) for r in got] == \
        [(r.t, r.seq, r.adverse, r.ehat_before) for r in recs]
    assert all(math.isnan(r.latency_wall) for r in got)
