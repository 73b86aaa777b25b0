"""Prescribed performance: rho_i (eq:rho), phi_T, the correction term s_i
(eq:s_flow, eq:s_reset) and the barrier control law (eq:consensus_dynamics).

Scalar, pure functions of their arguments; numpy arrays work wherever the
operations used are elementwise (``rho``, ``s_decay``, ``phi_t``).
"""

from __future__ import annotations

import math

import numpy as np


def rho(t, rho0: float, rho_inf: float, decay: float):
    """eq:rho: (rho0 - rho_inf) exp(-l t) + rho_inf."""
    if isinstance(t, np.ndarray):
        return (rho0 - rho_inf) * np.exp(-decay * t) + rho_inf
    return (rho0 - rho_inf) * math.exp(-decay * t) + rho_inf


def phi_t(xi):
    """phi_T(xi) = T'(xi) T(xi) = atanh(xi) / (1 - xi^2) on (-1, 1)."""
    if isinstance(xi, np.ndarray):
        return np.arctanh(xi) / (1.0 - xi * xi)
    return math.atanh(xi) / (1.0 - xi * xi)


def phi_t_prime(xi: float) -> float:
    """phi_T'(xi) = [1 + 2 xi atanh(xi)] / (1 - xi^2)^2 > 0 (proof of thm:main)."""
    w = 1.0 - xi * xi
    return (1.0 + 2.0 * xi * math.atanh(xi)) / (w * w)


def s_decay(s, dt, theta: float):
    """eq:s_flow integrated over dt: s exp(-theta dt)."""
    if isinstance(dt, np.ndarray):
        return s * np.exp(-theta * dt)
    return s * math.exp(-theta * dt)


def is_adverse(ehat_before: float, ehat_after: float) -> bool:
    """The aggregate update is adverse when |ehat^+| > |ehat^-| (eq:s_reset)."""
    return abs(ehat_after) > abs(ehat_before)


def s_reset(s_before: float, ehat_before: float, ehat_after: float, delta: float) -> float:
    """eq:s_reset: s^+ = s^- + Delta_i on an adverse update, s^- otherwise."""
    return s_before + delta if is_adverse(ehat_before, ehat_after) else s_before


def control(ehat: float, varrho: float, gain: float) -> float:
    """eq:consensus_dynamics: u = -(k / varrho) phi_T(ehat / varrho)."""
    return -(gain / varrho) * phi_t(ehat / varrho)


#: |xi_i| = |ehat_i| / (rho_i + s_i) right after a barrier recovery (recovered_s).
RECOVERY_XI = 0.9


def recovered_s(ehat: float, rho_now: float) -> float:
    """The correction term after a barrier recovery: s_i = |ehat_i| / 0.9 - rho_i(now),
    so that |xi_i| = |ehat_i| / (rho_i + s_i) = RECOVERY_XI.

    Outside the paper. thm:main excludes a broken barrier: with lossless
    delivery every aggregate update moves ehat_i by at most Delta_i
    (eq:Delta), eq:s_reset raises s_i by Delta_i whenever |ehat_i| grows, so
    |ehat_i| < rho_i + s_i holds after every reception, and the flow keeps
    it between receptions. A sample can still break it in an emulation:
    a forged value, losses beyond any budget (a jump of several c_j), or a
    rejoin from a stale state. The control law eq:consensus_dynamics is
    undefined there (phi_T has a pole at |xi| = 1), so the node cannot go
    on as the paper says. The one recovery, the same in every driver
    (FollowerCore, hence the virtual clock, one process, the process fleet
    and a rejoin): keep the samples (the sampled error is what it is) and
    raise s_i, which only widens the envelope rho_i + s_i and then decays
    back to rho_i by eq:s_flow, until |xi_i| = 0.9.

    Why 0.9: s_i must rise above |ehat_i| - rho_i (|xi_i| < 1 strictly); at
    0.9 the restart is well inside: phi_T(0.9) = 7.7, where phi_T(0.99) =
    133 and phi_T(0.999) = 1900 (the input, and the stiffness of the flow,
    grow without bound towards the barrier), with a 10 % margin left for
    the next jumps; a smaller |xi| would widen the envelope, and delay the
    return to the prescribed performance, more than the restart needs. It is
    the value a rejoin has always used.
    """
    return abs(ehat) / RECOVERY_XI - rho_now
