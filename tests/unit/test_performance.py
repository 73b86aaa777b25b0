import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from ppcnet.performance import control, is_adverse, phi_t, phi_t_prime, rho, s_decay, s_reset

xis = st.floats(min_value=-0.999999, max_value=0.999999)


@given(xis)
def test_phi_t_is_odd(xi):
    assert phi_t(-xi) == -phi_t(xi)


@given(xis, xis)
def test_phi_t_is_strictly_increasing(a, b):
    if a < b:
        assert phi_t(a) < phi_t(b)
    assert phi_t_prime(a) > 0.0


def test_phi_t_prime_matches_a_difference_quotient():
    for xi in (-0.9, -0.3, 0.0, 0.5, 0.95):
        h = 1e-6
        num = (phi_t(xi + h) - phi_t(xi - h)) / (2 * h)
        assert math.isclose(num, phi_t_prime(xi), rel_tol=1e-6)


@given(st.floats(0.2, 10), st.floats(0.01, 0.19), st.floats(0.05, 3))
def test_rho_decreases_monotonically_to_rho_inf(rho0, rho_inf, decay):
    t = np.linspace(0, 50, 2001)
    r = rho(t, rho0, rho_inf, decay)
    assert math.isclose(r[0], rho0, rel_tol=1e-15)
    assert np.all(np.diff(r) <= 0)
    assert np.all(r >= rho_inf)
    assert math.isclose(rho(2000.0, rho0, rho_inf, decay), rho_inf, rel_tol=1e-12)


def test_s_reset_adds_delta_only_on_adverse_updates():
    assert s_reset(0.2, ehat_before=0.5, ehat_after=-0.6, delta=0.01) == 0.2 + 0.01
    assert s_reset(0.2, ehat_before=0.5, ehat_after=0.4, delta=0.01) == 0.2
    assert not is_adverse(0.5, -0.5)          # equal magnitude is not adverse
    assert math.isclose(s_decay(1.0, 0.1, 10.0), math.exp(-1.0))


def test_control_drives_the_error_towards_zero():
    assert control(0.5, 1.0, 2.0) < 0 < control(-0.5, 1.0, 2.0)
    assert control(0.0, 1.0, 2.0) == 0.0
