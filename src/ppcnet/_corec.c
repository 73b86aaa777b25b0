/* node.FollowerCore's per-event methods, compiled (issue 10): the agent's core in
 * every driver (the virtual clock, the wall clock, the process fleet), where the
 * Python methods cost most of a run. node.py stays the definition: this is a
 * transcription of FollowerCore.next_deadline, advance, receive, state and
 * telemetry_rows, with FollowerFlow's step, advance, land, reset and
 * stiffness, the same arithmetic in the same order, tested bit for bit against
 * the Python core (tests/crosscheck/test_core_compiled.py). node_compiled.py
 * subclasses the type (CompiledFollowerCore) and builds it from a FollowerCore
 * at its start, so construction, rejoin (FollowerCore.resume) and the barrier
 * recovery (restart's fault path, a call back into Python) are the Python's.
 *
 * The look-ahead steps are the Python list ``_steps`` as buf[lo:hi]; ``scan`` is
 * an index into that list, as FollowerCore._scan is.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "_flow_kernel.h"

typedef struct {
    PyObject_HEAD
    law_t L;                        /* the flow's constants and segment (FollowerFlow._k) */
    double rtol, atol, horizon, lookahead, c_eff, delta;
    flow_t F;                       /* FollowerFlow.t, z, f, h_next, n_steps, n_rejected */
    double t, zhat, search_from, deadline;
    int has_deadline, exact;        /* _deadline is not None; _exact */
    long long node;
    long long seq;
    step_t *buf;
    Py_ssize_t lo, hi, cap, scan;
    int n_in;
    long long *in_id;
    double *w, *held;
    unsigned long long *held_seq;
    char *seq_known;                /* held_seq[q] is not None */
    /* the last aggregate update (apply_samples' Update) */
    int has_last, u_n, u_m;
    unsigned long long max_m;       /* node.MAX_SEQUENCE_STEPS, when the core was made */
    double u_t, u_eb, u_ea, u_sb, u_sa;
    long long *u_senders, *new_senders;     /* the last update's; the batch being applied */
    unsigned long long *u_seqs, *new_seqs;
    PyObject *bcast_type, *step_error, *barrier_error;
} Core;

/* ---- errors ----------------------------------------------------------------------------- */

static void raise_with(PyObject *type, PyObject *args) {
    if (args == NULL) return;
    PyObject *e = PyObject_Call(type, args, NULL);
    Py_DECREF(args);
    if (e != NULL) {
        PyErr_SetObject(type, e);
        Py_DECREF(e);
    }
}

static void step_error(Core *C, double t, double t_end) {     /* flow.StepError(t, t_end) */
    raise_with(C->step_error, Py_BuildValue("(dd)", t, t_end));
}

/* ---- the flow (FollowerFlow) -------------------------------------------------------------- */

static int push_step(Core *C, const step_t *S) {
    if (C->hi == C->cap) {
        if (C->lo > 0) {
            memmove(C->buf, C->buf + C->lo, sizeof(step_t) * (size_t)(C->hi - C->lo));
            C->hi -= C->lo;
            C->lo = 0;
        } else {
            Py_ssize_t cap = C->cap ? 2 * C->cap : 16;
            step_t *b = PyMem_Realloc(C->buf, sizeof(step_t) * (size_t)cap);
            if (b == NULL) {
                PyErr_NoMemory();
                return -1;
            }
            C->buf = b;
            C->cap = cap;
        }
    }
    C->buf[C->hi++] = *S;
    return 0;
}

/* FollowerFlow.step(t_end) (_flow_kernel.h), StepError raised: 0, or -1 */
static int step(Core *C, double t_end, step_t *S) {
    if (flow_step(&C->L, C->rtol, C->atol, &C->F, t_end, S)) return 0;
    step_error(C, C->F.t, t_end);
    return -1;
}

/* FollowerFlow.land(S, t) (_flow_kernel.h), StepError raised: 0, or -1 */
static int land(Core *C, const step_t *S, double t, step_t *sub) {
    if (flow_land(&C->L, C->rtol, C->atol, &C->F, S, t, sub)) return 0;
    step_error(C, C->F.t, t);
    return -1;
}

/* FollowerFlow.advance(steps, t_stop, t_end, t_from, zhat, c_eff), the compiled path:
 * 1 and *hit, 0 without a crossing, -1 (StepError) */
static int flow_advance(Core *C, double t_stop, double t_end, double t_from, double *hit) {
    step_t S;
    while (C->F.t < t_stop && C->F.t < t_end) {
        if (step(C, t_end, &S) || push_step(C, &S)) return -1;
        if (crossing((const double *)&S, t_from, C->zhat, C->c_eff, hit)) return 1;
    }
    return 0;
}

/* node.restart(flow, node, t, z, r, s, "reception", faults): the s the flow runs with,
 * or NAN with an exception. A broken barrier (or one within round-off, where the first
 * step cannot move t) calls self._fault(t, z, r, s, xi) (the Python recovery: a
 * BarrierFault recorded, s raised) and restarts with its s. */
static double restart(Core *C, double t, double z, double r, double s) {
    double xi, h_next = C->F.h_next;
    if (flow_reset(&C->L, &C->F, t, z, r, s, &xi)) {
        if (t + C->F.h_next != t) return s;
        /* within round-off of the barrier (xi as flow_reset found it): no step can move t
         * (node.restart) */
        C->F.h_next = h_next;                           /* sized anew for s_raised */
    }
    PyObject *res = PyObject_CallMethod((PyObject *)C, "_fault", "ddddd", t, z, r, s, xi);
    if (res == NULL) return NAN;
    double raised = PyFloat_AsDouble(res);
    Py_DECREF(res);
    if (raised == -1.0 && PyErr_Occurred()) return NAN;
    if (!flow_reset(&C->L, &C->F, t, z, r, raised, &xi)) {
        raise_with(C->barrier_error, Py_BuildValue("(d)", xi));
        return NAN;
    }
    return raised;
}

/* ---- FollowerCore ------------------------------------------------------------------------- */

/* FollowerCore._find_trigger: 0 with C->deadline, C->exact set, or -1 */
static int find_trigger(Core *C) {
    double hit;
    Py_ssize_t n = C->hi - C->lo;
    while (C->scan < n) {
        if (crossing((const double *)&C->buf[C->lo + C->scan], C->search_from, C->zhat,
                     C->c_eff, &hit)) {
            C->deadline = hit; C->exact = 1;
            return 0;
        }
        C->scan++;
    }
    double stop = C->F.t + C->lookahead;
    if (C->F.t < C->horizon) {
        int found = flow_advance(C, stop > C->F.t ? stop : nextafter(C->F.t, INFINITY), C->horizon,
                                 C->search_from, &hit);
        if (found < 0) return -1;
        n = C->hi - C->lo;
        if (found) {
            C->scan = n - 1;
            C->deadline = hit; C->exact = 1;
            return 0;
        }
        C->scan = n;
        if (C->F.t >= stop) {
            C->deadline = C->F.t; C->exact = 0;
            return 0;
        }
    }
    C->deadline = INFINITY; C->exact = 1;
    return 0;
}

static int next_deadline(Core *C, double *d) {
    if (!C->has_deadline) {
        if (find_trigger(C)) return -1;
        C->has_deadline = 1;
    }
    *d = C->deadline;
    return 0;
}

/* FollowerCore._forget */
static void forget(Core *C, double now) {
    Py_ssize_t len = C->hi - C->lo, n = len - 1 < C->scan ? len - 1 : C->scan;
    if (n > 0) {
        const step_t *steps = C->buf + C->lo;
        if (steps[0].t0 + steps[0].h <= now) {
            Py_ssize_t k = 1;
            while (k < n) {
                if (steps[k].t0 + steps[k].h > now) break;
                k++;
            }
            C->lo += k;
            C->scan -= k;
        }
    }
}

static int append_broadcast(Core *C, PyObject **out, double t) {
    if (*out == NULL && (*out = PyList_New(0)) == NULL) return -1;
    PyObject *args[4];
    args[0] = PyFloat_FromDouble(t);
    args[1] = PyLong_FromLongLong(C->node);
    args[2] = PyFloat_FromDouble(C->zhat);
    args[3] = PyLong_FromLongLong(C->seq);
    PyObject *b = NULL;
    if (args[0] && args[1] && args[2] && args[3])
        b = PyObject_Vectorcall(C->bcast_type, args, 4, NULL);
    for (int j = 0; j < 4; j++) Py_XDECREF(args[j]);
    if (b == NULL) return -1;
    int bad = PyList_Append(*out, b);
    Py_DECREF(b);
    return bad;
}

/* FollowerCore.advance(now): its broadcasts appended to *out (made when there is one) */
static int core_advance(Core *C, double now, PyObject **out) {
    if (!C->has_deadline || C->deadline <= now) {
        double d;
        for (;;) {
            if (next_deadline(C, &d)) return -1;
            if (!(d <= now)) break;
            C->has_deadline = 0;
            if (!C->exact) continue;
            C->seq++;
            if (C->scan >= C->hi - C->lo) {     /* advance(inf): no step there, as the Python */
                PyErr_SetString(PyExc_IndexError, "list index out of range");
                return -1;
            }
            const step_t *S = &C->buf[C->lo + C->scan];     /* trigger_sample: Step.z_at */
            double th = (d - S->t0) / S->h;
            C->zhat = S->z0 + S->h * th * (S->q0 + th * (S->q1 + th * (S->q2 + th * S->q3)));
            if (append_broadcast(C, out, d)) return -1;
            C->search_from = d;
        }
    }
    if (now > C->t) {
        C->t = now;
        forget(C, now);
    }
    return 0;
}

/* the first stored step holding t (FollowerCore._step_at), or NULL with an AssertionError */
static const step_t *step_at(Core *C, double t) {
    for (Py_ssize_t k = C->lo; k < C->hi; k++) {
        const step_t *S = &C->buf[k];
        if (S->t0 <= t && t <= S->t0 + S->h) return S;
    }
    char *text = PyOS_double_to_string(t, 'r', 0, Py_DTSF_ADD_DOT_0, NULL);
    PyErr_Format(PyExc_AssertionError, "node %lld: no step holds t=%s", C->node,
                 text ? text : "?");
    PyMem_Free(text);
    return NULL;
}

/* FollowerCore.state(now, exact): 0 and *z, or -1 */
static int core_state(Core *C, double now, int exact, double *z) {
    if (C->hi == C->lo && now <= C->F.t) {
        *z = C->F.z;
        return 0;
    }
    step_t S;
    while (C->F.t < now && C->F.t < C->horizon)
        if (step(C, C->horizon, &S) || push_step(C, &S)) return -1;
    if (now >= C->F.t) {
        if (exact && C->hi > C->lo) {
            step_t last = C->buf[C->hi - 1], sub;
            if (land(C, &last, now, &sub)) return -1;
        }
        *z = C->F.z;
        return 0;
    }
    const step_t *at = step_at(C, now);
    if (at == NULL) return -1;
    if (exact) {
        step_t copy = *at, sub;
        if (land(C, &copy, now, &sub)) return -1;
        *z = sub.z1;
    } else {
        double th = (now - at->t0) / at->h;
        *z = at->z0 + at->h * th * (at->q0 + th * (at->q1 + th * (at->q2 + th * at->q3)));
    }
    return 0;
}

/* ---- the methods -------------------------------------------------------------------------- */

static PyObject *empty_or(PyObject *out) {
    return out != NULL ? out : PyList_New(0);
}

static PyObject *Core_next_deadline(Core *C, PyObject *unused) {
    double d;
    if (next_deadline(C, &d)) return NULL;
    return PyFloat_FromDouble(d);
}

static PyObject *Core_advance(Core *C, PyObject *arg) {
    double now = PyFloat_AsDouble(arg);
    if (now == -1.0 && PyErr_Occurred()) return NULL;
    PyObject *out = NULL;
    if (core_advance(C, now, &out)) {
        Py_XDECREF(out);
        return NULL;
    }
    return empty_or(out);
}

static PyObject *Core_state(Core *C, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs < 1 || nargs > 2) {
        PyErr_SetString(PyExc_TypeError, "state(now, exact=False)");
        return NULL;
    }
    double now = PyFloat_AsDouble(args[0]), z;
    if (now == -1.0 && PyErr_Occurred()) return NULL;
    int exact = nargs == 2 ? PyObject_IsTrue(args[1]) : 0;
    if (exact < 0 || core_state(C, now, exact, &z)) return NULL;
    return PyFloat_FromDouble(z);
}

/* receive(samples, now): FollowerCore.receive for a list of Samples (sender, value, seq, ...) */
static PyObject *Core_receive(Core *C, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "receive(samples, now)");
        return NULL;
    }
    double now = PyFloat_AsDouble(args[1]), z;
    if (now == -1.0 && PyErr_Occurred()) return NULL;
    /* a copy: nothing called from here (a value's __float__) can change what is read */
    PyObject *samples = PySequence_Tuple(args[0]), *out = NULL;
    if (samples == NULL) return NULL;
    if (core_advance(C, now, &out) || core_state(C, now, 1, &z)) goto fail;
    /* newest: {sender: seq} in the order senders first appear (a dict's order) */
    int n_new = 0;
    Py_ssize_t n = PyTuple_GET_SIZE(samples);
    for (Py_ssize_t k = 0; k < n; k++) {
        PyObject *s = PyTuple_GET_ITEM(samples, k);
        if (!PyTuple_Check(s) || PyTuple_GET_SIZE(s) < 3) {
            PyErr_SetString(PyExc_TypeError, "receive: a sample is not a Sample");
            goto fail;
        }
        long long sender = PyLong_AsLongLong(PyTuple_GET_ITEM(s, 0));
        if (sender == -1 && PyErr_Occurred()) goto fail;
        int j = 0;
        while (j < C->n_in && C->in_id[j] != sender) j++;
        if (j == C->n_in) continue;                      /* not an in-neighbour: ignored */
        double value = PyFloat_AsDouble(PyTuple_GET_ITEM(s, 1));
        if (value == -1.0 && PyErr_Occurred()) goto fail;
        unsigned long long seq = PyLong_AsUnsignedLongLong(PyTuple_GET_ITEM(s, 2));
        if (PyErr_Occurred()) goto fail;
        C->held[j] = value;
        int d = 0;
        while (d < n_new && C->new_senders[d] != sender) d++;
        if (d == n_new) C->new_senders[n_new++] = sender;
        C->new_seqs[d] = seq;
    }
    /* node.sequence_steps, then held_seq.update(newest) */
    unsigned long long m = 1;
    for (int d = 0; d < n_new; d++) {
        int j = 0;
        while (C->in_id[j] != C->new_senders[d]) j++;
        if (C->seq_known[j] && C->new_seqs[d] > C->held_seq[j]
            && C->new_seqs[d] - C->held_seq[j] > m)
            m = C->new_seqs[d] - C->held_seq[j];
    }
    if (m > C->max_m) m = C->max_m;
    for (int d = 0; d < n_new; d++) {
        int j = 0;
        while (C->in_id[j] != C->new_senders[d]) j++;
        C->held_seq[j] = C->new_seqs[d];
        C->seq_known[j] = 1;
    }
    /* node.apply_samples */
    double r = held_sum(C->w, C->held, C->n_in), hh = C->L.hh;
    double eb = hh * z - C->L.r, ea = hh * z - r;
    double sb = C->L.s_seg * exp(-C->L.theta * (now - C->L.t_seg));      /* flow.s_at */
    double s = fabs(ea) > fabs(eb) ? sb + (double)m * C->delta : sb;      /* eq:s_reset */
    double sa = restart(C, now, z, r, s);
    if (isnan(sa) && PyErr_Occurred()) goto fail;
    C->has_last = 1;
    memcpy(C->u_senders, C->new_senders, sizeof(long long) * (size_t)n_new);
    memcpy(C->u_seqs, C->new_seqs, sizeof(unsigned long long) * (size_t)n_new);
    C->u_n = n_new; C->u_m = (int)m;
    C->u_t = now; C->u_eb = eb; C->u_ea = ea; C->u_sb = sb; C->u_sa = sa;
    C->lo = C->hi = 0;                                   /* self._steps = [] */
    C->scan = 0;
    C->search_from = now;
    C->has_deadline = 0;
    Py_DECREF(samples);
    return empty_or(out);
fail:
    Py_DECREF(samples);
    Py_XDECREF(out);
    return NULL;
}

/* _held() -> the held samples' values, in the order of the in-neighbours */
static PyObject *Core_held(Core *C, PyObject *unused) {
    PyObject *out = PyTuple_New(C->n_in);
    for (int j = 0; out != NULL && j < C->n_in; j++) {
        PyObject *v = PyFloat_FromDouble(C->held[j]);
        if (v == NULL) {
            Py_CLEAR(out);
            break;
        }
        PyTuple_SET_ITEM(out, j, v);
    }
    return out;
}

/* last_reception() -> (adverse, ehat_before, ehat_after, s_before, s_after) of the last update */
static PyObject *Core_last_reception(Core *C, PyObject *unused) {
    if (!C->has_last) Py_RETURN_NONE;
    return Py_BuildValue("(Ndddd)", PyBool_FromLong(fabs(C->u_ea) > fabs(C->u_eb)), C->u_eb,
                         C->u_ea, C->u_sb, C->u_sa);
}

/* last_update() -> (t, senders, ehat_before, ehat_after, s_before, s_after, seqs, m) or None */
static PyObject *Core_last_update(Core *C, PyObject *unused) {
    if (!C->has_last) Py_RETURN_NONE;
    PyObject *senders = PyTuple_New(C->u_n), *seqs = PyTuple_New(C->u_n);
    if (senders == NULL || seqs == NULL) goto fail;
    for (int d = 0; d < C->u_n; d++) {
        PyObject *a = PyLong_FromLongLong(C->u_senders[d]);
        PyObject *b = PyLong_FromUnsignedLongLong(C->u_seqs[d]);
        if (a == NULL || b == NULL) {
            Py_XDECREF(a); Py_XDECREF(b);
            goto fail;
        }
        PyTuple_SET_ITEM(senders, d, a);
        PyTuple_SET_ITEM(seqs, d, b);
    }
    return Py_BuildValue("(dNddddNi)", C->u_t, senders, C->u_eb, C->u_ea, C->u_sb, C->u_sa, seqs,
                         C->u_m);
fail:
    Py_XDECREF(senders); Py_XDECREF(seqs);
    return NULL;
}

/* the rows made into an array('d'), by one frombytes: 0, or -1 */
static int add_rows(PyObject *add, const double *rows, Py_ssize_t m) {
    if (m == 0) return 0;
    PyObject *b = PyBytes_FromStringAndSize((const char *)rows,
                                            (Py_ssize_t)(sizeof(double) * 8 * m));
    if (b == NULL) return -1;
    PyObject *res = PyObject_CallMethod(add, "frombytes", "O", b);
    Py_DECREF(b);
    if (res == NULL) return -1;
    Py_DECREF(res);
    return 0;
}

/* telemetry_rows(ts, lag, add): FollowerCore.telemetry_rows. ``add`` an array('d'): the
 * rows' values appended (by frombytes, at the end, or at an error: the rows made before
 * it are there, as the Python leaves them); another array: its extend(row) per row; else
 * a callable taking each row's tuple */
static PyObject *Core_telemetry_rows(Core *C, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "telemetry_rows(ts, lag, add)");
        return NULL;
    }
    double lag = PyFloat_AsDouble(args[1]);
    if (lag == -1.0 && PyErr_Occurred()) return NULL;
    PyObject *ts = PySequence_Tuple(args[0]);          /* a copy, as in receive */
    if (ts == NULL) return NULL;
    PyObject *add = args[2], *per_row = NULL, *out = NULL;
    int to_array = 0;
    if (strcmp(Py_TYPE(add)->tp_name, "array.array") == 0) {
        PyObject *code = PyObject_GetAttrString(add, "typecode");
        if (code == NULL) {
            Py_DECREF(ts);
            return NULL;
        }
        to_array = PyUnicode_Check(code) && PyUnicode_CompareWithASCIIString(code, "d") == 0;
        Py_DECREF(code);
        if (!to_array && (per_row = PyObject_GetAttrString(add, "extend")) == NULL) {
            Py_DECREF(ts);
            return NULL;
        }
    } else {
        per_row = Py_NewRef(add);
    }
    Py_ssize_t n = PyTuple_GET_SIZE(ts), m = 0;
    double *rows = PyMem_Malloc(sizeof(double) * 8 * (size_t)(n ? n : 1));
    if (rows == NULL) {
        PyErr_NoMemory();
        goto fail;
    }
    const law_t *L = &C->L;
    for (Py_ssize_t i = 0; i < n; i++) {
        double t = PyFloat_AsDouble(PyTuple_GET_ITEM(ts, i)), z;
        if (t == -1.0 && PyErr_Occurred()) goto fail;
        if (!C->has_deadline || C->deadline <= t) {
            if (core_advance(C, t, &out)) goto fail;
        } else if (t > C->t) {                          /* advance(t) when nothing fires there */
            C->t = t;
            if (C->hi - C->lo > 1 && C->scan > 0 && C->buf[C->lo].t0 + C->buf[C->lo].h <= t)
                forget(C, t);
        }
        /* FollowerCore._telemetry_row */
        if (C->hi > C->lo && t < C->F.t) {
            const step_t *S = step_at(C, t);
            if (S == NULL) goto fail;
            double th = (t - S->t0) / S->h;
            z = S->z0 + S->h * th * (S->q0 + th * (S->q1 + th * (S->q2 + th * S->q3)));
        } else if (core_state(C, t, 0, &z)) {
            goto fail;
        }
        double rho_i = L->a * exp(-L->decay * t) + L->rinf;            /* performance.rho */
        double s = L->s_seg * exp(-L->theta * (t - L->t_seg));          /* performance.s_decay */
        double ehat = L->hh * z - L->r, vr = rho_i + s, u;
        if (fabs(ehat) < vr) {                                          /* performance.control */
            double xi = ehat / vr;
            if (!(xi > -1.0 && xi < 1.0)) {
                PyErr_SetString(PyExc_ValueError, "math domain error");  /* math.atanh's */
                goto fail;
            }
            u = -(L->gain / vr) * (atanh(xi) / (1.0 - xi * xi));
        } else {
            u = Py_NAN;
        }
        double *row = rows + 8 * (to_array ? m++ : 0);
        row[0] = t; row[1] = z; row[2] = C->zhat; row[3] = ehat;
        row[4] = s; row[5] = rho_i; row[6] = u; row[7] = lag;
        if (!to_array) {
            PyObject *res = PyObject_CallFunction(per_row, "((dddddddd))", row[0], row[1], row[2],
                                                  row[3], row[4], row[5], row[6], row[7]);
            if (res == NULL) goto fail;
            Py_DECREF(res);
        }
    }
    if (to_array && add_rows(add, rows, m)) goto fail_added;
    PyMem_Free(rows);
    Py_DECREF(ts);
    Py_XDECREF(per_row);
    return empty_or(out);
fail:
    if (to_array && rows != NULL) {                     /* the rows made before the error */
        PyObject *type, *value, *tb;
        PyErr_Fetch(&type, &value, &tb);
        if (add_rows(add, rows, m)) PyErr_Clear();
        PyErr_Restore(type, value, tb);
    }
fail_added:
    PyMem_Free(rows);
    Py_DECREF(ts);
    Py_XDECREF(per_row);
    Py_XDECREF(out);
    return NULL;
}

/* _load(spec): the state of a FollowerCore at its start (node_compiled.py); spec is
 * (node, a, rho_inf, decay, theta, gain, h, rtol, atol, horizon, lookahead, c_eff, delta,
 *  flow t, z, f, r, s_seg, t_seg, h_next, t, zhat, search_from, seq,
 *  in_ids, weights, held, held_seqs (None: not known), Broadcast, StepError, BarrierError,
 *  MAX_SEQUENCE_STEPS) */
static PyObject *Core_load(Core *C, PyObject *spec) {
    if (!PyTuple_Check(spec) || PyTuple_GET_SIZE(spec) != 32) {
        PyErr_SetString(PyExc_TypeError, "_load: a 32-tuple");
        return NULL;
    }
    double v[22];
    C->node = PyLong_AsLongLong(PyTuple_GET_ITEM(spec, 0));
    if (PyErr_Occurred()) return NULL;
    for (int j = 0; j < 22; j++) {
        v[j] = PyFloat_AsDouble(PyTuple_GET_ITEM(spec, 1 + j));
        if (v[j] == -1.0 && PyErr_Occurred()) return NULL;
    }
    law_t L = {v[0], v[1], v[2], v[3], v[4], v[5], v[15], v[16], v[17]};
    C->L = L;
    C->rtol = v[6]; C->atol = v[7]; C->horizon = v[8]; C->lookahead = v[9];
    C->c_eff = v[10]; C->delta = v[11];
    C->F.t = v[12]; C->F.z = v[13]; C->F.f = v[14]; C->F.h_next = v[18];
    C->t = v[19]; C->zhat = v[20]; C->search_from = v[21];
    C->seq = PyLong_AsLongLong(PyTuple_GET_ITEM(spec, 23));
    if (PyErr_Occurred()) return NULL;
    PyObject *ids = PyTuple_GET_ITEM(spec, 24), *w = PyTuple_GET_ITEM(spec, 25);
    PyObject *held = PyTuple_GET_ITEM(spec, 26), *hs = PyTuple_GET_ITEM(spec, 27);
    if (!PyTuple_Check(ids) || !PyTuple_Check(w) || !PyTuple_Check(held) || !PyTuple_Check(hs)
        || PyTuple_GET_SIZE(w) != PyTuple_GET_SIZE(ids) || PyTuple_GET_SIZE(held) != PyTuple_GET_SIZE(ids)
        || PyTuple_GET_SIZE(hs) != PyTuple_GET_SIZE(ids) || PyTuple_GET_SIZE(ids) > INT_MAX / 2
        || C->in_id != NULL) {                          /* (loaded once) */
        PyErr_SetString(PyExc_TypeError, "_load: in-neighbours, weights, held, held_seq");
        return NULL;
    }
    int n = (int)PyTuple_GET_SIZE(ids);
    size_t k = (size_t)n + 1;
    C->in_id = PyMem_Calloc(k, sizeof(long long));
    C->w = PyMem_Calloc(k, sizeof(double));
    C->held = PyMem_Calloc(k, sizeof(double));
    C->held_seq = PyMem_Calloc(k, sizeof(unsigned long long));
    C->seq_known = PyMem_Calloc(k, 1);
    C->u_senders = PyMem_Calloc(k, sizeof(long long));
    C->u_seqs = PyMem_Calloc(k, sizeof(unsigned long long));
    C->new_senders = PyMem_Calloc(k, sizeof(long long));
    C->new_seqs = PyMem_Calloc(k, sizeof(unsigned long long));
    if (!C->in_id || !C->w || !C->held || !C->held_seq || !C->seq_known || !C->u_senders
        || !C->u_seqs || !C->new_senders || !C->new_seqs)
        return PyErr_NoMemory();
    C->n_in = n;
    for (int j = 0; j < n; j++) {
        C->in_id[j] = PyLong_AsLongLong(PyTuple_GET_ITEM(ids, j));
        C->w[j] = PyFloat_AsDouble(PyTuple_GET_ITEM(w, j));
        C->held[j] = PyFloat_AsDouble(PyTuple_GET_ITEM(held, j));
        PyObject *q = PyTuple_GET_ITEM(hs, j);
        if (q != Py_None) {
            C->held_seq[j] = PyLong_AsUnsignedLongLong(q);
            C->seq_known[j] = 1;
        }
        if (PyErr_Occurred()) return NULL;
    }
    Py_XSETREF(C->bcast_type, Py_NewRef(PyTuple_GET_ITEM(spec, 28)));
    Py_XSETREF(C->step_error, Py_NewRef(PyTuple_GET_ITEM(spec, 29)));
    Py_XSETREF(C->barrier_error, Py_NewRef(PyTuple_GET_ITEM(spec, 30)));
    C->max_m = PyLong_AsUnsignedLongLong(PyTuple_GET_ITEM(spec, 31));
    if (PyErr_Occurred()) return NULL;
    Py_RETURN_NONE;
}

static void Core_dealloc(Core *C) {
    PyObject_GC_UnTrack(C);
    PyMem_Free(C->buf); PyMem_Free(C->in_id); PyMem_Free(C->w); PyMem_Free(C->held);
    PyMem_Free(C->held_seq); PyMem_Free(C->seq_known); PyMem_Free(C->u_senders);
    PyMem_Free(C->u_seqs); PyMem_Free(C->new_senders); PyMem_Free(C->new_seqs);
    Py_CLEAR(C->bcast_type); Py_CLEAR(C->step_error); Py_CLEAR(C->barrier_error);
    Py_TYPE(C)->tp_free((PyObject *)C);
}

static int Core_traverse(Core *C, visitproc visit, void *arg) {
    Py_VISIT(C->bcast_type); Py_VISIT(C->step_error); Py_VISIT(C->barrier_error);
    return 0;
}

static PyMethodDef Core_methods[] = {
    {"next_deadline", (PyCFunction)Core_next_deadline, METH_NOARGS, "FollowerCore.next_deadline"},
    {"advance", (PyCFunction)Core_advance, METH_O, "FollowerCore.advance"},
    {"state", (PyCFunction)(void (*)(void))Core_state, METH_FASTCALL, "FollowerCore.state"},
    {"_receive", (PyCFunction)(void (*)(void))Core_receive, METH_FASTCALL,
     "FollowerCore.receive of a list of Samples"},
    {"last_reception", (PyCFunction)Core_last_reception, METH_NOARGS,
     "(adverse, ehat_before, ehat_after, s_before, s_after) of the last update, or None"},
    {"_last_update", (PyCFunction)Core_last_update, METH_NOARGS, "the last update's fields"},
    {"_held", (PyCFunction)Core_held, METH_NOARGS, "the held samples' values"},
    {"telemetry_rows", (PyCFunction)(void (*)(void))Core_telemetry_rows, METH_FASTCALL,
     "FollowerCore.telemetry_rows"},
    {"_load", (PyCFunction)Core_load, METH_O, "the state of a FollowerCore at its start"},
    {NULL}
};

static PyMemberDef Core_members[] = {
    {"t", T_DOUBLE, offsetof(Core, t), READONLY, "the core has been advanced to here"},
    {"zhat", T_DOUBLE, offsetof(Core, zhat), READONLY, "the last broadcast value"},
    {"seq", T_LONGLONG, offsetof(Core, seq), READONLY, "the last broadcast's sequence number"},
    {"lookahead", T_DOUBLE, offsetof(Core, lookahead), 0, "FollowerCore.lookahead"},
    {"_r", T_DOUBLE, offsetof(Core, L.r), READONLY, "the flow's held input r_i"},
    {"_s_seg", T_DOUBLE, offsetof(Core, L.s_seg), READONLY, "the flow's s_i at its segment start"},
    {"_t_seg", T_DOUBLE, offsetof(Core, L.t_seg), READONLY, "the flow's segment start"},
    {"n_steps", T_LONG, offsetof(Core, F.n_steps), READONLY, "steps taken"},
    {"n_rejected", T_LONG, offsetof(Core, F.n_rejected), READONLY, "trial steps rejected"},
    {NULL}
};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "ppcnet._corec.Core",
    .tp_basicsize = sizeof(Core),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE | Py_TPFLAGS_HAVE_GC,
    .tp_doc = "node.FollowerCore's per-event methods, compiled (node_compiled.py)",
    .tp_new = PyType_GenericNew,
    .tp_dealloc = (destructor)Core_dealloc,
    .tp_traverse = (traverseproc)Core_traverse,
    .tp_methods = Core_methods,
    .tp_members = Core_members,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_corec", NULL, -1, NULL};

PyMODINIT_FUNC PyInit__corec(void) {
    if (PyType_Ready(&CoreType) < 0) return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    if (PyModule_AddObjectRef(m, "Core", (PyObject *)&CoreType) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
