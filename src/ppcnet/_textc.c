/* The event log's reception lines, compiled (issue 10): event_log._reception_lines'
 * text for a batch of RECEPTION_DTYPE rows in one call, where the Python
 * formatting (a "%" of every row, the repr of its floats) cost most of the
 * monitor's reception path. event_log.py stays the definition; this returns
 * exactly its text, tested against it and against json.dumps of every record's
 * dict (tests/unit/test_event_log_text.py).
 *
 * reception_lines(node, rows) -> str, or None
 *   rows: a C-contiguous buffer of RECEPTION_DTYPE rows (the record array, or
 *   the payload bytes it views), ROW bytes a row, little-endian, packed.
 *   Floats are written as Python's repr (json.dumps writes float.__repr__):
 *   PyOS_double_to_string(x, 'r', 0, Py_DTSF_ADD_DOT_0), the function
 *   float.__repr__ calls; integers in decimal; adverse true/false; a wall
 *   latency that is not finite null. None when t, t_sent, s_before, s_after or
 *   latency_injected is not finite in some row: the caller writes json.dumps'
 *   NaN/Infinity text then (event_log._reception_dumps).
 *
 * The repr of t, t_sent and latency_injected is kept in a small table keyed by
 * the float's bits (an instant is received by every out-neighbour of its
 * sender, in batches of their own; the injected latency is mostly 0.0): the
 * text is repr's either way, -0.0 and 0.0 have different bits.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* RECEPTION_DTYPE's layout (event_log.py asserts it against messages.py's dtype) */
#define ROW 77
#define OFF_T 0
#define OFF_SENDER 8
#define OFF_SEQ 12
#define OFF_T_SENT 20
#define OFF_ADVERSE 28
#define OFF_S_BEFORE 45
#define OFF_S_AFTER 53
#define OFF_LATENCY_WALL 61
#define OFF_LATENCY_INJECTED 69

#define REPR_MAX 32                 /* repr of a double: at most 24 characters */
#define TABLE_BITS 12

typedef struct {
    uint64_t bits;
    unsigned char len;              /* 0: empty */
    char text[REPR_MAX - 1];
} slot_t;

static slot_t table[1 << TABLE_BITS];   /* under the GIL: one caller at a time */

static uint64_t load64(const unsigned char *p) {
    uint64_t v = 0;
    for (int k = 7; k >= 0; k--) v = (v << 8) | p[k];
    return v;
}

static uint32_t load32(const unsigned char *p) {
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static double as_double(uint64_t bits) {
    double x;
    memcpy(&x, &bits, sizeof x);
    return x;
}

/* repr(x) written at out; its length, or -1 with an exception set */
static int repr_into(double x, char *out) {
    char *s = PyOS_double_to_string(x, 'r', 0, Py_DTSF_ADD_DOT_0, NULL);
    if (s == NULL) return -1;
    size_t n = strlen(s);
    if (n >= REPR_MAX) {
        PyMem_Free(s);
        PyErr_SetString(PyExc_SystemError, "_textc: a float's repr longer than expected");
        return -1;
    }
    memcpy(out, s, n);
    PyMem_Free(s);
    return (int)n;
}

/* repr of the double with these bits, through the table */
static int repr_cached(uint64_t bits, char *out) {
    slot_t *e = &table[(bits * UINT64_C(0x9E3779B97F4A7C15)) >> (64 - TABLE_BITS)];
    if (e->len && e->bits == bits) {
        memcpy(out, e->text, e->len);
        return e->len;
    }
    int n = repr_into(as_double(bits), out);
    if (n > 0 && n < REPR_MAX - 1) {
        e->bits = bits;
        e->len = (unsigned char)n;
        memcpy(e->text, out, (size_t)n);
    }
    return n;
}

/* the column's last repr in this call (s_before repeats across the rows of one update) */
typedef struct {
    uint64_t bits;
    int len;                        /* -1: none yet */
    char text[REPR_MAX];
} memo_t;

static int repr_memo(memo_t *m, uint64_t bits, char *out) {
    if (m->len < 0 || m->bits != bits) {
        int n = repr_into(as_double(bits), m->text);
        if (n < 0) return -1;
        m->bits = bits;
        m->len = n;
    }
    memcpy(out, m->text, (size_t)m->len);
    return m->len;
}

static char *put_u64(char *p, unsigned long long v) {
    char tmp[24];
    int n = 0;
    do {
        tmp[n++] = (char)('0' + v % 10);
        v /= 10;
    } while (v);
    while (n) *p++ = tmp[--n];
    return p;
}

#define PUT(p, lit) (memcpy((p), (lit), sizeof(lit) - 1), (p) + sizeof(lit) - 1)

static const char L_T[] = "{\"type\": \"reception\", \"t\": ";
static const char L_NODE[] = ", \"node\": ";
static const char L_SENDER[] = ", \"sender\": ";
static const char L_SEQ[] = ", \"seq\": ";
static const char L_T_SENT[] = ", \"t_sent\": ";
static const char L_ADVERSE[] = ", \"adverse\": ";
static const char L_S_BEFORE[] = ", \"s_before\": ";
static const char L_S_AFTER[] = ", \"s_after\": ";
static const char L_WALL[] = ", \"latency_wall\": ";
static const char L_INJECTED[] = ", \"latency_injected\": ";
static const char L_END[] = "}\n";

/* the most one row can take: the literals, six floats, node, sender and seq, "false" */
#define ROW_TEXT_MAX (sizeof L_T + sizeof L_NODE + sizeof L_SENDER + sizeof L_SEQ \
                      + sizeof L_T_SENT + sizeof L_ADVERSE + sizeof L_S_BEFORE \
                      + sizeof L_S_AFTER + sizeof L_WALL + sizeof L_INJECTED + sizeof L_END \
                      + 6 * REPR_MAX + 3 * 24 + 8)
#define STACK_ROWS 16

static PyObject *reception_lines(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "reception_lines() takes 2 arguments (node, rows)");
        return NULL;
    }
    long long node = PyLong_AsLongLong(args[0]);
    if (node == -1 && PyErr_Occurred()) return NULL;
    Py_buffer view;
    if (PyObject_GetBuffer(args[1], &view, PyBUF_SIMPLE) < 0) return NULL;
    PyObject *result = NULL;
    char stack[STACK_ROWS * ROW_TEXT_MAX];
    char *buf = stack;
    if (view.len % ROW) {
        PyErr_Format(PyExc_ValueError, "reception_lines(): %zd bytes are not whole %d-byte rows",
                     view.len, ROW);
        goto done;
    }
    Py_ssize_t count = view.len / ROW;
    const unsigned char *row = view.buf;
    /* every row's floats finite first: None before any formatting otherwise */
    for (Py_ssize_t i = 0; i < count; i++, row += ROW) {
        if (!isfinite(as_double(load64(row + OFF_T))) ||
            !isfinite(as_double(load64(row + OFF_T_SENT))) ||
            !isfinite(as_double(load64(row + OFF_S_BEFORE))) ||
            !isfinite(as_double(load64(row + OFF_S_AFTER))) ||
            !isfinite(as_double(load64(row + OFF_LATENCY_INJECTED)))) {
            result = Py_None;
            Py_INCREF(result);
            goto done;
        }
    }
    if (count > STACK_ROWS) {
        if ((size_t)count > PY_SSIZE_T_MAX / ROW_TEXT_MAX) {
            PyErr_NoMemory();
            goto done;
        }
        buf = PyMem_Malloc((size_t)count * ROW_TEXT_MAX);
        if (buf == NULL) {
            PyErr_NoMemory();
            goto done;
        }
    }
    char node_text[24];
    char *q = node_text;
    if (node < 0) {
        *q++ = '-';
        q = put_u64(q, 0ULL - (unsigned long long)node);
    } else {
        q = put_u64(q, (unsigned long long)node);
    }
    size_t node_len = (size_t)(q - node_text);
    memo_t before = {0, -1, {0}}, after = {0, -1, {0}};
    char *p = buf;
    row = view.buf;
    for (Py_ssize_t i = 0; i < count; i++, row += ROW) {
        uint64_t t = load64(row + OFF_T), ts = load64(row + OFF_T_SENT);
        double wall = as_double(load64(row + OFF_LATENCY_WALL));
        int n;
        p = PUT(p, L_T);
        char *t_text = p;
        if ((n = repr_cached(t, p)) < 0) goto done;
        p += n;
        p = PUT(p, L_NODE);
        memcpy(p, node_text, node_len);
        p += node_len;
        p = PUT(p, L_SENDER);
        p = put_u64(p, load32(row + OFF_SENDER));
        p = PUT(p, L_SEQ);
        p = put_u64(p, load64(row + OFF_SEQ));
        p = PUT(p, L_T_SENT);
        if (ts == t) {
            memmove(p, t_text, (size_t)n);
        } else if ((n = repr_cached(ts, p)) < 0) {
            goto done;
        }
        p += n;
        p = PUT(p, L_ADVERSE);
        if (row[OFF_ADVERSE]) p = PUT(p, "true");
        else p = PUT(p, "false");
        p = PUT(p, L_S_BEFORE);
        if ((n = repr_memo(&before, load64(row + OFF_S_BEFORE), p)) < 0) goto done;
        p += n;
        p = PUT(p, L_S_AFTER);
        if ((n = repr_memo(&after, load64(row + OFF_S_AFTER), p)) < 0) goto done;
        p += n;
        p = PUT(p, L_WALL);
        if (isfinite(wall)) {
            if ((n = repr_into(wall, p)) < 0) goto done;
            p += n;
        } else {
            p = PUT(p, "null");
        }
        p = PUT(p, L_INJECTED);
        if ((n = repr_cached(load64(row + OFF_LATENCY_INJECTED), p)) < 0) goto done;
        p += n;
        p = PUT(p, L_END);
    }
    Py_ssize_t len = p - buf;
    result = PyUnicode_New(len, 127);
    if (result != NULL) memcpy(PyUnicode_DATA(result), buf, (size_t)len);
done:
    if (buf != stack) PyMem_Free(buf);
    PyBuffer_Release(&view);
    return result;
}

static PyMethodDef methods[] = {
    {"reception_lines", (PyCFunction)(void (*)(void))reception_lines, METH_FASTCALL,
     "reception_lines(node, rows) -> the event log's lines of the rows, or None"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_textc", NULL, -1, methods};

PyMODINIT_FUNC PyInit__textc(void) {
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    if (PyModule_AddIntConstant(m, "ROW", ROW) < 0) goto fail;
    PyObject *offsets = Py_BuildValue("(iiiiiiiii)", OFF_T, OFF_SENDER, OFF_SEQ, OFF_T_SENT,
                                      OFF_ADVERSE, OFF_S_BEFORE, OFF_S_AFTER, OFF_LATENCY_WALL,
                                      OFF_LATENCY_INJECTED);
    if (offsets == NULL || PyModule_AddObject(m, "OFFSETS", offsets) < 0) {
        Py_XDECREF(offsets);
        goto fail;
    }
    return m;
fail:
    Py_DECREF(m);
    return NULL;
}
