"""A sample that breaks the barrier |ehat_i| < rho_i + s_i, fed to a core by
hand with explicit now: a fault is recorded, s_i is raised until |xi| = 0.9
(performance.recovered_s) and the core goes on."""

import math

import pytest

from ppcnet.flow import BarrierError, FollowerFlow
from ppcnet.node import BarrierFault, FollowerCore, Sample, apply_samples, law_of
from ppcnet.performance import RECOVERY_XI, recovered_s, rho, s_reset


def core_3(paper, **kw):
    """Follower 3 of the paper (one in-neighbour, 1), holding zhat_1 = 2.0."""
    return FollowerCore(3, law_of(paper, 3), 0.01, paper.delta[3], {1: 1.0}, z0=1.5,
                        initial_samples={1: 2.0}, horizon=paper.horizon, **kw)


def test_a_forged_sample_is_a_fault_with_s_raised_to_xi_09_and_the_core_goes_on(paper):
    core = core_3(paper, lookahead=0.05)
    core.start()
    law = core.law
    now = 1.0
    z = core.state(now)
    s_before = core.flow.s_at(now)
    core.receive(Sample(1, 5.0, 1, now), now)    # a forged value, as in the finding (next seq: m = 1)
    rec = core.receptions[-1]
    ehat = rec.ehat_after                                  # the sampled error after the sample
    rho_now = rho(now, law.rho0, law.rho_inf, law.decay)
    s_protocol = s_reset(s_before, rec.ehat_before, rec.ehat_after, paper.delta[3])
    assert abs(rec.ehat_after - (z - 5.0)) < 1e-9
    # a barrier breaks only on an adverse update (otherwise |ehat^+| <= |ehat^-|
    # < varrho^-): both meanings of "adverse" agree on every fault
    assert rec.adverse and abs(rec.ehat_after) > abs(rec.ehat_before)
    [fault] = core.faults
    assert fault == BarrierFault(now, 3, ehat / (rho_now + s_protocol), ehat, s_protocol,
                                 abs(ehat) / 0.9 - rho_now, "reception")
    assert fault.xi < -1.0
    assert fault.s_raised == recovered_s(ehat, rho_now) == abs(ehat) / 0.9 - rho_now
    # the flow restarts with the raised s_i: the record, the telemetry and the flow agree
    assert rec.s_after == fault.s_raised == core.flow.s_seg
    tel = core.telemetry(now)
    assert tel["s"] == fault.s_raised
    assert abs(tel["ehat"]) / (tel["rho"] + tel["s"]) == pytest.approx(RECOVERY_XI, rel=1e-12)
    assert math.isfinite(tel["u"])
    # later advances, triggers and receptions do not raise, and the barrier holds
    t = now
    sent = []
    while t < paper.horizon:
        t = min(t + 0.37, paper.horizon)
        sent += core.advance(t)
        tel = core.telemetry(t)
        assert abs(tel["ehat"]) < tel["rho"] + tel["s"]
    assert len(sent) > 10 and core.t == paper.horizon
    core.receive(Sample(1, 5.01, 2, t), t)
    assert len(core.faults) == 1                           # a jump within Delta_i: no fault


def test_a_core_started_outside_the_barrier_recovers_at_its_start(paper):
    # a rejoin from a stale state: z_3 = 1.5, zhat_1 = -1.0, far beyond rho_3(12) + s
    law = law_of(paper, 3)
    t0 = 12.0
    core = FollowerCore(3, law, 0.01, paper.delta[3], {1: 1.0}, z0=1.5,
                        initial_samples={1: -1.0}, horizon=paper.horizon, t0=t0, s0=0.01)
    rho_now = rho(t0, law.rho0, law.rho_inf, law.decay)
    assert core.faults == [BarrierFault(t0, 3, 2.5 / (rho_now + 0.01), 2.5, 0.01,
                                        2.5 / 0.9 - rho_now, "start")]
    assert core.flow.s_seg == 2.5 / 0.9 - rho_now
    # a reception right away, with the barrier recovered before it, is a normal one
    core.receive(Sample(1, -0.99, 1, t0), t0 + 0.01)
    assert len(core.faults) == 1 and not core.receptions[-1].adverse
    core.advance(paper.horizon)


def test_a_core_inside_the_barrier_records_nothing(paper):
    core = core_3(paper)
    core.start()
    core.receive(Sample(1, 2.01, 1, 0.5), 0.5)
    assert core.faults == [] and core.receptions[-1].s_after == core.receptions[-1].s_before + \
        paper.delta[3]


@pytest.mark.parametrize("compiled", [True, False])
def test_landing_falls_back_to_adaptive_steps_when_its_sub_step_leaves_the_domain(paper, compiled):
    """flow.land takes one fixed sub-step (no error control); should one of
    its trial stages leave (-1, 1), z(t) comes from error-controlled steps."""
    law = law_of(paper, 3)

    class FailingOnce(FollowerFlow):
        """The first Python trial after ``fail`` is set raises, as a stage outside would."""
        __slots__ = ("fail",)

        def _trial(self, *args):
            if getattr(self, "fail", False):
                self.fail = False
                raise BarrierError(1.0)
            return super()._trial(*args)

    a = FollowerFlow(law, compiled=compiled)
    b = FailingOnce(law, compiled=compiled)
    for f in (a, b):
        f.reset(0.0, 1.5, 2.0, 0.0)
    sa, sb = a.step(30.0), b.step(30.0)
    mid = sa.t0 + 0.6 * sa.h
    want = a.land(sa, mid)
    if compiled:
        c_step = b._c
        if c_step is None:
            pytest.skip("the C kernel is not built")

        def failing(*args):
            if args[7] == 1.0:         # the fixed sub-step of land()
                raise ArithmeticError("sub-step left the barrier domain")
            return c_step(*args)
        b._c = failing
    else:
        b.fail = True                  # land()'s own trial
    got = b.land(sb, mid)
    assert not getattr(b, "fail", False)                   # the failing trial was taken
    assert (got.t0, got.t1, got.z0) == (want.t0, want.t1, want.z0)
    assert got.z1 == pytest.approx(want.z1, abs=1e-9)
    assert got.z_at(mid) == pytest.approx(sb.z_at(mid), rel=1e-13, abs=1e-14)  # the same dense output
    assert (b.t, b.z) == (mid, got.z1)
    assert abs(b.ehat(b.z)) < b.varrho(mid)
    b.reset(mid, b.z, 2.01, 0.0)                            # and the flow goes on from there
    b.step(30.0)


def test_a_huge_correction_term_does_not_divide_by_zero(paper):
    # varrho^2 overflows to inf, so the stiffness that sizes the first step is 0
    flow = FollowerFlow(law_of(paper, 3))
    flow.reset(1.0, 1e199, 0.0, 1e200)
    assert flow.h_next > 0.0
    step = flow.step(30.0)
    assert step.t1 > 1.0 and abs(flow.ehat(flow.z)) < flow.varrho(flow.t)


def test_the_shared_update_raises_for_the_reference_and_recovers_for_the_cores(paper):
    """node.apply_samples, the one aggregate update of FollowerCore.receive and
    reference.simulate: with faults None (the reference, where thm:main
    excludes a broken barrier) it raises; with a list it records the fault."""
    law = law_of(paper, 3)
    flows = [FollowerFlow(law), FollowerFlow(law)]
    for f in flows:
        f.reset(0.0, 1.5, 2.0, 0.0)
    with pytest.raises(BarrierError):
        apply_samples(flows[0], 3, 0.0, 1.5, 5.0, [1], paper.delta[3], None)
    faults = []
    u = apply_samples(flows[1], 3, 0.0, 1.5, 5.0, [1], paper.delta[3], faults)
    [fault] = faults
    assert (u.ehat_before, u.ehat_after, u.s_before) == (-0.5, -3.5, 0.0) and u.adverse
    assert fault.s == paper.delta[3] and u.s_after == fault.s_raised == flows[1].s_seg
    # inside the barrier both are the same eq:s_reset
    for f in flows:
        f.reset(0.0, 1.5, 2.0, 0.0)
    a = apply_samples(flows[0], 3, 0.0, 1.5, 2.01, [1], paper.delta[3], None)
    b = apply_samples(flows[1], 3, 0.0, 1.5, 2.01, [1], paper.delta[3], [])
    assert a == b and a.s_after == paper.delta[3]
