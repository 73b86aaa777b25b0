"""Wire formats: fixed little-endian structs with a version byte, validated
on decode.

Broadcast (``ppcnet/<run>/bcast/<node>``, the only control traffic): a
trace.Broadcast, the record every mode keeps, and the sender's wall stamp,
39 bytes::

    offset size type  field
    0      1    u8    version (= 1)
    1      1    u8    kind (= 1, broadcast)
    2      4    u32   sender id
    6      8    u64   sequence number (0 for the t = 0 broadcast, +1 per broadcast)
    14     8    f64   t_sim: the sender's simulated time of the broadcast (its trigger instant)
    22     8    f64   value: z_q(t_sim)
    30     8    f64   t_wall: the sender's CLOCK_MONOTONIC at publication, seconds
                      (for latency measurement on one machine)
    38     1    u8    reserved (= 0)

Telemetry (``.../telemetry/<node>``, kind 4) and reception records
(``.../event/<node>``, kind 3) travel in batches: a header (u8 version,
u8 kind, u32 node id, u16 count) followed by ``count`` rows. Telemetry is
columnar: the 8 f64 fields of ``Telemetry`` (t, z, zhat, ehat, s, rho, u,
lag) as 8 columns of ``count`` values each, so that a batch is encoded and
decoded as one numpy array (kind 2 was the row-major telemetry of earlier
versions; it is refused as ``kind``). A reception record row is f64 t,
u32 sender, u64 seq, f64 t_sent, u8 adverse, 6 x f64. Telemetry is not
control traffic and is never counted as a transmission.

Every put carries a Zenoh encoding: ``zenoh/bytes`` with the schema
``ppcnet.bcast.v1``, ``ppcnet.telemetry_columns.v1`` or ``ppcnet.reception.v1``
(the version is VERSION) for these structs, ``application/json`` for the
``ctl/*`` messages and the monitor's ``state/<node>`` replies. The complete
reference, for clients in other languages, is docs/wire.md (a test checks it
against the constants here).
"""

from __future__ import annotations

import math
import struct
from array import array
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .trace import Broadcast

VERSION = 1
KIND_BROADCAST, KIND_TELEMETRY, KIND_RECEPTION = 1, 4, 3

_BCAST = struct.Struct("<BBIQdddB")
_BATCH = struct.Struct("<BBIH")
_TELEM_ROW = struct.Struct("<dddddddd")      # the fields of one instant; on the wire, columns
_RECEP_ROW = struct.Struct("<dIQdBdddddd")
#: a reception batch's rows as one numpy record array (the same packed layout)
RECEPTION_DTYPE = np.dtype([("t", "<f8"), ("sender", "<u4"), ("seq", "<u8"), ("t_sent", "<f8"),
                            ("adverse", "u1"), ("ehat_before", "<f8"), ("ehat_after", "<f8"),
                            ("s_before", "<f8"), ("s_after", "<f8"), ("latency_wall", "<f8"),
                            ("latency_injected", "<f8")])
assert RECEPTION_DTYPE.itemsize == _RECEP_ROW.size
MAX_BATCH = 4096

BROADCAST_SIZE = _BCAST.size

#: Zenoh encodings (as strings, so that this module needs no zenoh import)
ENCODING_BROADCAST = f"zenoh/bytes;ppcnet.bcast.v{VERSION}"
ENCODING_TELEMETRY = f"zenoh/bytes;ppcnet.telemetry_columns.v{VERSION}"
ENCODING_RECEPTION = f"zenoh/bytes;ppcnet.reception.v{VERSION}"
ENCODING_JSON = "application/json"
_ENCODING_OF_KIND = {"bcast": ENCODING_BROADCAST, "telemetry": ENCODING_TELEMETRY,
                     "event": ENCODING_RECEPTION}


def encoding_of_key(key: str) -> str:
    """The encoding of what is published on ``key``: by its kind chunk
    (``.../<kind>/<node>``), JSON for everything else (``ctl/*``)."""
    chunks = key.split("/")
    return _ENCODING_OF_KIND.get(chunks[-2], ENCODING_JSON) if len(chunks) >= 2 else ENCODING_JSON


MAX_NODE_ID = 2**32 - 1


class DecodeError(ValueError):
    """A payload that is not a valid message; ``reason`` names why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Telemetry:
    node: int
    t: float
    z: float
    zhat: float       # the node's own last broadcast
    ehat: float       # sampled neighbourhood error on the samples it holds (nan for the leader)
    s: float          # correction term (0 for the leader)
    rho: float        # rho_i(t) (nan for the leader)
    u: float          # control input (dz_0/dt unknown: nan for the leader)
    lag: float = 0.0  # wall seconds this agent was late for this instant


class ReceptionRecord(NamedTuple):
    """Receiver ``node`` applied ``sender``'s sample ``seq`` at simulated time ``t``.

    An immutable named tuple (it was a frozen dataclass: the same fields,
    order and equality; built once per reception by the agent and once per
    record by the monitor, a tuple costs a fifth of its construction)."""

    node: int
    t: float
    sender: int
    seq: int
    t_sent: float      # the sender's simulated broadcast time
    adverse: bool
    ehat_before: float
    ehat_after: float
    s_before: float
    s_after: float
    latency_wall: float     # real network latency, wall seconds (publication to callback)
    latency_injected: float  # injected delay, simulated seconds


def encode_broadcast(b: Broadcast, t_wall: float = 0.0) -> bytes:
    """Node b.node's broadcast b (the trace's own record, trace.Broadcast), sent at
    monotonic wall time ``t_wall`` (0: not stamped)."""
    return _BCAST.pack(VERSION, KIND_BROADCAST, b.node, b.seq, b.t, b.value, t_wall, 0)


def decode_broadcast(payload: bytes) -> tuple[Broadcast, float]:
    """Decode and check a broadcast; raises DecodeError(reason) with reason in
    size (too short), oversized, version, kind, non_finite."""
    sender, seq, t_sim, value, t_wall = decode_broadcast_fields(payload)
    return Broadcast(t_sim, sender, value, seq), t_wall


def decode_broadcast_fields(payload: bytes) -> tuple[int, int, float, float, float]:
    """decode_broadcast's checks, and the fields without the record:
    (sender, seq, t_sim, value, t_wall), for a reader that keeps columns
    (the monitor)."""
    if len(payload) != BROADCAST_SIZE:                  # size, version, kind, then the values
        raise DecodeError("oversized" if len(payload) > BROADCAST_SIZE else "size")
    version, kind, sender, seq, t_sim, value, t_wall, _ = _BCAST.unpack(payload)
    if version != VERSION:
        raise DecodeError("version")
    if kind != KIND_BROADCAST:
        raise DecodeError("kind")
    isfinite = math.isfinite
    if not (isfinite(t_sim) and isfinite(value) and isfinite(t_wall)) or t_sim < 0:
        raise DecodeError("non_finite")
    return sender, seq, t_sim, value, t_wall


def _decode_header(payload: bytes, kind: int, row_size: int) -> tuple[int, int]:
    """(node, count) of a batch of ``kind`` whose rows take ``row_size`` bytes."""
    if len(payload) < _BATCH.size:
        raise DecodeError("size")
    version, k, node, count = _BATCH.unpack_from(payload)
    if version != VERSION:
        raise DecodeError("version")
    if k != kind:
        raise DecodeError("kind")
    if not 0 < count <= MAX_BATCH or len(payload) != _BATCH.size + count * row_size:
        raise DecodeError("size")
    return node, count


class TelemetryRows:
    """Telemetry rows of one node on their way out, appended one instant at a
    time (the fields of ``Telemetry`` after ``node``) into one flat float
    buffer, and encoded as columnar batches (encode_telemetry_rows)."""

    __slots__ = ("node", "buf")

    def __init__(self, node: int):
        self.node = node
        self.buf = array("d")

    def add(self, row: tuple) -> None:
        """One instant: (t, z, zhat, ehat, s, rho, u, lag)."""
        self.buf.extend(row)

    def extend(self, other: TelemetryRows) -> None:
        self.buf.extend(other.buf)

    def __len__(self) -> int:
        return len(self.buf) // 8

    def array(self) -> np.ndarray:
        """The rows as a (count, 8) float array (a view of the buffer)."""
        return np.frombuffer(self.buf, dtype=np.float64).reshape(-1, 8)


def encode_telemetry_array(node: int, rows: np.ndarray) -> bytes:
    """One columnar batch of node's telemetry: ``rows`` a (count, 8) float
    array in Telemetry field order, 1 <= count <= MAX_BATCH."""
    rows = np.asarray(rows, dtype="<f8")
    if rows.ndim != 2 or rows.shape[1] != 8:
        raise ValueError("telemetry rows must be a (count, 8) array")
    if not 0 < rows.shape[0] <= MAX_BATCH:
        raise ValueError(f"a batch holds 1 to {MAX_BATCH} rows")
    return _BATCH.pack(VERSION, KIND_TELEMETRY, node, rows.shape[0]) + rows.T.tobytes()


def encode_telemetry_rows(rows: TelemetryRows) -> list[bytes]:
    """TelemetryRows as batches of at most MAX_BATCH rows each."""
    a = rows.array()
    return [encode_telemetry_array(rows.node, a[k:k + MAX_BATCH]) for k in range(0, len(a), MAX_BATCH)]


def encode_telemetry(rows: list[Telemetry]) -> bytes:
    """One columnar batch of telemetry rows of one node."""
    return encode_telemetry_array(rows[0].node, [(m.t, m.z, m.zhat, m.ehat, m.s, m.rho, m.u, m.lag)
                                                 for m in rows])


def decode_telemetry(payload: bytes):
    """Decode and check a columnar telemetry batch: (node, rows) with the rows
    as a (count, 8) float array in Telemetry field order (t, z, zhat, ehat, s,
    rho, u, lag), a read-only view of the payload; raises DecodeError(reason)
    like decode_broadcast."""
    node, count = _decode_header(payload, KIND_TELEMETRY, _TELEM_ROW.size)
    cols = np.frombuffer(payload, dtype="<f8", offset=_BATCH.size).reshape(8, count)
    t, z = cols[0], cols[1]
    if not (np.isfinite(t).all() and np.isfinite(z).all() and (t >= 0).all()):
        raise DecodeError("non_finite")
    return node, cols.T


class ReceptionRows:
    """Reception records of one receiver on their way out, each packed as it
    is made into one buffer of wire rows (_RECEP_ROW: the fields of
    ReceptionRecord after ``node``), so that a batch is encoded with one
    copy (encode_reception_rows). ``count`` is the number of rows."""

    __slots__ = ("node", "buf", "count")

    def __init__(self, node: int):
        self.node = node
        self.buf = bytearray()
        self.count = 0

    def add(self, t: float, sender: int, seq: int, t_sent: float, adverse: bool,
            ehat_before: float, ehat_after: float, s_before: float, s_after: float,
            latency_wall: float, latency_injected: float) -> None:
        """One record of ``node`` (the fields of ReceptionRecord after it)."""
        self.buf += _RECEP_ROW.pack(t, sender, seq, t_sent, 1 if adverse else 0, ehat_before,
                                    ehat_after, s_before, s_after, latency_wall,
                                    latency_injected)
        self.count += 1

    def extend(self, other: ReceptionRows) -> None:
        self.buf += other.buf
        self.count += other.count

    def __len__(self) -> int:
        return self.count

    def records(self) -> list[ReceptionRecord]:
        """The rows as ReceptionRecords."""
        return reception_records(self.node, np.frombuffer(bytes(self.buf), RECEPTION_DTYPE))


def encode_reception_rows(rows: ReceptionRows) -> bytes:
    """ReceptionRows as one batch (1 to MAX_BATCH rows)."""
    if not 0 < rows.count <= MAX_BATCH:
        raise ValueError(f"a batch holds 1 to {MAX_BATCH} rows")
    return _BATCH.pack(VERSION, KIND_RECEPTION, rows.node, rows.count) + rows.buf


def encode_reception(rows: list[ReceptionRecord]) -> bytes:
    """One batch of reception records of one receiver (the fields after
    ``node``, in order, as _RECEP_ROW rows)."""
    if not 0 < len(rows) <= MAX_BATCH:
        raise ValueError(f"a batch holds 1 to {MAX_BATCH} rows")
    pack = _RECEP_ROW.pack
    return _BATCH.pack(VERSION, KIND_RECEPTION, rows[0].node, len(rows)) + b"".join(
        [pack(m[1], m[2], m[3], m[4], int(m[5]), *m[6:]) for m in rows])


_T_COLUMNS: dict[int, struct.Struct] = {}     # count -> the t column of count rows
#: the largest batch whose t column gets a struct of its own: at most about 1 MB of them,
#: whatever counts a (hostile) sender uses; larger batches read it as a strided array
_T_COLUMN_MAX = 256
_T_ROW = struct.Struct(f"<d{_RECEP_ROW.size - 8}x")


def _t_column(count: int) -> struct.Struct:
    """The t fields of ``count`` reception rows as one struct (t, then the
    rest of the row skipped): one unpack reads the column."""
    s = _T_COLUMNS.get(count)
    if s is None:
        s = _T_COLUMNS[count] = struct.Struct("<" + f"d{_RECEP_ROW.size - 8}x" * count)
    return s


def _t_finite(payload: bytes, count: int) -> bool:
    """Whether the t column of a reception batch of ``count`` rows is finite."""
    if count <= _T_COLUMN_MAX:
        return all(map(math.isfinite, _t_column(count).unpack_from(payload, _BATCH.size)))
    return all(math.isfinite(t) for (t,) in _T_ROW.iter_unpack(
        memoryview(payload)[_BATCH.size:_BATCH.size + count * _RECEP_ROW.size]))


def decode_reception_array(payload: bytes) -> tuple[int, np.ndarray]:
    """Decode and check a reception batch: (receiver, rows) with the rows as
    a RECEPTION_DTYPE record array (a read-only view of the payload);
    DecodeError(reason) like decode_broadcast."""
    node, count = _decode_header(payload, KIND_RECEPTION, _RECEP_ROW.size)
    # the t column, checked as read by one struct (the record array's field access,
    # or a strided view of it, costs more than the check at a batch's usual ten rows)
    if not _t_finite(payload, count):
        raise DecodeError("non_finite")
    return node, np.frombuffer(payload, dtype=RECEPTION_DTYPE, offset=_BATCH.size, count=count)


def reception_records(node: int, rows: np.ndarray) -> list[ReceptionRecord]:
    """A RECEPTION_DTYPE array of receiver ``node`` as ReceptionRecords."""
    new = tuple.__new__        # (ReceptionRecord(...) without the keyword handling)
    return [new(ReceptionRecord, (node, t, sender, seq, t_sent, bool(adv), eb, ea, sb, sa, lw, li))
            for (t, sender, seq, t_sent, adv, eb, ea, sb, sa, lw, li) in rows.tolist()]


def decode_reception(payload: bytes) -> list[ReceptionRecord]:
    return reception_records(*decode_reception_array(payload))
