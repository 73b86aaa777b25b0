"""Every Zenoh key expression of a run, in one place (docs/wire.md lists them).

``ppcnet/<run>/bcast/<node>``       broadcasts (the only control traffic)
``ppcnet/<run>/telemetry/<node>``   telemetry batches, for the monitor
``ppcnet/<run>/event/<node>``       reception-record batches
``ppcnet/<run>/ctl/<what>``         start, stop, end/<node>, done/<node>
``ppcnet/<run>/alive/<who>``        liveliness tokens (a node id, or ``monitor``)
``ppcnet/<run>/state/<node>``       the monitor's queryable, for a rejoin
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Keys:
    """Zenoh key expressions of one run: ``<prefix>/<run>/<kind>/<node>``."""

    run: str
    prefix: str = "ppcnet"

    @property
    def base(self) -> str:
        """``ppcnet/<run>``: every key of the run lies below it."""
        return f"{self.prefix}/{self.run}"

    def _k(self, kind: str, node: int | str) -> str:
        return f"{self.base}/{kind}/{node}"

    def bcast(self, node: int | str) -> str:
        return self._k("bcast", node)

    def telemetry(self, node: int | str) -> str:
        return self._k("telemetry", node)

    def event(self, node: int | str) -> str:
        return self._k("event", node)

    def ctl(self, what: str) -> str:
        """``ctl/start``, ``ctl/stop``, ``ctl/end/<node>``, ``ctl/done/<node>``."""
        return f"{self.base}/ctl/{what}"

    def alive(self, who: int | str) -> str:
        return self._k("alive", who)

    def state(self, node: int | str) -> str:
        return self._k("state", node)

    def everything(self) -> str:
        """Broadcasts, telemetry and records of every node (what the monitor hears)."""
        return f"{self.base}/*/*"

    def all(self) -> str:
        """Every key of the run, control included (``ppcnet/<run>/**``)."""
        return f"{self.base}/**"

    def node_of(self, key: str) -> int | None:
        """The node id that ends ``key``, or None."""
        last = key.rsplit("/", 1)[-1]
        return int(last) if last.isdigit() else None
