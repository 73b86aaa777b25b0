"""The event log's reception lines: the compiled formatting (_textc.c) gives
the Python formatting's text, and both give json.dumps' text of every
record's dict, for any row (signed zeros, subnormals, the extremes, integers
as floats, the largest sender and seq); a batch with a float json.dumps
writes as NaN or Infinity falls back to json.dumps itself."""

import json
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcnet import event_log, flow
from ppcnet.event_log import _reception_dumps, _reception_lines, _reception_lines_py
from ppcnet.messages import RECEPTION_DTYPE, ReceptionRecord, encode_reception, reception_records

try:
    from ppcnet import _textc as textc
except ImportError:
    textc = None
needs_c = pytest.mark.skipif(textc is None, reason="ppcnet._textc not built")

SPECIAL = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 2.225073858507201e-308,
           1e-300, 1e300, -1e300, 1.7976931348623157e308, 1.0, -3.0, 2.0 ** 53, 2.0 ** 53 + 2,
           1e15, 1e16, 1e17, 123456789012345678.0, 1e-4, 1e-5, 0.1, 1 / 3, 2 / 3, 9.5, 100.0]
FINITE = st.one_of(st.sampled_from(SPECIAL), st.floats(allow_nan=False, allow_infinity=False),
                   st.integers(-2 ** 60, 2 ** 60).map(float))
ANY = st.one_of(FINITE, st.sampled_from([math.nan, -math.nan, math.inf, -math.inf]))


def dumps_text(node, rows) -> str:
    """json.dumps of each record's dict, the wall latency None when not finite."""
    return "".join(json.dumps({
        "type": "reception", "t": m.t, "node": m.node, "sender": m.sender, "seq": m.seq,
        "t_sent": m.t_sent, "adverse": m.adverse, "s_before": m.s_before, "s_after": m.s_after,
        "latency_wall": m.latency_wall if math.isfinite(m.latency_wall) else None,
        "latency_injected": m.latency_injected}) + "\n" for m in reception_records(node, rows))


def as_rows(fields: list[tuple]) -> np.ndarray:
    """Rows (t, sender, seq, t_sent, adverse, s_before, s_after, latency_wall,
    latency_injected) as the monitor has them: a read-only view of bytes."""
    a = np.zeros(len(fields), RECEPTION_DTYPE)
    for k, (t, q, seq, ts, adv, sb, sa, lw, li) in enumerate(fields):
        a[k] = (t, q, seq, ts, adv, 0.5, -0.5, sb, sa, lw, li)
    return np.frombuffer(a.tobytes(), RECEPTION_DTYPE)


def row_of(floats):
    return st.tuples(floats, st.integers(0, 2 ** 32 - 1), st.integers(0, 2 ** 64 - 1), floats,
                     st.integers(0, 255), floats, floats, ANY, floats)


def test_the_compiled_formatting_is_built_with_the_kernels_and_used():
    """Where flow.py's kernel is built, so is _textc, and _reception_lines
    uses it: it ignores ``known`` (the Python formatting's cache of repr),
    which here holds a wrong text for t."""
    if flow._c_step is None:
        pytest.skip("no compiled kernels in this install")
    assert textc is not None and event_log._c_lines is textc.reception_lines
    rows = as_rows([(0.25, 1, 2, 0.25, 0, 0.0, 0.0, math.nan, 0.0)] * 3)
    for r in (rows[:1], rows):              # a small batch and a larger one
        assert _reception_lines(4, r, {0.25: "WRONG"}) == dumps_text(4, r)
    assert "WRONG" in _reception_lines_py(4, rows, {0.25: "WRONG"})     # (the cache at work)


@needs_c
@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.lists(row_of(FINITE), min_size=1, max_size=40))
def test_compiled_text_is_the_python_text_and_json_dumps(node, fields):
    rows = as_rows(fields)
    want = dumps_text(node, rows)
    assert textc.reception_lines(node, rows) == want
    assert _reception_lines_py(node, rows) == want
    known = {x: repr(x) for x in rows["t"].tolist() if x > 0.0}     # as the monitor keeps them
    assert _reception_lines_py(node, rows, known) == want
    assert _reception_lines(node, rows, known) == want
    assert textc.reception_lines(node, rows.tobytes()) == want      # the payload's bytes too


@needs_c
@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.lists(row_of(ANY), min_size=1, max_size=24))
def test_any_floats_give_json_dumps_text_and_none_from_c_when_not_finite(node, fields):
    """NaN or an infinity in t, t_sent, s_before, s_after or latency_injected:
    None from C, and _reception_lines writes json.dumps' own text (NaN,
    Infinity); a wall latency that is not finite is null either way."""
    rows = as_rows(fields)
    finite = all(math.isfinite(x) for f in fields for x in (f[0], f[3], f[5], f[6], f[8]))
    got = textc.reception_lines(node, rows)
    want = dumps_text(node, rows) if finite else _reception_dumps(node, rows)
    assert (got is None) == (not finite)
    if finite:
        assert got == want
    assert _reception_lines(node, rows) == _reception_lines_py(node, rows) == want


@needs_c
@pytest.mark.parametrize("n", [1, 16, 17, 4096])
def test_random_bit_patterns_and_a_full_batch(n):
    """Floats of every exponent (random bits), many distinct instants (the
    compiled table's slots collide), the row-by-row and the column paths."""
    rng = np.random.default_rng(n)
    a = np.zeros(n, RECEPTION_DTYPE)
    for f in ("t", "t_sent", "s_before", "s_after", "latency_wall", "latency_injected"):
        a[f] = rng.integers(0, 2 ** 64, n, dtype=np.uint64).view(np.float64)
    a["t_sent"][::3] = a["t"][::3]
    a["latency_wall"][::5] = math.nan
    a["latency_wall"][1::5] = -math.inf
    a["sender"] = rng.integers(0, 2 ** 32, n, dtype=np.uint32)
    a["seq"] = rng.integers(0, 2 ** 64, n, dtype=np.uint64)
    a["adverse"] = rng.integers(0, 256, n)
    for f in ("t", "t_sent", "s_before", "s_after", "latency_injected"):
        col = a[f]
        col[~np.isfinite(col)] = 1.5        # (a NaN here: the fallback, tested above)
    rows = np.frombuffer(a.tobytes(), RECEPTION_DTYPE)
    want = dumps_text(2 ** 32 - 1, rows)
    assert "null" in want and "NaN" not in want
    assert textc.reception_lines(2 ** 32 - 1, rows) == want == _reception_lines_py(2 ** 32 - 1, rows)


@needs_c
def test_signed_zeros_and_repeated_instants_across_calls():
    """0.0 and -0.0 (equal as floats, different text) in turn, the same
    instant in several receivers' batches: each line is json.dumps' text."""
    for k in range(6):
        z = -0.0 if k % 2 else 0.0
        rows = as_rows([(z, 1, k, z, 0, z, -z, z, z), (z, 2, k, -z, 1, 0.0, -0.0, -0.0, -z),
                        (0.3, 3, k, 0.3, 0, 0.3, 0.3, 0.3, 0.3)])
        assert textc.reception_lines(k, rows) == dumps_text(k, rows)
        assert ('"t": -0.0' in textc.reception_lines(k, rows)) == (z == 0.0 and k % 2 == 1)


@needs_c
def test_the_rows_of_a_reception_payload():
    """The payload a receiver sends, decoded by the monitor's decoder, and its
    rows' bytes directly; a strided view takes the Python formatting."""
    from ppcnet.messages import decode_reception_array
    recs = [ReceptionRecord(9, 0.1 * k, k, 2 ** 40 + k, 0.1 * k - 1e-3, k % 2 == 1, 0.1, 0.2,
                            1e-17 * k, 0.05 + k, math.nan if k % 3 else 1e-4 * k, 0.002 * k)
            for k in range(30)]
    payload = encode_reception(recs)
    node, rows = decode_reception_array(payload)
    want = dumps_text(node, rows)
    assert textc.reception_lines(node, rows) == want == _reception_lines(node, rows)
    assert textc.reception_lines(node, memoryview(payload)[struct.calcsize("<BBIH"):]) == want
    assert _reception_lines(node, rows[::2]) == dumps_text(node, rows[::2])


@needs_c
def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="whole 77-byte rows"):
        textc.reception_lines(1, b"\0" * 76)
    with pytest.raises(TypeError):
        textc.reception_lines(1)
    with pytest.raises(TypeError):
        textc.reception_lines("1", b"")
    assert textc.reception_lines(1, b"") == ""


def test_without_the_extension_the_python_formatting_writes_the_text(monkeypatch):
    """_textc not built (as where no compiler was found): _reception_lines is
    the Python formatting, ``known`` and all, with the same text."""
    monkeypatch.setattr(event_log, "_c_lines", None)
    rows = as_rows([(0.25, 1, 2, 0.25, 0, 0.0, 0.0, math.nan, 0.0)] * 20)
    for r in (rows[:3], rows):
        assert _reception_lines(4, r, {0.25: "0.25"}) == dumps_text(4, r)
        assert "WRONG" in _reception_lines(4, r, {0.25: "WRONG"})
    odd = as_rows([(0.5, 1, 2, 0.5, 1, math.nan, 1.0, 1.0, 0.0)])
    assert _reception_lines(4, odd) == _reception_dumps(4, odd)
    assert '"s_before": NaN' in _reception_dumps(4, odd)
