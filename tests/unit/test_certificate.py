import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ppcnet.certificate import certify, d_condition_sides, phi_t_one_minus
from ppcnet.performance import phi_t


def test_paper_certificate_constants(paper):
    cert = certify(paper)
    assert cert.z_low == -2.0 and cert.z_high == 2.0 and cert.D == 4.0
    assert round(cert.sigma_min, 7) == 0.5176381
    assert [f.delta for f in cert.followers] == [0.01] * 6
    assert math.isclose(cert.tau0, 0.02)
    assert [f.ebar for f in cert.followers] == [4.0] * 6
    assert [f.d0 for f in cert.followers] == pytest.approx([0.5, 0.5, 0.5, 0.5, 0.5, 0.5])


def test_dbar_is_the_supremum_of_the_d_condition(paper):
    cert = certify(paper)
    for f in cert.followers:
        spec = paper.follower[f.id]
        args = (f.h, spec.gain, f.ebar, spec.rho0, spec.rho_inf, spec.decay, spec.theta)
        assert 0 < f.dbar < f.dbar_sup <= min(f.d0, spec.rho_inf)
        lhs, rhs = d_condition_sides(f.dbar, *args)
        assert lhs > rhs                                   # dbar is admissible
        lhs, rhs = d_condition_sides(f.dbar_sup * (1 + 1e-9), *args)
        assert lhs <= rhs                                  # and nothing above the sup is
        assert f.beta == pytest.approx(f.ebar / (f.ebar + f.dbar))
        assert f.vbar == pytest.approx(spec.gain / spec.rho_inf * phi_t(f.beta), rel=1e-6)
        assert f.tau == pytest.approx(spec.threshold / f.vbar)


def test_sbar_follows_eq_sbar(paper):
    cert = certify(paper)
    by_id = {f.id: f for f in cert.followers}
    tau = {0: cert.tau0, **{i: f.tau for i, f in by_id.items()}}
    for f in cert.followers:
        want = f.delta * sum(1 / (1 - math.exp(-paper.follower[f.id].theta * tau[q]))
                             for q in f.in_neighbours)
        assert f.sbar == pytest.approx(want, rel=1e-9)
    # a leader term: 0.01 / (1 - exp(-10 * 0.02))
    assert by_id[1].sbar == pytest.approx(0.01 / (1 - math.exp(-0.2)))


@given(st.floats(1e-6, 1.999))
def test_phi_t_one_minus_matches_phi_t(x):
    # below 1e-6, phi_t(1 - x) itself loses the digits phi_t_one_minus keeps
    assert phi_t_one_minus(x) == pytest.approx(phi_t(1 - x), rel=1e-6)


@given(st.floats(1e-6, 0.079), st.floats(1e-6, 0.079))
def test_d_condition_left_side_decreases_and_right_side_does_not(d1, d2):
    args = (1.0, 1.0, 4.0, 2.5, 0.08, 0.6, 10.0)
    lo, hi = sorted((d1, d2))
    l_lo, r_lo = d_condition_sides(lo, *args)
    l_hi, r_hi = d_condition_sides(hi, *args)
    assert l_lo >= l_hi
    assert r_lo <= r_hi


def test_a_silent_transmitter_contributes_one_delta(tmp_path):
    from ppcnet.scenario import load
    from tests.conftest import CONFIGS
    sc = load(CONFIGS / "constant_leader.yaml")
    cert = certify(sc)
    assert math.isinf(cert.tau0)
    assert cert.followers[0].sbar == pytest.approx(sc.delta[1])   # Q_1 = {0}, tau_0 = inf
