"""Wire formats: fixed little-endian structs with a version byte, validated
on decode.

Broadcast (``ppcnet/<run>/bcast/<node>``, the only control traffic), 39 bytes::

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

Telemetry (``.../telemetry/<node>``, kind 2) and reception records
(``.../event/<node>``, kind 3) share the header (version, kind, node id) and
carry the fields of ``Telemetry`` and ``ReceptionRecord`` as f64/u64.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

VERSION = 1
KIND_BROADCAST, KIND_TELEMETRY, KIND_RECEPTION = 1, 2, 3

_BCAST = struct.Struct("<BBIQdddB")
_TELEM = struct.Struct("<BBIdddddddd")
_RECEP = struct.Struct("<BBIdIQdBdddddd")

BROADCAST_SIZE = _BCAST.size
MAX_NODE_ID = 2**32 - 1


class DecodeError(ValueError):
    """A payload that is not a valid message; ``reason`` names why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class BroadcastMsg:
    sender: int
    seq: int
    t_sim: float
    value: float
    t_wall: float = 0.0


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


@dataclass(frozen=True, slots=True)
class ReceptionRecord:
    """Receiver ``node`` applied ``sender``'s sample ``seq`` at simulated time ``t``."""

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


def encode_broadcast(m: BroadcastMsg) -> bytes:
    return _BCAST.pack(VERSION, KIND_BROADCAST, m.sender, m.seq, m.t_sim, m.value, m.t_wall, 0)


def _header(payload: bytes, kind: int, size: int) -> None:
    if len(payload) != size:
        raise DecodeError("size")
    if payload[0] != VERSION:
        raise DecodeError("version")
    if payload[1] != kind:
        raise DecodeError("kind")


def decode_broadcast(payload: bytes) -> BroadcastMsg:
    """Decode and check a broadcast; raises DecodeError(reason) with reason in
    size, version, kind, non_finite."""
    _header(payload, KIND_BROADCAST, _BCAST.size)
    _, _, sender, seq, t_sim, value, t_wall, _ = _BCAST.unpack(payload)
    if not (math.isfinite(t_sim) and math.isfinite(value) and math.isfinite(t_wall)) or t_sim < 0:
        raise DecodeError("non_finite")
    return BroadcastMsg(sender, seq, t_sim, value, t_wall)


def encode_telemetry(m: Telemetry) -> bytes:
    return _TELEM.pack(VERSION, KIND_TELEMETRY, m.node, m.t, m.z, m.zhat, m.ehat, m.s, m.rho,
                       m.u, m.lag)


def decode_telemetry(payload: bytes) -> Telemetry:
    _header(payload, KIND_TELEMETRY, _TELEM.size)
    _, _, node, t, z, zhat, ehat, s, rho, u, lag = _TELEM.unpack(payload)
    if not (math.isfinite(t) and math.isfinite(z)):
        raise DecodeError("non_finite")
    return Telemetry(node, t, z, zhat, ehat, s, rho, u, lag)


def encode_reception(m: ReceptionRecord) -> bytes:
    return _RECEP.pack(VERSION, KIND_RECEPTION, m.node, m.t, m.sender, m.seq, m.t_sent,
                       int(m.adverse), m.ehat_before, m.ehat_after, m.s_before, m.s_after,
                       m.latency_wall, m.latency_injected)


def decode_reception(payload: bytes) -> ReceptionRecord:
    _header(payload, KIND_RECEPTION, _RECEP.size)
    (_, _, node, t, sender, seq, t_sent, adverse, eb, ea, sb, sa, lw, li) = _RECEP.unpack(payload)
    if not math.isfinite(t):
        raise DecodeError("non_finite")
    return ReceptionRecord(node, t, sender, seq, t_sent, bool(adverse), eb, ea, sb, sa, lw, li)
