/* metrics.Audit._add_bounded's passes over a block of the grid, compiled
 * (issue 10): one pass over the block's states instead of some twenty numpy
 * passes and temporaries of N x T values. The numpy code in metrics.py stays
 * the definition (and the path without a compiler); this computes the very
 * same values in the same order: every element the same IEEE operations as
 * numpy's elementwise ufuncs (no fused multiply-adds: -ffp-contract=off),
 * the sparse sums in Graph.a_sparse's slot order, the column norms as
 * np.linalg.norm(axis=0) sums them (row 0 first, then each row in turn), and
 * maxima and minima NaN where a NaN is (numpy's max, min and maximum).
 * tests/crosscheck/test_audit_compiled.py checks it bit for bit. held (below):
 * stream.StreamSamples' held values of a block, the same values as its numpy.
 *
 * block(z, zhat, s, rho, z0, zhat0, h, b, starts, cols, weights, offsets,
 *       extras, thresholds, sampled, out) -> None, with N followers and T columns:
 *   z, zhat, s, rho: (N, T) float64, rows of contiguous values (z may be a view
 *     of the window: any row stride); zhat is read only with ``sampled``
 *   z0, zhat0: (T,); h, b: (N,); starts (N + 1,), cols, weights: A's nonzeros
 *     row by row, each row's in order of column (Graph._a_slots' order);
 *   offsets (K, N), extras (M, N), thresholds (L, N) float64;
 *   out: (samp_max, samp_low, z_top, zhat_top, d_top, cont_max (K, N),
 *     cont_low (K, N), leader (T,), bound_norm (M, T), s_max (N,), s_count (L,) int64),
 *     written:
 *   with varrho = rho + s and d = z - z0,
 *   samp_max[r]   = max_t |h z - sum_j w zhat_j - b zhat0| / varrho   (with ``sampled``)
 *   samp_low[r]   = min_t varrho
 *   z_top, zhat_top, d_top: metrics._abs_top of z, zhat, d
 *   cont_max[k,r] = max_t |h d - sum_j w d_j| / (varrho + offsets[k]); cont_low: the min of the latter
 *   leader[t]     = ||d[:, t]||_2; bound_norm[m, t] = ||rho[:, t] + extras[m]||_2
 *   s_max[r]      = max_t s; s_count[l] = #{(r, t): s > thresholds[l, r]}
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define MAXBUF 32
#define MAXK 4            /* offsets: the audit's delta and delta_net */

typedef struct { Py_buffer v[MAXBUF]; int n; } bufs_t;

static void release(bufs_t *B) {
    for (int i = 0; i < B->n; i++) PyBuffer_Release(&B->v[i]);
    B->n = 0;
}

/* a float64 (or int64: fmt "q") buffer of ``ndim`` dimensions, rows of contiguous items */
static Py_buffer *get(bufs_t *B, PyObject *o, int ndim, const char *fmt, int writable,
                      const char *name) {
    if (B->n == MAXBUF) {
        PyErr_SetString(PyExc_TypeError, "too many arrays");
        return NULL;
    }
    Py_buffer *v = &B->v[B->n];
    int flags = PyBUF_STRIDES | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(o, v, flags)) return NULL;
    B->n++;
    if (v->ndim != ndim || v->itemsize != 8 || v->format == NULL
        || !(strcmp(v->format, fmt) == 0 || (fmt[0] == 'q' && strcmp(v->format, "l") == 0))
        || (ndim >= 1 && v->shape[ndim - 1] > 1 && v->strides[ndim - 1] != 8)) {
        PyErr_Format(PyExc_TypeError, "_auditc: %s must be %d-d %s with contiguous rows", name,
                     ndim, fmt[0] == 'q' ? "int64" : "float64");
        return NULL;
    }
    return v;
}

/* a 2-d buffer read or written as [k * ncols + r]: its rows one after the other */
static int packed(Py_buffer *v, const char *name) {
    if (v->ndim == 2 && v->shape[0] > 1 && v->strides[0] != v->shape[1] * 8) {
        PyErr_Format(PyExc_TypeError, "_auditc: %s must be C-contiguous", name);
        return 0;
    }
    return 1;
}

static int shape_is(Py_buffer *v, Py_ssize_t a, Py_ssize_t b, const char *name) {
    if (v->shape[0] != a || (v->ndim == 2 && v->shape[1] != b)) {
        PyErr_Format(PyExc_ValueError, "_auditc: %s has the wrong shape", name);
        return 0;
    }
    return 1;
}

#define ROW(v, r) ((double *)((char *)(v)->buf + (r) * ((v)->ndim == 2 ? (v)->strides[0] : 0)))

/* numpy's max and min of a row: NaN if one is */
typedef struct { double max, min; int nan; } range_t;
static inline __attribute__((always_inline)) void see(range_t *R, double x) {
    if (x != x) R->nan = 1;
    else {
        if (x > R->max) R->max = x;
        if (x < R->min) R->min = x;
    }
}
static inline double top_of(const range_t *R) {       /* metrics._abs_top */
    if (R->nan) return NAN;
    double neg = -R->min;
    return R->max >= neg ? R->max : neg;
}

static PyObject *block(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 16) {
        PyErr_SetString(PyExc_TypeError, "block takes 16 arguments");
        return NULL;
    }
    bufs_t B = {.n = 0};
    PyObject *result = NULL;
    double *acc = NULL;
    int sampled = PyObject_IsTrue(args[14]);
    if (sampled < 0) return NULL;
    PyObject *out = args[15];
    if (!PyTuple_Check(out) || PyTuple_GET_SIZE(out) != 11) {
        PyErr_SetString(PyExc_TypeError, "block: out must be a tuple of 11 arrays");
        return NULL;
    }
    Py_buffer *z = get(&B, args[0], 2, "d", 0, "z"), *zh = NULL, *s, *rho, *z0, *zh0, *h, *b,
              *st, *co, *w, *off, *ext, *thr;
    if (z == NULL) goto done;
    Py_ssize_t N = z->shape[0], T = z->shape[1];
    if (!(zh = get(&B, args[1], 2, "d", 0, "zhat")) || !(s = get(&B, args[2], 2, "d", 0, "s"))
        || !(rho = get(&B, args[3], 2, "d", 0, "rho")) || !(z0 = get(&B, args[4], 1, "d", 0, "z0"))
        || !(zh0 = get(&B, args[5], 1, "d", 0, "zhat0")) || !(h = get(&B, args[6], 1, "d", 0, "h"))
        || !(b = get(&B, args[7], 1, "d", 0, "b")) || !(st = get(&B, args[8], 1, "q", 0, "starts"))
        || !(co = get(&B, args[9], 1, "q", 0, "cols"))
        || !(w = get(&B, args[10], 1, "d", 0, "weights"))
        || !(off = get(&B, args[11], 2, "d", 0, "offsets"))
        || !(ext = get(&B, args[12], 2, "d", 0, "extras"))
        || !(thr = get(&B, args[13], 2, "d", 0, "thresholds")))
        goto done;
    Py_ssize_t K = off->shape[0], M = ext->shape[0], L = thr->shape[0];
    if (!packed(off, "offsets") || !packed(ext, "extras") || !packed(thr, "thresholds"))
        goto done;
    if (K > MAXK) {
        PyErr_SetString(PyExc_ValueError, "block: at most 4 offsets");
        goto done;
    }
    if (!shape_is(s, N, T, "s") || !shape_is(rho, N, T, "rho") || !shape_is(z0, T, 0, "z0")
        || !shape_is(h, N, 0, "h") || !shape_is(b, N, 0, "b") || !shape_is(st, N + 1, 0, "starts")
        || !shape_is(w, co->shape[0], 0, "weights") || (K && !shape_is(off, K, N, "offsets"))
        || (M && !shape_is(ext, M, N, "extras")) || (L && !shape_is(thr, L, N, "thresholds"))
        || (sampled && (!shape_is(zh, N, T, "zhat") || !shape_is(zh0, T, 0, "zhat0"))))
        goto done;
    const int64_t *start = (const int64_t *)st->buf, *col = (const int64_t *)co->buf;
    Py_ssize_t nnz = co->shape[0];
    if (start[0] != 0 || start[N] != nnz) {
        PyErr_SetString(PyExc_ValueError, "block: starts must run from 0 to len(cols)");
        goto done;
    }
    for (Py_ssize_t r = 0; r < N; r++)
        if (start[r + 1] < start[r]) {
            PyErr_SetString(PyExc_ValueError, "block: starts must not decrease");
            goto done;
        }
    for (Py_ssize_t e = 0; e < nnz; e++)
        if (col[e] < 0 || col[e] >= N) {
            PyErr_SetString(PyExc_ValueError, "block: a column outside the rows");
            goto done;
        }
    static const char *names[11] = {"samp_max", "samp_low", "z_top", "zhat_top", "d_top",
                                    "cont_max", "cont_low", "leader", "bound_norm", "s_max",
                                    "s_count"};
    static const int dims[11] = {1, 1, 1, 1, 1, 2, 2, 1, 2, 1, 1};
    Py_buffer *o[11];
    for (int i = 0; i < 11; i++) {
        if (!(o[i] = get(&B, PyTuple_GET_ITEM(out, i), dims[i], i == 10 ? "q" : "d", 1, names[i])))
            goto done;
        Py_ssize_t a = i == 5 || i == 6 ? K : i == 8 ? M : i == 10 ? L : i == 7 ? T : N;
        Py_ssize_t c = i == 8 ? T : N;
        if (!(dims[i] == 1 ? shape_is(o[i], a, 0, names[i]) : (a == 0 || shape_is(o[i], a, c, names[i])))
            || !packed(o[i], names[i]))
            goto done;
    }
    const double *Z0 = (const double *)z0->buf, *ZH0 = sampled ? (const double *)zh0->buf : NULL;
    const double *H = (const double *)h->buf, *Bv = (const double *)b->buf, *W = (const double *)w->buf;
    double *samp_max = (double *)o[0]->buf, *samp_low = (double *)o[1]->buf;
    double *z_top = (double *)o[2]->buf, *zhat_top = (double *)o[3]->buf, *d_top = (double *)o[4]->buf;
    double *leader = (double *)o[7]->buf, *s_max = (double *)o[9]->buf;
    int64_t *s_count = (int64_t *)o[10]->buf;
    for (Py_ssize_t l = 0; l < L; l++) s_count[l] = 0;
    /* the column sums of the norms (M of them), then four rows of scratch: varrho, d, the sums */
    acc = PyMem_Malloc(sizeof(double) * (size_t)((M + 4) * (T > 0 ? T : 1)));
    if (acc == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    double *vr = acc + M * T, *dr = vr + T, *sum = dr + T, *q = sum + T;
    const double *OFF = (const double *)off->buf, *EXT = (const double *)ext->buf;
    const double *THR = (const double *)thr->buf;
    for (Py_ssize_t r = 0; r < N; r++) {
        const double *zr = ROW(z, r), *sr = ROW(s, r), *rr = ROW(rho, r);
        const Py_ssize_t e0 = start[r], e1 = start[r + 1];
        const double hr = H[r], br = Bv[r];
        range_t Rz = {-INFINITY, INFINITY, 0}, Rd = Rz, Rs = Rz, Rv = Rz;
        for (Py_ssize_t t = 0; t < T; t++) {
            vr[t] = rr[t] + sr[t];                          /* varrho = rho + s */
            dr[t] = zr[t] - Z0[t];                           /* d = z - z0 */
        }
        for (Py_ssize_t t = 0; t < T; t++) {
            see(&Rz, zr[t]);
            see(&Rd, dr[t]);
            see(&Rs, sr[t]);
            see(&Rv, vr[t]);
        }
        z_top[r] = top_of(&Rz);
        d_top[r] = top_of(&Rd);
        s_max[r] = Rs.nan ? NAN : Rs.max;
        samp_low[r] = Rv.nan ? NAN : Rv.min;
        for (Py_ssize_t l = 0; l < L; l++) {
            const double bar = THR[l * N + r];
            int64_t above = 0;
            for (Py_ssize_t t = 0; t < T; t++) above += sr[t] > bar;
            s_count[l] += above;
        }
        if (r == 0)                                          /* np.linalg.norm(d, axis=0) */
            for (Py_ssize_t t = 0; t < T; t++) leader[t] = dr[t] * dr[t];
        else
            for (Py_ssize_t t = 0; t < T; t++) leader[t] = leader[t] + dr[t] * dr[t];
        for (Py_ssize_t m = 0; m < M; m++) {                 /* ||rho + extra||_2 */
            const double x = EXT[m * N + r];
            double *am = acc + m * T;
            if (r == 0)
                for (Py_ssize_t t = 0; t < T; t++) am[t] = (rr[t] + x) * (rr[t] + x);
            else
                for (Py_ssize_t t = 0; t < T; t++) am[t] = am[t] + (rr[t] + x) * (rr[t] + x);
        }
        if (sampled) {                                       /* eq:sampled_error_stacked */
            const double *zhr = ROW(zh, r);
            range_t Rzh = Rz, Rq = Rz;
            Rzh.nan = Rq.nan = 0;
            Rzh.max = Rq.max = -INFINITY;
            Rzh.min = Rq.min = INFINITY;
            for (Py_ssize_t t = 0; t < T; t++) see(&Rzh, zhr[t]);
            zhat_top[r] = top_of(&Rzh);
            if (e0 == e1)
                for (Py_ssize_t t = 0; t < T; t++) sum[t] = 0.0;
            for (Py_ssize_t e = e0; e < e1; e++) {          /* Graph.a_sparse's slot order */
                const double *zj = ROW(zh, col[e]), we = W[e];
                if (e == e0)
                    for (Py_ssize_t t = 0; t < T; t++) sum[t] = zj[t] * we;
                else
                    for (Py_ssize_t t = 0; t < T; t++) sum[t] = sum[t] + zj[t] * we;
            }
            for (Py_ssize_t t = 0; t < T; t++) {
                double v = hr * zr[t] - sum[t];
                v = v - br * ZH0[t];
                q[t] = fabs(v) / vr[t];
            }
            for (Py_ssize_t t = 0; t < T; t++) see(&Rq, q[t]);
            samp_max[r] = Rq.nan ? NAN : Rq.max;
        }
        if (e0 == e1)                                        /* eq:actual_error_stacked */
            for (Py_ssize_t t = 0; t < T; t++) sum[t] = 0.0;
        for (Py_ssize_t e = e0; e < e1; e++) {
            const double *zj = ROW(z, col[e]), we = W[e];
            if (e == e0)
                for (Py_ssize_t t = 0; t < T; t++) sum[t] = (zj[t] - Z0[t]) * we;
            else
                for (Py_ssize_t t = 0; t < T; t++) sum[t] = sum[t] + (zj[t] - Z0[t]) * we;
        }
        for (Py_ssize_t t = 0; t < T; t++) sum[t] = fabs(hr * dr[t] - sum[t]);
        for (Py_ssize_t k = 0; k < K; k++) {
            const double o_k = OFF[k * N + r];
            range_t Rc = Rz, Rw = Rz;
            Rc.nan = Rw.nan = 0;
            Rc.max = Rw.max = -INFINITY;
            Rc.min = Rw.min = INFINITY;
            for (Py_ssize_t t = 0; t < T; t++) {
                const double wide = vr[t] + o_k;
                see(&Rc, sum[t] / wide);
                see(&Rw, wide);
            }
            ((double *)o[5]->buf)[k * N + r] = Rc.nan ? NAN : Rc.max;
            ((double *)o[6]->buf)[k * N + r] = Rw.nan ? NAN : Rw.min;
        }
    }
    for (Py_ssize_t m = 0; m < M; m++) {
        double *bn = (double *)((char *)o[8]->buf + m * o[8]->strides[0]);
        for (Py_ssize_t t = 0; t < T; t++) bn[t] = sqrt(acc[m * T + t]);
    }
    for (Py_ssize_t t = 0; t < T; t++) leader[t] = sqrt(leader[t]);
    result = Py_None;
    Py_INCREF(result);
done:
    PyMem_Free(acc);
    release(&B);
    return result;
}

/* held(rows, times, t, clip, cols, first, last) -> None: stream.StreamSamples' held values,
 * what _last_at's index and the gathers of its block give, for every row at once:
 *   rows (R,) int64 in [0, n), times (R,) float64: the block's records, in time order;
 *   t (T,): the block's instants; clip (n,) uint8: rows with no sample before (_held's clip:
 *   before a row's first record, that one);
 *   cols: a tuple of (prev (n,), values (R,), out (n, T)) float64: out[r, c] = values of the
 *   row's last record at or before t[c] (times <= t[c]), else values of its first record where
 *   clip[r], else prev[r];
 *   first, last (n,) int64: each row's first and last record (-1: none). */
static PyObject *held(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "held takes 7 arguments");
        return NULL;
    }
    bufs_t B = {.n = 0};
    PyObject *result = NULL;
    Py_ssize_t *order = NULL, *at = NULL;
    Py_buffer *rw, *tm, *tb, *cl, *fi, *la;
    if (!(rw = get(&B, args[0], 1, "q", 0, "rows")) || !(tm = get(&B, args[1], 1, "d", 0, "times"))
        || !(tb = get(&B, args[2], 1, "d", 0, "t")) || !(fi = get(&B, args[5], 1, "q", 1, "first"))
        || !(la = get(&B, args[6], 1, "q", 1, "last")))
        goto done;
    cl = &B.v[B.n];                                         /* (B.n < MAXBUF: five so far) */
    if (PyObject_GetBuffer(args[3], cl, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT)) goto done;
    B.n++;
    Py_ssize_t R = rw->shape[0], T = tb->shape[0], n = fi->shape[0];
    if (cl->itemsize != 1 || cl->len != n || !shape_is(tm, R, 0, "times") || !shape_is(la, n, 0, "last")) {
        PyErr_SetString(PyExc_ValueError, "held: clip, first and last must be (n,), times (R,)");
        goto done;
    }
    PyObject *cols = args[4];
    if (!PyTuple_Check(cols) || PyTuple_GET_SIZE(cols) > 8) {
        PyErr_SetString(PyExc_TypeError, "held: cols must be a tuple of at most 8 triples");
        goto done;
    }
    Py_ssize_t J = PyTuple_GET_SIZE(cols);
    Py_buffer *prev[8], *val[8], *out[8];
    for (Py_ssize_t j = 0; j < J; j++) {
        PyObject *c = PyTuple_GET_ITEM(cols, j);
        if (!PyTuple_Check(c) || PyTuple_GET_SIZE(c) != 3) {
            PyErr_SetString(PyExc_TypeError, "held: each of cols must be (prev, values, out)");
            goto done;
        }
        if (!(prev[j] = get(&B, PyTuple_GET_ITEM(c, 0), 1, "d", 0, "prev"))
            || !(val[j] = get(&B, PyTuple_GET_ITEM(c, 1), 1, "d", 0, "values"))
            || !(out[j] = get(&B, PyTuple_GET_ITEM(c, 2), 2, "d", 1, "out"))
            || !shape_is(prev[j], n, 0, "prev") || !shape_is(val[j], R, 0, "values")
            || !shape_is(out[j], n, T, "out"))
            goto done;
    }
    const int64_t *row = (const int64_t *)rw->buf;
    const double *time = (const double *)tm->buf, *t = (const double *)tb->buf;
    const unsigned char *clip = (const unsigned char *)cl->buf;
    int64_t *first = (int64_t *)fi->buf, *lastr = (int64_t *)la->buf;
    order = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)(R > 0 ? R : 1));
    at = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)(n + 1));
    if (order == NULL || at == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    for (Py_ssize_t r = 0; r <= n; r++) at[r] = 0;       /* the records by row, in time order */
    for (Py_ssize_t e = 0; e < R; e++) {
        if (row[e] < 0 || row[e] >= n) {
            PyErr_SetString(PyExc_ValueError, "held: a record's row outside [0, n)");
            goto done;
        }
        at[row[e] + 1]++;
    }
    for (Py_ssize_t r = 0; r < n; r++) at[r + 1] += at[r];
    for (Py_ssize_t e = 0; e < R; e++) order[at[row[e]]++] = e;
    for (Py_ssize_t r = n; r > 0; r--) at[r] = at[r - 1];  /* back to the starts */
    at[0] = 0;
    for (Py_ssize_t r = 0; r < n; r++) {
        const Py_ssize_t *mine = order + at[r];
        Py_ssize_t cnt = at[r + 1] - at[r], p = 0;
        first[r] = cnt ? mine[0] : -1;
        lastr[r] = cnt ? mine[cnt - 1] : -1;
        for (Py_ssize_t c = 0; c < T; c++) {
            while (p < cnt && time[mine[p]] <= t[c]) p++;
            Py_ssize_t e = p ? mine[p - 1] : (clip[r] && cnt ? mine[0] : -1);
            for (Py_ssize_t j = 0; j < J; j++) {
                double *o = (double *)((char *)out[j]->buf + r * out[j]->strides[0]);
                o[c] = e >= 0 ? ((const double *)val[j]->buf)[e] : ((const double *)prev[j]->buf)[r];
            }
        }
    }
    result = Py_None;
    Py_INCREF(result);
done:
    PyMem_Free(order);
    PyMem_Free(at);
    release(&B);
    return result;
}

static PyMethodDef methods[] = {
    {"block", (PyCFunction)(void (*)(void))block, METH_FASTCALL,
     "metrics.Audit._add_bounded's passes over a block (see the module's comment)"},
    {"held", (PyCFunction)(void (*)(void))held, METH_FASTCALL,
     "stream.StreamSamples' held values of a block (see its comment)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_auditc", NULL, -1, methods};

PyMODINIT_FUNC PyInit__auditc(void) { return PyModule_Create(&module); }
