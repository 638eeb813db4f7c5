/* driving_intention.ros._wire: the two per-vehicle loops of the node's wire format, compiled.
 *
 * An optional accelerator of ros/cdr.py and ros/cdr_answer.py (setup.py builds it when a C compiler
 * and the Python headers are there; without it those modules run their Python loops, which give the
 * same results: test/test_wire.py checks the two against each other and against rclpy).
 *
 *   vehicle_ids(buf, o, n) -> (ids, pose_offsets, o) or None
 *       The loop over the vehicles of a serialized TrackedVehicleArray: each vehicle's id string and
 *       the offset of its (8-aligned) pose, relative to the end of the 4-byte encapsulation header.
 *       None for anything the Python decoder hands to rclpy (an empty string, a string that does not
 *       end at its NUL or runs past the buffer, bytes that are not UTF-8).
 *
 *   covariances_zero(buf, at) -> bool
 *       Whether the pose and the twist covariance (36 float64 each) of every vehicle whose pose starts at
 *       relative offset at[i] (int64 bytes, as vehicle_ids gives them) are all zero (+0.0 or -0.0): the
 *       usual message, whose covariances ros/cdr.py then need not gather. ValueError for offsets whose
 *       vehicle does not lie inside the buffer.
 *
 *   first_ids(ids) -> bytes
 *       The indices (int64) of the ids that get an entry: each non-empty str id's first occurrence.
 *
 *   entries(n, keep, ids, status, reason, intention, mid, lane_id, heads, tails) -> bytes
 *       The VehicleIntention entries `keep` of an answer, from relative offset n (4-aligned): the
 *       layout of cdr_answer._entries (see there), tails = None (no paths: 8-byte heads only) or
 *       (a, a_at, count, la): every vehicle's path blocks as laid out by cdr_answer._Tails.
 *
 * Only the buffer protocol and the stable parts of the C API are used (no numpy headers).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

#define BASE 4
#define POSE_BYTES ((3 + 4 + 36) * 8)
#define TWIST_BYTES ((3 + 3 + 36) * 8)
#define TAIL_BYTES (3 * 4)
#define VEHICLE_REST (((((POSE_BYTES + 1 + 7) & ~7) + TWIST_BYTES + 3) & ~3) + TAIL_BYTES)

static uint32_t rd_u32(const unsigned char *p) {
    uint32_t v;
    memcpy(&v, p, 4);
    return v;                                   /* little-endian machines only (checked at import) */
}

static PyObject *vehicle_ids(PyObject *self, PyObject *args) {
    Py_buffer b;
    Py_ssize_t o, n;
    if (!PyArg_ParseTuple(args, "y*nn", &b, &o, &n))
        return NULL;
    const unsigned char *buf = (const unsigned char *)b.buf;
    Py_ssize_t end = b.len;
    PyObject *ids = NULL, *at = NULL, *res = NULL;
    if (n < 0 || o < 0)
        goto none;
    ids = PyList_New(n);
    at = PyBytes_FromStringAndSize(NULL, n * 8);
    if (!ids || !at)
        goto fail;
    int64_t *pa = (int64_t *)PyBytes_AS_STRING(at);
    for (Py_ssize_t i = 0; i < n; i++) {
        o = (o + 3) & ~(Py_ssize_t)3;
        if (BASE + o + 4 > end)
            goto none;
        Py_ssize_t m = (Py_ssize_t)rd_u32(buf + BASE + o);
        o += 4;
        if (m == 0 || BASE + o + m > end)
            goto none;
        const unsigned char *raw = buf + BASE + o;
        const void *nul = memchr(raw, 0, (size_t)m);
        if (nul != (const void *)(raw + m - 1))
            goto none;
        PyObject *s = PyUnicode_DecodeUTF8((const char *)raw, m - 1, "strict");
        if (!s) {
            if (!PyErr_ExceptionMatches(PyExc_UnicodeDecodeError))
                goto fail;
            PyErr_Clear();
            goto none;
        }
        PyList_SET_ITEM(ids, i, s);
        o = (o + m + 7) & ~(Py_ssize_t)7;
        pa[i] = (int64_t)o;
        o += VEHICLE_REST;
    }
    res = Py_BuildValue("(OOn)", ids, at, o);
    Py_DECREF(ids);
    Py_DECREF(at);
    PyBuffer_Release(&b);
    return res;
none:
    Py_XDECREF(ids);
    Py_XDECREF(at);
    PyBuffer_Release(&b);
    Py_RETURN_NONE;
fail:
    Py_XDECREF(ids);
    Py_XDECREF(at);
    PyBuffer_Release(&b);
    return NULL;
}

#define POSE_COV_AT ((3 + 4) * 8)               /* the covariance after Point and Quaternion */
#define TWIST_COV_AT ((3 + 3) * 8)              /* after linear and angular */

/* whether the 36 float64 at p are all zero; -0.0 is zero too (as numpy's any sees it) */
#if defined(__GNUC__)                           /* GCC and Clang: 16-byte vectors, two chains */
typedef uint64_t u64x2 __attribute__((vector_size(16)));

static int cov_zero(const unsigned char *p) {
    u64x2 a = {0, 0}, b = {0, 0}, w, x;
    for (int k = 0; k < 36; k += 4) {
        memcpy(&w, p + 8 * k, 16);
        memcpy(&x, p + 8 * k + 16, 16);
        a |= w;
        b |= x;
    }
    a |= b;
    return ((a[0] | a[1]) & 0x7fffffffffffffffULL) == 0;
}
#else
static int cov_zero(const unsigned char *p) {
    uint64_t acc = 0, w;
    for (int k = 0; k < 36; k++) {
        memcpy(&w, p + 8 * k, 8);
        acc |= w;
    }
    return (acc & 0x7fffffffffffffffULL) == 0;
}
#endif

static PyObject *covariances_zero(PyObject *self, PyObject *args) {
    Py_buffer b, a;
    if (!PyArg_ParseTuple(args, "y*y*", &b, &a))
        return NULL;
    const unsigned char *buf = (const unsigned char *)b.buf;
    Py_ssize_t n = a.len / 8;
    int zero = 1;
    if (a.len % 8) {
        PyErr_SetString(PyExc_ValueError, "covariances_zero: the offsets are not int64");
        goto fail;
    }
    for (Py_ssize_t i = 0; i < n && zero; i++) {
        int64_t o;
        memcpy(&o, (const unsigned char *)a.buf + 8 * i, 8);
        if (o < 0 || o > b.len) {
            PyErr_SetString(PyExc_ValueError, "covariances_zero: a vehicle outside the buffer");
            goto fail;
        }
        Py_ssize_t twist = (((Py_ssize_t)o + POSE_BYTES + 1 + 7) & ~(Py_ssize_t)7);
        if (BASE + twist + TWIST_BYTES > b.len) {
            PyErr_SetString(PyExc_ValueError, "covariances_zero: a vehicle outside the buffer");
            goto fail;
        }
        zero = cov_zero(buf + BASE + o + POSE_COV_AT) && cov_zero(buf + BASE + twist + TWIST_COV_AT);
    }
    PyBuffer_Release(&b);
    PyBuffer_Release(&a);
    return PyBool_FromLong(zero);
fail:
    PyBuffer_Release(&b);
    PyBuffer_Release(&a);
    return NULL;
}

/* a string's UTF-8 bytes up to its first NUL (rclpy writes C strings) */
typedef struct {
    const char *p;
    Py_ssize_t n;
} text;

static int get_text(PyObject *list, Py_ssize_t i, text *t) {
    PyObject *s = PyList_GET_ITEM(list, i);
    if (!PyUnicode_Check(s)) {
        PyErr_SetString(PyExc_TypeError, "entries: a string field is not a str");
        return -1;
    }
    Py_ssize_t n;
    const char *p = PyUnicode_AsUTF8AndSize(s, &n);
    if (!p)
        return -1;
    const char *nul = memchr(p, 0, (size_t)n);
    t->p = p;
    t->n = nul ? (Py_ssize_t)(nul - p) : n;
    return 0;
}

typedef struct {
    Py_buffer keep, status, intention, mid, heads, a, a_at, count;
    int have[8];
} bufs;

static void release(bufs *B) {
    Py_buffer *all[8] = {&B->keep, &B->status, &B->intention, &B->mid, &B->heads, &B->a, &B->a_at, &B->count};
    for (int i = 0; i < 8; i++)
        if (B->have[i])
            PyBuffer_Release(all[i]);
}

static int get_buf(PyObject *o, Py_buffer *v, int *have, Py_ssize_t min_len, const char *what) {
    if (PyObject_GetBuffer(o, v, PyBUF_SIMPLE) < 0)
        return -1;
    *have = 1;
    if (v->len < min_len) {
        PyErr_Format(PyExc_ValueError, "entries: %s holds %zd bytes, %zd needed", what, v->len, min_len);
        return -1;
    }
    return 0;
}

/* the writers of `entries`: at relative offset n, into w (NULL in the sizing pass) from offset n0 on;
   a string field is a uint32 length counting the NUL, the bytes, the NUL */
#define PUT_STRING(t)                                                                                  \
    do {                                                                                               \
        uint32_t len_ = (uint32_t)((t).n + 1);                                                         \
        if (w) {                                                                                       \
            memcpy(w + (n - n0), &len_, 4);                                                                   \
            memcpy(w + (n - n0) + 4, (t).p, (size_t)(t).n);                                                   \
            w[(n - n0) + 4 + (t).n] = 0;                                                                      \
        }                                                                                              \
        n += 4 + (t).n + 1;                                                                            \
    } while (0)
#define PAD(a)                                                                                         \
    do {                                                                                               \
        Py_ssize_t p_ = (-n) & ((a) - 1);                                                              \
        if (w && p_)                                                                                   \
            memset(w + (n - n0), 0, (size_t)p_);                                                              \
        n += p_;                                                                                       \
    } while (0)
#define PUT(src, len)                                                                                  \
    do {                                                                                               \
        if (w)                                                                                         \
            memcpy(w + (n - n0), (src), (size_t)(len));                                                       \
        n += (len);                                                                                    \
    } while (0)

static PyObject *entries(PyObject *self, PyObject *args) {
    Py_ssize_t n0;
    PyObject *keep_o, *ids, *status_o, *reason, *intention_o, *mid_o, *lane, *heads_o, *tails;
    if (!PyArg_ParseTuple(args, "nOO!OO!OOO!OO", &n0, &keep_o, &PyList_Type, &ids, &status_o, &PyList_Type,
                          &reason, &intention_o, &mid_o, &PyList_Type, &lane, &heads_o, &tails))
        return NULL;
    if (n0 & 3) {
        PyErr_SetString(PyExc_ValueError, "entries: the start offset is not 4-aligned");
        return NULL;
    }
    Py_ssize_t N = PyList_GET_SIZE(ids);
    if (PyList_GET_SIZE(reason) != N || PyList_GET_SIZE(lane) != N) {
        PyErr_SetString(PyExc_ValueError, "entries: ids, reasons and lane ids differ in length");
        return NULL;
    }
    bufs B;
    memset(&B, 0, sizeof B);
    text *tx = NULL;
    PyObject *out = NULL;
    Py_ssize_t la = 0;
    int with_tails = tails != Py_None;
    if (get_buf(keep_o, &B.keep, &B.have[0], 0, "keep") < 0 ||
        get_buf(status_o, &B.status, &B.have[1], N * 8, "status") < 0 ||
        get_buf(intention_o, &B.intention, &B.have[2], N * 8, "intention") < 0 ||
        get_buf(mid_o, &B.mid, &B.have[3], N * 52, "mid") < 0 ||
        get_buf(heads_o, &B.heads, &B.have[4], N * 8, "heads") < 0)
        goto done;
    if (with_tails) {
        PyObject *a_o, *at_o, *count_o;
        if (!PyArg_ParseTuple(tails, "OOOn", &a_o, &at_o, &count_o, &la))
            goto done;
        if (get_buf(a_o, &B.a, &B.have[5], 0, "tails") < 0 || get_buf(at_o, &B.a_at, &B.have[6], N * 8, "tail offsets") < 0 ||
            get_buf(count_o, &B.count, &B.have[7], N * 8, "path counts") < 0)
            goto done;
    }
    Py_ssize_t K = B.keep.len / 8;
    const int64_t *keep = (const int64_t *)B.keep.buf;
    const int64_t *status = (const int64_t *)B.status.buf, *intention = (const int64_t *)B.intention.buf;
    const unsigned char *mid = (const unsigned char *)B.mid.buf, *heads = (const unsigned char *)B.heads.buf;
    const unsigned char *ta = (const unsigned char *)B.a.buf;
    const int64_t *t_at = (const int64_t *)B.a_at.buf, *t_count = (const int64_t *)B.count.buf;
    tx = PyMem_Malloc(sizeof(text) * (size_t)(3 * (K ? K : 1)));
    if (!tx) {
        PyErr_NoMemory();
        goto done;
    }
    for (Py_ssize_t j = 0; j < K; j++) {         /* checks and the strings' bytes, once */
        int64_t i = keep[j];
        if (i < 0 || i >= N) {
            PyErr_SetString(PyExc_IndexError, "entries: a kept index is out of range");
            goto done;
        }
        if (status[i] < 0 || status[i] > 255 || intention[i] < 0 || intention[i] > 255) {
            PyErr_SetString(PyExc_ValueError, "entries: status or intention outside 0..255");
            goto done;
        }
        if (with_tails && t_count[i] && (t_at[i] < 0 || t_at[i] + t_count[i] * la > B.a.len)) {
            PyErr_SetString(PyExc_ValueError, "entries: a vehicle's paths lie outside the tails");
            goto done;
        }
        if (get_text(ids, i, &tx[3 * j]) < 0 || get_text(reason, i, &tx[3 * j + 1]) < 0 ||
            get_text(lane, i, &tx[3 * j + 2]) < 0)
            goto done;
    }
    unsigned char *w = NULL;
    for (int pass = 0; pass < 2; pass++) {       /* the size, then the bytes */
        Py_ssize_t n = n0;
        for (Py_ssize_t j = 0; j < K; j++) {
            int64_t i = keep[j];
            unsigned char c;
            PUT_STRING(tx[3 * j]);
            c = (unsigned char)status[i];
            PUT(&c, 1);
            PAD(4);
            PUT_STRING(tx[3 * j + 1]);
            c = (unsigned char)intention[i];
            PUT(&c, 1);
            PAD(4);
            const unsigned char *m = mid + 52 * i;   /* prob, 4 pad, ll, end, steps, 1 pad */
            if (n & 7) {
                PUT(m, 12);
                PUT(m + 16, 36);
            } else {
                PUT(m, 52);
            }
            PUT_STRING(tx[3 * j + 2]);
            PAD(4);
            PUT(heads + 8 * i, 8);
            if (with_tails) {
                int64_t k = t_count[i];
                if (k) {
                    const unsigned char *a0 = ta + t_at[i];
                    if (n & 7) {                     /* the first path starts at 4 modulo 8: no padding */
                        PUT(a0, 20);
                        PUT(a0 + 24, k * la - 24);
                    } else {
                        PUT(a0, k * la);
                    }
                }
            }
        }
        if (pass == 0) {
            out = PyBytes_FromStringAndSize(NULL, n - n0);
            if (!out)
                goto done;
            w = (unsigned char *)PyBytes_AS_STRING(out);   /* w + (n - n0): the byte at relative offset n */
        }
    }
done:
    PyMem_Free(tx);
    release(&B);
    if (PyErr_Occurred()) {
        Py_XDECREF(out);
        return NULL;
    }
    return out;
}

static PyObject *first_ids(PyObject *self, PyObject *arg) {
    if (!PyList_Check(arg)) {
        PyErr_SetString(PyExc_TypeError, "first_ids: a list is needed");
        return NULL;
    }
    Py_ssize_t N = PyList_GET_SIZE(arg), k = 0;
    PyObject *seen = PySet_New(NULL);
    PyObject *out = PyBytes_FromStringAndSize(NULL, N * 8);
    if (!seen || !out)
        goto fail;
    int64_t *o = (int64_t *)PyBytes_AS_STRING(out);
    for (Py_ssize_t i = 0; i < N; i++) {
        PyObject *v = PyList_GET_ITEM(arg, i);
        if (!PyUnicode_Check(v) || PyUnicode_GET_LENGTH(v) == 0)
            continue;
        int has = PySet_Contains(seen, v);
        if (has < 0 || (!has && PySet_Add(seen, v) < 0))
            goto fail;
        if (!has)
            o[k++] = (int64_t)i;
    }
    Py_DECREF(seen);
    if (_PyBytes_Resize(&out, k * 8) < 0)
        return NULL;
    return out;
fail:
    Py_XDECREF(seen);
    Py_XDECREF(out);
    return NULL;
}

static PyMethodDef methods[] = {
    {"first_ids", first_ids, METH_O, "The indices of each non-empty id's first occurrence."},
    {"vehicle_ids", vehicle_ids, METH_VARARGS, "The ids and pose offsets of a TrackedVehicleArray's vehicles."},
    {"covariances_zero", covariances_zero, METH_VARARGS, "Whether every vehicle's pose and twist covariance is zero."},
    {"entries", entries, METH_VARARGS, "The VehicleIntention entries of an answer, as bytes."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_wire", NULL, -1, methods};

PyMODINIT_FUNC PyInit__wire(void) {
    const uint16_t one = 1;
    if (*(const unsigned char *)&one != 1) {
        PyErr_SetString(PyExc_ImportError, "_wire: little-endian machines only");
        return NULL;
    }
    return PyModule_Create(&module);
}
