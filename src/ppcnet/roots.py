"""Bracketed scalar root finding, shared by the follower and leader trigger
searches (eq:trigger_rule)."""

from __future__ import annotations


def bracketed_root(f, a: float, b: float, fa: float, fb: float, ftol: float, xtol: float) -> float:
    """A root of f in [a, b] with f(a) < 0 <= f(b), by the Illinois method.

    Returns the right end of the final bracket, where f >= 0 holds, once
    f there is below ``ftol`` or the bracket is narrower than ``xtol``."""
    side = 0
    fb_true = fb
    for _ in range(80):
        if fb_true < ftol or b - a <= xtol:
            break
        c = (a * fb - b * fa) / (fb - fa)
        if not a < c < b:
            c = 0.5 * (a + b)
        fc = f(c)
        if fc >= 0.0:
            b, fb, fb_true = c, fc, fc
            if side == 1:
                fa *= 0.5
            side = 1
        else:
            a, fa = c, fc
            if side == -1:
                fb *= 0.5
            side = -1
    return b


def sign_change(df, a: float, b: float, df_a: float, xtol: float) -> float:
    """Where df changes sign in [a, b] (df(a) = df_a and df(b) differ in
    sign), by bisection: the extremum of the function df differentiates."""
    for _ in range(60):
        m = 0.5 * (a + b)
        if df(m) * df_a > 0.0:
            a = m
        else:
            b = m
        if b - a <= xtol:
            break
    return 0.5 * (a + b)
