/* driving_intention/_buffers.h: the argument check the core's C kernels share (models/_hmm.c, _resample.c,
 * _lanes.c, _paths.c; header only, included by each).
 *
 * A kernel reads and writes numpy arrays through the buffer protocol: each argument must be C-contiguous, of
 * the expected item type and of exactly the expected number of items, or the call raises -- so a kernel never
 * reads or writes outside the memory it was given. */
#ifndef DRIVING_INTENTION_BUFFERS_H
#define DRIVING_INTENTION_BUFFERS_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

enum { DI_F64, DI_I64, DI_BYTE, DI_C128 };   /* float64, int64, bool / uint8, complex128 */

/* Take the buffer of `o` into `v` (`*have` = 1 once held: release it whatever follows): C-contiguous, items of
 * `kind`, exactly `count` of them (count < 0: any number), writable if asked. -1 with a TypeError / ValueError
 * naming `func` and `what` otherwise. */
static int di_buffer(PyObject *o, Py_buffer *v, int *have, Py_ssize_t count, int kind, int writable,
                     const char *func, const char *what) {
    if (PyObject_GetBuffer(o, v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0)
        return -1;
    *have = 1;
    const char *f = v->format ? v->format : "B";
    if (*f == '<' || *f == '=' || *f == '@')
        f++;
    static const char *names[] = {"float64", "int64", "bool or uint8", "complex128"};
    const Py_ssize_t size = kind == DI_BYTE ? 1 : kind == DI_C128 ? 16 : 8;
    const int fits = v->itemsize == size &&
                     (kind == DI_F64 ? strcmp(f, "d") == 0
                      : kind == DI_I64 ? (strcmp(f, "q") == 0 || strcmp(f, "l") == 0)
                      : kind == DI_C128 ? strcmp(f, "Zd") == 0
                                        : (strcmp(f, "?") == 0 || strcmp(f, "B") == 0));
    if (!fits) {
        PyErr_Format(PyExc_TypeError, "%s: %s must be %s (got format %s, %zd bytes per item)", func, what,
                     names[kind], v->format ? v->format : "B", v->itemsize);
        return -1;
    }
    if (count >= 0 && v->len != count * size) {
        PyErr_Format(PyExc_ValueError, "%s: %s holds %zd items, %zd expected", func, what, v->len / size, count);
        return -1;
    }
    return 0;
}

/* Release the buffers b[0 .. n-1] that are held. */
static void di_release(Py_buffer *b, const int *have, int n) {
    for (int i = 0; i < n; i++)
        if (have[i])
            PyBuffer_Release(&b[i]);
}

#endif
