"""node.FollowerCore's per-event methods, compiled (_corec.c).

A run's cost is its followers' cores: every broadcast, reception and
telemetry instant goes through FollowerCore.advance, receive,
next_deadline and telemetry_rows, a few microseconds of Python each. The
Python FollowerCore is the definition; ``CompiledFollowerCore`` is the
same core with those methods transcribed into C (the same steps, the same
arithmetic in the same order: flow.py's step, advance, land, reset,
node.py's trigger search, sequence_steps, held_input, apply_samples with
eq:s_reset), checked bit for bit against it
(tests/crosscheck/test_core_compiled.py). It is built from a FollowerCore
at its start (``compile_core``), so construction and rejoin
(FollowerCore.resume) stay the Python's, and so does the barrier recovery
(node.barrier_recovery, called back from C where a sample breaks the
barrier). Every driver's agents use it where the kernel is built
(runtime/agent.py build_agents); node.build_cores keeps the Python cores.

Where the two differ (inputs no driver gives): a sample value is read as a
float (the Python core holds the object itself); it has no ``flow``, its
``held`` is a copy, ``state`` takes no keywords, and times become floats.
"""

from __future__ import annotations

from . import node
from .flow import BarrierError, StepError
from .node import FollowerCore, Sample, barrier_recovery, telemetry_values
from .performance import s_decay
from .trace import Broadcast, Update

try:  # the compiled core (setup.py); node.FollowerCore computes the same
    from ._corec import Core as _Core
except ImportError:  # pragma: no cover - exercised where no compiler is available
    _Core = None

__all__ = ["CompiledFollowerCore", "available", "compilable", "compile_core"]


def available() -> bool:
    """Whether the compiled core is built (and the flow's kernel with it)."""
    return _Core is not None


if _Core is not None:
    class CompiledFollowerCore(_Core):
        """A FollowerCore whose per-event methods run compiled: next_deadline,
        advance, receive, state, telemetry_rows, last_reception (C), and
        telemetry, receptions, faults, set_lookahead here."""

        def __init__(self, core: FollowerCore):
            if not compilable(core):
                raise ValueError("a compiled core is made from a FollowerCore at its start, "
                                 "with the compiled flow and a sequence number below 2**62")
            flow, law = core.flow, core.law
            self.node = core.node
            self.law = law
            self.horizon = core.horizon
            self.faults = core.faults                 # the start's fault, if any, and later ones
            self._keep = core._keep
            self._receptions: list[Update] = list(core.receptions)
            ids = self._ids = tuple(core.weights)
            self._load((core.node, law.rho0 - law.rho_inf, law.rho_inf, law.decay, law.theta,
                        law.gain, law.h, flow.rtol, flow.atol, core.horizon, core.lookahead,
                        core.c_eff, core.delta, flow.t, flow.z, flow.f, flow.r, flow.s_seg,
                        flow.t_seg, flow.h_next, core.t, core.zhat, core._search_from, core.seq,
                        ids, tuple(core.weights[q] for q in ids),
                        tuple(core.held[q] for q in ids), tuple(core.held_seq[q] for q in ids),
                        Broadcast, StepError, BarrierError, node.MAX_SEQUENCE_STEPS))

        def start(self) -> list[Broadcast]:
            return [Broadcast(self.t, self.node, self.zhat, self.seq)]

        def set_lookahead(self, lookahead: float) -> None:
            """FollowerCore.set_lookahead."""
            self.lookahead = lookahead

        def receive(self, samples, now: float) -> list[Broadcast]:
            """FollowerCore.receive."""
            if isinstance(samples, Sample):
                samples = (samples,)
            out = self._receive(samples, now)
            if self._keep:
                self._receptions.append(self._update())
            return out

        @property
        def held(self) -> dict[int, float]:
            """FollowerCore.held: {in-neighbour: the value held}."""
            return dict(zip(self._ids, self._held()))

        @property
        def receptions(self) -> list[Update]:
            """FollowerCore.receptions: every aggregate update, or only the last."""
            if self._keep:
                return self._receptions
            last = self._last_update()
            return [] if last is None else [self._update(last)]

        def _update(self, last=None) -> Update:
            t, senders, eb, ea, sb, sa, seqs, m = last or self._last_update()
            return Update(t, self.node, senders, eb, ea, sb, sa, seqs, m)

        def _fault(self, t: float, z: float, r: float, s: float, xi: float) -> float:
            """restart()'s fault path, from C: the barrier is broken at a reception."""
            return barrier_recovery(self.law, self.node, t, z, r, s, xi, "reception", self.faults)

        def telemetry(self, now: float) -> dict[str, float]:
            """FollowerCore.telemetry."""
            z = self.state(now)
            s = s_decay(self._s_seg, now - self._t_seg, self.law.theta)      # flow.s_at
            return telemetry_values(self.law, now, z, self.zhat, self._r, s)
else:  # pragma: no cover
    CompiledFollowerCore = None


def compilable(core) -> bool:
    """Whether ``core`` is a FollowerCore at its start (nothing advanced,
    integrated or received since it was made) with the compiled flow, whose
    sequence numbers the compiled core's 64-bit counter holds (a rejoin
    from a reported one near 2**63 stays in Python)."""
    return (type(core) is FollowerCore and core.flow._adv is not None and not core._steps
            and core._deadline is None and not core.receptions and core.flow.n_steps == 0
            and 0 <= core.seq < 2**62)


def compile_core(core):
    """``core`` as a CompiledFollowerCore where the kernel is built and it is
    compilable(); else ``core``."""
    if _Core is None or not compilable(core):
        return core
    return CompiledFollowerCore(core)
