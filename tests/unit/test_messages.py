import math
import struct

from hypothesis import given
from hypothesis import strategies as st

from ppcnet.trace import Broadcast
from ppcnet.messages import (BROADCAST_SIZE, DecodeError, ReceptionRecord, Telemetry,
                             decode_broadcast, decode_reception, decode_telemetry,
                             encode_broadcast, encode_reception, encode_telemetry)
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
