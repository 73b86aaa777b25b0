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
