"""The network-aware certificate (network_certificate.py, docs/network.md).

A zero budget is the ideal certificate, field for field; a larger budget
never gives tighter bounds; the constants of one follower pinned to values
worked out by hand; the delay margin is the boundary it says it is. Steps 2
and 3 of docs/network.md are checked against an adversary that plays the
budget directly (send instants at least tau_q apart, delays inside the
window, in-order application, at most L consecutive losses): the bounds
hold for every play hypothesis finds, and constructed plays just outside the
budget (or under the paper's reset) break the ideal ones.
"""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcnet.certificate import certify
from ppcnet.network_certificate import (EdgeBudget, NetworkBudget, bunching_sum,
                                        correction_term, network_constants)
from ppcnet.performance import s_reset
from ppcnet.scenario import from_dict, load
from tests.conftest import CONFIGS

BUNDLED = sorted(p.name for p in CONFIGS.glob("*.yaml"))

#: the paper's leader and its followers 1 and 2 only (their in-neighbour is the
#: leader, whose vbar_0 = 0.5 is small): a scenario whose delay margin is finite
STAR = {
    "name": "star", "horizon": 10.0,
    "leader": {"trajectory": "sin(0.5*t)", "threshold": 0.01, "bounds": [-1.0, 1.0],
               "max_rate": 0.5},
    "defaults": {"rho_inf": 0.08, "decay": 0.6, "gain": 1.0, "theta": 10.0, "threshold": 0.01},
    "followers": [{"id": 1, "z0": 2.0, "rho0": 2.5}, {"id": 2, "z0": -1.0, "rho0": 2.5}],
    "edges": [{"from": 0, "to": 1, "weight": 1.0}, {"from": 0, "to": 2, "weight": 2.0}],
}


# -- a zero budget is the ideal certificate -------------------------------------------------

@pytest.mark.parametrize("name", BUNDLED)
def test_a_zero_budget_is_the_ideal_certificate(name):
    sc = load(CONFIGS / name)
    ideal = certify(sc)
    assert certify(sc, network=NetworkBudget(0.0, 0.0, 0)) == ideal      # every field
    assert certify(sc, network=NetworkBudget(0.0, 0.0, 0)).to_dict() == ideal.to_dict()
    net = network_constants(sc, ideal, NetworkBudget(0.0))
    for f, n in zip(ideal.followers, net.followers):
        assert n.id == f.id
        assert n.delta_net == f.delta              # exactly: the same operations
        assert n.sbar_net == f.sbar
    assert net.leader_bound_0 == ideal.leader_bound_0
    assert net.leader_bound_inf == ideal.leader_bound_inf
    assert net.paper_reset_suffices


@pytest.mark.parametrize("name", BUNDLED)
def test_a_pure_delay_leaves_sbar_alone(name):
    # step 3: sbar^net depends on J and L only; d_min cancels
    sc = load(CONFIGS / name)
    ideal = certify(sc)
    net = network_constants(sc, ideal, NetworkBudget(0.05, 0.0, 0))
    assert [n.sbar_net for n in net.followers] == [f.sbar for f in ideal.followers]
    assert all(n.delta_net > f.delta for f, n in zip(ideal.followers, net.followers)
               if any(q == 0 and ideal.vbar0 > 0 or q != 0 for q in f.in_neighbours))


# -- monotone in the budget -------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(st.floats(0, 0.1), st.floats(0, 1), st.integers(0, 4),
       st.floats(0, 0.1), st.floats(0, 1), st.integers(0, 4),
       st.sampled_from(["paper.yaml", "hetero.yaml", "constant_leader.yaml", "silent.yaml"]))
def test_a_larger_budget_never_gives_tighter_bounds(d, fj, n, dd, dj, dn, name):
    sc = load(CONFIGS / name)
    lo = NetworkBudget(d, d * fj, n)
    hi_delay = d + dd
    hi = NetworkBudget(hi_delay, lo.jitter + dj * (hi_delay - lo.jitter), n + dn)
    cert = certify(sc)
    small, large = network_constants(sc, cert, lo), network_constants(sc, cert, hi)
    le = lambda a, b: a <= b + 1e-13 * abs(b)  # noqa: E731  (rounding of sums and norms only)
    for f, s, g in zip(cert.followers, small.followers, large.followers):
        assert f.delta <= s.delta_net <= g.delta_net
        assert f.sbar <= s.sbar_net and le(s.sbar_net, g.sbar_net)
        assert le(s.envelope_inf, g.envelope_inf)
        assert all(le(x, y) for x, y in zip(s.terms, g.terms))
        assert le(g.delay_max, s.delay_max)
    assert cert.leader_bound_0 <= small.leader_bound_0 and le(small.leader_bound_0,
                                                              large.leader_bound_0)
    assert cert.leader_bound_inf <= small.leader_bound_inf and le(small.leader_bound_inf,
                                                                  large.leader_bound_inf)
    m = lambda x: -math.inf if x is None else x  # noqa: E731
    assert m(small.delay_margin) >= m(large.delay_margin)


@given(st.floats(0.1, 20), st.floats(1e-3, 1), st.floats(0, 2), st.floats(0, 2))
def test_the_bunching_sum_grows_with_jitter_and_stays_below_the_simple_factor(theta, tau, j1, j2):
    lo, hi = sorted((j1, j2))
    n_lo, n_hi = bunching_sum(theta, tau, lo), bunching_sum(theta, tau, hi)
    assert n_lo <= n_hi * (1 + 1e-12)
    ideal = 1 / -math.expm1(-theta * tau)
    assert ideal * (1 - 1e-12) <= n_lo <= math.exp(theta * lo) * ideal * (1 + 1e-12)
    if hi < tau:                       # the tau_q - J spacing bound exists, and is looser
        assert n_hi <= 1 / -math.expm1(-theta * (tau - hi)) * (1 + 1e-12)


def test_large_theta_keeps_the_bunching_sum_bounded():
    # rem:theta under jitter: N -> floor(J / tau) + 1 as theta -> inf, where the simple
    # factor exp(theta J) / (1 - exp(-theta tau)) grows without bound
    for theta in (1e3, 1e4, 1e6):
        assert bunching_sum(theta, 0.02, 0.05) == pytest.approx(3.0, abs=1e-4)
        assert bunching_sum(theta, 0.02, 0.05) >= 3.0
    assert math.exp(1e3 * 0.05) / -math.expm1(-1e3 * 0.02) > 1e21


# -- one follower by hand ---------------------------------------------------------------------

def test_follower_one_of_the_paper_by_hand(paper):
    # follower 1: Q_1 = {0}, a_10 = 1, c_0 = 0.01, vbar_0 = 0.5, tau_0 = c_0 / vbar_0 = 0.02 s,
    # theta_1 = 10, Delta_1 = 0.01. With J = 0.002 s: J < tau_0, so n = floor(J / tau_0) = 0 and
    # N = 1 + exp(theta J - theta tau_0) / (1 - exp(-theta tau_0))
    #   = 1 + exp(-0.18) / (1 - exp(-0.2)) = 1 + 0.835270211 / 0.181269247 = 5.6078981
    cert = certify(paper, network=NetworkBudget(0.005, 0.002, 0))
    one = cert.network.followers[0]
    assert one.id == 1
    assert one.terms == (pytest.approx(5.6078981, abs=1e-7),)
    assert one.sbar_net == pytest.approx(0.056078981, abs=1e-9)
    # the simpler factor exp(theta J) / (1 - exp(-theta tau)) = 1.02020134 * 5.51665557
    # = 5.6280951, and the tau - J spacing 1 / (1 - exp(-0.18)) = 6.0719...: both looser
    assert bunching_sum(10.0, 0.02, 0.002) < 5.6280951 < 6.0719
    # Delta_1^net = 0.01 + 1 * (0 * 0.01 + 0.5 * 0.005) = 0.0125
    assert one.delta_net == pytest.approx(0.0125, abs=1e-15)
    # L = 1: one more Delta_1 per in-neighbour in sbar, one more a c in Delta
    lossy = certify(paper, network=NetworkBudget(0.005, 0.002, 1)).network.followers[0]
    assert lossy.terms == (pytest.approx(6.6078981, abs=1e-7),)
    assert lossy.delta_net == pytest.approx(0.0225, abs=1e-15)
    # J = 0.05 s > 2 tau_0: n = 2, N = 3 + exp(0.5 - 0.6) / (1 - exp(-0.2)) = 3 + 0.904837418 / 0.181269247 = 3 + 4.9916764
    assert bunching_sum(10.0, 0.02, 0.05) == pytest.approx(7.9916764, abs=1e-7)
    # steady envelope rho^inf + Delta^net + sbar^net = 0.08 + 0.0125 + 0.056078981
    assert one.envelope_inf == pytest.approx(0.148578981, abs=1e-9)
    # delay margin of follower 1: (ebar - 0.08 - 0.01 - 0.056078981) / vbar_0 = 3.853921019 / 0.5
    assert one.delay_max == pytest.approx(7.707842038, abs=1e-8)


def test_a_silent_transmitter_counts_once_whatever_the_budget():
    sc = load(CONFIGS / "constant_leader.yaml")        # tau_0 = inf: no broadcast after t = 0
    assert correction_term(10.0, math.inf, NetworkBudget(1.0, 1.0, 5)) == 1.0
    cert = certify(sc, network=NetworkBudget(1.0, 1.0, 5))
    f1 = cert.network.followers[0]
    assert f1.sbar_net == pytest.approx(sc.delta[1])
    assert f1.delta_net == pytest.approx(sc.delta[1] + 5 * 0.01)    # vbar_0 = 0: no v D term


# -- per-edge budgets ------------------------------------------------------------------------

def test_a_budget_on_one_edge_moves_only_its_receiver(paper):
    cert = certify(paper)
    budget = NetworkBudget(0.0, edges={(0, 1): EdgeBudget(0.02, 0.002, 1)})
    assert not budget.is_zero and budget.on(0, 1) == EdgeBudget(0.02, 0.002, 1)
    assert budget.on(0, 2) is budget
    net = network_constants(paper, cert, budget)
    one, *rest = net.followers
    # Delta_1^net = 0.01 + 1 * (1 * 0.01 + 0.5 * 0.02) = 0.03; N = 5.6078981 (J = 2 ms), + L = 1
    assert one.delta_net == pytest.approx(0.03, abs=1e-15)
    assert one.terms == (pytest.approx(6.6078981, abs=1e-7),)
    assert not one.paper_reset_suffices                     # a loss on 0-1
    for f, n in zip(cert.followers[1:], rest):               # every other follower: ideal, exactly
        assert (n.delta_net, n.sbar_net, n.paper_reset_suffices) == (f.delta, f.sbar, True)
    assert certify(paper, network=budget).to_dict()["network"]["edges"] == {
        "0-1": {"delay_bound": 0.02, "jitter": 0.002, "max_losses": 1}}
    assert "edges" not in certify(paper, network=NetworkBudget(0.02)).to_dict()["network"]


@pytest.mark.parametrize("name", ["paper.yaml", "hetero.yaml", "cycle.yaml"])
def test_the_same_budget_on_every_edge_is_the_global_budget(name):
    sc = load(CONFIGS / name)
    cert = certify(sc)
    glob = network_constants(sc, cert, NetworkBudget(0.01, 0.004, 2))
    each = network_constants(sc, cert, NetworkBudget(0.0, edges={
        (q, i): (0.01, 0.004, 2) for q, i, _ in sc.graph.edges}))
    for g, e in zip(glob.followers, each.followers):
        assert e.delta_net == pytest.approx(g.delta_net, rel=1e-14)
        assert e.sbar_net == g.sbar_net and e.terms == g.terms
        assert e.delay_max == pytest.approx(g.delay_max, rel=1e-12, abs=1e-12)
    assert each.leader_bound_inf == pytest.approx(glob.leader_bound_inf, rel=1e-14)


def test_a_bad_edge_budget_is_refused():
    with pytest.raises(ValueError, match="jitter must be <= delay"):
        NetworkBudget(0.1, edges={(0, 1): (0.01, 0.02, 0)})
    with pytest.raises(ValueError, match="losses must be an integer"):
        NetworkBudget(0.1, edges={(0, 1): (0.01, 0.0, -1)})


# -- the delay margin is the boundary -----------------------------------------------------------

@pytest.mark.parametrize("jitter, losses", [(0.0, 0), (0.002, 0), (0.01, 2)])
def test_the_delay_margin_is_the_boundary(jitter, losses):
    sc = from_dict(STAR)
    cert = certify(sc)
    margin = network_constants(sc, cert, NetworkBudget(jitter, jitter, losses)).delay_margin
    assert margin is not None and jitter < margin < math.inf

    def informative(d):
        net = network_constants(sc, cert, NetworkBudget(d, jitter, losses))
        assert net.delay_margin == pytest.approx(margin, rel=1e-12)   # D does not move it
        return all(f.envelope_inf < f.ebar for f in net.followers)

    assert informative(margin * (1 - 1e-9))
    assert not informative(margin * (1 + 1e-9))


def test_no_margin_when_even_no_delay_is_too_much(paper):
    # followers 3-6 of the paper have a follower in-neighbour with vbar ~ 1.7e5:
    # their ideal sbar is already above ebar, so no delay keeps them informative
    net = network_constants(paper, certify(paper), NetworkBudget(0.005, 0.002))
    assert net.delay_margin is None
    assert [f.delay_max > 0 for f in net.followers] == [True, True, False, False, False, False]


def test_the_paper_reset_suffices_only_without_losses_and_bunching():
    sc = from_dict(STAR)
    cert = certify(sc)                                   # tau_0 = 0.02 s
    net = lambda d, j, n: network_constants(sc, cert, NetworkBudget(d, j, n))  # noqa: E731
    assert net(0.1, 0.019, 0).paper_reset_suffices
    assert not net(0.1, 0.02, 0).paper_reset_suffices    # J = tau_0: two samples may coincide
    assert not net(0.0, 0.0, 1).paper_reset_suffices


def test_the_paper_reset_suffices_per_follower(paper):
    # followers 1 and 2 listen to the leader (tau_0 = 0.02 s), 3-6 to a follower (tau ~ 6e-8 s)
    net = network_constants(paper, certify(paper), NetworkBudget(0.005, 0.002))
    assert [f.paper_reset_suffices for f in net.followers] == [True, True] + [False] * 4
    assert not net.paper_reset_suffices


@pytest.mark.parametrize("args, text", [
    ((-1.0,), "delay must be a finite number >= 0"), ((math.nan,), "delay must be"),
    ((math.inf,), "delay must be"), ((0.1, -0.1), "jitter must be a finite"),
    ((0.1, 0.2), "jitter must be <= delay"), ((0.1, 0.0, -1), "losses must be an integer"),
    ((0.1, 0.0, 1.5), "losses must be an integer"), ((0.1, 0.0, True), "losses must be"),
])
def test_a_bad_budget_is_refused(args, text):
    with pytest.raises(ValueError, match=text):
        NetworkBudget(*args)


# -- steps 2 and 3 against an adversary that plays the budget ---------------------------------

def _apply(sends, delays, lost):
    """Application instants at one receiver of the samples 1.. of one sender:
    sample k sent at sends[k] arrives at sends[k] + delays[k] unless lost, and
    is applied no earlier than the previous applied one (in order)."""
    out, last = [], 0.0
    for k, (t, d, gone) in enumerate(zip(sends, delays, lost), start=1):
        if not gone:
            last = max(last, t + d)
            out.append((last, k))
    return out


def _losses(flags, limit):
    """flags with no more than ``limit`` consecutive True."""
    out, run = [], 0
    for f in flags:
        run = run + 1 if f and run < limit else 0
        out.append(run > 0)
    return out


def _worst_s(theta, delta, applications):
    """s_i after every update if every update is adverse (the worst case), with
    the sequence-aware reset s += m Delta (eq:s_flow between updates)."""
    steps = {}            # instant -> {sender: largest seq applied}
    for q, apps in applications.items():
        for a, k in apps:
            steps.setdefault(a, {})[q] = k
    last = {q: 0 for q in applications}
    s, t_prev, peak = 0.0, 0.0, 0.0
    for t in sorted(steps):
        m = max(k - last[q] for q, k in steps[t].items())
        last.update(steps[t])
        s = s * math.exp(-theta * (t - t_prev)) + m * delta
        t_prev = t
        peak = max(peak, s)
    return peak


sender = st.tuples(
    st.floats(0.05, 1.0),                                           # tau_q
    st.lists(st.tuples(st.sampled_from([0.0, 0.0, 0.3, 2.0]),       # extra gap / tau_q
                       st.sampled_from([0.0, 1.0, 0.5, 0.137]),     # delay - d_min, / J
                       st.booleans()), min_size=1, max_size=40))    # lost?


@settings(max_examples=300, deadline=None)
@given(st.floats(0.5, 20), st.floats(0, 0.3), st.floats(0, 2.5), st.integers(0, 3),
       st.lists(sender, min_size=1, max_size=3))
def test_the_correction_stays_below_sbar_net_for_any_play_inside_the_budget(
        theta, d_min, j_over_tau, losses, senders):
    delta = 1.0
    jitter = j_over_tau * min(tau for tau, _ in senders)
    budget = NetworkBudget(d_min + jitter, jitter, losses)
    apps = {}
    for q, (tau, plays) in enumerate(senders):
        sends, t = [], 0.0
        for extra, _, _ in plays:
            t += tau * (1 + extra)
            sends.append(t)
        delays = [d_min + f * jitter for _, f, _ in plays]
        apps[q] = _apply(sends, delays, _losses([g for _, _, g in plays], losses))
    bound = delta * sum(correction_term(theta, tau, budget) for tau, _ in senders)
    assert _worst_s(theta, delta, apps) <= bound * (1 + 1e-12)


def test_just_outside_the_ideal_network_the_ideal_sbar_fails():
    theta, tau, delta = 1.0, 1.0, 1.0
    ideal = delta * correction_term(theta, tau, NetworkBudget(0.0))        # 1/(1 - e^-1) = 1.582
    # jitter J = tau: sample 1 delayed by J, sample 2 by 0: both applied at t = 2, m = 2
    bunched = _worst_s(theta, delta, {0: _apply([1.0, 2.0], [1.0, 0.0], [False, False])})
    assert bunched == 2.0 > ideal
    assert bunched <= delta * correction_term(theta, tau, NetworkBudget(1.0, 1.0, 0))   # 2.582
    # one loss: sample 1 lost, sample 2 applied at t = 2 advances the sender by m = 2
    lossy = _worst_s(theta, delta, {0: _apply([1.0, 2.0], [0.0, 0.0], [True, False])})
    assert lossy == 2.0 > ideal
    assert lossy <= delta * correction_term(theta, tau, NetworkBudget(0.0, 0.0, 1))     # 2.582


def test_a_bunched_update_breaks_the_barrier_under_the_paper_reset_only():
    # ex:jump_violation with two samples of one sender applied together (jitter >= tau_q,
    # or one loss): a = 1, c = 0.25, Delta = 0.25, rho = 1, s = 0, ehat^- = 0.9; the sender
    # moved by 2 c since the held sample, so ehat^+ = 0.9 + 0.5 = 1.4
    rho, delta, before, after = 1.0, 0.25, 0.9, 1.4
    paper = s_reset(0.0, before, after, delta)                 # eq:s_reset: + Delta
    assert abs(after) >= rho + paper                           # |xi| >= 1: barrier broken
    assert abs(after) < rho + 0.0 + 2 * delta                  # s += m Delta, m = 2: kept
    # and the margin m_i = varrho - |ehat| does not decrease (eq:margin_jump)
    assert rho + 2 * delta - abs(after) >= rho - abs(before)


def _sender_path(segments, c):
    """A sender moving along straight segments (duration, velocity), triggering
    when it is c away from its last broadcast (eq:trigger_rule): the breakpoints
    (t, z) and the broadcasts (t_k, z_k), k >= 1."""
    t, z, held = 0.0, 0.0, 0.0
    points, sends = [(0.0, 0.0)], []
    for dur, v in segments:
        end = t + dur
        while v != 0:
            target = held + math.copysign(c, v)
            hit = t + (target - z) / v
            if hit > end:
                break
            t, z, held = hit, target, target
            sends.append((t, z))
            points.append((t, z))
        z += v * (end - t)
        t = end
        points.append((t, z))
    return points, sends


@settings(max_examples=300, deadline=None)
@given(st.floats(0.01, 1), st.floats(0.1, 3), st.floats(0, 0.5), st.floats(0, 1),
       st.integers(0, 3),
       st.lists(st.tuples(st.floats(0.01, 2), st.floats(-1, 1)), min_size=1, max_size=20),
       st.lists(st.tuples(st.sampled_from([0.0, 1.0, 0.5, 0.31]), st.booleans()), max_size=400))
def test_the_held_sample_stays_within_the_actual_state_bound(c, vbar, d_min, jit, losses,
                                                            segments, draws):
    # step 2: |z_q(t) - zhat_q^(i)(t)| <= (L + 1) c_q + vbar_q D for every t
    jitter = jit * 0.5
    D = d_min + jitter
    points, sends = _sender_path([(d, v * vbar) for d, v in segments], c)
    draws = (draws * (len(sends) // max(len(draws), 1) + 1))[:len(sends)] if draws else \
        [(0.0, False)] * len(sends)
    lost = _losses([g for _, g in draws], losses)
    apps = _apply([t for t, _ in sends], [d_min + f * jitter for f, _ in draws], lost)
    value = {0: 0.0, **{k: z for k, (_, z) in enumerate(sends, start=1)}}
    # the held value at i changes at the application instants; z is piecewise linear, so
    # |z - zhat| is largest at a breakpoint of z or an application instant (both sides)
    end = points[-1][0]
    times = sorted({t for t, _ in points} | {a for a, _ in apps if a <= end})

    def z_at(t):
        for (t0, z0), (t1, z1) in zip(points, points[1:]):
            if t0 <= t <= t1:
                return z0 if t1 == t0 else z0 + (z1 - z0) * (t - t0) / (t1 - t0)
        return points[-1][1]

    worst = 0.0
    for t in times:
        before = [k for a, k in apps if a < t]
        upto = [k for a, k in apps if a <= t]
        z = z_at(t)
        worst = max(worst, abs(z - value[before[-1] if before else 0]),
                    abs(z - value[upto[-1] if upto else 0]))
    assert worst <= (losses + 1) * c + vbar * D + 1e-9 * (1 + vbar + c)


def test_a_delay_alone_breaks_the_ideal_mismatch_bound():
    # a sender moving at vbar = 1 with c = 0.1, every sample delayed by D = 0.05:
    # just before a delayed sample lands, z - zhat = c + vbar D = 0.15 > c
    points, sends = _sender_path([(1.0, 1.0)], 0.1)
    apps = _apply([t for t, _ in sends], [0.05] * len(sends), [False] * len(sends))
    t_land, k = apps[1]                     # sample 2 (sent at 0.2) lands at 0.25
    assert k == 2 and t_land == pytest.approx(0.25)
    gap = t_land - sends[0][1]              # z(0.25) = 0.25 against the held zhat = z_1 = 0.1
    assert gap == pytest.approx(0.15) and gap > 0.1
    assert gap <= 0.1 + 1.0 * 0.05 + 1e-12
