"""One node's runtime logic around its core, shared by every driver.

Still sans-IO: an ``Agent`` is handed payloads with their reception time and
woken at instants it asks for; it returns what to publish. It decodes and
validates broadcasts (malformed, forged, replayed or implausible ones are
counted by reason and dropped) and holds received samples for the injected
delay (a pure draw of (seed, sender, receiver, seq), transport/latency.py),
in order per edge as a reliable ordered transport delivers: a sample is
released at max(arrival + delay, the release of the previous sample from the
same sender). It applies released samples to the core in time order, and
emits telemetry on its simulated grid and a reception record per applied
sample. A sample that breaks the barrier
is applied too: the core records the fault and recovers (node.py), and the
driver hands ``faults()`` to the monitor at the end.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import Counter
from collections.abc import Callable

from ..keys import Keys
from ..messages import (_RECEP_ROW, DecodeError, ReceptionRecord, ReceptionRows, Telemetry,
                        TelemetryRows, decode_broadcast, encode_broadcast, encode_reception_rows,
                        encode_telemetry_rows)
from ..node import FollowerCore, LeaderCore, Sample, build_cores
from ..node_compiled import compile_core
from ..scenario import Scenario
from ..trace import Broadcast
from ..transport.latency import LatencyModel, release


def plausible_range(scenario: Scenario, cert=None) -> tuple[float, float]:
    """The values a broadcast may carry (Certificate.plausible_values);
    ``cert``: the scenario's certificate, else certify(scenario)."""
    if cert is None:                 # certify(scenario), unless the caller has it
        from ..certificate import certify
        cert = certify(scenario)
    return cert.plausible_values


class Agent:
    def __init__(self, scenario: Scenario, node: int, core: LeaderCore | FollowerCore,
                 latency: LatencyModel, telemetry_period: float, telemetry_wake_every: int = 1,
                 value_range: tuple[float, float] | None = None):
        self.scenario = scenario
        self.node = node
        self.core = core
        self.horizon = scenario.horizon
        self.in_neighbours = set(scenario.graph.in_weights(node)) if node else set()
        self.latency = latency
        self._no_delay = latency.is_zero          # every draw 0.0: none is made
        self.period = telemetry_period
        self._last = self.horizon + 1e-12         # the last telemetry instant is at most this
        # only every n-th telemetry instant wakes the agent; the ones between are
        # emitted, exactly, whenever it wakes (0: never; the virtual clock, where
        # nobody watches in between, and the last instants at the horizon)
        self.telemetry_wake_every = telemetry_wake_every
        # the telemetry turn of this agent: its position among the nodes, mod the batch
        self._tel_phase = [0, *scenario.graph.ids].index(node) % max(1, telemetry_wake_every)
        self._k_tel = 0                                   # next telemetry index
        self._pending: list = []                          # (t_release, n, msg, latency_wall, injected)
        self._n = itertools.count()
        self._last_seq = {q: -1 for q in self.in_neighbours}
        self._last_release = {q: -math.inf for q in self.in_neighbours}  # in-order per edge
        self.value_range = value_range or plausible_range(scenario)
        self.dropped: Counter[str] = Counter()
        self.lost_injected = 0
        self.lost_injected_from: Counter[int] = Counter()  # the same per in-neighbour
        self.sent = 0
        self.records = 0                                  # reception records emitted
        self.telemetry_rows = 0                           # telemetry rows emitted

    # -- inputs ----------------------------------------------------------------------
    def start(self) -> list[Broadcast]:
        return self._broadcasts(self.core.start())

    def on_payload(self, key_node: int | None, payload: bytes, t_recv: float,
                   wall_recv: float | None = None) -> None:
        """A payload arrived on ``.../bcast/<key_node>`` at simulated time
        t_recv (monotonic wall time wall_recv, for the latency record)."""
        try:
            msg, t_wall = decode_broadcast(payload)
        except DecodeError as exc:
            self.dropped[exc.reason] += 1
            return
        self.on_broadcast(key_node, msg, t_wall, t_recv, wall_recv)

    def on_decoded(self, key_node: int | None, decoded, t_recv: float,
                   wall_recv: float | None = None) -> None:
        """on_payload of a payload already decoded by decode_broadcast:
        ``decoded`` its (Broadcast, t_wall), or the DecodeError it raised
        (counted by reason, as on_payload does). A driver that delivers one
        payload to many agents of one process decodes it once
        (runtime/virtual.py, runtime/wall.py); every agent still checks what it holds."""
        if type(decoded) is tuple:
            self.on_broadcast(key_node, decoded[0], decoded[1], t_recv, wall_recv)
        else:
            self.dropped[decoded.reason] += 1

    def on_broadcast(self, key_node: int | None, msg: Broadcast, t_wall: float, t_recv: float,
                     wall_recv: float | None = None) -> None:
        """A decoded broadcast (decode_broadcast: well formed and finite) that
        arrived on ``.../bcast/<key_node>``: checked against the key, the
        in-neighbours, replays, the horizon and the plausible range, then held
        for its injected delay (on_payload)."""
        sender = msg.node
        if sender != key_node:
            self.dropped["sender_mismatch"] += 1
            return
        if sender not in self.in_neighbours:
            self.dropped["not_in_neighbour"] += 1
            return
        if msg.seq <= self._last_seq[sender]:
            self.dropped["replayed"] += 1
            return
        if msg.t > self.horizon:                  # no broadcast of the run comes after its end
            self.dropped["late_instant"] += 1     # and its sequence number is not taken
            return
        lo, hi = self.value_range
        if not lo <= msg.value <= hi:
            self.dropped["out_of_range"] += 1     # and its sequence number is not taken
            return
        self._last_seq[sender] = msg.seq
        delay = 0.0 if self._no_delay else self.latency.draw(sender, self.node, msg.seq)
        if delay is None:
            self.lost_injected += 1
            self.lost_injected_from[sender] += 1
            return
        latency_wall = math.nan if wall_recv is None else wall_recv - t_wall
        t_release = release(t_recv, delay, self._last_release[sender])
        self._last_release[sender] = t_release
        heapq.heappush(self._pending, (t_release, next(self._n), msg, latency_wall, delay))

    # -- scheduling ------------------------------------------------------------------
    def _next_telemetry(self) -> float:
        t = self._k_tel * self.period
        return t if t <= self._last else math.inf

    def next_wake(self) -> float:
        t = self.core.next_deadline()
        pending = self._pending
        if pending and pending[0][0] < t and pending[0][0] <= self.horizon:   # (past it: held)
            t = pending[0][0]
        last = self._last
        if self._k_tel * self.period <= last:                      # _next_telemetry() < inf
            n = self.telemetry_wake_every
            if n:
                # the next index of this agent's turn (its position mod n): the agents of
                # one process take turns instead of all waking at the same instants
                phase = self._tel_phase
                k = phase + max(0, -(-(self._k_tel - phase) // n)) * n
                t = min(t, k * self.period, self.horizon)
            elif t > self.horizon:
                t = self.horizon
        return t if t <= last else math.inf

    def last_seq(self, sender: int) -> int:
        """The highest sequence number accepted from ``sender`` (-1: none)."""
        return self._last_seq[sender]

    def resume(self, t: float, last_seq: dict[int, int]) -> None:
        """Continue a run at simulated time t (a rejoin): telemetry from the
        next grid instant on, and no sample older than ``last_seq`` accepted."""
        self._k_tel = math.ceil(t / self.period - 1e-9)
        for q, seq in last_seq.items():
            if q in self._last_seq:
                self._last_seq[q] = seq

    def faults(self) -> list[dict]:
        """The barrier faults of this node's core (node.BarrierFault.to_dict),
        in time order: each a broken barrier it recovered from."""
        return [f.to_dict() for f in getattr(self.core, "faults", ())]

    def in_flight(self) -> Counter[int]:
        """Accepted samples not applied yet, per sender (held past the horizon)."""
        return Counter(m.node for _, _, m, _, _ in self._pending)

    def wake(self, now: float, lag: float = 0.0) -> list:
        """Process everything due up to ``now`` in time order; returns the
        messages to publish: Broadcast and, when samples were applied, one
        ReceptionRows holding their records (packed as they are made) and,
        when telemetry instants were due, one TelemetryRows holding them."""
        out: list = []
        core = self.core
        pending = self._pending
        heappop = heapq.heappop
        tel: TelemetryRows | None = None
        recs: ReceptionRows | None = None
        inf = math.inf
        period, last = self.period, self._last
        k = self._k_tel
        t_tel = k * period                          # the next telemetry instant (_next_telemetry)
        if t_tel > last:
            t_tel = inf
        horizon = self.horizon
        while True:
            t_rel = pending[0][0] if pending else inf
            if t_rel > horizon:                     # released past the horizon: held, in flight
                t_rel = inf                         # at the end (as the reference's), not applied
            if t_rel <= t_tel:                      # a release first (at a tie, too)
                if t_rel > now or t_rel == inf:
                    break
                batch = [heappop(pending)]
                while pending and pending[0][0] <= t_rel:
                    batch.append(heappop(pending))
                # a sample applied late (its instant already passed here) takes the present
                t_apply = t_rel if t_rel >= core.t else core.t          # max(t_rel, core.t)
                bs = core.receive([Sample(m.node, m.value, m.seq, m.t) for _, _, m, _, _ in batch],
                                  t_apply)
                if bs:
                    self.sent += len(bs)
                    out += bs
                adverse, eb, ea, sb, sa = core.last_reception()
                adverse = 1 if adverse else 0
                if recs is None:
                    recs = ReceptionRows(self.node)
                    out.append(recs)
                buf, pack = recs.buf, _RECEP_ROW.pack       # ReceptionRows.add, inline
                for _, _, m, lw, inj in batch:
                    buf += pack(t_apply, m.node, m.seq, m.t, adverse, eb, ea, sb, sa, lw, inj)
                recs.count += len(batch)
                self.records += len(batch)
                continue
            if t_tel > now:
                break
            if tel is None:
                tel = TelemetryRows(self.node)
                out.append(tel)
            # the telemetry instants before the next release and up to now, in one call
            k0 = k
            ts = []
            while True:
                ts.append(t_tel)
                k += 1
                t_tel = k * period
                if t_tel > last:
                    t_tel = inf
                if t_tel > now or t_tel >= t_rel:
                    break
            bs = core.telemetry_rows(ts, lag, tel.buf)      # the rows straight into its buffer
            if bs:
                self.sent += len(bs)
                out += bs
            self._k_tel = k
            self.telemetry_rows += k - k0
        bs = core.advance(now if now <= self.horizon else self.horizon)    # min(now, horizon)
        if bs:
            self.sent += len(bs)
            out += bs
        return out

    def _broadcasts(self, bs: list[Broadcast]) -> list[Broadcast]:
        self.sent += len(bs)
        return bs

    def telemetry_row(self, t: float, lag: float = 0.0) -> tuple:
        """The telemetry of instant t: (t, z, zhat, ehat, s, rho, u, lag)."""
        core = self.core
        if isinstance(core, LeaderCore):
            nan = math.nan
            return (t, core.state(t), core.zhat, nan, 0.0, nan, nan, lag)
        v = core.telemetry(t)
        return (t, v["z"], v["zhat"], v["ehat"], v["s"], v["rho"], v["u"], lag)

    def telemetry(self, t: float, lag: float = 0.0) -> Telemetry:
        return Telemetry(self.node, *self.telemetry_row(t, lag))


class Outbox:
    """Encodes one agent's outputs onto the run's keys: broadcasts at once;
    reception records (ReceptionRows, or ReceptionRecords one by one) in
    batches of ``batch`` rows, sent also whenever
    ``batch`` telemetry instants have passed since the last records went out
    (a record reaches the monitor within ``batch`` instants, 0.1 simulated s
    at 100 Hz); telemetry as columnar batches, at those same moments (default)
    or, with ``telemetry_batch``, at the first of them when it holds at least
    that many rows (a batch holds at most messages.MAX_BATCH rows; more are
    split). flush() sends what is left. ``local``, when set, is also handed
    each broadcast's payload as it goes out: a driver delivers it to the
    agents of its own process that hear this one (runtime/wall.py)."""

    def __init__(self, put, keys: Keys, node: int, batch: int = 10,
                 telemetry_batch: int | None = None):
        from ..messages import MAX_BATCH
        self.put, self.keys, self.node, self.batch = put, keys, node, batch
        self.telemetry_batch = telemetry_batch
        self.local: Callable[[bytes], None] | None = None
        if not 0 < (telemetry_batch or batch) <= MAX_BATCH or not 0 < batch <= MAX_BATCH:
            raise ValueError(f"batches hold 1 to {MAX_BATCH} rows")
        self._bcast_key = keys.bcast(node)
        self._event_key = keys.event(node)
        self._tel_key = keys.telemetry(node)
        self._tel = TelemetryRows(node)
        self._tel_since = 0                # telemetry rows since the records last went out
        self._rec = ReceptionRows(node)

    def send(self, messages: list, t_wall: float = 0.0) -> None:
        if not messages:        # (nothing new: the batches were below their sizes after the last)
            return
        put = self.put
        for m in messages:
            tm = type(m)
            if tm is Broadcast:
                payload = encode_broadcast(m, t_wall)
                put(self._bcast_key, payload)
                if self.local is not None:
                    self.local(payload)
            elif tm is TelemetryRows:
                self._tel.buf.extend(m.buf)             # (TelemetryRows.extend)
                self._tel_since += len(m.buf) >> 3      # (len(m): 8 values a row)
            elif tm is ReceptionRows:
                self._rec.extend(m)
            elif isinstance(m, ReceptionRecord):
                self._rec.add(*m[1:])
        if self._tel_since >= self.batch or self._rec.count >= self.batch:
            self._send_records()
            if self.telemetry_batch is None or len(self._tel) >= self.telemetry_batch:
                self._send_telemetry()

    def _send_records(self) -> None:
        self._tel_since = 0
        if self._rec.count:
            self.put(self._event_key, encode_reception_rows(self._rec))
            self._rec = ReceptionRows(self.node)

    def _send_telemetry(self) -> None:
        if len(self._tel):
            tel, self._tel = self._tel, TelemetryRows(self.node)
            for payload in encode_telemetry_rows(tel):
                self.put(self._tel_key, payload)

    def flush(self) -> None:
        self._send_records()
        self._send_telemetry()


def build_agents(scenario: Scenario, latency: LatencyModel, telemetry_period: float,
                 lookahead: float, rtol: float | None = None, atol: float | None = None,
                 nodes=None, telemetry_wake_every: int = 1, cert=None,
                 keep_receptions: bool = False, compiled: bool = True) -> dict[int, Agent]:
    """One Agent per node (of ``nodes``, default all); ``cert``: the
    scenario's certificate, if the caller has it (certify takes seconds at
    a thousand followers). The cores keep only their last aggregate update
    (the monitor records every reception), unless ``keep_receptions``. The
    followers' cores are compiled (node_compiled.py: the same results)
    where the kernel is built, unless ``compiled`` is False."""
    kw = {k: v for k, v in (("rtol", rtol), ("atol", atol)) if v is not None}
    cores = build_cores(scenario, lookahead=lookahead, nodes=nodes,
                        keep_receptions=keep_receptions, **kw)
    if compiled:
        cores = {q: compile_core(core) for q, core in cores.items()}
    values = plausible_range(scenario, cert)
    return {q: Agent(scenario, q, core, latency, telemetry_period, telemetry_wake_every, values)
            for q, core in cores.items()}
