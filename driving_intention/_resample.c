/* driving_intention._resample: resample.states_at's rule, compiled (one loop per query).
 *
 * An optional accelerator of resample.py (setup.py builds it when a C compiler and the Python headers are
 * there; without it states_at runs its numpy form, which gives the same states: test/test_resample_kernel.py
 * checks the two against each other on jittered, gapped, extrapolated and unsorted-looking input).
 *
 *   states(t, vals, q, out, flags, P, K, V, n, sub_dt, max_gap_s, max_extrapolation_s)
 *         t      (P, K)    float64  each query's observation times, ascending, empty places -inf at the front
 *         vals   (P, K, V) float64  their values: x, y, cos(heading), sin(heading), speed (NaN = unknown), ...
 *         q      (P,)      float64  query times
 *         out    (5, P)    float64  written: x, y, speed of the smoothed state (NaN: not covered), and the
 *                                   sums of the heading's cos and sin (the caller takes their arctan2 with numpy,
 *                                   so the heading is numpy's to the last bit too)
 *         flags  (3, P)    uint8    written: covered, exact, extrapolated
 *       n sub-times q, q - sub_dt, ..., q - (n-1) sub_dt, each taken from an observation within TIME_EPS,
 *       interpolated across a gap of at most max_gap_s, extrapolated at most max_extrapolation_s after the
 *       newest observation (or, the query time itself, before the first); the mean over the available ones
 *       (resample.py's docstring is the rule; this is the same arithmetic in the same order).
 *
 * Only the buffer protocol and the stable parts of the C API are used (no numpy headers). Wrong sizes or
 * types raise ValueError / TypeError; the kernel never reads or writes outside the buffers.
 */
#include "_buffers.h"
#include <math.h>
#include <stdint.h>
#include <string.h>

#define TIME_EPS 1e-6
#define EXACT_TOL 1e-3
#define MAX_SUB 64
enum { X, Y, COS, SIN, SPEED };

/* a sum in numpy's order (its pairwise summation of a contiguous row of at most 128 values: eight partial
 * sums from 8 values on), so that the means are numpy's to the last bit */
static double pw_sum(const double *a, Py_ssize_t n) {
    if (n < 8) {
        double res = 0.0;
        for (Py_ssize_t i = 0; i < n; i++)
            res += a[i];
        return res;
    }
    double r[8];
    for (int j = 0; j < 8; j++)
        r[j] = a[j];
    Py_ssize_t i;
    for (i = 8; i < n - (n % 8); i += 8)
        for (int j = 0; j < 8; j++)
            r[j] += a[i + j];
    double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for (; i < n; i++)
        res += a[i];
    return res;
}

static PyObject *states(PyObject *self, PyObject *args) {
    PyObject *ot, *ov, *oq, *oo, *of;
    Py_ssize_t P, K, V, n;
    double sub_dt, max_gap, max_ex;
    if (!PyArg_ParseTuple(args, "OOOOOnnnnddd", &ot, &ov, &oq, &oo, &of, &P, &K, &V, &n, &sub_dt, &max_gap,
                          &max_ex))
        return NULL;
    if (P < 0 || K < 1 || V < 5 || n < 1 || n > MAX_SUB) {
        PyErr_SetString(PyExc_ValueError, "states: need P >= 0, K >= 1, V >= 5, 1 <= n <= 64");
        return NULL;
    }
    Py_buffer b[5];
    int have[5] = {0, 0, 0, 0, 0};
    PyObject *res = NULL;
    if (di_buffer(ot, &b[0], &have[0], P * K, DI_F64, 0, "states", "t") < 0 ||
        di_buffer(ov, &b[1], &have[1], P * K * V, DI_F64, 0, "states", "vals") < 0 ||
        di_buffer(oq, &b[2], &have[2], P, DI_F64, 0, "states", "q") < 0 ||
        di_buffer(oo, &b[3], &have[3], 5 * P, DI_F64, 1, "states", "out") < 0 ||
        di_buffer(of, &b[4], &have[4], 3 * P, DI_BYTE, 1, "states", "flags") < 0)
        goto done;
    const double *T = b[0].buf, *VA = b[1].buf, *Q = b[2].buf;
    double *out = b[3].buf;
    unsigned char *fl = b[4].buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t p = 0; p < P; p++) {
        const double *t = T + p * K;
        const double *va = VA + p * K * V;
        const double q = Q[p];
        double vx[MAX_SUB], vy[MAX_SUB], vc[MAX_SUB], vs[MAX_SUB], vsp[MAX_SUB];
        unsigned char avail[MAX_SUB] = {0};
        int has_l0 = 0, has_r0 = 0, extrap0 = 0;
        double tl0 = 0.0, tr0 = 0.0;
        for (Py_ssize_t j = 0; j < n; j++) {
            const double s = q - sub_dt * (double)j;
            Py_ssize_t left = -1;
            for (Py_ssize_t k = 0; k < K; k++)
                left += t[k] <= s + TIME_EPS;
            Py_ssize_t li = left > 0 ? left : 0, ri = left + 1 < K - 1 ? left + 1 : K - 1;
            double tl = left >= 0 ? t[li] : -INFINITY;
            int has_r = left + 1 <= K - 1;
            double tr = has_r ? t[ri] : INFINITY;
            int has_l = isfinite(tl);
            has_r = has_r && isfinite(tr);
            int exact = has_l && (s - tl <= TIME_EPS);
            int interp = has_l && has_r && !exact && (tr - tl <= max_gap + TIME_EPS);
            int extrap = has_l && !has_r && !exact && (s - tl <= max_ex + TIME_EPS);
            int back = !has_l && has_r && j == 0 && (tr - s <= max_ex + TIME_EPS) && (tr - s > TIME_EPS);
            avail[j] = exact || interp || extrap || back;
            const double *vl = va + li * V, *vr = va + ri * V;
            if (!has_l && has_r)
                vl = vr;                       /* before the first observation: its value, moved back below */
            double v[5];
            if (interp) {
                double w = (s - tl) / (tr - tl);
                for (int c = 0; c < 5; c++)
                    v[c] = (1.0 - w) * vl[c] + w * vr[c];
            } else {
                for (int c = 0; c < 5; c++)
                    v[c] = vl[c];
            }
            if (extrap || back) {
                double dt = back ? s - tr : s - tl;
                double sp = isfinite(vl[SPEED]) ? vl[SPEED] : 0.0;
                double c = vl[COS], sn = vl[SIN];
                double norm = hypot(c, sn);
                norm = norm > 0 ? norm : 1.0;
                v[X] = vl[X] + sp * dt * c / norm;
                v[Y] = vl[Y] + sp * dt * sn / norm;
            }
            vx[j] = v[X];
            vy[j] = v[Y];
            vc[j] = v[COS];
            vs[j] = v[SIN];
            vsp[j] = v[SPEED];
            if (j == 0) {
                has_l0 = has_l;
                has_r0 = has_r;
                tl0 = tl;
                tr0 = tr;
                extrap0 = extrap || back;
            }
        }
        Py_ssize_t cnt = 0, n_sp = 0;
        for (Py_ssize_t j = 0; j < n; j++)
            cnt += avail[j];
        double den = (double)(cnt > 1 ? cnt : 1);
        /* positions relative to the newest sub-time's value (precision with large coordinates) */
        double x0 = avail[0] ? vx[0] : 0.0, y0 = avail[0] ? vy[0] : 0.0;
        for (Py_ssize_t j = 0; j < n; j++) {      /* the terms of the means, 0 where not available */
            int ok = avail[j] && isfinite(vsp[j]);
            n_sp += ok;
            vsp[j] = ok ? vsp[j] : 0.0;
            vx[j] = avail[j] ? vx[j] - x0 : 0.0;
            vy[j] = avail[j] ? vy[j] - y0 : 0.0;
            vc[j] = avail[j] ? vc[j] : 0.0;
            vs[j] = avail[j] ? vs[j] : 0.0;
        }
        double sx = pw_sum(vx, n), sy = pw_sum(vy, n), mc = pw_sum(vc, n), ms = pw_sum(vs, n),
               ssp = pw_sum(vsp, n);
        int covered = avail[0];
        int near = (has_l0 && q - tl0 <= EXACT_TOL) || (has_r0 && tr0 - q <= EXACT_TOL);
        out[p] = covered ? sx / den + x0 : NAN;
        out[P + p] = covered ? sy / den + y0 : NAN;
        out[2 * P + p] = covered && n_sp > 0 ? ssp / (double)n_sp : NAN;
        out[3 * P + p] = mc;
        out[4 * P + p] = ms;
        fl[p] = (unsigned char)covered;
        fl[P + p] = (unsigned char)(covered && near && !extrap0);
        fl[2 * P + p] = (unsigned char)(covered && extrap0);
    }
    Py_END_ALLOW_THREADS
    Py_INCREF(Py_None);
    res = Py_None;
done:
    di_release(b, have, 5);
    return res;
}

static PyMethodDef methods[] = {
    {"states", states, METH_VARARGS, "Smoothed states at query times (resample.states_at's rule)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_resample", NULL, -1, methods};

/* the limit, for the caller to choose the numpy form beyond it (resample.py) */
PyMODINIT_FUNC PyInit__resample(void) {
    PyObject *mod = PyModule_Create(&module);
    if (mod && PyModule_AddIntConstant(mod, "MAX_SUB_TIMES", MAX_SUB) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
