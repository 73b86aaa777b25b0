/* reference.simulate's event loop, compiled (issue 10), over the ideal network or a link model:
 * the same scheduler, the same protocol steps and the same arithmetic in the
 * same order as the Python loop of reference.py, which stays the definition
 * (and the path with keep_steps, or without a compiler).
 * tests/crosscheck/test_reference_compiled.py checks the two bit for bit.
 *
 * run(followers, leader_out, leader_next, leader_fire, horizon, reach, rtol, atol,
 *     grid, gz, window, broadcasts, updates, errors, draw, deliveries)
 *   -> (n_steps, n_rejected)
 *
 * followers: one tuple per follower, in reference.simulate's order (position k):
 *   (id, row, t, z, f, h_next, a, rho_inf, decay, theta, gain, h, r, s_seg, t_seg,
 *    zhat, c_eff, delta, in_pos, in_id, weights, held, out_pos, out_slot)
 *   with the flow as FollowerFlow.reset left it at t = 0; in_pos/in_id/weights/held:
 *   the in-neighbours in the order of graph.in_weights (in_pos -1: the leader);
 *   out_pos/out_slot: the out-neighbours' positions in order of id, and this
 *   node's slot among each one's in-neighbours. leader_out: (out_pos, out_slot).
 * leader_fire(t_next, t_ev) -> (z_0(t_next), the leader's next trigger or inf).
 * grid: the metric grid; gz: the (N, grid.size) states (the whole grid), or None
 *   and ``window`` the stream.GridWindow (fill's room check, room(need, low),
 *   wants_settle, the tails a block at a time).
 * broadcasts/updates: the record columns (records.Broadcasts/Updates._cols and
 *   the flat senders/seqs with their offsets and r), extended by frombytes before
 *   every call into Python that may read them (the window's blocks) and at the end.
 * errors: (flow.BarrierError, flow.StepError), raised as the Python loop raises them.
 * draw: None (the ideal network: every sample applied at once), or a LatencyModel's
 *   draw(sender, receiver, seq) -> delay or None (lost), called for every sample on
 *   every edge in the Python loop's order; each is then recorded in ``deliveries``
 *   (records.Deliveries._cols; release NaN: lost) and applied at its release
 *   (transport.latency.release: in order per edge).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <limits.h>
#include <stdint.h>
#include <string.h>

#include "_flow_kernel.h"

#define BUFFER 64           /* reference._BUFFER */
#define SIMULTANEOUS 1e-12  /* reference.SIMULTANEOUS */
#define MAX_SEQUENCE_STEPS 100  /* node.MAX_SEQUENCE_STEPS */

typedef struct {
    flow_t fl;                  /* FollowerFlow.t, z, f, h_next, n_steps, n_rejected */
    law_t L;
    int64_t id;
    Py_ssize_t row, g;
    double zhat, c_eff, search_from, trigger, delta;
    long version;
    int64_t seq;
    int n_in, n_out, n_due;
    int *in_pos, *out_pos, *out_slot, *due_slot;
    double *out_last;           /* the last release on each out-edge (a latency model) */
    int64_t *in_id, *held_seq, *due_seq;
    double *w, *held, *due_val;
    step_t *buf, last;
    Py_ssize_t lo, hi, cap;
    int has_last;
} fol_t;

typedef struct { double key; long k, v; } entry_t;
typedef struct { entry_t *e; Py_ssize_t n, cap; } heap_t;

typedef struct { char *p; size_t n, cap; } vec_t;

/* a delivery in flight: (t_rel, n) orders it, as the Python loop's tuples do */
typedef struct { double t_rel; long n; int pos, slot; int64_t seq; double value; } sample_t;
typedef struct { sample_t *e; Py_ssize_t n, cap; } pending_t;

static int pend_less(const sample_t *a, const sample_t *b) {
    return a->t_rel != b->t_rel ? a->t_rel < b->t_rel : a->n < b->n;
}

static int pend_push(pending_t *H, const sample_t *x) {
    if (H->n == H->cap) {
        Py_ssize_t cap = H->cap ? 2 * H->cap : 256;
        sample_t *e = PyMem_Realloc(H->e, sizeof(sample_t) * (size_t)cap);
        if (e == NULL) return -1;
        H->e = e;
        H->cap = cap;
    }
    Py_ssize_t i = H->n++;
    while (i > 0) {
        Py_ssize_t p = (i - 1) / 2;
        if (!pend_less(x, &H->e[p])) break;
        H->e[i] = H->e[p];
        i = p;
    }
    H->e[i] = *x;
    return 0;
}

static sample_t pend_pop(pending_t *H) {
    sample_t top = H->e[0], x = H->e[--H->n];
    Py_ssize_t i = 0, n = H->n;
    for (;;) {
        Py_ssize_t c = 2 * i + 1;
        if (c >= n) break;
        if (c + 1 < n && pend_less(&H->e[c + 1], &H->e[c])) c++;
        if (!pend_less(&H->e[c], &x)) break;
        H->e[i] = H->e[c];
        i = c;
    }
    if (n) H->e[i] = x;
    return top;
}

static int less(const entry_t *a, const entry_t *b) {  /* Python's tuple order */
    if (a->key != b->key) return a->key < b->key;
    if (a->k != b->k) return a->k < b->k;
    return a->v < b->v;
}

static int heap_push(heap_t *H, double key, long k, long v) {
    if (H->n == H->cap) {
        Py_ssize_t cap = H->cap ? 2 * H->cap : 256;
        entry_t *e = PyMem_Realloc(H->e, sizeof(entry_t) * (size_t)cap);
        if (e == NULL) return -1;
        H->e = e;
        H->cap = cap;
    }
    entry_t x = {key, k, v};
    Py_ssize_t i = H->n++;
    while (i > 0) {
        Py_ssize_t p = (i - 1) / 2;
        if (!less(&x, &H->e[p])) break;
        H->e[i] = H->e[p];
        i = p;
    }
    H->e[i] = x;
    return 0;
}

static entry_t heap_pop(heap_t *H) {
    entry_t top = H->e[0], x = H->e[--H->n];
    Py_ssize_t i = 0, n = H->n;
    for (;;) {
        Py_ssize_t c = 2 * i + 1;
        if (c >= n) break;
        if (c + 1 < n && less(&H->e[c + 1], &H->e[c])) c++;
        if (!less(&H->e[c], &x)) break;
        H->e[i] = H->e[c];
        i = c;
    }
    if (n) H->e[i] = x;
    return top;
}

static int vec_put(vec_t *V, const void *x) {   /* one 8-byte value */
    if (V->n + 8 > V->cap) {
        size_t cap = V->cap ? 2 * V->cap : 4096;
        char *p = PyMem_Realloc(V->p, cap);
        if (p == NULL) return -1;
        V->p = p;
        V->cap = cap;
    }
    memcpy(V->p + V->n, x, 8);
    V->n += 8;
    return 0;
}
#define PUT_D(V, x) do { double _d = (x); if (vec_put((V), &_d)) goto nomem; } while (0)
#define PUT_Q(V, x) do { int64_t _q = (x); if (vec_put((V), &_q)) goto nomem; } while (0)

enum { BT, BN, BV, BS, UT, UN, UEB, UEA, USB, USA, UM, USEND, USEND_AT, USEQ, USEQ_AT, UR,
       DS, DR, DQ, DT, DL, NCOL };

typedef struct {
    fol_t *F;
    Py_ssize_t N;
    int *leader_out, *leader_slot, n_leader_out;
    double *leader_last;
    double horizon, rtol, atol;
    const double *t;              /* the grid */
    Py_ssize_t size;
    Py_buffer tb;
    /* the states written: the whole grid (gz) or the window's columns [off, off + width) */
    PyObject *window;
    Py_buffer zb;
    int have_zb;
    double *z, last;
    Py_ssize_t off, width;
    int wants;
    PyObject *cols[NCOL];
    vec_t vec[NCOL];
    int64_t n_send, n_seq;        /* the flat senders/seqs written so far (their offsets) */
    PyObject *barrier_error, *step_error;
} ctx_t;

/* every buffered record into the Python columns (array.frombytes) */
static int flush_records(ctx_t *C) {
    for (int j = 0; j < NCOL; j++) {
        if (C->cols[j] == NULL || C->vec[j].n == 0) continue;
        PyObject *mv = PyMemoryView_FromMemory(C->vec[j].p, (Py_ssize_t)C->vec[j].n, PyBUF_READ);
        if (mv == NULL) return -1;
        PyObject *res = PyObject_CallMethod(C->cols[j], "frombytes", "O", mv);
        Py_DECREF(mv);
        if (res == NULL) return -1;
        Py_DECREF(res);
        C->vec[j].n = 0;
    }
    return 0;
}

/* the window's current columns: z, off, width (len(tw)), last (tw[-1]) */
static int read_window(ctx_t *C) {
    if (C->have_zb) {
        PyBuffer_Release(&C->zb);
        C->have_zb = 0;
    }
    PyObject *z = PyObject_GetAttrString(C->window, "z");
    if (z == NULL) return -1;
    int bad = PyObject_GetBuffer(z, &C->zb, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT);
    Py_DECREF(z);
    if (bad) return -1;
    C->have_zb = 1;
    if (C->zb.format == NULL || strcmp(C->zb.format, "d") != 0) {
        PyErr_SetString(PyExc_TypeError, "run: the window's z must be float64");
        return -1;
    }
    PyObject *off = PyObject_GetAttrString(C->window, "off");
    if (off == NULL) return -1;
    C->off = PyLong_AsSsize_t(off);
    Py_DECREF(off);
    if (PyErr_Occurred()) return -1;
    PyObject *tw = PyObject_GetAttrString(C->window, "tw");
    if (tw == NULL) return -1;
    C->width = PyObject_Size(tw);
    Py_DECREF(tw);
    if (C->width < 0) return -1;
    PyObject *wants = PyObject_GetAttrString(C->window, "wants_settle");
    if (wants == NULL) return -1;
    C->wants = PyObject_IsTrue(wants);
    Py_DECREF(wants);
    if (PyErr_Occurred()) return -1;
    if (C->width < 1 || C->off < 0 || C->off + C->width > C->size
        || C->zb.len < (Py_ssize_t)sizeof(double) * C->N * C->width) {
        PyErr_SetString(PyExc_ValueError, "run: the window is not (N, len(tw)) columns of the grid");
        return -1;
    }
    C->z = (double *)C->zb.buf;
    C->last = C->t[C->off + C->width - 1];
    return 0;
}

/* GridWindow.fill's check: room for columns up to ``end`` (the window's room(need, low)) */
static int make_room(ctx_t *C, double end) {
    if (!(end > C->last && C->off + C->width < C->size)) return 0;
    Py_ssize_t need = C->size;
    if (end != INFINITY) {                     /* np.searchsorted(t, end, "left") */
        Py_ssize_t lo = 0, hi = C->size;
        while (lo < hi) {
            Py_ssize_t mid = (lo + hi) / 2;
            if (C->t[mid] < end) lo = mid + 1; else hi = mid;
        }
        need = lo;
    }
    if (need <= C->off + C->width) return 0;
    Py_ssize_t low = C->F[0].g;
    for (Py_ssize_t k = 1; k < C->N; k++)
        if (C->F[k].g < low) low = C->F[k].g;
    if (flush_records(C)) return -1;
    PyObject *res = PyObject_CallMethod(C->window, "room", "nn", need, low);
    if (res == NULL) return -1;
    Py_DECREF(res);
    return read_window(C);
}

/* reference's final(f, k, end): buf[lo:lo + k] on the grid (grid_filler's fill), then final */
static int final(ctx_t *C, fol_t *F, Py_ssize_t k, double end) {
    if (C->window != NULL && make_room(C, end)) return -1;
    Py_ssize_t g = F->g, top = C->off + C->width;
    if (g < C->off) {           /* a column the window has passed on: GridWindow never does this */
        PyErr_SetString(PyExc_RuntimeError, "run: a follower's grid column left the window");
        return -1;
    }
    double *out = C->z + F->row * C->width;     /* column g of the grid: out[g - off] */
    const double *t = C->t;
    for (Py_ssize_t n = 0; n < k; n++) {
        const step_t *S = &F->buf[F->lo + n];
        double stop = n + 1 < k ? F->buf[F->lo + n + 1].t0 : end;
        double t0 = S->t0, h = S->h, z0 = S->z0, q0 = S->q0, q1 = S->q1, q2 = S->q2, q3 = S->q3;
        double hh = h > 0.0 ? h : 1.0;
        while (g < top && t[g] < stop) {
            double th = (t[g] - t0) / hh;
            if (th < 0.0) th = 0.0;
            if (th > 1.0) th = 1.0;
            out[g - C->off] = z0 + h * th * (q0 + th * (q1 + th * (q2 + th * q3)));
            g++;
        }
    }
    F->g = g;
    F->last = F->buf[F->lo + k - 1];
    F->has_last = 1;
    F->lo += k;
    if (F->lo == F->hi) F->lo = F->hi = 0;
    return 0;
}

static int push_step(fol_t *F, const step_t *S) {
    if (F->hi == F->cap) {
        if (F->lo > 0) {
            memmove(F->buf, F->buf + F->lo, sizeof(step_t) * (size_t)(F->hi - F->lo));
            F->hi -= F->lo;
            F->lo = 0;
        } else {
            Py_ssize_t cap = F->cap ? 2 * F->cap : 16;
            step_t *b = PyMem_Realloc(F->buf, sizeof(step_t) * (size_t)cap);
            if (b == NULL) return -1;
            F->buf = b;
            F->cap = cap;
        }
    }
    F->buf[F->hi++] = *S;
    return 0;
}

static void step_error(ctx_t *C, double t, double t_end) {
    PyObject *e = PyObject_CallFunction(C->step_error, "dd", t, t_end);
    if (e != NULL) {
        PyErr_SetObject(C->step_error, e);
        Py_DECREF(e);
    }
}

/* FollowerFlow.advance (the compiled path): 1 and *hit, 0 without a crossing, -1 on error */
static int advance(ctx_t *C, fol_t *F, double t_stop, double t_from, double *hit) {
    double t_end = C->horizon;
    step_t S;
    while (F->fl.t < t_stop && F->fl.t < t_end) {
        if (!flow_step(&F->L, C->rtol, C->atol, &F->fl, t_end, &S)) {
            step_error(C, F->fl.t, t_end);
            return -1;
        }
        if (push_step(F, &S)) {
            PyErr_NoMemory();
            return -1;
        }
        if (crossing((const double *)&S, t_from, F->zhat, F->c_eff, hit)) return 1;
    }
    return 0;
}

/* FollowerFlow.land(S, t): S becomes the sub-step [S.t0, t], the flow's state z(t) */
static int land(ctx_t *C, fol_t *F, step_t *S, double t) {
    if (flow_land(&F->L, C->rtol, C->atol, &F->fl, S, t, S)) return 0;
    step_error(C, F->fl.t, t);
    return -1;
}

/* FollowerFlow.reset(t, z, r, s); -1 with BarrierError(xi) raised outside (-1, 1) */
static int reset(ctx_t *C, fol_t *F, double t, double z, double r, double s) {
    double xi;
    if (flow_reset(&F->L, &F->fl, t, z, r, s, &xi)) return 0;
    PyObject *e = PyObject_CallFunction(C->barrier_error, "d", xi);
    if (e != NULL) {
        PyErr_SetObject(C->barrier_error, e);
        Py_DECREF(e);
    }
    return -1;
}

/* ---- reading the arguments ---------------------------------------------------------- */

static int int_tuple(PyObject *o, int n, int *out) {
    if (!PyTuple_Check(o) || PyTuple_GET_SIZE(o) != n) return -1;
    for (int j = 0; j < n; j++) {
        long v = PyLong_AsLong(PyTuple_GET_ITEM(o, j));
        if (v == -1 && PyErr_Occurred()) return -1;
        if (v < -1 || v > INT_MAX) return -1;         /* no position or slot: the range check */
        out[j] = (int)v;
    }
    return 0;
}

static int load_follower(fol_t *F, PyObject *spec) {
    if (!PyTuple_Check(spec) || PyTuple_GET_SIZE(spec) != 24) return -1;
    double v[16];
    F->id = PyLong_AsLongLong(PyTuple_GET_ITEM(spec, 0));
    if (PyErr_Occurred()) return -1;
    F->row = PyLong_AsSsize_t(PyTuple_GET_ITEM(spec, 1));
    if (PyErr_Occurred()) return -1;
    for (int j = 0; j < 16; j++) {
        v[j] = PyFloat_AsDouble(PyTuple_GET_ITEM(spec, 2 + j));
        if (v[j] == -1.0 && PyErr_Occurred()) return -1;
    }
    F->fl.t = v[0]; F->fl.z = v[1]; F->fl.f = v[2]; F->fl.h_next = v[3];
    law_t L = {v[4], v[5], v[6], v[7], v[8], v[9], v[10], v[11], v[12]};
    F->L = L;
    F->zhat = v[13]; F->c_eff = v[14]; F->delta = v[15];
    F->search_from = 0.0; F->trigger = INFINITY;
    PyObject *in_pos = PyTuple_GET_ITEM(spec, 18), *in_id = PyTuple_GET_ITEM(spec, 19);
    PyObject *w = PyTuple_GET_ITEM(spec, 20), *held = PyTuple_GET_ITEM(spec, 21);
    PyObject *out_pos = PyTuple_GET_ITEM(spec, 22), *out_slot = PyTuple_GET_ITEM(spec, 23);
    if (!PyTuple_Check(in_pos) || !PyTuple_Check(out_pos)) return -1;
    int n = (int)PyTuple_GET_SIZE(in_pos), m = (int)PyTuple_GET_SIZE(out_pos);
    F->n_in = n; F->n_out = m;
    F->in_pos = PyMem_Calloc((size_t)n + 1, sizeof(int));
    F->due_slot = PyMem_Calloc((size_t)n + 1, sizeof(int));
    F->in_id = PyMem_Calloc((size_t)n + 1, sizeof(int64_t));
    F->held_seq = PyMem_Calloc((size_t)n + 1, sizeof(int64_t));
    F->due_seq = PyMem_Calloc((size_t)n + 1, sizeof(int64_t));
    F->w = PyMem_Calloc((size_t)n + 1, sizeof(double));
    F->held = PyMem_Calloc((size_t)n + 1, sizeof(double));
    F->due_val = PyMem_Calloc((size_t)n + 1, sizeof(double));
    F->out_pos = PyMem_Calloc((size_t)m + 1, sizeof(int));
    F->out_slot = PyMem_Calloc((size_t)m + 1, sizeof(int));
    F->out_last = PyMem_Calloc((size_t)m + 1, sizeof(double));
    if (!F->out_last) {
        PyErr_NoMemory();
        return -1;
    }
    for (int j = 0; j < m; j++) F->out_last[j] = -INFINITY;
    if (!F->in_pos || !F->due_slot || !F->in_id || !F->held_seq || !F->due_seq || !F->w
        || !F->held || !F->due_val || !F->out_pos || !F->out_slot) {
        PyErr_NoMemory();
        return -1;
    }
    if (int_tuple(in_pos, n, F->in_pos) || int_tuple(out_pos, m, F->out_pos)
        || int_tuple(out_slot, m, F->out_slot) || !PyTuple_Check(in_id) || !PyTuple_Check(w)
        || !PyTuple_Check(held) || PyTuple_GET_SIZE(in_id) != n || PyTuple_GET_SIZE(w) != n
        || PyTuple_GET_SIZE(held) != n)
        return -1;
    for (int j = 0; j < n; j++) {
        F->in_id[j] = PyLong_AsLongLong(PyTuple_GET_ITEM(in_id, j));
        if (PyErr_Occurred()) return -1;
        F->w[j] = PyFloat_AsDouble(PyTuple_GET_ITEM(w, j));
        if (PyErr_Occurred()) return -1;
        F->held[j] = PyFloat_AsDouble(PyTuple_GET_ITEM(held, j));
        if (PyErr_Occurred()) return -1;
    }
    return 0;
}

static void free_follower(fol_t *F) {
    PyMem_Free(F->in_pos); PyMem_Free(F->due_slot); PyMem_Free(F->in_id);
    PyMem_Free(F->held_seq); PyMem_Free(F->due_seq); PyMem_Free(F->w); PyMem_Free(F->held);
    PyMem_Free(F->due_val); PyMem_Free(F->out_pos); PyMem_Free(F->out_slot); PyMem_Free(F->buf);
    PyMem_Free(F->out_last);
}

/* reference.simulate's settle(cut) */
static int settle(ctx_t *C, double cut) {
    for (Py_ssize_t k = 0; k < C->N; k++) {
        fol_t *F = &C->F[k];
        Py_ssize_t n = 0, len = F->hi - F->lo;
        while (n + 1 < len && F->buf[F->lo + n + 1].t0 <= cut) n++;
        if (n && final(C, F, n, F->buf[F->lo + n].t0)) return -1;
    }
    return 0;
}

/* a sample of the sender in the receiver's slot: due[i][q] = (seq, value) */
static void deliver(fol_t *R, int pos, int slot, int64_t seq, double value, int *due_list,
                    Py_ssize_t *n_due) {
    for (int d = 0; d < R->n_due; d++)
        if (R->due_slot[d] == slot) {
            R->due_seq[d] = seq;
            R->due_val[d] = value;
            return;
        }
    if (R->n_due == 0) due_list[(*n_due)++] = pos;
    R->due_slot[R->n_due] = slot;
    R->due_seq[R->n_due] = seq;
    R->due_val[R->n_due] = value;
    R->n_due++;
}

typedef struct { int64_t node, seq; double value; int pos; } fired_t;

static PyObject *run(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 16 || !PyList_Check(args[0]) || !PyTuple_Check(args[1])
        || !PyTuple_Check(args[11]) || PyTuple_GET_SIZE(args[11]) != 4
        || !PyTuple_Check(args[12]) || PyTuple_GET_SIZE(args[12]) != 12
        || !PyTuple_Check(args[13]) || PyTuple_GET_SIZE(args[13]) != 2
        || (args[14] != Py_None && (!PyTuple_Check(args[15]) || PyTuple_GET_SIZE(args[15]) != 5))) {
        PyErr_SetString(PyExc_TypeError, "run(followers, leader_out, leader_next, leader_fire, "
                        "horizon, reach, rtol, atol, grid, gz, window, broadcasts, updates, errors, "
                        "draw, deliveries)");
        return NULL;
    }
    PyObject *draw = args[14] == Py_None ? NULL : args[14];   /* a latency model's draw */
    pending_t pending = {0};
    long n_pushed = 0;
    ctx_t C;
    memset(&C, 0, sizeof C);
    PyObject *result = NULL, *leader_fire = args[3];
    heap_t behind = {0}, triggers = {0};
    int *due_list = NULL;
    fired_t *fired = NULL;
    int *firing = NULL;
    C.N = PyList_GET_SIZE(args[0]);
    double leader_next = PyFloat_AsDouble(args[2]);
    C.horizon = PyFloat_AsDouble(args[4]);
    double reach = PyFloat_AsDouble(args[5]);
    C.rtol = PyFloat_AsDouble(args[6]);
    C.atol = PyFloat_AsDouble(args[7]);
    if (PyErr_Occurred()) return NULL;
    C.barrier_error = PyTuple_GET_ITEM(args[13], 0);
    C.step_error = PyTuple_GET_ITEM(args[13], 1);
    for (int j = 0; j < 4; j++) C.cols[BT + j] = PyTuple_GET_ITEM(args[11], j);
    for (int j = 0; j < 12; j++) C.cols[UT + j] = PyTuple_GET_ITEM(args[12], j);
    if (draw != NULL)
        for (int j = 0; j < 5; j++) C.cols[DS + j] = PyTuple_GET_ITEM(args[15], j);
    if (C.cols[UR] == Py_None) C.cols[UR] = NULL;
    if (PyObject_GetBuffer(args[8], &C.tb, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return NULL;
    if (C.tb.format == NULL || strcmp(C.tb.format, "d") != 0) {
        PyBuffer_Release(&C.tb);
        PyErr_SetString(PyExc_TypeError, "run: the grid must be float64");
        return NULL;
    }
    C.t = (const double *)C.tb.buf;
    C.size = C.tb.len / (Py_ssize_t)sizeof(double);
    C.F = PyMem_Calloc((size_t)C.N + 1, sizeof(fol_t));
    due_list = PyMem_Calloc((size_t)C.N + 1, sizeof(int));
    firing = PyMem_Calloc((size_t)C.N + 1, sizeof(int));
    fired = PyMem_Calloc((size_t)C.N + 2, sizeof(fired_t));
    if (!C.F || !due_list || !firing || !fired) {
        PyErr_NoMemory();
        goto done;
    }
    for (Py_ssize_t k = 0; k < C.N; k++)
        if (load_follower(&C.F[k], PyList_GET_ITEM(args[0], k))) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_TypeError, "run: a follower's tuple");
            goto done;
        }
    {
        if (PyTuple_GET_SIZE(args[1]) != 2) goto bad_leader;
        PyObject *lp = PyTuple_GET_ITEM(args[1], 0), *ls = PyTuple_GET_ITEM(args[1], 1);
        if (!PyTuple_Check(lp)) goto bad_leader;
        C.n_leader_out = (int)PyTuple_GET_SIZE(lp);
        C.leader_out = PyMem_Calloc((size_t)C.n_leader_out + 1, sizeof(int));
        C.leader_slot = PyMem_Calloc((size_t)C.n_leader_out + 1, sizeof(int));
        C.leader_last = PyMem_Calloc((size_t)C.n_leader_out + 1, sizeof(double));
        if (!C.leader_out || !C.leader_slot || !C.leader_last) {
            PyErr_NoMemory();
            goto done;
        }
        for (int j = 0; j < C.n_leader_out; j++) C.leader_last[j] = -INFINITY;
        if (int_tuple(lp, C.n_leader_out, C.leader_out) || int_tuple(ls, C.n_leader_out, C.leader_slot))
            goto bad_leader;
    }
    for (Py_ssize_t k = 0; k < C.N; k++) {     /* every index in range */
        fol_t *F = &C.F[k];
        if (F->row < 0 || F->row >= C.N) goto bad_index;
        for (int j = 0; j < F->n_in; j++)
            if (F->in_pos[j] < -1 || F->in_pos[j] >= C.N) goto bad_index;
        for (int j = 0; j < F->n_out; j++)
            if (F->out_pos[j] < 0 || F->out_pos[j] >= C.N || F->out_slot[j] < 0
                || F->out_slot[j] >= C.F[F->out_pos[j]].n_in) goto bad_index;
    }
    for (int j = 0; j < C.n_leader_out; j++)
        if (C.leader_out[j] < 0 || C.leader_out[j] >= C.N || C.leader_slot[j] < 0
            || C.leader_slot[j] >= C.F[C.leader_out[j]].n_in) goto bad_index;
    if (args[9] != Py_None) {                  /* the whole grid */
        if (PyObject_GetBuffer(args[9], &C.zb, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT)
            < 0) goto done;
        C.have_zb = 1;
        if (C.zb.format == NULL || strcmp(C.zb.format, "d") != 0
            || C.zb.len < (Py_ssize_t)sizeof(double) * C.N * C.size) {
            PyErr_SetString(PyExc_ValueError, "run: gz is not a float64 (N, grid.size) array");
            goto done;
        }
        C.z = (double *)C.zb.buf;
        C.off = 0;
        C.width = C.size;
        C.last = C.size ? C.t[C.size - 1] : -INFINITY;
    } else {
        C.window = args[10];
        if (read_window(&C)) goto done;
    }
    for (int j = 0; j < 2; j++) {               /* the offsets of the flat senders/seqs */
        Py_ssize_t n = PyObject_Size(C.cols[j ? USEQ : USEND]);
        if (n < 0) goto done;
        if (j) C.n_seq = n; else C.n_send = n;
    }

    int64_t leader_seq = 0;
    for (Py_ssize_t k = 0; k < C.N; k++)
        if (heap_push(&behind, 0.0, (long)k, 0)) goto nomem;
    double t_done = 0.0, horizon = C.horizon;
    long events = 0, polls = 0;

    for (;;) {
        double t_ev = leader_next;
        if (pending.n && pending.e[0].t_rel < t_ev) t_ev = pending.e[0].t_rel;
        while (triggers.n) {
            entry_t *top = &triggers.e[0];
            if (C.F[top->k].version != top->v) {
                heap_pop(&triggers);
                continue;
            }
            if (top->key < t_ev) t_ev = top->key;
            break;
        }
        while (behind.n && behind.e[0].key < t_ev) {
            entry_t x = heap_pop(&behind);
            if (++polls % 4096 == 0 && PyErr_CheckSignals()) goto done;   /* Ctrl-C */
            fol_t *F = &C.F[x.k];
            if (F->version != x.v) continue;
            double t_stop = t_ev, bound = INFINITY;   /* the ideal network's reach */
            for (int j = 0; draw == NULL && j < F->n_in; j++) {
                double e;
                if (F->in_pos[j] < 0) {
                    e = leader_next;
                } else {
                    fol_t *G = &C.F[F->in_pos[j]];
                    e = G->trigger != INFINITY ? G->trigger : G->fl.t;
                }
                if (e < bound) bound = e;
            }
            if (draw == NULL && bound > t_stop) t_stop = bound;   /* (ideal only) */
            if (t_stop > x.key + reach) t_stop = x.key + reach;
            double hit;
            int found = advance(&C, F, t_stop, F->search_from, &hit);
            if (found < 0) goto done;
            if (found) {
                F->trigger = hit;
                if (heap_push(&triggers, hit, x.k, x.v)) goto nomem;
                if (hit < t_ev) t_ev = hit;
            } else if (F->fl.t < horizon) {
                if (heap_push(&behind, F->fl.t, x.k, x.v)) goto nomem;
            }
            Py_ssize_t len = F->hi - F->lo;
            if (len >= BUFFER) {                   /* bound the unsampled steps */
                Py_ssize_t n = 0;
                while (n + 1 < len && F->buf[F->lo + n + 1].t0 <= t_done) n++;
                if (n && final(&C, F, n, F->buf[F->lo + n].t0)) goto done;
            }
        }
        if (t_ev > horizon) break;
        if (++events % 4096 == 0 && PyErr_CheckSignals()) goto done;

        /* S_l: every node triggering at t_ev; eq:sample_reset */
        int n_fired = 0, n_firing = 0;
        double cutoff = t_ev + SIMULTANEOUS, leader_after = leader_next;
        if (leader_next <= cutoff) {
            PyObject *res = PyObject_CallFunction(leader_fire, "dd", leader_next, t_ev);
            if (res == NULL) goto done;
            double value = 0.0;
            if (!PyTuple_Check(res) || PyTuple_GET_SIZE(res) != 2) {
                PyErr_SetString(PyExc_TypeError, "run: leader_fire must return (value, next)");
            } else {
                value = PyFloat_AsDouble(PyTuple_GET_ITEM(res, 0));
                if (!(value == -1.0 && PyErr_Occurred()))
                    leader_after = PyFloat_AsDouble(PyTuple_GET_ITEM(res, 1));
            }
            Py_DECREF(res);
            if (PyErr_Occurred()) goto done;
            leader_seq++;
            PUT_D(&C.vec[BT], t_ev); PUT_Q(&C.vec[BN], 0); PUT_D(&C.vec[BV], value);
            PUT_Q(&C.vec[BS], leader_seq);
            fired_t fl = {0, leader_seq, value, -1};
            fired[n_fired++] = fl;
        }
        while (triggers.n && triggers.e[0].key <= cutoff) {
            entry_t x = heap_pop(&triggers);
            if (C.F[x.k].version != x.v) continue;
            if (n_firing == C.N) {
                PyErr_SetString(PyExc_RuntimeError, "run: a follower fires twice at once");
                goto done;
            }
            firing[n_firing++] = (int)x.k;
        }
        for (int a = 1; a < n_firing; a++) {      /* sorted(firing) */
            int x = firing[a], b = a - 1;
            while (b >= 0 && firing[b] > x) {
                firing[b + 1] = firing[b];
                b--;
            }
            firing[b + 1] = x;
        }
        for (int a = 0; a < n_firing; a++) {
            fol_t *F = &C.F[firing[a]];
            if (F->hi == F->lo) {
                PyErr_SetString(PyExc_RuntimeError, "run: a trigger without its step");
                goto done;
            }
            const step_t *S = &F->buf[F->hi - 1];     /* the trigger lies in the last step */
            double th = (F->trigger - S->t0) / S->h;  /* node.trigger_sample: Step.z_at */
            double value = S->z0 + S->h * th * (S->q0 + th * (S->q1 + th * (S->q2 + th * S->q3)));
            F->seq++;
            F->zhat = value;
            PUT_D(&C.vec[BT], t_ev); PUT_Q(&C.vec[BN], F->id); PUT_D(&C.vec[BV], value);
            PUT_Q(&C.vec[BS], F->seq);
            fired_t ff = {F->id, F->seq, value, firing[a]};
            fired[n_fired++] = ff;
            F->trigger = INFINITY;
            F->search_from = t_ev;
        }

        /* each sample to each out-neighbour: at once (the ideal network), or at its
         * release (transport.latency.release: in order per edge), or lost */
        Py_ssize_t n_due = 0;
        for (int a = 0; a < n_fired; a++) {
            int m = fired[a].pos < 0 ? C.n_leader_out : C.F[fired[a].pos].n_out;
            const int *pos = fired[a].pos < 0 ? C.leader_out : C.F[fired[a].pos].out_pos;
            const int *slot = fired[a].pos < 0 ? C.leader_slot : C.F[fired[a].pos].out_slot;
            double *last = fired[a].pos < 0 ? C.leader_last : C.F[fired[a].pos].out_last;
            for (int j = 0; j < m; j++) {
                if (draw == NULL) {
                    deliver(&C.F[pos[j]], pos[j], slot[j], fired[a].seq, fired[a].value, due_list,
                            &n_due);
                    continue;
                }
                int64_t receiver = C.F[pos[j]].id;
                PyObject *d = PyObject_CallFunction(draw, "LLL", (long long)fired[a].node,
                                                    (long long)receiver, (long long)fired[a].seq);
                if (d == NULL) goto done;
                double delay = 0.0, t_rel = NAN;
                if (d != Py_None) {
                    delay = PyFloat_AsDouble(d);
                    if (delay == -1.0 && PyErr_Occurred()) {
                        Py_DECREF(d);
                        goto done;
                    }
                }
                int lost = d == Py_None;
                Py_DECREF(d);
                if (!lost) {
                    t_rel = t_ev + delay;                  /* release(t_ev, d, last) */
                    if (!(t_rel >= last[j])) t_rel = last[j];
                    last[j] = t_rel;
                    sample_t x = {t_rel, n_pushed++, pos[j], slot[j], fired[a].seq, fired[a].value};
                    if (pend_push(&pending, &x)) goto nomem;
                }
                PUT_Q(&C.vec[DS], fired[a].node); PUT_Q(&C.vec[DR], receiver);
                PUT_Q(&C.vec[DQ], fired[a].seq); PUT_D(&C.vec[DT], t_ev); PUT_D(&C.vec[DL], t_rel);
            }
        }
        while (pending.n && pending.e[0].t_rel <= cutoff) {   /* every delivery due now */
            sample_t x = pend_pop(&pending);
            deliver(&C.F[x.pos], x.pos, x.slot, x.seq, x.value, due_list, &n_due);
        }
        for (Py_ssize_t a = 1; a < n_due; a++) {  /* sorted(due): by id */
            int x = due_list[a];
            Py_ssize_t b = a - 1;
            while (b >= 0 && C.F[due_list[b]].id > C.F[x].id) {
                due_list[b + 1] = due_list[b];
                b--;
            }
            due_list[b + 1] = x;
        }

        /* receptions, aggregated per receiver; eq:sample_reset, eq:s_reset */
        for (Py_ssize_t a = 0; a < n_due; a++) {
            int k = due_list[a];
            fol_t *F = &C.F[k];
            while (F->hi > F->lo && F->buf[F->hi - 1].t0 >= t_ev) F->hi--;
            if (F->hi > F->lo) {
                if (land(&C, F, &F->buf[F->hi - 1], t_ev)) goto done;
                if (final(&C, F, F->hi - F->lo, t_ev)) goto done;
            } else if (F->hi == F->lo) {
                F->lo = F->hi = 0;
            }
            F->trigger = INFINITY;
            F->version++;
            F->search_from = t_ev;
            int64_t m = 1;                           /* node.sequence_steps */
            for (int d = 0; d < F->n_due; d++) {
                int64_t prev = F->held_seq[F->due_slot[d]];
                if (F->due_seq[d] - prev > m) m = F->due_seq[d] - prev;
            }
            if (m > MAX_SEQUENCE_STEPS) m = MAX_SEQUENCE_STEPS;
            for (int d = 0; d < F->n_due; d++) {
                F->held[F->due_slot[d]] = F->due_val[d];
                F->held_seq[F->due_slot[d]] = F->due_seq[d];
            }
            double r = held_sum(F->w, F->held, F->n_in);
            /* node.apply_samples */
            double z = F->fl.z, hh = F->L.hh;
            double ehat_before = hh * z - F->L.r, ehat_after = hh * z - r;
            double s_before = F->L.s_seg * exp(-F->L.theta * (t_ev - F->L.t_seg));
            double s_after = fabs(ehat_after) > fabs(ehat_before)   /* performance.s_reset */
                             ? s_before + (double)m * F->delta : s_before;
            if (reset(&C, F, t_ev, z, r, s_after)) goto done;
            PUT_D(&C.vec[UT], t_ev); PUT_Q(&C.vec[UN], F->id);
            PUT_D(&C.vec[UEB], ehat_before); PUT_D(&C.vec[UEA], ehat_after);
            PUT_D(&C.vec[USB], s_before); PUT_D(&C.vec[USA], s_after); PUT_Q(&C.vec[UM], m);
            for (int d = 0; d < F->n_due; d++) {
                PUT_Q(&C.vec[USEND], F->in_id[F->due_slot[d]]);
                PUT_Q(&C.vec[USEQ], F->due_seq[d]);
            }
            C.n_send += F->n_due;
            C.n_seq += F->n_due;
            PUT_Q(&C.vec[USEND_AT], C.n_send);
            PUT_Q(&C.vec[USEQ_AT], C.n_seq);
            if (C.cols[UR] != NULL) PUT_D(&C.vec[UR], r);
            if (F->fl.t < horizon && heap_push(&behind, F->fl.t, (long)k, F->version)) goto nomem;
        }

        /* the new samples move every broadcaster's own trigger reference */
        for (int a = 0; a < n_fired; a++) {
            if (fired[a].pos < 0) {
                leader_next = leader_after;
                continue;
            }
            int k = fired[a].pos;
            fol_t *F = &C.F[k];
            if (F->trigger != INFINITY) continue;
            double hit;
            int found = 0;
            if (F->hi > F->lo && F->buf[F->hi - 1].t0 + F->buf[F->hi - 1].h > t_ev)
                found = crossing((const double *)&F->buf[F->hi - 1], t_ev, F->zhat, F->c_eff, &hit);
            if (found) {
                F->trigger = hit;
                if (heap_push(&triggers, hit, (long)k, F->version)) goto nomem;
            } else if (F->fl.t < horizon && F->n_due == 0) {
                if (heap_push(&behind, F->fl.t, (long)k, F->version)) goto nomem;
            }
        }
        for (Py_ssize_t a = 0; a < n_due; a++) C.F[due_list[a]].n_due = 0;
        t_done = t_ev;
        if (C.window != NULL && C.wants) {
            C.wants = 0;
            if (PyObject_SetAttrString(C.window, "wants_settle", Py_False)) goto done;
            if (settle(&C, t_done)) goto done;
        }
    }

    if (C.window != NULL) {                      /* the tails, a block of columns at a time */
        PyObject *d = PyObject_GetAttrString(C.window, "done");
        PyObject *b = d == NULL ? NULL : PyObject_GetAttrString(C.window, "block");
        Py_ssize_t done_ = d == NULL ? -1 : PyLong_AsSsize_t(d);
        Py_ssize_t block = b == NULL ? -1 : PyLong_AsSsize_t(b);
        Py_XDECREF(d);
        Py_XDECREF(b);
        if (PyErr_Occurred()) goto done;
        if (block < 1) {
            PyErr_SetString(PyExc_ValueError, "run: the window's block");
            goto done;
        }
        for (Py_ssize_t g = done_ + block; g < C.size; g += block)
            if (settle(&C, C.t[g])) goto done;
    }
    for (Py_ssize_t k = 0; k < C.N; k++) {       /* the rest of every trajectory is final */
        fol_t *F = &C.F[k];
        if (F->hi > F->lo) {
            if (final(&C, F, F->hi - F->lo, INFINITY)) goto done;
        } else if (F->has_last) {
            F->lo = F->hi = 0;
            if (push_step(F, &F->last)) goto nomem;
            if (final(&C, F, 1, INFINITY)) goto done;
        }
    }
    if (flush_records(&C)) goto done;
    long n_steps = 0, n_rejected = 0;
    for (Py_ssize_t k = 0; k < C.N; k++) {
        n_steps += C.F[k].fl.n_steps;
        n_rejected += C.F[k].fl.n_rejected;
    }
    result = Py_BuildValue("(ll)", n_steps, n_rejected);
    goto done;

nomem:
    PyErr_NoMemory();
    goto done;
bad_leader:
    if (!PyErr_Occurred()) PyErr_SetString(PyExc_TypeError, "run: leader_out");
    goto done;
bad_index:
    PyErr_SetString(PyExc_IndexError, "run: a position or slot outside the network");
done:
    if (result == NULL) {                        /* what was recorded stays recorded */
        PyObject *et, *ev, *tb;
        PyErr_Fetch(&et, &ev, &tb);
        if (C.F != NULL && flush_records(&C)) PyErr_Clear();
        PyErr_Restore(et, ev, tb);
    }
    if (C.F != NULL)
        for (Py_ssize_t k = 0; k < C.N; k++) free_follower(&C.F[k]);
    PyMem_Free(C.F);
    PyMem_Free(C.leader_out);
    PyMem_Free(C.leader_slot);
    PyMem_Free(C.leader_last);
    PyMem_Free(pending.e);
    PyMem_Free(due_list);
    PyMem_Free(firing);
    PyMem_Free(fired);
    PyMem_Free(behind.e);
    PyMem_Free(triggers.e);
    for (int j = 0; j < NCOL; j++) PyMem_Free(C.vec[j].p);
    if (C.have_zb) PyBuffer_Release(&C.zb);
    PyBuffer_Release(&C.tb);
    return result;
}

static PyMethodDef methods[] = {
    {"run", (PyCFunction)(void (*)(void))run, METH_FASTCALL,
     "reference.simulate's event loop over the ideal network."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_netc", NULL, -1, methods};

PyMODINIT_FUNC PyInit__netc(void) { return PyModule_Create(&module); }
