/* driving_intention._paths: the predicted paths of vehicles that all get paths, compiled (one loop per path).
 *
 * An optional accelerator of predicted_paths.py (setup.py builds it when a C compiler and the Python headers
 * are there; without it PathPredictor._rows runs its numpy form, which gives the same paths to rounding:
 * test/test_paths_kernel.py checks the two against each other).
 *
 *   rows(lane, keep, has, moved, x, y, heading, speed, D, proj, ends, centre, normal, settings, out,
 *        N, NL, S, M, M2, K)
 *         lane     (N, 3)     int64       the route of each (vehicle, rank) row (0 <= lane < NL)
 *         keep     (N, 3)     uint8       the row of the keep path (one per vehicle)
 *         has      (N, 3)     uint8       the rows that are paths (the others are blanked)
 *         moved    (N,)       uint8       vehicles finishing a change: their paths settle on the centre line
 *         x, y, heading, speed (N,) float64
 *         D        (N, 3)     float64     each row's time left of the lateral motion [s]
 *         proj     (9, NL, S) float64     every route's segments, padded to S: start x, start y, conj(d) / |d|^2
 *                                         re and im, arc length at the start, d re and im, |d|, angle of d
 *         ends     (2, NL)    float64     each route's first and last arc length in the tables below
 *         centre   (3, M)     float64     arc length, centre point x, y (all routes, one increasing table)
 *         normal   (3, M2)    float64     arc length, unit left normal x, y (the direction table)
 *         settings (4,)       float64     step_s, keep_offset (0 / 1), max_offset_m, the end margin (1e-6)
 *         out      (N, 3, 3 + 7 K) float64  written, every element: 3 zero slots, then K poses x, y, z, qx, qy,
 *                                         qz, qw
 *       The rule is predicted_paths.py's (PathPredictor._rows): the vehicle projected on each row's route
 *       (arc length s0, offset e0, direction th), the offset's cubic Hermite from e0 to its end value over D,
 *       the arc length advancing at v cos(heading - th), the route's centre point and normal interpolated at
 *       it, the pose's yaw from the step from the previous pose. The same arithmetic where numpy's is plain
 *       IEEE; lengths as sqrt(x^2 + y^2) (numpy's SIMD absolute value differs in the last place), the
 *       interpolation as np.interp's.
 *
 * Only the buffer protocol and the stable parts of the C API are used (no numpy headers). Wrong sizes or
 * types raise ValueError / TypeError; the kernel never reads or writes outside the buffers (a route index
 * outside the tables raises too).
 */
#include "_buffers.h"
#include <math.h>
#include <stdint.h>
#include <string.h>

/* np.interp of one point on an increasing table xp (n >= 2), the index hint updated (the points of a path
 * are near each other): the value at x from the segment [xp[j], xp[j+1]] holding it */
static inline double interp_at(double x, const double *xp, const double *fp, Py_ssize_t n, Py_ssize_t *hint,
                               double *slope_out, Py_ssize_t *j_out) {
    if (!(x >= xp[0])) {                           /* below (or NaN: np.interp gives NaN then too) */
        *j_out = -1;
        return isnan(x) ? x : fp[0];
    }
    if (x >= xp[n - 1]) {
        *j_out = -2;
        return fp[n - 1];
    }
    Py_ssize_t j = *hint;
    if (j < 0 || j > n - 2)
        j = 0;
    if (xp[j] <= x && x < xp[j + 1]) {
        /* the hint holds */
    } else if (j + 2 < n && xp[j + 1] <= x && x < xp[j + 2]) {
        j = j + 1;
    } else {
        Py_ssize_t lo = 0, hi = n - 1;             /* xp[lo] <= x < xp[hi] */
        while (hi - lo > 1) {
            Py_ssize_t mid = lo + (hi - lo) / 2;
            if (xp[mid] <= x)
                lo = mid;
            else
                hi = mid;
        }
        j = lo;
    }
    *hint = j;
    *j_out = j;
    double slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
    *slope_out = slope;
    return slope * (x - xp[j]) + fp[j];
}

/* a complex table (re, im interleaved as two arrays) at x */
static inline void interp_z(double x, const double *xp, const double *re, const double *im, Py_ssize_t n,
                            Py_ssize_t *hint, double *out_re, double *out_im) {
    double s;
    Py_ssize_t j;
    *out_re = interp_at(x, xp, re, n, hint, &s, &j);
    if (j >= 0) {
        *out_im = ((im[j + 1] - im[j]) / (xp[j + 1] - xp[j])) * (x - xp[j]) + im[j];
    } else if (j == -1) {
        *out_im = isnan(x) ? x : im[0];
    } else {
        *out_im = im[n - 1];
    }
}

static PyObject *rows(PyObject *self, PyObject *args) {
    PyObject *o[15];
    Py_ssize_t N, S, M, M2, K, NL;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOOOOOOnnnnnn", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7],
                          &o[8], &o[9], &o[10], &o[11], &o[12], &o[13], &o[14], &N, &NL, &S, &M, &M2, &K))
        return NULL;
    if (N < 0 || NL < 1 || S < 1 || M < 2 || M2 < 2 || K < 1) {
        PyErr_SetString(PyExc_ValueError, "rows: need N >= 0, a route, a segment, tables of 2 entries, K >= 1");
        return NULL;
    }
    Py_buffer b[15];
    int have[15] = {0};
    PyObject *res = NULL;
    const Py_ssize_t L = 3 + 7 * K;
    static const struct { int n; int kind; int wr; const char *what; } arg[15] = {
        {3, DI_I64, 0, "lane"}, {3, DI_BYTE, 0, "keep"}, {3, DI_BYTE, 0, "has"}, {1, DI_BYTE, 0, "moved"},
        {1, DI_F64, 0, "x"}, {1, DI_F64, 0, "y"}, {1, DI_F64, 0, "heading"}, {1, DI_F64, 0, "speed"},
        {3, DI_F64, 0, "D"}, {0, DI_F64, 0, "proj"}, {0, DI_F64, 0, "ends"}, {0, DI_F64, 0, "centre"},
        {0, DI_F64, 0, "normal"}, {0, DI_F64, 0, "settings"}, {0, DI_F64, 1, "out"}};
    const Py_ssize_t fixed[15] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 9 * NL * S, 2 * NL, 3 * M, 3 * M2, 4, N * 3 * L};
    for (int i = 0; i < 15; i++)                   /* per-vehicle arrays: n x N items; tables: their sizes */
        if (di_buffer(o[i], &b[i], &have[i], arg[i].n ? arg[i].n * N : fixed[i], arg[i].kind, arg[i].wr, "rows",
                      arg[i].what) < 0)
            goto done;
    const int64_t *lane = b[0].buf;
    const unsigned char *keep = b[1].buf, *has = b[2].buf, *moved = b[3].buf;
    const double *X = b[4].buf, *Y = b[5].buf, *H = b[6].buf, *V = b[7].buf, *DD = b[8].buf, *P = b[9].buf,
                 *ends = b[10].buf, *ct = b[11].buf, *nt = b[12].buf, *st = b[13].buf;
    double *out = b[14].buf;
    for (Py_ssize_t i = 0; i < 3 * N; i++)
        if (lane[i] < 0 || lane[i] >= NL) {
            PyErr_SetString(PyExc_ValueError, "rows: a route index outside the tables");
            goto done;
        }
    const double step_s = st[0], max_off = st[2], margin = st[3];
    const int keep_offset = st[1] != 0.0;
    const Py_ssize_t LS = NL * S;
    const double *p0r = P, *p0i = P + LS, *cdr = P + 2 * LS, *cdi = P + 3 * LS, *ps = P + 4 * LS,
                 *pdr = P + 5 * LS, *pdi = P + 6 * LS, *plen = P + 7 * LS, *pth = P + 8 * LS;
    const double *cs = ct, *czr = ct + M, *czi = ct + 2 * M, *ns = nt, *nzr = nt + M2, *nzi = nt + 2 * M2;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < N; i++) {
        const double x = X[i], y = Y[i];
        double s0[3], e0[3], th[3];
        for (int j = 0; j < 3; j++) {              /* the projection on each row's route (_project_batch) */
            const Py_ssize_t base = lane[3 * i + j] * S;
            double best = INFINITY, bu = 0.0, bwi = 0.0;
            Py_ssize_t bk = 0;
            for (Py_ssize_t k = 0; k < S; k++) {
                const Py_ssize_t a = base + k;
                double rr = x - p0r[a], ri = y - p0i[a];
                double wr = rr * cdr[a] - ri * cdi[a], wi = rr * cdi[a] + ri * cdr[a];
                double u = wr < 0.0 ? 0.0 : (wr > 1.0 ? 1.0 : wr);
                double offr = rr - u * pdr[a], offi = ri - u * pdi[a];
                double d2 = offr * offr + offi * offi;
                if (k == 0 || d2 < best) {
                    best = d2;
                    bk = k;
                    bu = u;
                    bwi = wi;
                }
            }
            const Py_ssize_t a = base + bk;
            s0[j] = ps[a] + bu * plen[a];
            e0[j] = (bwi > 0.0 ? 1.0 : bwi < 0.0 ? -1.0 : 0.0) * sqrt(best);
            th[j] = pth[a];
        }
        double own = 0.0;
        for (int j = 0; j < 3; j++)
            if (keep[3 * i + j])
                own = e0[j] < -max_off ? -max_off : (e0[j] > max_off ? max_off : e0[j]);
        const double v = V[i] > 0.0 ? V[i] : 0.0;
        for (int j = 0; j < 3; j++) {
            double *o_ = out + (3 * i + j) * L;
            o_[0] = o_[1] = o_[2] = 0.0;
            double *p = o_ + 3;
            if (!has[3 * i + j]) {
                for (Py_ssize_t k = 0; k < K; k++, p += 7) {
                    p[0] = p[1] = p[2] = p[3] = p[4] = p[5] = 0.0;
                    p[6] = 1.0;
                }
                continue;
            }
            const Py_ssize_t l = lane[3 * i + j];
            double e_end = keep_offset ? (keep[3 * i + j] ? e0[j] : own) : 0.0;
            if (moved[i])
                e_end = 0.0;
            const double dh = H[i] - th[j];
            const double rel_r = cos(dh), rel_i = sin(dh);
            const double D = DD[3 * i + j];
            const double de = e0[j] - e_end;
            const double g1 = D * v * rel_i, g2 = -3.0 * de - 2.0 * g1, g3 = 2.0 * de + g1;
            const double lo = ends[l], hi = ends[NL + l] - margin;
            const double along = v * rel_r;
            Py_ssize_t hc = -1, hn = -1;
            double prr = x, pri = y;                   /* the previous pose: the vehicle */
            for (Py_ssize_t k = 0; k < K; k++, p += 7) {
                const double t = step_s * (double)(k + 1);
                double u = t / D;
                u = u < 1.0 ? u : 1.0;
                const double e = e0[j] + u * (g1 + u * (g2 + u * g3));
                double sl = s0[j] + along * t;
                sl = sl < lo ? lo : (sl > hi ? hi : sl);
                double cr, ci, nr, ni;
                interp_z(sl, cs, czr, czi, M, &hc, &cr, &ci);
                interp_z(sl, ns, nzr, nzi, M2, &hn, &nr, &ni);
                const double qr = cr + nr * e, qi = ci + ni * e;
                const double sr = qr - prr, si = qi - pri;
                const double n = sqrt(sr * sr + si * si);
                double hr = sr + n, hi_ = si;
                if (n <= 1e-3) {                       /* standing still: the route's direction + 1 */
                    hr = 1.0 + ni;
                    hi_ = -nr;
                }
                const double m = sqrt(hr * hr + hi_ * hi_);
                double qz, qw;
                if (m <= 1e-9) {                       /* yaw = pi */
                    qz = 1.0;
                    qw = 0.0;
                } else {
                    const double inv = 1.0 / m;
                    qz = hi_ * inv;
                    qw = hr * inv;
                }
                p[0] = qr;
                p[1] = qi;
                p[2] = p[3] = p[4] = 0.0;
                p[5] = qz;
                p[6] = qw;
                prr = qr;
                pri = qi;
            }
        }
    }
    Py_END_ALLOW_THREADS
    Py_INCREF(Py_None);
    res = Py_None;
done:
    di_release(b, have, 15);
    return res;
}

static PyMethodDef methods[] = {
    {"rows", rows, METH_VARARGS, "The ranked path blocks of vehicles that all get paths (PathPredictor._rows)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_paths", NULL, -1, methods};

PyMODINIT_FUNC PyInit__paths(void) { return PyModule_Create(&module); }
