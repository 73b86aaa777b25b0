import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from ppcnet.flow import FollowerFlow, FollowerLaw, first_crossing
from ppcnet.reference import simulate

LAW = FollowerLaw(gain=1.0, h=1.0, rho0=2.5, rho_inf=0.08, decay=0.6, theta=10.0)


def rhs(t, z, law, r, s0, t0):
    vr = (law.rho0 - law.rho_inf) * math.exp(-law.decay * t) + law.rho_inf \
        + s0 * math.exp(-law.theta * (t - t0))
    xi = (law.h * z[0] - r) / vr
    return [-(law.gain / vr) * math.atanh(xi) / (1 - xi * xi)]


@pytest.mark.parametrize("t0, z0, r, s0", [(0.0, 2.0, 0.0, 0.0), (3.0, 0.5, 0.4, 0.02),
                                           (10.0, -0.2, -0.12, 0.05)])
def test_one_segment_matches_scipy_radau(t0, z0, r, s0):
    flow = FollowerFlow(LAW)
    flow.reset(t0, z0, r, s0)
    t1 = t0 + 1.0
    steps = []
    while flow.t < t1:
        steps.append(flow.step(t1))
    ref = solve_ivp(rhs, (t0, t1), [z0], method="Radau", rtol=1e-12, atol=1e-14,
                    args=(LAW, r, s0, t0), dense_output=True)
    assert abs(flow.z - ref.y[0, -1]) < 1e-8
    for st_ in steps[::7]:
        tm = st_.t0 + 0.5 * st_.h
        assert abs(st_.z_at(tm) - ref.sol(tm)[0]) < 1e-7      # dense output
    # land(): an exact sub-step to an interior instant
    mid = steps[len(steps) // 2]
    tm = mid.t0 + 0.3 * mid.h
    assert abs(flow.land(mid, tm).z1 - ref.sol(tm)[0]) < 1e-8


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.9999, 0.9999), st.floats(0.0, 0.5), st.floats(0.0, 20.0))
def test_the_flow_never_leaves_the_barrier(xi0, s0, t0):
    flow = FollowerFlow(LAW)
    vr = (LAW.rho0 - LAW.rho_inf) * math.exp(-LAW.decay * t0) + LAW.rho_inf + s0
    flow.reset(t0, xi0 * vr, 0.0, s0)
    while flow.t < t0 + 0.5:
        step = flow.step(t0 + 0.5)
        for th in (0.25, 0.5, 0.75, 1.0):
            t = step.t0 + th * step.h
            assert abs(step.z_at(t)) / flow.varrho(t) < 1.0
    # eq:ehat_flow: |ehat| never grows between receptions (here r = 0, h = 1)
    assert abs(flow.z) <= abs(xi0 * vr) + 10 * flow.atol   # up to the integrator tolerance


def test_first_crossing_is_the_first_instant_at_the_threshold():
    flow = FollowerFlow(LAW)
    flow.reset(0.0, 2.0, 0.0, 0.0)
    zhat, c = 2.0, 0.05
    found = None
    while found is None:
        step = flow.step(5.0)
        found = first_crossing(step, 0.0, zhat, c)
    assert abs(abs(step.z_at(found) - zhat) - c) < 1e-13
    ts = np.linspace(step.t0, found, 200)[:-1]
    assert all(abs(step.z_at(t) - zhat) < c for t in ts)


def test_no_crossing_while_the_drift_stays_below_the_threshold():
    flow = FollowerFlow(LAW)
    flow.reset(0.0, 2.0, 0.0, 0.0)
    step = flow.step(5.0)
    drift = abs(step.z1 - step.z0)
    assert first_crossing(step, 0.0, step.z0, drift * 1.5) is None
    assert first_crossing(step, 0.0, step.z0, drift * 0.5) is not None


def test_the_compiled_step_computes_what_the_python_step_computes():
    from ppcnet import flow as flow_mod
    if flow_mod._c_step is None:
        pytest.skip("the C kernel is not built here (no compiler at install)")
    a, b = FollowerFlow(LAW, compiled=True), FollowerFlow(LAW, compiled=False)
    for f in (a, b):
        f.reset(0.0, 2.0, 0.0, 0.0)
    for _ in range(300):
        sa, sb = a.step(30.0), b.step(30.0)
        assert sa == pytest.approx(sb, rel=1e-13, abs=1e-15)
    assert a.n_rejected == b.n_rejected
    mid = sa.t0 + 0.4 * sa.h
    assert a.land(sa, mid) == pytest.approx(b.land(sb, mid), rel=1e-13, abs=1e-15)


def test_the_compiled_trigger_search_finds_what_the_python_one_finds(paper):
    from ppcnet import flow as flow_mod
    if flow_mod._c_first_crossing is None:
        pytest.skip("the C kernel is not built here (no compiler at install)")
    c_fc, py_fc = flow_mod._c_first_crossing, flow_mod._py_first_crossing
    rng = np.random.default_rng(7)
    hits = misses = 0
    for steps in simulate(paper, keep_steps=True).steps.values():
        for step in steps[::7]:
            # thresholds around the step's own drift: found inside, at an
            # interior extremum, at its end, or not at all
            for zhat, c in ((step.z0, abs(step.z1 - step.z0) * rng.uniform(0.2, 1.5) + 1e-15),
                            (step.z0 + rng.normal(0, 1e-3), 1e-3),
                            (step.z1, 0.01)):
                t_from = step.t0 + step.h * rng.uniform(-0.5, 0.9)
                a, b = c_fc(step, t_from, zhat, c), py_fc(step, t_from, zhat, c)
                assert (a is None) == (b is None), (step, t_from, zhat, c)
                if a is None:
                    misses += 1
                else:
                    hits += 1
                    assert a == b          # the same arithmetic in the same order
    assert hits > 1000 and misses > 1000
