"""reference.simulate's event loop, compiled (_netc.c).

The Python loop in reference.py is the definition; _netc.run is the same
scheduler and the same protocol steps (node.py's held_input,
trigger_sample, sequence_steps, apply_samples with eq:s_reset, flow.py's
step, land, reset and trigger search) transcribed into C, operation for
operation, so that it gives the same steps, events and grid to the last
bit (tests/crosscheck/test_reference_compiled.py, every bundled config and
generated fleets, whole grid and streamed, ideal and over link models). It
is used wherever the Python loop's per-event work is what a run costs:
without keep_steps, where the kernel is built (over a latency model it
calls the model's draw for every sample, in the Python loop's order). Kept
steps and a missing compiler run the Python loop.
"""

from __future__ import annotations

import math

from .flow import BarrierError, StepError
from .graph import LEADER
from .leader import next_crossing

try:  # the compiled loop (setup.py); reference.py's own loop computes the same
    from . import _netc
except ImportError:  # pragma: no cover - exercised where no compiler is available
    _netc = None

__all__ = ["available", "run"]


def available() -> bool:
    return _netc is not None


def run(sc, order, out, leader_next: float, c0_eff: float, reach: float, rtol: float,
        atol: float, gt, gz, window, trace, latency=None) -> tuple[int, int]:
    """The event loop of reference.simulate from t = 0 (every follower of
    ``order`` as simulate set it up: flow reset, t = 0 samples held) to the
    end of the horizon, over the ideal network or the LatencyModel
    ``latency`` (its draw() called for every sample on every edge), the
    records appended to ``trace``'s and the grid written into ``gz`` (the
    whole grid) or ``window`` (stream.GridWindow); returns the integrator's
    (steps, rejected steps)."""
    position = {f.id: k for k, f in enumerate(order)}
    slot = {f.id: {q: j for j, q in enumerate(f.weights)} for f in order}
    followers = []
    for f in order:
        flow, law = f.flow, f.flow.law
        receivers = out[f.id]
        followers.append((
            f.id, f.row, flow.t, flow.z, flow.f, flow.h_next, law.rho0 - law.rho_inf, law.rho_inf,
            law.decay, law.theta, law.gain, law.h, flow.r, flow.s_seg, flow.t_seg, f.zhat,
            f.c_eff, f.delta,
            tuple(-1 if q == LEADER else position[q] for q in f.weights), tuple(f.weights),
            tuple(f.weights.values()), tuple(f.held[q] for q in f.weights),
            tuple(position[i] for i in receivers), tuple(slot[i][f.id] for i in receivers)))
    leader_out = (tuple(position[i] for i in out[LEADER]),
                  tuple(slot[i][LEADER] for i in out[LEADER]))
    horizon = sc.horizon

    def leader_fire(t_next: float, t_ev: float) -> tuple[float, float]:
        """The leader's sample at its trigger t_next and its next trigger from t_ev."""
        value = sc.leader(t_next)
        nxt = next_crossing(sc.leader, t_ev, value, c0_eff, horizon)
        return value, math.inf if nxt is None else nxt

    b, u = trace.broadcasts, trace.updates
    return _netc.run(followers, leader_out, leader_next, leader_fire, horizon, reach, rtol,
                     atol, gt, gz, window, b._cols,
                     (*u._cols, u._senders, u._sender_at, u._seqs, u._seq_at, u._r),
                     (BarrierError, StepError), None if latency is None else latency.draw,
                     trace.deliveries._cols)
