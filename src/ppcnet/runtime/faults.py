"""What the monitor process reads of the agents' ends: their final reports
(``ctl/done/<node>``, checked field by field by parse_done) and the
liveliness faults (FaultBook: a vanished token is a fault unless its node
had finished)."""

from __future__ import annotations

import json
import math

from ..monitor import MAX_LISTED_FAULTS

#: a vanished token becomes a fault when no done message of its node follows
#: within this many wall seconds (the two travel on different keys)
LOSS_SETTLE = 0.3


def parse_done(payload: bytes, key_node: int | None, nodes) -> dict:
    """An agent's final report (ctl/done/<node>), checked field by field
    (raises ValueError, KeyError or TypeError): the monitor's summary is
    built from it, so a malformed or forged one must not reach it."""
    msg = json.loads(payload)
    if not isinstance(msg, dict):
        raise TypeError("not an object")

    def count(x) -> int:
        if isinstance(x, bool) or not isinstance(x, int) or x < 0:
            raise ValueError(f"not a count: {x!r}")
        return x

    def seconds(x) -> float | None:
        if x is None:
            return None
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ValueError(f"not a number: {x!r}")
        return float(x)

    node = count(msg["node"])
    if node != key_node or node not in nodes:
        raise ValueError(f"node {node} on the key of {key_node}")
    if not isinstance(msg["complete"], bool):
        raise TypeError("complete")
    lag = msg.get("lag") or {}
    if not isinstance(lag, dict):
        raise TypeError("lag")
    rejoined = msg.get("rejoined") or None
    if rejoined is not None and not isinstance(rejoined, dict):
        raise TypeError("rejoined")
    faults = msg.get("faults") or []
    if not isinstance(faults, list) or len(faults) > MAX_LISTED_FAULTS:
        raise TypeError("faults")
    faults = [barrier_fault(f, node) for f in faults]
    return {"node": node, "complete": msg["complete"],
            **{k: count(msg.get(k, 0)) for k in ("sent", "telemetry", "records", "lost_injected")},
            "faults": faults, "barrier_faults": max(count(msg.get("barrier_faults", 0)), len(faults)),
            "dropped": {str(r): count(n) for r, n in dict(msg.get("dropped", {})).items()},
            "in_flight": {str(int(q)): count(n) for q, n in dict(msg.get("in_flight", {})).items()},
            "lag": {"p99": seconds(lag.get("p99")), "max": seconds(lag.get("max"))},
            "rejoined": rejoined}


def barrier_fault(f, node: int) -> dict:
    """One barrier fault of a final report (node.BarrierFault.to_dict), checked."""
    if not isinstance(f, dict) or f.get("kind") != "barrier" or f.get("node") != node:
        raise ValueError(f"not a barrier fault of node {node}: {f!r}")
    if f.get("at") not in ("reception", "start"):
        raise ValueError(f"at: {f.get('at')!r}")
    out = {"kind": "barrier", "node": node}
    for k in ("t_sim", "xi", "ehat", "s", "s_raised"):
        x = f.get(k)
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ValueError(f"{k}: not a number: {x!r}")
        out[k] = float(x)
    out["at"] = f["at"]
    return out


class FaultBook:
    """The monitor's faults: lost and rejoined nodes, for the summary and the
    sink's ``/faults`` alike.

    A vanished liveliness token is a fault unless its node has finished: a
    token deleted after the node's done message is a normal end. The done
    message and the DELETE travel on different keys (other threads in the
    monitor) and may arrive in either order, so a loss is recorded only once
    it is known: when LOSS_SETTLE wall seconds pass without a done message
    (``schedule(delay, fn)``, e.g. loop.call_later), at ``finish()`` for a
    loss at or after the horizon, or when the node's token comes back."""

    def __init__(self, sink, horizon: float, done_msgs: dict, schedule):
        self.sink, self.horizon, self.done_msgs, self.schedule = sink, horizon, done_msgs, schedule
        self.faults: list[dict] = []
        self.lost: set[int] = set()           # gone and not (yet) back or done
        self._pending: dict[int, tuple[dict, object]] = {}

    def token_lost(self, node: int, t_sim: float, after_s: float, at_unix: float) -> None:
        if node in self.done_msgs:
            return                             # after its done message: a normal end
        self.lost.add(node)
        entry = {"node": node, "kind": "lost", "t_sim": t_sim, "detected_after_s": after_s,
                 "detected_at_unix": at_unix}
        at_end = t_sim >= self.horizon - 1e-9
        timer = None if at_end else self.schedule(LOSS_SETTLE, self._confirm, node)
        self._pending[node] = (entry, timer)

    def token_back(self, node: int, t_sim: float, at_unix: float) -> None:
        if node not in self.lost:
            return
        self._confirm(node)                    # back before the settle time: lost all the same
        self.lost.discard(node)
        self.faults.append({"node": node, "kind": "rejoined", "t_sim": t_sim,
                            "detected_after_s": 0.0, "detected_at_unix": at_unix})
        self.sink.fault(node, t_sim, "rejoined")

    def done(self, node: int) -> None:
        """Its done message arrived: a loss still pending was the node's end."""
        entry, timer = self._pending.pop(node, (None, None))
        if timer is not None:
            timer.cancel()

    def _confirm(self, node: int) -> None:
        entry, timer = self._pending.pop(node, (None, None))
        if timer is not None:
            timer.cancel()
        if entry is not None and node not in self.done_msgs:
            self.faults.append(entry)
            self.sink.fault(node, entry["t_sim"], "lost liveliness")

    def finish(self) -> None:
        """At the end: a loss still pending had no done message, a fault."""
        for node in sorted(self._pending):
            self._confirm(node)
        self.faults.sort(key=lambda f: (f["detected_at_unix"], f["node"]))
