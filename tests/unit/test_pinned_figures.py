"""Pinned values of the prescribed-performance function rho_i (eq:rho).

test_performance.py checks its shape (monotone, from rho0 to rho_inf); these
pin the numbers, so a wrong rate (exp(-l t / 2) for exp(-l t)) fails here.
"""

import math

import numpy as np
import pytest

from ppcnet.performance import rho


@pytest.mark.parametrize("t, rho0, rho_inf, decay, expected", [
    # rho(t, rho0, rho_inf, decay) = (rho0 - rho_inf) exp(-decay t) + rho_inf
    (1.0, 2.5, 0.08, 0.6, 2.42 * math.exp(-0.6) + 0.08),       # 1.408124...
    (0.0, 2.5, 0.08, 0.6, 2.5),
    (2.0, 4.5, 0.08, 0.6, 4.42 * math.exp(-1.2) + 0.08),
    (5.0, 1.0, 0.1, 2.0, 0.9 * math.exp(-10.0) + 0.1),
])
def test_rho_is_pinned(t, rho0, rho_inf, decay, expected):
    assert rho(t, rho0, rho_inf, decay) == pytest.approx(expected, rel=1e-14)


def test_rho_pinned_to_printed_digits():
    # 2.42 e^-0.6 + 0.08, the paper's follower 1 at t = 1 s
    assert rho(1.0, 2.5, 0.08, 0.6) == pytest.approx(1.4081242, abs=1e-7)


def test_rho_on_arrays_is_pinned():
    t = np.array([0.0, 1.0, 2.0, 10.0])
    expected = 2.42 * np.exp(-0.6 * t) + 0.08
    np.testing.assert_allclose(rho(t, 2.5, 0.08, 0.6), expected, rtol=1e-14)
