/* driving_intention._lanes: LaneMap.locate's search, compiled (one loop per point).
 *
 * An optional accelerator of lanes.py (setup.py builds it when a C compiler and the Python headers are
 * there; without it locate runs its numpy form, which gives the same locations: test/test_lanes_kernel.py
 * checks the two against each other, bit for bit, on points on, between, beside and far off the lanes of
 * the bundled maps and of generated ones).
 *
 *   locate(x, y, grid, keys, table, edges, quads, tol, lane, out)
 *         x, y   (N,)        float64  query points
 *         grid   (5,)        float64  origin x, origin y, cell size, cells along x, cells along y
 *         keys   (R,)        int64    the occupied cells' keys (ix * cells_y + iy), ascending
 *         table  (R + 1, Kc) int64    each occupied cell's candidate quads (-1 = none); the last row empty
 *         edges  (Qd, 4, 5)  float64  each quad's four edges: start x, y, edge x, y, length
 *         quads  (7, Qd)     float64  each quad's lane index, direction, centre-line start x and y, the
 *                                     direction's cos and sin, and the arc length at the start (one row each)
 *         tol    float               how far outside a quad a point may lie and still be on it [m]
 *         lane   (N,)        int64    written: lane index, -1 = none
 *         out    (4, N)      float64  written: d1 (left line), d2 (right line), direction, arc length; NaN
 *                                     where no lane
 *       The rule is lanes.py's (LaneMap.locate): the point's grid cell, then among that cell's quads the one it
 *       lies inside (the most central first), else the nearest within tol; the same arithmetic in the same
 *       order, so the results are numpy's to the last bit.
 *
 * Only the buffer protocol and the stable parts of the C API are used (no numpy headers). Wrong sizes or
 * types raise ValueError / TypeError; the kernel never reads or writes outside the buffers (a candidate quad
 * outside the edge table raises too).
 */
#include "_buffers.h"
#include <math.h>
#include <stdint.h>
#include <string.h>

#define MAX_QUERY_M 1e15

static PyObject *locate(PyObject *self, PyObject *args) {
    PyObject *ox, *oy, *og, *ok, *ot, *oe, *oq, *ol, *oo;
    Py_ssize_t N, R, Kc, Qd;
    double tol;
    if (!PyArg_ParseTuple(args, "OOOOOOOdOOnnnn", &ox, &oy, &og, &ok, &ot, &oe, &oq, &tol, &ol, &oo, &N, &R, &Kc,
                          &Qd))
        return NULL;
    if (N < 0 || R < 1 || Kc < 1 || Qd < 1) {
        PyErr_SetString(PyExc_ValueError, "locate: need N >= 0 and at least one cell, candidate and quad");
        return NULL;
    }
    Py_buffer b[9];
    int have[9] = {0};
    PyObject *res = NULL;
    if (di_buffer(ox, &b[0], &have[0], N, DI_F64, 0, "locate", "x") < 0 ||
        di_buffer(oy, &b[1], &have[1], N, DI_F64, 0, "locate", "y") < 0 ||
        di_buffer(og, &b[2], &have[2], 5, DI_F64, 0, "locate", "grid") < 0 ||
        di_buffer(ok, &b[3], &have[3], R, DI_I64, 0, "locate", "keys") < 0 ||
        di_buffer(ot, &b[4], &have[4], (R + 1) * Kc, DI_I64, 0, "locate", "table") < 0 ||
        di_buffer(oe, &b[5], &have[5], Qd * 20, DI_F64, 0, "locate", "edges") < 0 ||
        di_buffer(oq, &b[6], &have[6], Qd * 7, DI_F64, 0, "locate", "quads") < 0 ||
        di_buffer(ol, &b[7], &have[7], N, DI_I64, 1, "locate", "lane") < 0 ||
        di_buffer(oo, &b[8], &have[8], 4 * N, DI_F64, 1, "locate", "out") < 0)
        goto done;
    const double *X = b[0].buf, *Y = b[1].buf, *G = b[2].buf, *E = b[5].buf, *QD = b[6].buf;
    const int64_t *keys = b[3].buf, *table = b[4].buf;
    int64_t *lane = b[7].buf;
    double *out = b[8].buf;
    for (Py_ssize_t i = 0; i < (R + 1) * Kc; i++)
        if (table[i] >= Qd) {
            PyErr_SetString(PyExc_ValueError, "locate: a candidate quad outside the edge table");
            goto done;
        }
    const double gx = G[0], gy = G[1], cell = G[2];
    const int64_t s0 = (int64_t)G[3], s1 = (int64_t)G[4];
    const double *q_lane = QD, *q_dir = QD + Qd, *c0x = QD + 2 * Qd, *c0y = QD + 3 * Qd, *q_cos = QD + 4 * Qd,
                 *q_sin = QD + 5 * Qd, *q_s0 = QD + 6 * Qd;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < N; i++) {
        int finite = isfinite(X[i]) && isfinite(Y[i]) && fabs(X[i]) < MAX_QUERY_M && fabs(Y[i]) < MAX_QUERY_M;
        double x = finite ? X[i] : NAN, y = finite ? Y[i] : NAN;
        int64_t ix = (int64_t)floor(((finite ? x : 0.0) - gx) / cell);
        int64_t iy = (int64_t)floor(((finite ? y : 0.0) - gy) / cell);
        int inside = finite && ix >= 0 && iy >= 0 && ix < s0 && iy < s1;
        int64_t key = ix * s1 + iy;
        Py_ssize_t lo = 0, hi = R;                 /* searchsorted, side left */
        while (lo < hi) {
            Py_ssize_t mid = lo + (hi - lo) / 2;
            if (keys[mid] < key)
                lo = mid + 1;
            else
                hi = mid;
        }
        Py_ssize_t pos = lo < R - 1 ? lo : R - 1;
        int hit = inside && keys[pos] == key;
        const int64_t *cand = table + (hit ? pos : R) * Kc;
        double best_score = INFINITY, best_dl = NAN, best_dr = NAN;
        int64_t best_q = cand[0] >= 0 ? cand[0] : 0;
        for (Py_ssize_t k = 0; k < Kc; k++) {
            int valid = cand[k] >= 0;
            int64_t q = valid ? cand[k] : 0;
            const double *et = E + q * 20;
            double dist[4];
            for (int e = 0; e < 4; e++) {
                const double *r = et + 5 * e;
                dist[e] = (r[2] * (y - r[1]) - r[3] * (x - r[0])) / r[4];
            }
            double outside = 0.0;
            int nan = 0;
            for (int e = 0; e < 4; e++) {
                double v = -dist[e];
                if (isnan(v))
                    nan = 1;
                else if (v > outside)
                    outside = v;
            }
            if (nan)
                outside = NAN;
            if (!valid)
                outside = INFINITY;
            double dr = dist[0], dl = dist[2];
            double centrality = (isnan(dl) || isnan(dr)) ? NAN : (dl < dr ? dl : dr);
            double score = outside <= 1e-9 ? -centrality : 1e6 + outside;
            if (!(valid && outside <= tol))
                score = INFINITY;
            if (k == 0 || score < best_score) {    /* argmin: the first of equal scores */
                best_score = score;
                best_q = q;
                best_dl = dl;
                best_dr = dr;
            }
        }
        int ok = isfinite(best_score);
        lane[i] = ok ? (int64_t)q_lane[best_q] : -1;
        out[i] = ok ? best_dl : NAN;
        out[N + i] = ok ? best_dr : NAN;
        out[2 * N + i] = ok ? q_dir[best_q] : NAN;
        double along = (x - c0x[best_q]) * q_cos[best_q] + (y - c0y[best_q]) * q_sin[best_q];
        out[3 * N + i] = ok ? q_s0[best_q] + along : NAN;
    }
    Py_END_ALLOW_THREADS
    Py_INCREF(Py_None);
    res = Py_None;
done:
    di_release(b, have, 9);
    return res;
}

static PyMethodDef methods[] = {
    {"locate", locate, METH_VARARGS, "Lane, line offsets, direction and arc length of points (LaneMap.locate)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_lanes", NULL, -1, methods};

PyMODINIT_FUNC PyInit__lanes(void) { return PyModule_Create(&module); }
