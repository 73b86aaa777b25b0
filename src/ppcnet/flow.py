"""The flow of one follower between receptions, integrated exactly enough.

Between two receptions at follower i every held sample is constant
(eq:sample_hold), so z_i follows the scalar ODE

    dz_i/dt = u_i = -(k_i / varrho_i(t)) phi_T((h_i z_i - r_i) / varrho_i(t))

with r_i = sum_j a_ij zhat_j + b_i zhat_0 held, varrho_i = rho_i + s_i,
rho_i from eq:rho and s_i decaying by eq:s_flow (eq:consensus_dynamics,
eq:ehat_flow). The equation is stiff near the barrier |xi_i| -> 1, so it is
integrated with an adaptive Dormand-Prince 5(4) pair whose trial stages are
rejected (and the step shrunk) whenever one would leave (-1, 1); its fourth
order dense output locates trigger crossings inside a step.

Everything here is pure: no clock, no I/O. Both the node cores (node.py) and
the reference simulator (reference.py) drive these objects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from .performance import s_decay
from .roots import bracketed_root, sign_change

# Dormand-Prince 5(4) tableau and Shampine's dense output, as in Dormand &
# Prince (1980) and scipy.integrate.RK45.
_A21 = 1 / 5
_A31, _A32 = 3 / 40, 9 / 40
_A41, _A42, _A43 = 44 / 45, -56 / 15, 32 / 9
_A51, _A52, _A53, _A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
_A61, _A62, _A63, _A64, _A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
_B1, _B3, _B4, _B5, _B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
_C2, _C3, _C4, _C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
_E1, _E3, _E4, _E5, _E6, _E7 = (
    -71 / 57600, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40)
_P = (
    (1.0, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432),
    (0.0, 0.0, 0.0, 0.0),
    (0.0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799),
    (0.0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072),
    (0.0, 127303824393 / 49829197408, -318862633887 / 49829197408,
     701980252875 / 199316789632),
    (0.0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844),
    (0.0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423),
)

#: Contacts within this relative distance of a threshold count as reaching it.
#: eq:trigger_rule fires on ``|z - zhat| >= c``; the paper's data put some
#: extrema exactly on the threshold lattice (z_0 = sin(0.5 t) touches 1 when
#: zhat_0 = 0.99), so whether such a tangential contact fires would otherwise
#: depend on round-off. Comparing against ``c (1 - TRIGGER_RTOL)`` makes every
#: contact up to round-off fire, deterministically, in every mode.
TRIGGER_RTOL = 1e-9

try:  # the compiled kernel (setup.py); the Python code below computes the same
    from . import _flowc
except ImportError:  # pragma: no cover - exercised where no compiler is available
    _flowc = None
_c_step = getattr(_flowc, "step", None)
_c_first_crossing = getattr(_flowc, "first_crossing", None)
_c_advance = getattr(_flowc, "advance", None)
_c_telemetry = getattr(_flowc, "telemetry", None)

DEFAULT_RTOL = 1e-9
DEFAULT_ATOL = 1e-11


def effective_threshold(c: float) -> float:
    return c * (1.0 - TRIGGER_RTOL)


class StepError(ArithmeticError):
    """The integrator cannot take a step from ``t``: its step size underflowed,
    which happens only when the flow is too stiff for floating point (gains,
    decays or theta of order 1e300, say). Reported as one line, not a crash."""

    def __init__(self, t: float, t_end: float):
        self.t, self.t_end = t, t_end
        super().__init__(f"the integrator cannot step from t = {t:.6g} s towards {t_end:.6g} s "
                         "(the step size underflows: the dynamics are too stiff for these numbers)")


class BarrierError(ArithmeticError):
    """A trial stage would leave the barrier domain (-1, 1)."""


@dataclass(frozen=True, slots=True)
class FollowerLaw:
    """The constants of follower i's closed loop."""

    gain: float      # k_i
    h: float         # h_i = sum_j a_ij + b_i
    rho0: float      # rho_i^0
    rho_inf: float   # rho_i^inf
    decay: float     # l_i
    theta: float     # theta_i


class Step(NamedTuple):
    """One accepted step [t0, t0 + h] with its dense output."""

    t0: float
    h: float
    z0: float
    z1: float
    f0: float
    f1: float
    q0: float
    q1: float
    q2: float
    q3: float

    @property
    def t1(self) -> float:
        return self.t0 + self.h

    def z_at(self, t: float) -> float:
        th = (t - self.t0) / self.h
        return self.z0 + self.h * th * (self.q0 + th * (self.q1 + th * (self.q2 + th * self.q3)))


class FollowerFlow:
    """Adaptive integration of one follower's held-input flow.

    ``reset(t, z, r, s)`` starts a segment (new held inputs r, correction s at
    t); ``step(t_end)`` takes one accepted step and returns it; ``land(step,
    t)`` recomputes the state at an interior instant with one exact sub-step
    from the step's start (5th order, not the dense output), which is where a
    reception starts the next segment.
    """

    __slots__ = ("law", "rtol", "atol", "t", "z", "f", "r", "s_seg", "t_seg",
                 "h_next", "n_steps", "n_rejected", "_a", "_c", "_adv", "_k")

    def __init__(self, law: FollowerLaw, rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
                 compiled: bool = True):
        self.law = law
        self._c = _c_step if compiled else None
        self._adv = _c_advance if compiled and _c_first_crossing is not None else None
        self.rtol = rtol
        self.atol = atol
        self._a = law.rho0 - law.rho_inf
        self.n_steps = 0
        self.n_rejected = 0
        self.h_next = 0.0
        self.t = self.z = self.f = self.r = self.s_seg = self.t_seg = 0.0
        self._k = (self._a, law.rho_inf, law.decay, law.theta, law.gain, law.h, 0.0, 0.0, 0.0)

    # -- closed-loop quantities -------------------------------------------------
    def varrho(self, t: float) -> float:
        """varrho_i = rho_i + s_i in the current segment."""
        law = self.law
        return (self._a * math.exp(-law.decay * t) + law.rho_inf
                + self.s_seg * math.exp(-law.theta * (t - self.t_seg)))

    def s_at(self, t: float) -> float:
        return s_decay(self.s_seg, t - self.t_seg, self.law.theta)

    def ehat(self, z: float) -> float:
        return self.law.h * z - self.r

    def rate(self, t: float, z: float) -> float:
        """u_i(t) of eq:consensus_dynamics; raises BarrierError outside (-1, 1)."""
        law = self.law
        vr = (self._a * math.exp(-law.decay * t) + law.rho_inf
              + self.s_seg * math.exp(-law.theta * (t - self.t_seg)))
        xi = (law.h * z - self.r) / vr
        if not -1.0 < xi < 1.0:
            raise BarrierError(xi)
        return -(law.gain / vr) * (math.atanh(xi) / (1.0 - xi * xi))

    def stiffness(self, t: float, z: float) -> float:
        """|d u_i / d z_i| = (k_i h_i / varrho^2) phi_T'(xi)."""
        law = self.law
        vr = self.varrho(t)
        xi = (law.h * z - self.r) / vr
        w = 1.0 - xi * xi
        return law.gain * law.h / (vr * vr) * (1.0 + 2.0 * xi * math.atanh(xi)) / (w * w)

    # -- segments and steps -----------------------------------------------------
    def reset(self, t: float, z: float, r: float, s: float) -> None:
        """Start a segment at t: held inputs r, correction term s (after eq:s_reset)."""
        self.t, self.z, self.r, self.s_seg, self.t_seg = t, z, r, s, t
        law = self.law        # the compiled step's constants of this segment
        self._k = (self._a, law.rho_inf, law.decay, law.theta, law.gain, law.h, r, s, t)
        self.f = self.rate(t, z)
        # a jump in the inputs restarts the transient: size the first step
        # from the local time constant rather than from the last segment.
        k = self.stiffness(t, z)
        h0 = 0.1 / k if k > 0.0 else math.inf    # k = 0: varrho^2 overflowed (a huge s)
        if self.h_next <= 0.0 or h0 < self.h_next:
            self.h_next = h0

    def _trial(self, t: float, z: float, f0: float, h: float):
        """One Dormand-Prince step of size h from (t, z); raises BarrierError."""
        law = self.law
        a, rinf, decay, theta = self._a, law.rho_inf, law.decay, law.theta
        gain, hh, r, s_seg, t_seg = law.gain, law.h, self.r, self.s_seg, self.t_seg
        exp, atanh = math.exp, math.atanh

        def rate(tt: float, zz: float) -> float:  # eq:consensus_dynamics, inlined
            vr = a * exp(-decay * tt) + rinf + s_seg * exp(-theta * (tt - t_seg))
            xi = (hh * zz - r) / vr
            if not -1.0 < xi < 1.0:
                raise BarrierError(xi)
            return -(gain / vr) * (atanh(xi) / (1.0 - xi * xi))

        k2 = rate(t + _C2 * h, z + h * (_A21 * f0))
        k3 = rate(t + _C3 * h, z + h * (_A31 * f0 + _A32 * k2))
        k4 = rate(t + _C4 * h, z + h * (_A41 * f0 + _A42 * k2 + _A43 * k3))
        k5 = rate(t + _C5 * h, z + h * (_A51 * f0 + _A52 * k2 + _A53 * k3 + _A54 * k4))
        k6 = rate(t + h, z + h * (_A61 * f0 + _A62 * k2 + _A63 * k3 + _A64 * k4 + _A65 * k5))
        z1 = z + h * (_B1 * f0 + _B3 * k3 + _B4 * k4 + _B5 * k5 + _B6 * k6)
        k7 = rate(t + h, z1)
        return z1, k2, k3, k4, k5, k6, k7

    def step(self, t_end: float) -> Step:
        """Take one accepted adaptive step from the current state, not past t_end
        (StepError where none can be taken, or none that moves t: next to the
        barrier, as a forged sample can put it, h can fall below t's ulp)."""
        if self._c is None:
            return self._py_step(t_end)
        t, z, f0 = self.t, self.z, self.f
        try:
            h, z1, k7, q1, q2, q3, h_next, rejected = self._c(
                t, z, f0, self.h_next, t_end, self.rtol, self.atol, 0.0, *self._k)
        except ArithmeticError:
            raise StepError(t, t_end) from None
        t1 = t_end if t_end - (t + h) <= 1e-12 * max(1.0, abs(t_end)) else t + h    # snapped
        if t1 == t:                     # a step too small to move t: the flow cannot go on
            raise StepError(t, t_end)
        self.h_next = h_next
        self.n_rejected += rejected
        self.t, self.z, self.f = t1, z1, k7
        self.n_steps += 1
        return Step(t, t1 - t, z, z1, f0, k7, f0, q1, q2, q3)

    def advance(self, steps: list[Step], t_stop: float, t_end: float, t_from: float,
                zhat: float, c_eff: float) -> float | None:
        """Steps towards ``t_end`` (appended to ``steps``), each searched for the
        first instant from ``t_from`` on where |z - zhat| reaches ``c_eff``
        (first_crossing), while t < t_stop and t < t_end: the crossing, or
        None. Exactly step() and first_crossing() in a loop (node.search_step
        repeated); one call of the compiled kernel where it is built."""
        if self._adv is None:
            while self.t < t_stop and self.t < t_end:
                step = self.step(t_end)
                steps.append(step)
                hit = first_crossing(step, t_from, zhat, c_eff)
                if hit is not None:
                    return hit
            return None
        t = self.t
        hit, self.t, self.z, self.f, self.h_next, n, rejected, failed = self._adv(
            t, self.z, self.f, self.h_next, t_end, t_stop, self.rtol, self.atol, *self._k,
            t_from, zhat, c_eff, Step, steps)
        self.n_steps += n
        self.n_rejected += rejected
        if failed:
            raise StepError(self.t, t_end)
        return hit

    def _py_step(self, t_end: float) -> Step:
        t, z, f0 = self.t, self.z, self.f
        h = min(self.h_next, t_end - t)
        if h <= 0.0:
            raise StepError(t, t_end)
        while True:
            try:
                z1, k2, k3, k4, k5, k6, k7 = self._trial(t, z, f0, h)
            except BarrierError:
                self.n_rejected += 1
                h *= 0.25
                continue
            err = h * abs(_E1 * f0 + _E3 * k3 + _E4 * k4 + _E5 * k5 + _E6 * k6 + _E7 * k7)
            scale = self.atol + self.rtol * max(abs(z), abs(z1))
            errn = err / scale
            if errn <= 1.0:
                fac = 10.0 if errn == 0.0 else min(10.0, 0.9 * errn ** -0.2)
                self.h_next = h * fac
                break
            self.n_rejected += 1
            h *= max(0.2, 0.9 * errn ** -0.2)
        t1 = t_end if t_end - (t + h) <= 1e-12 * max(1.0, abs(t_end)) else t + h    # snapped
        if t1 == t:                     # (step's check; h_next, n_rejected moved on)
            raise StepError(t, t_end)
        self.t, self.z, self.f = t1, z1, k7
        self.n_steps += 1
        return self._dense(t, z, f0, t1 - t, (z1, k2, k3, k4, k5, k6, k7))

    def land(self, step: Step, t: float) -> Step:
        """Cut ``step`` at t in [step.t0, step.t1] and make z(t) the current
        state, by one exact sub-step from step.t0 (5th order, not the dense
        output): a reception at t starts the next segment there. Returns the
        sub-step [step.t0, t].

        The next segment's first step is proposed from ``step``: h_next =
        step.h (reset() shrinks it to 0.1 / stiffness where that is
        smaller), whatever was integrated past t. A segment's steps depend
        only on its start, so every driver landing on the same step takes
        the same steps after it: the node cores and the reference agree to
        the last bit (tests/crosscheck/test_virtual_events.py)."""
        # the next segment's first step is proposed from the step holding t
        # (reset() may shrink it), not from the last step taken: how far past
        # t a driver integrated must not change anything (see the docstring)
        self.h_next = step.h
        if t >= step.t1:
            self.t, self.z, self.f = step.t1, step.z1, step.f1
            return step
        h = t - step.t0
        if h <= 0.0:
            self.t, self.z, self.f = step.t0, step.z0, step.f0
            return Step(step.t0, 0.0, step.z0, step.z0, step.f0, step.f0, step.f0, 0.0, 0.0, 0.0)
        try:
            if self._c is None:
                sub = self._dense(step.t0, step.z0, step.f0, h,
                                  self._trial(step.t0, step.z0, step.f0, h))
            else:
                _, z1, k7, q1, q2, q3, _, _ = self._c(
                    step.t0, step.z0, step.f0, h, t, self.rtol, self.atol, 1.0, *self._k)
                sub = Step(step.t0, h, step.z0, z1, step.f0, k7, step.f0, q1, q2, q3)
        except ArithmeticError:
            sub = self._land_adaptive(step, t)
        self.t, self.z, self.f = t, sub.z1, sub.f1
        return sub

    def _land_adaptive(self, step: Step, t: float) -> Step:
        """land() where its one sub-step has a trial stage outside (-1, 1)
        (possible, in round-off, with |xi| very near 1; an accepted step
        never leaves the domain, since rejected stages shrink it): z(t) by
        error-controlled steps from step.t0 instead, which reject such
        stages like every step, so z(t) is inside the barrier whenever the
        flow is. Returns step's dense output cut at t (exactly the same
        polynomial on [step.t0, t]) ending at that z(t)."""
        saved = self.h_next
        self.t, self.z, self.f = step.t0, step.z0, step.f0
        self.h_next = t - step.t0
        while self.t < t:
            self.step(t)
        self.h_next = saved            # step.h, set by land()
        lam = (t - step.t0) / step.h
        return Step(step.t0, t - step.t0, step.z0, self.z, step.f0, self.f, step.q0,
                    lam * step.q1, lam * lam * step.q2, lam * lam * lam * step.q3)

    @staticmethod
    def _dense(t: float, z: float, f0: float, h: float, stages) -> Step:
        z1, _k2, k3, k4, k5, k6, k7 = stages
        p = _P
        q1 = p[0][1] * f0 + p[2][1] * k3 + p[3][1] * k4 + p[4][1] * k5 + p[5][1] * k6 + p[6][1] * k7
        q2 = p[0][2] * f0 + p[2][2] * k3 + p[3][2] * k4 + p[4][2] * k5 + p[5][2] * k6 + p[6][2] * k7
        q3 = p[0][3] * f0 + p[2][3] * k3 + p[3][3] * k4 + p[4][3] * k5 + p[5][3] * k6 + p[6][3] * k7
        return Step(t, h, z, z1, f0, k7, f0, q1, q2, q3)


def _py_first_crossing(step: Step, t_from: float, zhat: float, c_eff: float) -> float | None:
    """First t in [t_from, step.t1] with |z(t) - zhat| >= c_eff on the dense
    output of ``step`` (eq:trigger_rule), or None.

    The maximum of |z - zhat| over the step lies at its end or at an interior
    extremum of z (a sign change of dz/dt); either is bracketed and the
    crossing refined by the Illinois method.
    """
    t0, h = step.t0, step.h
    z0, q0, q1, q2, q3 = step.z0, step.q0, step.q1, step.q2, step.q3
    lo = (t_from - t0) / h if t_from > t0 else 0.0
    if lo >= 1.0:
        return None
    g_hi = abs(step.z1 - zhat) - c_eff
    d_hi = q0 + 2.0 * q1 + 3.0 * q2 + 4.0 * q3
    d_lo = q0 + lo * (2.0 * q1 + lo * (3.0 * q2 + lo * 4.0 * q3))
    if g_hi < 0.0 and d_lo * d_hi > 0.0:
        return None          # monotone on [lo, 1] and below the threshold at its end

    def g(th: float) -> float:
        return abs(z0 + h * th * (q0 + th * (q1 + th * (q2 + th * q3))) - zhat) - c_eff

    def dz(th: float) -> float:
        return q0 + th * (2.0 * q1 + th * (3.0 * q2 + th * 4.0 * q3))

    g_lo = g(lo)
    if g_lo >= 0.0:
        return t0 + lo * h
    hi = 1.0
    if g_hi < 0.0:
        if d_lo * d_hi >= 0.0:
            return None
        # an extremum of z inside: find it, see whether it reaches the threshold
        hi = sign_change(dz, lo, 1.0, d_lo, 1e-15)
        g_hi = g(hi)
        if g_hi < 0.0:
            return None
    return t0 + h * bracketed_root(g, lo, hi, g_lo, g_hi, 1e-15 * (abs(zhat) + c_eff), 1e-15)


#: first_crossing(step, t_from, zhat, c_eff): compiled when the kernel is built
#: (_flowc.c computes what _py_first_crossing computes), else the Python one.
first_crossing = _c_first_crossing or _py_first_crossing
