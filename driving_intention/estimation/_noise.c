/* driving_intention.estimation._noise: estimation/noise.py's estimate, compiled (one loop per query).
 *
 * An optional accelerator of noise.py (setup.py builds it when a C compiler and the Python headers are there;
 * without it estimate runs its numpy form: the same rule, the same estimates to rounding --
 * test/test_noise_kernel.py checks the two against each other on clean, white, drifting, uneven and short
 * tracks, with and without reported variances).
 *
 *   estimate(t, vals, q, out, P, K, V, span_s)
 *         t      (P, K)    float64  each query's observation times, ascending, empty places -inf at the front
 *         vals   (P, K, V) float64  x, y, cos(heading), sin(heading), speed (NaN = unknown), var_x, cov_xy,
 *                                   var_y, var_yaw, var_speed (NaN = not reported); V >= 10
 *         q      (P,)      float64  query times
 *         out    (4, P)    float64  written: white, drift, heading, reported (NaN: no estimate)
 *       noise.py's docstring is the rule: the observations of the last span_s seconds up to q, at most the
 *       MAX_OBS newest, in the frame of their mean heading; the mean size of their second differences (white,
 *       heading) and the median of the squared 1 s differences of the lateral position against the headings'
 *       lateral motion (drift).
 *
 * Only the buffer protocol and the stable parts of the C API are used (no numpy headers). Wrong sizes or types
 * raise ValueError / TypeError; the kernel never reads or writes outside the buffers.
 */
#include "../_buffers.h"
#include <math.h>
#include <stdint.h>
#include <string.h>

#define TIME_EPS 1e-6
#define MAX_OBS 32
#define MIN_OBS 5
#define DRIFT_LAG_S 1.0
#define DRIFT_TAU_S 20.0
#define MEAN_ABS 1.2533141373155003      /* sqrt(pi / 2): std / mean |N(0, std)| */
#define MEDIAN_CHI2_1 0.4549364231195725
#define INV_SQRT_1_5 0.816496580927726
#define EVEN_TOL 1e-6
#define RATE_PER_LEVEL 0.3123157873028067  /* sqrt(2 (1 - exp(-1 s / 20 s))): the drift's 1 s rate per unit level */
enum { X, Y, COS, SIN, SPEED, VAR_X, COV_XY, VAR_Y, VAR_YAW, VAR_SPEED };

/* the k-th smallest of a[0 .. n-1] (0-based), reordering a */
static double select_kth(double *a, int n, int k) {
    int lo = 0, hi = n - 1;
    while (lo < hi) {
        double pivot = a[(lo + hi) / 2];
        int i = lo, j = hi;
        while (i <= j) {
            while (a[i] < pivot)
                i++;
            while (a[j] > pivot)
                j--;
            if (i <= j) {
                double tmp = a[i];
                a[i] = a[j];
                a[j] = tmp;
                i++;
                j--;
            }
        }
        if (k <= j)
            hi = j;
        else if (k >= i)
            lo = i;
        else
            return a[k];
    }
    return a[k];
}

/* the median of a[0 .. n-1] as noise.py's _median takes it (the mean of the two middle values), NaN for n = 0 */
static double median(double *a, int n) {
    if (n <= 0)
        return NAN;
    int lo = (n - 1) / 2, hi = n / 2;
    double m_lo = select_kth(a, n, lo);
    if (hi == lo)
        return m_lo;
    double m_hi = a[hi];                      /* after the selection a[lo+1 ..] >= a[lo]: the next is their min */
    for (int i = hi + 1; i < n; i++)
        if (a[i] < m_hi)
            m_hi = a[i];
    return 0.5 * (m_lo + m_hi);
}

static double mean(const double *a, int n) {
    double sum = 0.0;
    for (int i = 0; i < n; i++)
        sum += a[i];
    return sum / (double)n;
}

/* second-difference residuals of z over the block, normalised (noise.py _second_difference) */
static int second_differences(const double *z, const double *tt, int n, double *r) {
    int m = 0;
    for (int j = 1; j + 1 < n; j++) {
        double span = tt[j + 1] - tt[j - 1];
        double a = (tt[j + 1] - tt[j]) / span;
        int even = fabs(a - 0.5) < EVEN_TOL;       /* even spacing (to stamp rounding): the constant norm */
        a = even ? 0.5 : a;
        double b = 1.0 - a;
        double v = z[j] - (a * z[j - 1] + b * z[j + 1]);
        r[m++] = even ? fabs(v) * INV_SQRT_1_5 : fabs(v) / sqrt(1.0 + a * a + b * b);
    }
    return m;
}

/* the estimates of one query at q from its K observations t (ascending, -inf places at the front) and their
 * values va (K x V): writes out[0 * stride], out[1 * stride], out[2 * stride], out[3 * stride] */
static void estimate_row(const double *t, const double *va, Py_ssize_t K, Py_ssize_t V, double q, double span_s,
                         double *out, Py_ssize_t stride) {
    double white = NAN, drift = NAN, heading = NAN, rep = NAN;
    /* the block of observations in [q - span, q], at most MAX_OBS, newest last */
    Py_ssize_t hi = K - 1, lo = 0;            /* the newest at or before q (times ascending: from the end) */
    while (hi >= 0 && !(t[hi] <= q + TIME_EPS))
        hi--;
    if (hi >= 0) {
        lo = hi;
        while (lo - 1 >= 0 && t[lo - 1] >= q - span_s - TIME_EPS && hi - (lo - 1) + 1 <= MAX_OBS)
            lo--;
        if (!(t[hi] >= q - span_s - TIME_EPS))
            hi = -1;
    }
    int n = hi >= 0 ? (int)(hi - lo + 1) : 0;
    if (n > 0) {
        double c = 0.0, s = 0.0;
        for (int j = 0; j < n; j++) {
            c += va[(lo + j) * V + COS];
            s += va[(lo + j) * V + SIN];
        }
        double norm = hypot(c, s);
        norm = norm > 0 ? norm : 1.0;
        c /= norm;
        s /= norm;
        const double *last = va + hi * V;
        double x0 = last[X], y0 = last[Y];
        double lat[MAX_OBS], tt[MAX_OBS], rel[MAX_OBS], u[MAX_OBS], cum[MAX_OBS], r[MAX_OBS], sp_sum = 0.0;
        for (int j = 0; j < n; j++) {
            const double *v = va + (lo + j) * V;
            lat[j] = -(v[X] - x0) * s + (v[Y] - y0) * c;
            tt[j] = t[lo + j] - q;
            rel[j] = v[SIN] * c - v[COS] * s;
            double sp = isfinite(v[SPEED]) ? v[SPEED] : 0.0;
            sp_sum += sp;
            u[j] = sp * rel[j];
        }
        int n_r = second_differences(lat, tt, n, r);
        double w_track = n_r > 0 ? mean(r, n_r) * MEAN_ABS : NAN;
        int n_h = second_differences(rel, tt, n, r);
        double h_track = n_h > 0 ? mean(r, n_h) * MEAN_ABS : NAN;
        cum[0] = 0.0;
        for (int j = 1; j < n; j++)
            cum[j] = cum[j - 1] + 0.5 * (u[j] + u[j - 1]) * (tt[j] - tt[j - 1]);
        double step = n > 1 ? (tt[n - 1] - tt[0]) / (double)(n - 1) : NAN;
        Py_ssize_t lag = 0;
        if (isfinite(step) && step > 0)
            lag = (Py_ssize_t)nearbyint(DRIFT_LAG_S / step);
        if (lag < 1)
            lag = 1;
        if (lag > (K - 1 > 1 ? K - 1 : 1))
            lag = K - 1 > 1 ? K - 1 : 1;
        int n_p = 0;
        for (int j = 0; j + lag < n; j++) {
            double dtp = tt[j + lag] - tt[j];
            if (fabs(dtp - DRIFT_LAG_S) <= 0.3 * DRIFT_LAG_S) {
                double d = (lat[j + lag] - lat[j]) - (cum[j + lag] - cum[j]);
                r[n_p++] = d * d;
            }
        }
        double med2 = median(r, n_p);
        double vbar = sp_sum / (double)n;
        double hh = isnan(h_track) ? 0.0 : h_track, ww = isnan(w_track) ? 0.0 : w_track;
        double head_int = (vbar * hh) * (vbar * hh) * (isfinite(step) ? step : 0.1) * DRIFT_LAG_S;
        double excess = med2 / MEDIAN_CHI2_1 - 2.0 * ww * ww - head_int;
        double d_track = isnan(excess) ? NAN : sqrt(excess > 0.0 ? excess : 0.0) / RATE_PER_LEVEL;
        int enough = n >= MIN_OBS;
        white = enough && n_r >= 3 ? w_track : NAN;
        heading = enough && n_r >= 3 ? h_track : NAN;
        d_track = enough && n_p >= 3 ? d_track : NAN;
        double vx = last[VAR_X], vy = last[VAR_Y], vyaw = last[VAR_YAW];
        if (isfinite(vx) && isfinite(vy)) {
            double m = 0.5 * (vx + vy);
            rep = sqrt(m > 0.0 ? m : 0.0);
        }
        double rep_h = NAN;
        if (isfinite(vyaw))
            rep_h = sqrt(vyaw > 0.0 ? vyaw : 0.0);
        if (isfinite(rep)) {
            double w = isfinite(white) ? (white < rep ? white : rep) : rep;
            double ex = rep * rep - (isnan(w) ? 0.0 : w) * (isnan(w) ? 0.0 : w);
            white = w;
            drift = sqrt(ex > 0.0 ? ex : 0.0);
        } else {
            drift = d_track;
        }
        if (isfinite(rep_h))
            heading = isfinite(heading) ? (heading < rep_h ? heading : rep_h) : rep_h;
    }    out[0] = white;
    out[stride] = drift;
    out[2 * stride] = heading;
    out[3 * stride] = rep;
}

static PyObject *estimate(PyObject *self, PyObject *args) {
    PyObject *ot, *ov, *oq, *oo;
    Py_ssize_t P, K, V;
    double span_s;
    if (!PyArg_ParseTuple(args, "OOOOnnnd", &ot, &ov, &oq, &oo, &P, &K, &V, &span_s))
        return NULL;
    if (P < 0 || K < 1 || V < 10) {
        PyErr_SetString(PyExc_ValueError, "estimate: need P >= 0, K >= 1, V >= 10");
        return NULL;
    }
    Py_buffer b[4];
    int have[4] = {0, 0, 0, 0};
    PyObject *res = NULL;
    if (di_buffer(ot, &b[0], &have[0], P * K, DI_F64, 0, "estimate", "t") < 0 ||
        di_buffer(ov, &b[1], &have[1], P * K * V, DI_F64, 0, "estimate", "vals") < 0 ||
        di_buffer(oq, &b[2], &have[2], P, DI_F64, 0, "estimate", "q") < 0 ||
        di_buffer(oo, &b[3], &have[3], 4 * P, DI_F64, 1, "estimate", "out") < 0)
        goto done;
    const double *T = b[0].buf, *VA = b[1].buf, *Q = b[2].buf;
    double *out = b[3].buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t p = 0; p < P; p++)
        estimate_row(T + p * K, VA + p * K * V, K, V, Q[p], span_s, out + p, P);
    Py_END_ALLOW_THREADS
    Py_INCREF(Py_None);
    res = Py_None;
done:
    di_release(b, have, 4);
    return res;
}

/* the same, read in place from the live history's buffers (online/history.py): vehicle slots[p]'s K newest
 * observations are obs_t[slot, head[slot] .. head[slot] + K - 1] of a (cap, 2K) buffer */
static PyObject *estimate_history(PyObject *self, PyObject *args) {
    PyObject *ot, *ov, *oh, *os, *oq, *oo;
    Py_ssize_t P, cap, K, V;
    double span_s;
    if (!PyArg_ParseTuple(args, "OOOOOOnnnnd", &ot, &ov, &oh, &os, &oq, &oo, &P, &cap, &K, &V, &span_s))
        return NULL;
    if (P < 0 || cap < 0 || K < 1 || V < 10) {
        PyErr_SetString(PyExc_ValueError, "estimate_history: need P >= 0, cap >= 0, K >= 1, V >= 10");
        return NULL;
    }
    Py_buffer b[6];
    int have[6] = {0, 0, 0, 0, 0, 0};
    PyObject *res = NULL;
    if (di_buffer(ot, &b[0], &have[0], cap * 2 * K, DI_F64, 0, "estimate_history", "obs_t") < 0 ||
        di_buffer(ov, &b[1], &have[1], cap * 2 * K * V, DI_F64, 0, "estimate_history", "obs_v") < 0 ||
        di_buffer(oh, &b[2], &have[2], cap, DI_I64, 0, "estimate_history", "head") < 0 ||
        di_buffer(os, &b[3], &have[3], P, DI_I64, 0, "estimate_history", "slots") < 0 ||
        di_buffer(oq, &b[4], &have[4], P, DI_F64, 0, "estimate_history", "q") < 0 ||
        di_buffer(oo, &b[5], &have[5], 4 * P, DI_F64, 1, "estimate_history", "out") < 0)
        goto done;
    const double *T = b[0].buf, *VA = b[1].buf, *Q = b[4].buf;
    const int64_t *H = b[2].buf, *S = b[3].buf;
    double *out = b[5].buf;
    for (Py_ssize_t p = 0; p < P; p++)
        if (S[p] < 0 || S[p] >= cap || H[S[p]] < 0 || H[S[p]] > K) {
            PyErr_SetString(PyExc_ValueError, "estimate_history: a slot or its head is outside the buffers");
            goto done;
        }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t p = 0; p < P; p++) {
        const Py_ssize_t s = S[p], h = H[s];
        estimate_row(T + s * 2 * K + h, VA + (s * 2 * K + h) * V, K, V, Q[p], span_s, out + p, P);
    }
    Py_END_ALLOW_THREADS
    Py_INCREF(Py_None);
    res = Py_None;
done:
    di_release(b, have, 6);
    return res;
}

static PyMethodDef methods[] = {
    {"estimate", estimate, METH_VARARGS, "Noise estimates at query times (estimation/noise.py's rule)."},
    {"estimate_history", estimate_history, METH_VARARGS, "The same, read in place from the live history."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_noise", NULL, -1, methods};

PyMODINIT_FUNC PyInit__noise(void) {
    PyObject *mod = PyModule_Create(&module);
    if (mod && PyModule_AddIntConstant(mod, "MAX_OBS", MAX_OBS) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
