/* The Dormand-Prince 5(4) step of flow.py and its trigger search, compiled:
 * the hot loop of every mode. It computes exactly what FollowerFlow._py_step computes (same
 * tableau, same controller, same operation order where it matters) and is
 * tested against it; flow.py falls back to the Python version when this
 * module is not built.
 *
 * step(t, z, f0, h, t_end, rtol, atol, fixed,
 *      a, rho_inf, decay, theta, gain, hh, r, s_seg, t_seg)
 *   -> (h, z1, k7, q1, q2, q3, h_next, rejected)
 * fixed != 0: one trial of size h, no error control (raises ArithmeticError
 * if a stage leaves the barrier domain).
 * advance(...): FollowerFlow.advance's loop (steps and trigger search) in one call;
 * fill(...): trace.grid_filler's dense output on the metric grid;
 * telemetry(...): FollowerCore.telemetry_rows' loop while nothing fires.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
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

static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    double v[17];
    if (nargs != 17) {
        PyErr_SetString(PyExc_TypeError, "step() takes 17 arguments");
        return NULL;
    }
    for (int i = 0; i < 17; i++) {
        v[i] = PyFloat_AsDouble(args[i]);
        if (v[i] == -1.0 && PyErr_Occurred()) return NULL;
    }
    law_t L = {v[8], v[9], v[10], v[11], v[12], v[13], v[14], v[15], v[16]};
    double o[8];
    if (!do_step(&L, v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7] != 0.0, o)) {
        PyErr_SetString(PyExc_ArithmeticError, v[7] != 0.0 ? "sub-step left the barrier domain"
                                                           : "step size underflow");
        return NULL;
    }
    return Py_BuildValue("(dddddddl)", o[0], o[1], o[2], o[3], o[4], o[5], o[6], (long)o[7]);
}

/* flow.first_crossing, compiled: the same arithmetic in the same order as
 * flow._py_first_crossing, roots.sign_change and roots.bracketed_root.
 *
 * first_crossing(step, t_from, zhat, c_eff) -> float or None
 * step: the Step tuple (t0, h, z0, z1, f0, f1, q0, q1, q2, q3). */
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

static PyObject *first_crossing(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4 || !PyTuple_Check(args[0]) || PyTuple_GET_SIZE(args[0]) != 10) {
        PyErr_SetString(PyExc_TypeError, "first_crossing(step, t_from, zhat, c_eff)");
        return NULL;
    }
    double v[10];
    for (int i = 0; i < 10; i++) {
        v[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(args[0], i));
        if (v[i] == -1.0 && PyErr_Occurred()) return NULL;
    }
    double t_from = PyFloat_AsDouble(args[1]), zhat = PyFloat_AsDouble(args[2]),
           c_eff = PyFloat_AsDouble(args[3]);
    if (PyErr_Occurred()) return NULL;
    double hit;
    if (!crossing(v, t_from, zhat, c_eff, &hit)) Py_RETURN_NONE;
    return PyFloat_FromDouble(hit);
}

/* FollowerFlow.advance, compiled: search_step (one FollowerFlow.step towards t_end,
 * then first_crossing) repeated while t < t_stop and t < t_end, until a crossing.
 *
 * advance(t, z, f0, h_next, t_end, t_stop, rtol, atol,
 *         a, rho_inf, decay, theta, gain, hh, r, s_seg, t_seg,
 *         t_from, zhat, c_eff, step_type, steps)
 *   -> (hit or None, t, z, f, h_next, n_steps, n_rejected, failed)
 * Every step is appended to the list ``steps`` as a step_type (flow.Step);
 * failed: the step from the returned t could not be taken (FollowerFlow raises
 * StepError). */
static PyObject *advance(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    double v[20];
    if (nargs != 22 || !PyType_Check(args[20]) || !PyList_Check(args[21])) {
        PyErr_SetString(PyExc_TypeError, "advance() takes 20 floats, the Step type and a list");
        return NULL;
    }
    for (int i = 0; i < 20; i++) {
        v[i] = PyFloat_AsDouble(args[i]);
        if (v[i] == -1.0 && PyErr_Occurred()) return NULL;
    }
    PyTypeObject *type = (PyTypeObject *)args[20];
    PyObject *steps = args[21];
    double t = v[0], z = v[1], f0 = v[2], h_next = v[3], t_end = v[4], t_stop = v[5];
    double rtol = v[6], atol = v[7], t_from = v[17], zhat = v[18], c_eff = v[19];
    law_t L = {v[8], v[9], v[10], v[11], v[12], v[13], v[14], v[15], v[16]};
    long n_steps = 0, n_rejected = 0;
    int failed = 0, found = 0;
    double hit = 0.0, o[8], snap = 1e-12 * fmax(1.0, fabs(t_end));
    while (t < t_stop && t < t_end) {
        if (!do_step(&L, t, z, f0, h_next, t_end, rtol, atol, 0, o)) {
            failed = 1;
            break;
        }
        h_next = o[6];
        n_rejected += (long)o[7];
        double t1 = t + o[0];
        if (t_end - t1 <= snap) t1 = t_end;
        double sv[10] = {t, t1 - t, z, o[1], f0, o[2], f0, o[3], o[4], o[5]};
        PyObject *st = type->tp_alloc(type, 10);
        if (st == NULL) return NULL;
        for (int i = 0; i < 10; i++) {
            PyObject *x = PyFloat_FromDouble(sv[i]);
            if (x == NULL) {
                Py_DECREF(st);
                return NULL;
            }
            PyTuple_SET_ITEM(st, i, x);
        }
        int bad = PyList_Append(steps, st);
        Py_DECREF(st);
        if (bad) return NULL;
        t = t1; z = o[1]; f0 = o[2];
        n_steps++;
        if (crossing(sv, t_from, zhat, c_eff, &hit)) {
            found = 1;
            break;
        }
    }
    PyObject *h = found ? PyFloat_FromDouble(hit) : Py_NewRef(Py_None);
    if (h == NULL) return NULL;
    return Py_BuildValue("(Nddddlli)", h, t, z, f0, h_next, n_steps, n_rejected, failed);
}

/* trace.grid_filler's fill, compiled: the same arithmetic as trace.dense_states.
 *
 * fill(z, t, row, g, steps, k, end) -> g'
 * z: C-contiguous (N, T) float64 array, t: the (T,) grid; for each of the first
 * k steps of the list ``steps`` (flow.Step tuples) in turn, writes z[row, j] for
 * j = g, g + 1, ... while t[j] is before the next step's t0 (``end`` after the
 * k-th) from that step's dense output (th clipped to [0, 1]); returns the first
 * j not written. */
static PyObject *fill(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 7 || !PyList_Check(args[4])) {
        PyErr_SetString(PyExc_TypeError, "fill(z, t, row, g, steps, k, end)");
        return NULL;
    }
    Py_ssize_t row = PyLong_AsSsize_t(args[2]), g = PyLong_AsSsize_t(args[3]);
    Py_ssize_t k = PyLong_AsSsize_t(args[5]);
    double end = PyFloat_AsDouble(args[6]);
    if (PyErr_Occurred()) return NULL;
    PyObject *steps = args[4];
    if (k < 0 || k > PyList_GET_SIZE(steps)) {
        PyErr_SetString(PyExc_IndexError, "fill: k outside the list of steps");
        return NULL;
    }
    Py_buffer zb, tb;
    if (PyObject_GetBuffer(args[0], &zb, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) return NULL;
    if (PyObject_GetBuffer(args[1], &tb, PyBUF_C_CONTIGUOUS) < 0) {
        PyBuffer_Release(&zb);
        return NULL;
    }
    Py_ssize_t size = tb.len / (Py_ssize_t)sizeof(double);
    if (row < 0 || g < 0 || (row + 1) * size * (Py_ssize_t)sizeof(double) > zb.len) {
        PyBuffer_Release(&zb);
        PyBuffer_Release(&tb);
        PyErr_SetString(PyExc_IndexError, "fill: row outside the grid array");
        return NULL;
    }
    const double *t = (const double *)tb.buf;
    double *out = (double *)zb.buf + row * size;
    double v[10], next_t0 = 0.0;
    int ok = 1;
    for (Py_ssize_t n = 0; n < k && ok; n++) {
        PyObject *st = PyList_GET_ITEM(steps, n);
        if (!PyTuple_Check(st) || PyTuple_GET_SIZE(st) != 10) {
            PyErr_SetString(PyExc_TypeError, "fill: a step is not a 10-tuple");
            ok = 0;
            break;
        }
        for (int i = 0; i < 10; i++) v[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(st, i));
        double stop = end;
        if (n + 1 < k) {
            PyObject *nx = PyList_GET_ITEM(steps, n + 1);
            if (!PyTuple_Check(nx) || PyTuple_GET_SIZE(nx) != 10) {
                PyErr_SetString(PyExc_TypeError, "fill: a step is not a 10-tuple");
                ok = 0;
                break;
            }
            next_t0 = PyFloat_AsDouble(PyTuple_GET_ITEM(nx, 0));
            stop = next_t0;
        }
        if (PyErr_Occurred()) {
            ok = 0;
            break;
        }
        double t0 = v[0], h = v[1], z0 = v[2], q0 = v[6], q1 = v[7], q2 = v[8], q3 = v[9];
        double hh = h > 0.0 ? h : 1.0;
        while (g < size && t[g] < stop) {
            double th = (t[g] - t0) / hh;
            if (th < 0.0) th = 0.0;
            if (th > 1.0) th = 1.0;
            out[g] = z0 + h * th * (q0 + th * (q1 + th * (q2 + th * q3)));
            g++;
        }
    }
    PyBuffer_Release(&zb);
    PyBuffer_Release(&tb);
    if (!ok) return NULL;
    return PyLong_FromSsize_t(g);
}

/* telemetry(steps, lo, bound, ts, i, t_core, flow_t, deadline, zhat, lag,
 *           a, rho_inf, decay, theta, gain, hh, r, s_seg, t_seg) -> (i', lo', t_core', rows)
 * FollowerCore.telemetry_rows' loop over the instants ts[i], ts[i + 1], ... (a list of
 * floats) for as long as nothing fires (deadline > t) and the state is in the stored
 * look-ahead steps (t < flow_t): per instant, advance(t)'s forgetting (steps[lo] is
 * forgotten while lo < bound and its t1 <= t, where t > t_core), then the first step
 * from lo holding t, its dense output z, and rho_i, s_i, ehat_i, u_i as the Python loop
 * computes them, in the same operations (eq:rho, eq:s_flow, eq:consensus_dynamics).
 * rows: bytes of 8 doubles (t, z, zhat, ehat, s, rho, u, lag) per instant done; i' the
 * first instant not done (left to the Python loop), lo' the steps to forget. */
static PyObject *telemetry(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 19 || !PyList_Check(args[0]) || !PyList_Check(args[3])) {
        PyErr_SetString(PyExc_TypeError, "telemetry(steps, lo, bound, ts, i, t_core, flow_t, "
                                         "deadline, zhat, lag, a, rho_inf, decay, theta, gain, "
                                         "hh, r, s_seg, t_seg)");
        return NULL;
    }
    PyObject *steps = args[0], *ts = args[3];
    Py_ssize_t lo = PyLong_AsSsize_t(args[1]), bound = PyLong_AsSsize_t(args[2]);
    Py_ssize_t i = PyLong_AsSsize_t(args[4]);
    double c[14];
    for (int j = 0; j < 14; j++) c[j] = PyFloat_AsDouble(args[5 + j]);
    if (PyErr_Occurred()) return NULL;
    double t_core = c[0], flow_t = c[1], deadline = c[2], zhat = c[3], lag = c[4];
    double a = c[5], rinf = c[6], decay = c[7], theta = c[8], gain = c[9], hh = c[10],
           r = c[11], s_seg = c[12], t_seg = c[13];
    Py_ssize_t L = PyList_GET_SIZE(steps), n = PyList_GET_SIZE(ts);
    if (lo < 0 || bound > L || i < 0 || i > n) {
        PyErr_SetString(PyExc_IndexError, "telemetry: lo, bound or i outside the lists");
        return NULL;
    }
    double *out = PyMem_Malloc(sizeof(double) * 8 * (size_t)(n - i + 1));
    if (out == NULL) return PyErr_NoMemory();
    Py_ssize_t m = 0;
    int ok = 1;
    for (; i < n; i++) {
        double t = PyFloat_AsDouble(PyList_GET_ITEM(ts, i));
        if (t == -1.0 && PyErr_Occurred()) {
            ok = 0;
            break;
        }
        if (!(deadline > t) || !(t < flow_t) || L == 0) break;
        double v[10];
        if (t > t_core) {                            /* advance(t): FollowerCore._forget */
            t_core = t;
            while (lo < bound) {
                PyObject *st = PyList_GET_ITEM(steps, lo);
                if (!PyTuple_Check(st) || PyTuple_GET_SIZE(st) != 10) goto not_a_step;
                double t0 = PyFloat_AsDouble(PyTuple_GET_ITEM(st, 0));
                double h = PyFloat_AsDouble(PyTuple_GET_ITEM(st, 1));
                if (!(t0 + h <= t)) break;
                lo++;
            }
        }
        Py_ssize_t k = lo;                           /* state(t): the first step holding t */
        for (; k < L; k++) {
            PyObject *st = PyList_GET_ITEM(steps, k);
            if (!PyTuple_Check(st) || PyTuple_GET_SIZE(st) != 10) goto not_a_step;
            for (int j = 0; j < 10; j++) v[j] = PyFloat_AsDouble(PyTuple_GET_ITEM(st, j));
            if (v[0] <= t && t <= v[0] + v[1]) break;
        }
        if (PyErr_Occurred()) {
            ok = 0;
            break;
        }
        if (k == L) break;                           /* none: the Python loop says so */
        double t0 = v[0], h = v[1], z0 = v[2], q0 = v[6], q1 = v[7], q2 = v[8], q3 = v[9];
        double th = (t - t0) / h;                    /* Step.z_at */
        double z = z0 + h * th * (q0 + th * (q1 + th * (q2 + th * q3)));
        double rho_i = a * exp(-decay * t) + rinf;
        double s = s_seg * exp(-theta * (t - t_seg));
        double ehat = hh * z - r;
        double vr = rho_i + s, u;
        if (fabs(ehat) < vr) {
            double xi = ehat / vr;
            if (!(xi > -1.0 && xi < 1.0)) break;    /* math.atanh would refuse it: Python */
            u = -(gain / vr) * (atanh(xi) / (1.0 - xi * xi));
        } else {
            u = Py_NAN;
        }
        double *row = out + 8 * m++;
        row[0] = t; row[1] = z; row[2] = zhat; row[3] = ehat;
        row[4] = s; row[5] = rho_i; row[6] = u; row[7] = lag;
        continue;
    not_a_step:
        PyErr_SetString(PyExc_TypeError, "telemetry: a step is not a 10-tuple");
        ok = 0;
        break;
    }
    PyObject *res = NULL;
    if (ok) {
        PyObject *rows = PyBytes_FromStringAndSize((const char *)out, (Py_ssize_t)(sizeof(double) * 8 * m));
        if (rows != NULL) res = Py_BuildValue("(nndN)", i, lo, t_core, rows);
    }
    PyMem_Free(out);
    return res;
}

static PyMethodDef methods[] = {
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL, "One Dormand-Prince 5(4) step."},
    {"first_crossing", (PyCFunction)(void (*)(void))first_crossing, METH_FASTCALL,
     "The first trigger crossing in a step's dense output, or None."},
    {"advance", (PyCFunction)(void (*)(void))advance, METH_FASTCALL,
     "Steps with the trigger search until a crossing or t_stop."},
    {"fill", (PyCFunction)(void (*)(void))fill, METH_FASTCALL,
     "A step's dense output on the metric grid."},
    {"telemetry", (PyCFunction)(void (*)(void))telemetry, METH_FASTCALL,
     "FollowerCore.telemetry_rows' loop while nothing fires."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_flowc", NULL, -1, methods};

PyMODINIT_FUNC PyInit__flowc(void) { return PyModule_Create(&module); }
