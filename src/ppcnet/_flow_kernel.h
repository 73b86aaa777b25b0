/* The numerical kernel shared by the compiled modules (_flowc.c: flow.py's step,
 * trigger search, grid fill and telemetry; _netc.c: reference.py's event loop;
 * _corec.c: the agents' follower cores): FollowerFlow's Dormand-Prince 5(4) step,
 * first_crossing's search, and FollowerFlow's step, land and reset and node's
 * held_input on a flow_t, the same arithmetic in the same order as the Python
 * (flow.py, roots.py, node.py), tested bitwise against it. Static functions,
 * included once per module. */
#ifndef PPCNET_FLOW_KERNEL_H
#define PPCNET_FLOW_KERNEL_H
#include <math.h>

typedef struct {
    double a, rinf, decay, theta, gain, hh, r, s_seg, t_seg;
} law_t;

/* eq:consensus_dynamics; returns 0 outside the barrier domain (-1, 1) */
static int rate(const law_t *L, double t, double z, double *out) {
    double vr = L->a * exp(-L->decay * t) + L->rinf + L->s_seg * exp(-L->theta * (t - L->t_seg));
    double xi = (L->hh * z - L->r) / vr;
    if (!(xi > -1.0 && xi < 1.0)) return 0;
    *out = -(L->gain / vr) * (atanh(xi) / (1.0 - xi * xi));
    return 1;
}

static const double C2 = 1.0 / 5, C3 = 3.0 / 10, C4 = 4.0 / 5, C5 = 8.0 / 9;
static const double A21 = 1.0 / 5;
static const double A31 = 3.0 / 40, A32 = 9.0 / 40;
static const double A41 = 44.0 / 45, A42 = -56.0 / 15, A43 = 32.0 / 9;
static const double A51 = 19372.0 / 6561, A52 = -25360.0 / 2187, A53 = 64448.0 / 6561,
                    A54 = -212.0 / 729;
static const double A61 = 9017.0 / 3168, A62 = -355.0 / 33, A63 = 46732.0 / 5247,
                    A64 = 49.0 / 176, A65 = -5103.0 / 18656;
static const double B1 = 35.0 / 384, B3 = 500.0 / 1113, B4 = 125.0 / 192,
                    B5 = -2187.0 / 6784, B6 = 11.0 / 84;
static const double E1 = -71.0 / 57600, E3 = 71.0 / 16695, E4 = -71.0 / 1920,
                    E5 = 17253.0 / 339200, E6 = -22.0 / 525, E7 = 1.0 / 40;
static const double P[7][4] = {
    {1.0, -8048581381.0 / 2820520608, 8663915743.0 / 2820520608, -12715105075.0 / 11282082432},
    {0.0, 0.0, 0.0, 0.0},
    {0.0, 131558114200.0 / 32700410799, -68118460800.0 / 10900136933, 87487479700.0 / 32700410799},
    {0.0, -1754552775.0 / 470086768, 14199869525.0 / 1410260304, -10690763975.0 / 1880347072},
    {0.0, 127303824393.0 / 49829197408, -318862633887.0 / 49829197408,
     701980252875.0 / 199316789632},
    {0.0, -282668133.0 / 205662961, 2019193451.0 / 616988883, -1453857185.0 / 822651844},
    {0.0, 40617522.0 / 29380423, -110615467.0 / 29380423, 69997945.0 / 29380423},
};

/* one trial; returns 0 if a stage left the barrier domain */
static int trial(const law_t *L, double t, double z, double f0, double h, double k[8]) {
    double k2, k3, k4, k5, k6, k7, z1;
    if (!rate(L, t + C2 * h, z + h * (A21 * f0), &k2)) return 0;
    if (!rate(L, t + C3 * h, z + h * (A31 * f0 + A32 * k2), &k3)) return 0;
    if (!rate(L, t + C4 * h, z + h * (A41 * f0 + A42 * k2 + A43 * k3), &k4)) return 0;
    if (!rate(L, t + C5 * h, z + h * (A51 * f0 + A52 * k2 + A53 * k3 + A54 * k4), &k5)) return 0;
    if (!rate(L, t + h, z + h * (A61 * f0 + A62 * k2 + A63 * k3 + A64 * k4 + A65 * k5), &k6))
        return 0;
    z1 = z + h * (B1 * f0 + B3 * k3 + B4 * k4 + B5 * k5 + B6 * k6);
    if (!rate(L, t + h, z1, &k7)) return 0;
    k[0] = f0; k[1] = k2; k[2] = k3; k[3] = k4; k[4] = k5; k[5] = k6; k[6] = k7; k[7] = z1;
    return 1;
}

/* one step: out = (h, z1, k7, q1, q2, q3, h_next, rejected); 0 on failure
 * (a fixed trial leaving the barrier domain, or the step size underflowing) */
static int do_step(const law_t *L, double t, double z, double f0, double h, double t_end,
                   double rtol, double atol, int fixed, double out[8]) {
    double k[8], h_next = h;
    long rejected = 0;
    if (fixed) {
        if (!trial(L, t, z, f0, h, k)) return 0;
    } else {
        if (t_end - t < h) h = t_end - t;
        for (;;) {
            if (!(h > 0.0) || rejected > 10000) return 0;
            if (!trial(L, t, z, f0, h, k)) {
                rejected++;
                h *= 0.25;
                continue;
            }
            double err = h * fabs(E1 * f0 + E3 * k[2] + E4 * k[3] + E5 * k[4] + E6 * k[5]
                                  + E7 * k[6]);
            double scale = atol + rtol * fmax(fabs(z), fabs(k[7]));
            double errn = err / scale;
            if (errn <= 1.0) {
                double fac = errn == 0.0 ? 10.0 : fmin(10.0, 0.9 * pow(errn, -0.2));
                h_next = h * fac;
                break;
            }
            rejected++;
            h *= fmax(0.2, 0.9 * pow(errn, -0.2));
        }
    }
    out[0] = h; out[1] = k[7]; out[2] = k[6];
    for (int j = 1; j < 4; j++)
        out[2 + j] = P[0][j] * k[0] + P[2][j] * k[2] + P[3][j] * k[3] + P[4][j] * k[4]
                     + P[5][j] * k[5] + P[6][j] * k[6];
    out[6] = h_next; out[7] = (double)rejected;
    return 1;
}

/* flow.first_crossing's search: the same arithmetic in the same order as
 * flow._py_first_crossing, roots.sign_change and roots.bracketed_root. */
typedef struct {
    double z0, h, q0, q1, q2, q3, zhat, c_eff;
} dense_t;

static double g_of(const dense_t *D, double th) {   /* |z(th) - zhat| - c_eff */
    return fabs(D->z0 + D->h * th * (D->q0 + th * (D->q1 + th * (D->q2 + th * D->q3))) - D->zhat)
           - D->c_eff;
}

static double dz_of(const dense_t *D, double th) {  /* dz/dth over h */
    return D->q0 + th * (2.0 * D->q1 + th * (3.0 * D->q2 + th * 4.0 * D->q3));
}

static double sign_change(const dense_t *D, double a, double b, double df_a, double xtol) {
    for (int i = 0; i < 60; i++) {
        double m = 0.5 * (a + b);
        if (dz_of(D, m) * df_a > 0.0)
            a = m;
        else
            b = m;
        if (b - a <= xtol) break;
    }
    return 0.5 * (a + b);
}

static double bracketed_root(const dense_t *D, double a, double b, double fa, double fb,
                             double ftol, double xtol) {
    int side = 0;
    double fb_true = fb;
    for (int i = 0; i < 80; i++) {
        if (fb_true < ftol || b - a <= xtol) break;
        double c = (a * fb - b * fa) / (fb - fa);
        if (!(a < c && c < b)) c = 0.5 * (a + b);
        double fc = g_of(D, c);
        if (fc >= 0.0) {
            b = c; fb = fc; fb_true = fc;
            if (side == 1) fa *= 0.5;
            side = 1;
        } else {
            a = c; fa = fc;
            if (side == -1) fb *= 0.5;
            side = -1;
        }
    }
    return b;
}

/* the first crossing in step v (t0, h, z0, z1, f0, f1, q0, q1, q2, q3) from t_from:
 * 1 and *hit, or 0 */
static int crossing(const double v[10], double t_from, double zhat, double c_eff, double *hit) {
    double t0 = v[0], h = v[1];
    dense_t D = {v[2], h, v[6], v[7], v[8], v[9], zhat, c_eff};
    double lo = t_from > t0 ? (t_from - t0) / h : 0.0;
    if (lo >= 1.0) return 0;
    double g_hi = fabs(v[3] - zhat) - c_eff;
    double d_hi = D.q0 + 2.0 * D.q1 + 3.0 * D.q2 + 4.0 * D.q3;
    double d_lo = D.q0 + lo * (2.0 * D.q1 + lo * (3.0 * D.q2 + lo * 4.0 * D.q3));
    if (g_hi < 0.0 && d_lo * d_hi > 0.0) return 0;
    double g_lo = g_of(&D, lo);
    if (g_lo >= 0.0) {
        *hit = t0 + lo * h;
        return 1;
    }
    double hi = 1.0;
    if (g_hi < 0.0) {
        if (d_lo * d_hi >= 0.0) return 0;
        hi = sign_change(&D, lo, 1.0, d_lo, 1e-15);
        g_hi = g_of(&D, hi);
        if (g_hi < 0.0) return 0;
    }
    *hit = t0 + h * bracketed_root(&D, lo, hi, g_lo, g_hi, 1e-15 * (fabs(zhat) + c_eff), 1e-15);
    return 1;
}

/* ---- FollowerFlow's state and the methods of it the compiled drivers share
 * (_netc.c: the reference's loop; _corec.c: the agents' cores) ----------------------- */

typedef struct { double t0, h, z0, z1, f0, f1, q0, q1, q2, q3; } step_t;   /* flow.Step */

typedef struct {                    /* FollowerFlow.t, z, f, h_next and its counters */
    double t, z, f, h_next;
    long n_steps, n_rejected;
} flow_t;

/* FollowerFlow.step(t_end): 1 and the step in *S, or 0 where it cannot be taken, or
 * would not move t (FollowerFlow raises StepError(F->t, t_end)); F unchanged then */
static inline int flow_step(const law_t *L, double rtol, double atol, flow_t *F, double t_end,
                     step_t *S) {
    double o[8], t = F->t;
    if (!do_step(L, t, F->z, F->f, F->h_next, t_end, rtol, atol, 0, o)) return 0;
    double t1 = t + o[0];
    if (t_end - t1 <= 1e-12 * fmax(1.0, fabs(t_end))) t1 = t_end;
    if (t1 == t) return 0;                  /* a step too small to move t: no progress */
    F->h_next = o[6];
    F->n_rejected += (long)o[7];
    step_t U = {t, t1 - t, F->z, o[1], F->f, o[2], F->f, o[3], o[4], o[5]};
    *S = U;
    F->t = t1; F->z = o[1]; F->f = o[2];
    F->n_steps++;
    return 1;
}

/* FollowerFlow.land(S, t): the flow's state becomes z(t) and *sub the sub-step [S.t0, t]
 * (sub may be S); 1, or 0 where a step of _land_adaptive cannot be taken (StepError(F->t, t)) */
static inline int flow_land(const law_t *L, double rtol, double atol, flow_t *F, const step_t *S,
                     double t, step_t *sub) {
    F->h_next = S->h;
    if (t >= S->t0 + S->h) {
        F->t = S->t0 + S->h; F->z = S->z1; F->f = S->f1;
        *sub = *S;
        return 1;
    }
    double h = t - S->t0, o[8];
    if (h <= 0.0) {
        F->t = S->t0; F->z = S->z0; F->f = S->f0;
        step_t Z = {S->t0, 0.0, S->z0, S->z0, S->f0, S->f0, S->f0, 0.0, 0.0, 0.0};
        *sub = Z;
        return 1;
    }
    if (do_step(L, S->t0, S->z0, S->f0, h, t, rtol, atol, 1, o)) {
        step_t U = {S->t0, h, S->z0, o[1], S->f0, o[2], S->f0, o[3], o[4], o[5]};
        *sub = U;
    } else {                                   /* FollowerFlow._land_adaptive */
        double saved = F->h_next;
        step_t T;
        F->t = S->t0; F->z = S->z0; F->f = S->f0;
        F->h_next = t - S->t0;
        while (F->t < t)
            if (!flow_step(L, rtol, atol, F, t, &T)) return 0;
        F->h_next = saved;
        double lam = (t - S->t0) / S->h;
        step_t U = {S->t0, t - S->t0, S->z0, F->z, S->f0, F->f, S->q0, lam * S->q1,
                    lam * lam * S->q2, lam * lam * lam * S->q3};
        *sub = U;
    }
    F->t = t; F->z = sub->z1; F->f = sub->f1;
    return 1;
}

/* FollowerFlow.reset(t, z, r, s) with its stiffness: 1, or 0 outside the barrier domain
 * (FollowerFlow raises BarrierError(xi)); *xi = ehat / varrho at t, either way */
static inline int flow_reset(law_t *L, flow_t *F, double t, double z, double r, double s,
                             double *xi) {
    F->t = t; F->z = z; L->r = r; L->s_seg = s; L->t_seg = t;
    double vr = L->a * exp(-L->decay * t) + L->rinf + L->s_seg * exp(-L->theta * (t - L->t_seg));
    double x = *xi = (L->hh * z - L->r) / vr;           /* flow.ehat(z) / flow.varrho(t) */
    if (!rate(L, t, z, &F->f)) return 0;
    double w = 1.0 - x * x;                             /* FollowerFlow.stiffness */
    double k = L->gain * L->hh / (vr * vr) * (1.0 + 2.0 * x * atanh(x)) / (w * w);
    double h0 = k > 0.0 ? 0.1 / k : INFINITY;
    if (F->h_next <= 0.0 || h0 < F->h_next) F->h_next = h0;
    return 1;
}

/* node.held_input: sum(w * held[q] for q in weights), as this interpreter's sum() adds */
static inline double held_sum(const double *w, const double *held, int n) {
#if PY_VERSION_HEX >= 0x030C0000
    /* Python 3.12's sum() of floats: Neumaier's compensated summation */
    if (n == 0) return 0.0;
    double s = 0.0 + w[0] * held[0], c = 0.0;
    for (int j = 1; j < n; j++) {
        double x = w[j] * held[j], t = s + x;
        if (fabs(s) >= fabs(x)) c += (s - t) + x; else c += (x - t) + s;
        s = t;
    }
    if (c != 0.0 && isfinite(c)) s += c;
    return s;
#else
    double s = 0.0;
    for (int j = 0; j < n; j++) s += w[j] * held[j];
    return s;
#endif
}

#endif
