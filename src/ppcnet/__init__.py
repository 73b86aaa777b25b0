"""ppcnet: prescribed-performance leader-following consensus with event-based
broadcasting, simulated exactly, certified, and emulated over Eclipse Zenoh.

The Python API (api.py), imported on first use so that ``import ppcnet``
and the command line stay light::

    import ppcnet
    sc = ppcnet.load("configs/paper.yaml", overrides={"horizon": 10})
    ref = ppcnet.simulate(sc, latency="0.005,0.002", seed=1)     # -> Result
    emu = ppcnet.emulate(sc, clock="virtual")                     # -> Result
"""

from __future__ import annotations

from contextvars import ContextVar
from typing import TYPE_CHECKING

__version__ = "0.1.0"

#: the command line of the ``ppcnet`` command being run, for the summaries'
#: provenance: set by cli.main for the length of one command (None otherwise:
#: a call of the Python API)
COMMAND: ContextVar[str | None] = ContextVar("ppcnet_command", default=None)

__all__ = ["__version__", "load", "simulate", "emulate", "emulate_async", "certify", "Result",
           "Scenario", "ScenarioError", "RunError"]

if TYPE_CHECKING:
    from .api import Result, RunError, Scenario, ScenarioError, certify, emulate, emulate_async, load, simulate


def __getattr__(name: str):
    if name in __all__:
        from . import api
        return getattr(api, name)
    raise AttributeError(f"module 'ppcnet' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
