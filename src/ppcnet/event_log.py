"""The event log: JSON lines written from a thread of their own (LineWriter)
and the reception records' lines, formatted as json.dumps would (compiled,
_textc.c, when it is built; the Python formatting here otherwise)."""

from __future__ import annotations

import json
import math
import threading
from collections import deque
from math import isfinite

import numpy as np

from .messages import RECEPTION_DTYPE, reception_records

try:
    from ._textc import OFFSETS as _C_OFFSETS
    from ._textc import ROW as _C_ROW
    from ._textc import reception_lines as _c_lines
except ImportError:     # not built: the Python formatting below (the same text, slower)
    _c_lines = None
else:   # a build whose row layout is not RECEPTION_DTYPE's is not used (tests: it is used)
    if _C_ROW != RECEPTION_DTYPE.itemsize or _C_OFFSETS != tuple(
            RECEPTION_DTYPE.fields[f][1] for f in ("t", "sender", "seq", "t_sent", "adverse",
                                                   "s_before", "s_after", "latency_wall",
                                                   "latency_injected")):
        _c_lines = None


class LineWriter:
    """JSON lines written from a thread of its own: the event loop hands over
    records and never waits for their formatting or for the disk."""

    def __init__(self, path: str, period: float = 0.2):
        self._file = open(path, "w")  # noqa: SIM115 - closed in close()
        self._lines: deque = deque()     # appended and popped without a lock (thread-safe)
        self._stop = threading.Event()
        self._period = period
        self._thread = threading.Thread(target=self._run, name="line-writer", daemon=True)
        self._thread.start()

    def write(self, record: dict) -> None:
        self._lines.append(record)

    def write_text(self, lines: str) -> None:
        """Lines already formatted (each a JSON object and a newline), in
        their place among the records written."""
        self._lines.append(lines)

    def _drain(self) -> None:
        q = self._lines
        records = [q.popleft() for _ in range(len(q))]
        if records:
            self._file.write("".join(r if isinstance(r, str) else json.dumps(r) + "\n"
                                     for r in records))

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            self._drain()

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._drain()
        self._file.close()


def _finite(x: float):
    return x if math.isfinite(x) else None


assert RECEPTION_DTYPE.names == ("t", "sender", "seq", "t_sent", "adverse", "ehat_before",
                                 "ehat_after", "s_before", "s_after", "latency_wall",
                                 "latency_injected")     # _reception_lines unpacks rows so
_RECEPTION_LINE = ('{"type": "reception", "t": %s, "node": %d, "sender": %d, "seq": %d, '
                   '"t_sent": %s, "adverse": %s, "s_before": %r, "s_after": %r, '
                   '"latency_wall": %s, "latency_injected": %r}\n')
_LINE_OF: dict[int, str] = {}        # receiver -> _RECEPTION_LINE with it put in


def _reception_lines(node: int, rows: np.ndarray, known: dict[float, str] | None = None) -> str:
    """The event log's lines of a batch of reception records: the text
    json.dumps gives each record's dict (floats as repr, the wall latency
    null when unknown, NaN and Infinity json.dumps' way). _textc's when it is
    built (the rows as they are decoded: contiguous), _reception_lines_py's
    otherwise; ``known`` (repr of instants) serves the Python formatting only."""
    if _c_lines is not None and rows.dtype == RECEPTION_DTYPE and rows.flags.c_contiguous:
        text = _c_lines(node, rows)
        return _reception_dumps(node, rows) if text is None else text
    return _reception_lines_py(node, rows, known)


def _reception_lines_py(node: int, rows: np.ndarray, known: dict[float, str] | None = None) -> str:
    """_reception_lines in Python, the definition _textc.c transcribes: the
    text json.dumps gives each record's dict, formatted with the receiver put
    in once; a small batch (a wall-clock run's) row by row, a large one over
    its columns.

    The instants t and t_sent repeat a broadcast's (t_sent is its t, and so
    is t on an ideal network, where a sample is applied as it is sent): their
    text is taken from ``known`` (the repr of instants > 0, the monitor's
    recent broadcasts) when it is there, and t_sent's is t's when they are
    equal (not at 0.0, which may be -0.0)."""
    fmt = _LINE_OF.get(node)
    if fmt is None:
        fmt = _RECEPTION_LINE.replace("%d", str(int(node)), 1)
        if len(_LINE_OF) < 1 << 16:
            _LINE_OF[node] = fmt
    get = (known or {}).get
    if rows.size <= 16:
        out = []
        for t, q, seq, ts, adv, _, _, sb, sa, lw, li in rows.tolist():
            if not isfinite(t + ts + sb + sa + li):     # (an overflow too: still exact)
                return _reception_dumps(node, rows)
            tt = get(t) or repr(t)
            out.append(fmt % (tt, q, seq, tt if ts == t and t > 0.0 else get(ts) or repr(ts),
                              "true" if adv else "false", sb, sa,
                              repr(lw) if isfinite(lw) else "null", li))
        return "".join(out)
    with np.errstate(over="ignore", invalid="ignore"):    # (an overflow too: still exact)
        finite = np.isfinite(rows["t"] + rows["t_sent"] + rows["s_before"] + rows["s_after"]
                             + rows["latency_injected"]).all()
    if not finite:
        return _reception_dumps(node, rows)
    wall = [repr(x) if isfinite(x) else "null" for x in rows["latency_wall"].tolist()]
    adverse = ["true" if a else "false" for a in rows["adverse"].tolist()]
    t_col = rows["t"].tolist()
    t = [get(x) or repr(x) for x in t_col]
    t_sent = [a if y == x and x > 0.0 else get(y) or repr(y)
              for a, x, y in zip(t, t_col, rows["t_sent"].tolist())]
    return "".join([fmt % z for z in zip(
        t, rows["sender"].tolist(), rows["seq"].tolist(), t_sent,
        adverse, rows["s_before"].tolist(), rows["s_after"].tolist(), wall,
        rows["latency_injected"].tolist())])


def _reception_dumps(node: int, rows: np.ndarray) -> str:
    """json.dumps of each record's dict: NaN and Infinity its way."""
    return "".join(json.dumps({
        "type": "reception", "t": m.t, "node": m.node, "sender": m.sender, "seq": m.seq,
        "t_sent": m.t_sent, "adverse": m.adverse, "s_before": m.s_before,
        "s_after": m.s_after, "latency_wall": _finite(m.latency_wall),
        "latency_injected": m.latency_injected}) + "\n" for m in reception_records(node, rows))
