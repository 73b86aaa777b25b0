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
 * telemetry(...): FollowerCore.telemetry_rows' loop while nothing fires;
 * leader_crossing(...): leader.next_crossing's search (below).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#include "_flow_kernel.h"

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

/* first_crossing(step, t_from, zhat, c_eff) -> float or None
 * step: the Step tuple (t0, h, z0, z1, f0, f1, q0, q1, q2, q3). */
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
        double t1 = t + o[0];
        if (t_end - t1 <= snap) t1 = t_end;
        if (t1 == t) {                      /* a step too small to move t (FollowerFlow.step) */
            failed = 1;
            break;
        }
        h_next = o[6];
        n_rejected += (long)o[7];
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

/* ---- the leader's crossing search: leader._py_next_crossing, compiled ----------------
 * leader_crossing(ops, values, scalar, max_rate, t_from, zhat, c_eff, t_end) -> float or None
 * z_0 is the trajectory's program (leader._program: postfix operations, one byte each, and
 * the numbers they push), evaluated operation for operation as its scalar function does;
 * where that function would raise and take numpy's path (a division by zero, a math
 * function of a non-finite value or with a non-finite result) the point is handed back to
 * ``scalar`` itself, so every value is the scalar function's. */
enum { OP_T, OP_NUMBER, OP_NEG, OP_ADD, OP_SUB, OP_MUL, OP_DIV, OP_POW, OP_SIN, OP_COS,
       OP_TAN, OP_EXP, OP_LOG, OP_SQRT, OP_TANH, OP_ATAN, OP_ABS, OP_MIN, OP_MAX, OP_COUNT };

typedef struct {
    const unsigned char *ops;
    Py_ssize_t n;
    const double *values;
    double *stack;
    PyObject *scalar;
    int failed;          /* a Python error is set: the search stops */
} program_t;

/* 1 and z_0(t) in *out, or 0 where the scalar function would raise */
static int run_program(const program_t *P, double t, double *out) {
    double *sp = P->stack;
    const double *val = P->values;
    for (Py_ssize_t k = 0; k < P->n; k++) {
        unsigned char op = P->ops[k];
        double x, y, r;
        switch (op) {
        case OP_T: *sp++ = t; continue;
        case OP_NUMBER: *sp++ = *val++; continue;
        case OP_NEG: sp[-1] = -sp[-1]; continue;
        case OP_ABS: sp[-1] = fabs(sp[-1]); continue;
        case OP_ADD: sp--; sp[-1] = sp[-1] + sp[0]; continue;
        case OP_SUB: sp--; sp[-1] = sp[-1] - sp[0]; continue;
        case OP_MUL: sp--; sp[-1] = sp[-1] * sp[0]; continue;
        case OP_DIV:                                  /* ZeroDivisionError in Python */
            sp--;
            if (sp[0] == 0.0) return 0;
            sp[-1] = sp[-1] / sp[0];
            continue;
        case OP_MIN:                                  /* leader._min, _max */
            sp--; x = sp[-1]; y = sp[0];
            sp[-1] = x <= y ? x : (y < x ? y : Py_NAN);
            continue;
        case OP_MAX:
            sp--; x = sp[-1]; y = sp[0];
            sp[-1] = x >= y ? x : (y > x ? y : Py_NAN);
            continue;
        case OP_POW:                                  /* math.pow of finite values: libm's */
            sp--; x = sp[-1]; y = sp[0];
            if (!isfinite(x) || !isfinite(y)) return 0;
            r = pow(x, y);
            break;
        default:                                      /* math.<name> of a finite value */
            x = sp[-1];
            if (!isfinite(x)) return 0;
            switch (op) {
            case OP_SIN: r = sin(x); break;
            case OP_COS: r = cos(x); break;
            case OP_TAN: r = tan(x); break;
            case OP_EXP: r = exp(x); break;
            case OP_LOG: if (!(x > 0.0)) return 0; r = log(x); break;
            case OP_SQRT: r = sqrt(x); break;
            case OP_TANH: r = tanh(x); break;
            default: r = atan(x); break;               /* OP_ATAN (checked at the call) */
            }
        }
        if (!isfinite(r)) return 0;
        sp[-1] = r;
    }
    *out = sp[-1];
    return 1;
}

static double z0_at(program_t *P, double t) {
    double z;
    if (run_program(P, t, &z)) return z;
    PyObject *arg = PyFloat_FromDouble(t);
    if (arg == NULL) { P->failed = 1; return 0.0; }
    PyObject *res = PyObject_CallOneArg(P->scalar, arg);
    Py_DECREF(arg);
    if (res == NULL) { P->failed = 1; return 0.0; }
    z = PyFloat_AsDouble(res);
    Py_DECREF(res);
    if (z == -1.0 && PyErr_Occurred()) P->failed = 1;
    return z;
}

static inline double py_min(double a, double b) { return b < a ? b : a; }   /* min(a, b) */
static inline double py_max(double a, double b) { return b > a ? b : a; }   /* max(a, b) */

static double py_ulp(double x) {                  /* math.ulp */
    if (isnan(x)) return x;
    x = fabs(x);
    if (isinf(x)) return x;
    double x2 = nextafter(x, Py_HUGE_VAL);
    if (isinf(x2)) return x - nextafter(x, -Py_HUGE_VAL);
    return x2 - x;
}

typedef struct { program_t *P; double zhat, delta, t_end, c_eff; } search_t;

static double lg_of(search_t *S, double t) { return fabs(z0_at(S->P, t) - S->zhat); }

static double d_of(search_t *S, double t) {
    double hi = z0_at(S->P, py_min(t + S->delta, S->t_end));
    return hi - z0_at(S->P, py_max(t - S->delta, 0.0));
}

/* roots.sign_change of d_of */
static double sign_change_d(search_t *S, double a, double b, double df_a, double xtol) {
    for (int k = 0; k < 60 && !S->P->failed; k++) {
        double m = 0.5 * (a + b);
        if (d_of(S, m) * df_a > 0.0) a = m;
        else b = m;
        if (b - a <= xtol) break;
    }
    return 0.5 * (a + b);
}

/* roots.bracketed_root of lg_of - c_eff; 0 with ZeroDivisionError set where Python raises */
static int root_g(search_t *S, double a, double b, double fa, double fb, double ftol,
                  double xtol, double *out) {
    int side = 0;
    double fb_true = fb;
    for (int k = 0; k < 80; k++) {
        if (fb_true < ftol || b - a <= xtol) break;
        if (fb - fa == 0.0) {
            PyErr_SetString(PyExc_ZeroDivisionError, "float division by zero");
            return 0;
        }
        double c = (a * fb - b * fa) / (fb - fa);
        if (!(a < c && c < b)) c = 0.5 * (a + b);
        double fc = lg_of(S, c) - S->c_eff;
        if (S->P->failed) return 0;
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
    *out = b;
    return 1;
}

static PyObject *leader_crossing(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 8 || !PyBytes_Check(args[0]) || !PyBytes_Check(args[1])
            || !PyCallable_Check(args[2])) {
        PyErr_SetString(PyExc_TypeError, "leader_crossing(ops: bytes, values: bytes, scalar, "
                                         "max_rate, t_from, zhat, c_eff, t_end)");
        return NULL;
    }
    double x[5];
    for (int k = 0; k < 5; k++) {
        x[k] = PyFloat_AsDouble(args[3 + k]);
        if (x[k] == -1.0 && PyErr_Occurred()) return NULL;
    }
    double v = x[0], t_from = x[1], zhat = x[2], c_eff = x[3], t_end = x[4];
    program_t P = {(const unsigned char *)PyBytes_AS_STRING(args[0]), PyBytes_GET_SIZE(args[0]),
                   (const double *)PyBytes_AS_STRING(args[1]), NULL, args[2], 0};
    /* the program checked: known operations, a stack that never runs dry and ends with
     * one value, one number for each push */
    Py_ssize_t depth = 0, numbers = 0;
    for (Py_ssize_t k = 0; k < P.n; k++) {
        unsigned char op = P.ops[k];
        int pops = op >= OP_COUNT ? -1 : (op == OP_T || op == OP_NUMBER) ? 0
                   : (op >= OP_ADD && op <= OP_POW) || op == OP_MIN || op == OP_MAX ? 2 : 1;
        if (pops < 0 || depth < pops) { depth = -1; break; }
        numbers += op == OP_NUMBER;
        depth += 1 - pops;
    }
    if (depth != 1 || numbers * (Py_ssize_t)sizeof(double) != PyBytes_GET_SIZE(args[1])) {
        PyErr_SetString(PyExc_ValueError, "leader_crossing: not a trajectory's program");
        return NULL;
    }
    if (v <= 0.0) Py_RETURN_NONE;         /* a constant leader never drifts from its sample */
    double small[64];
    P.stack = P.n <= 64 ? small : PyMem_Malloc(sizeof(double) * (size_t)P.n);
    if (P.stack == NULL) return PyErr_NoMemory();
    double span = py_max(1.0, fabs(t_end));
    search_t S = {&P, zhat, 1e-6 * span, t_end, c_eff};
    double width = py_max(0.25 * c_eff / v, 4.0 * py_ulp(span));
    PyObject *res = NULL;
    double a = t_from, da = d_of(&S, a);
    int found = 0;
    double hit_t = 0.0;
    while (!P.failed && a < t_end) {
        double b = py_min(a + width, t_end);
        double db = d_of(&S, b);
        double hit = b, g_hit = lg_of(&S, b);
        if (g_hit < c_eff && da * db < 0.0) {          /* an extremum of z_0 inside */
            hit = sign_change_d(&S, a, b, da, 1e-13 * span);
            g_hit = lg_of(&S, hit);
        }
        if (P.failed) break;
        if (g_hit >= c_eff) {
            double fa = lg_of(&S, a) - c_eff;
            if (P.failed) break;
            if (root_g(&S, a, hit, fa, g_hit - c_eff, 1e-16 * (c_eff + 1.0),
                       1e-15 * py_max(1.0, fabs(hit)), &hit_t))
                found = 1;
            else
                P.failed = 1;
            break;
        }
        a = b;
        da = db;
    }
    if (!P.failed) {
        if (found) res = PyFloat_FromDouble(hit_t);
        else { Py_INCREF(Py_None); res = Py_None; }
    }
    if (P.stack != small) PyMem_Free(P.stack);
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
    {"leader_crossing", (PyCFunction)(void (*)(void))leader_crossing, METH_FASTCALL,
     "leader.next_crossing's search on the trajectory's program."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_flowc", NULL, -1, methods};

PyMODINIT_FUNC PyInit__flowc(void) { return PyModule_Create(&module); }
