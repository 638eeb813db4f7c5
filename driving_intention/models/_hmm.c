/* driving_intention.models._hmm: the scorer's backward recursion over the windows, compiled.
 *
 * An optional accelerator of models/scorer.py (setup.py builds it when a C compiler and the Python
 * headers are there; without it the scorer runs its numpy recursion, which gives the same
 * log-likelihoods to rounding: test/test_hmm_kernel.py checks the two against each other and against
 * the log-space recursion).
 *
 *   scale(logb, ok, d, m, N, T, C, Q)
 *       Each step's emissions scaled to a maximum of 1 over the states (the caller then takes exp(d) in
 *       one vectorised pass):
 *         logb   (N, T, C, Q) float64  log emission densities
 *         ok     (N, T)       uint8    the steps to use
 *         d      (N, T, C, Q) float64  written: logb - m (0 at a step not used: log b = 0 there)
 *         m      (N, T, C)    float64  written: the maximum over the states (0 at a step not used)
 *
 *   suffix(b, m, trans, pis, starts, out, N, T, C, Q)
 *       The log-likelihoods of the windows' suffixes under every component, one scaled backward
 *       recursion per (window, component):
 *         b, m                         exp(d) and m of `scale`
 *         trans  (C, Q, Q)    float64  transition matrices
 *         pis    (T, C, Q)    float64  the state distribution after t unobserved steps (startprob A^t)
 *         starts (nk,)        int64    the first step t_j = T - k_j of each suffix (0 <= t_j < T)
 *         out    (N, C, nk)   float64  written: log-likelihood of steps t_j ... T-1
 *       The suffix starting at t has likelihood pis[t] . (b_t * beta_t) (beta_t: the backward
 *       variables, b_t the emissions scaled to a maximum of 1 over the states, the scale kept as a
 *       log). beta is rescaled only when its sum leaves 1e-100 ... 1e100: in most windows never, so
 *       no log per step. A (window, component) whose likelihood or scale comes near underflow, or is
 *       not finite (e.g. a used step whose emissions are all zero), gets NaN in all its suffixes: the
 *       caller redoes that window in log space.
 *
 * Only the buffer protocol and the stable parts of the C API are used (no numpy headers). Wrong sizes
 * or types raise ValueError / TypeError; the kernel never reads or writes outside the buffers.
 */
#include "../_buffers.h"
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define UNDERFLOW 1e-250
#define RESCALE_BELOW 1e-100   /* beta is rescaled when its sum leaves 1e-100 ... 1e100 */
#define MAX_Q 64
#define MAX_K 64
#define MAX_T 256

typedef struct {
    Py_buffer v[7];
    int have[7];
} views;

static void release(views *V) { di_release(V->v, V->have, 7); }

static PyObject *scale(PyObject *self, PyObject *args) {
    PyObject *olb, *ook, *od, *om;
    Py_ssize_t N, T, C, Q;
    if (!PyArg_ParseTuple(args, "OOOOnnnn", &olb, &ook, &od, &om, &N, &T, &C, &Q))
        return NULL;
    if (N < 0 || T < 1 || C < 1 || Q < 1) {
        PyErr_SetString(PyExc_ValueError, "scale: need N >= 0, T >= 1, C >= 1, Q >= 1");
        return NULL;
    }
    views V;
    memset(&V, 0, sizeof V);
    if (di_buffer(olb, &V.v[0], &V.have[0], N * T * C * Q, DI_F64, 0, "scale", "logb") < 0 ||
        di_buffer(ook, &V.v[1], &V.have[1], N * T, DI_BYTE, 0, "scale", "ok") < 0 ||
        di_buffer(od, &V.v[2], &V.have[2], N * T * C * Q, DI_F64, 1, "scale", "d") < 0 ||
        di_buffer(om, &V.v[3], &V.have[3], N * T * C, DI_F64, 1, "scale", "m") < 0) {
        release(&V);
        return NULL;
    }
    const double *lb = V.v[0].buf;
    const unsigned char *ok = V.v[1].buf;
    double *d = V.v[2].buf, *m = V.v[3].buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t nt = 0; nt < N * T; nt++) {
        for (Py_ssize_t c = 0; c < C; c++) {
            Py_ssize_t k = nt * C + c;
            const double *l = lb + k * Q;
            double *dk = d + k * Q;
            if (!ok[nt]) {                 /* a step not used: log b = 0 */
                m[k] = 0.0;
                for (Py_ssize_t q = 0; q < Q; q++)
                    dk[q] = 0.0;
                continue;
            }
            double mx = l[0];
            for (Py_ssize_t q = 1; q < Q; q++)
                mx = l[q] > mx ? l[q] : mx;
            m[k] = mx;
            for (Py_ssize_t q = 0; q < Q; q++)
                dk[q] = l[q] - mx;
        }
    }
    Py_END_ALLOW_THREADS
    release(&V);
    Py_RETURN_NONE;
}

static PyObject *suffix(PyObject *self, PyObject *args) {
    PyObject *ob, *om, *otr, *opi, *ost, *oout;
    Py_ssize_t N, T, C, Q;
    if (!PyArg_ParseTuple(args, "OOOOOOnnnn", &ob, &om, &otr, &opi, &ost, &oout, &N, &T, &C, &Q))
        return NULL;
    if (N < 0 || T < 1 || C < 1 || Q < 1 || Q > MAX_Q) {
        PyErr_SetString(PyExc_ValueError, "suffix: need N >= 0, T >= 1, C >= 1, 1 <= Q <= 64");
        return NULL;
    }
    views V;
    memset(&V, 0, sizeof V);
    if (di_buffer(ost, &V.v[5], &V.have[5], -1, DI_I64, 0, "suffix", "starts") < 0)
        goto fail;
    Py_ssize_t nk = V.v[5].len / 8;
    if (nk < 1 || nk > MAX_K) {
        PyErr_SetString(PyExc_ValueError, "suffix: starts must hold 1 to 64 values");
        goto fail;
    }
    if (di_buffer(ob, &V.v[0], &V.have[0], N * T * C * Q, DI_F64, 0, "suffix", "b") < 0 ||
        di_buffer(om, &V.v[1], &V.have[1], N * T * C, DI_F64, 0, "suffix", "m") < 0 ||
        di_buffer(otr, &V.v[3], &V.have[3], C * Q * Q, DI_F64, 0, "suffix", "trans") < 0 ||
        di_buffer(opi, &V.v[4], &V.have[4], T * C * Q, DI_F64, 0, "suffix", "pis") < 0 ||
        di_buffer(oout, &V.v[6], &V.have[6], N * C * nk, DI_F64, 1, "suffix", "out") < 0)
        goto fail;
    const double *b = V.v[0].buf, *m = V.v[1].buf, *A = V.v[3].buf, *pis = V.v[4].buf;
    const int64_t *st = V.v[5].buf;
    double *out = V.v[6].buf;
    Py_ssize_t first = T;
    for (Py_ssize_t j = 0; j < nk; j++) {
        if (st[j] < 0 || st[j] >= T) {
            PyErr_SetString(PyExc_ValueError, "suffix: a start step outside 0 ... T-1");
            goto fail;
        }
        if (st[j] < first)
            first = st[j];
    }
    signed char at[MAX_T];          /* at[t]: a suffix starting at t (its first j), or -1 */
    if (T > MAX_T) {
        PyErr_SetString(PyExc_ValueError, "suffix: windows of at most 256 steps");
        goto fail;
    }
    for (Py_ssize_t t = 0; t < T; t++)
        at[t] = -1;
    for (Py_ssize_t j = nk - 1; j >= 0; j--)
        at[st[j]] = (signed char)j;
    Py_ssize_t NC = N * C;
    double *u = PyMem_Malloc(sizeof(double) * (size_t)(NC * Q + NC + 1));
    unsigned char *bad = PyMem_Malloc((size_t)NC + 1);
    if (!u || !bad) {
        PyMem_Free(u);
        PyMem_Free(bad);
        PyErr_NoMemory();
        goto fail;
    }
    double *L = u + NC * Q;          /* per (window, component): the log-scales taken out so far */
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < NC * Q; i++)
        u[i] = 1.0;
    memset(L, 0, sizeof(double) * (size_t)NC);
    memset(bad, 0, (size_t)NC);
    /* steps outermost: the (window, component) recursions are independent, so one step of all of them
     * runs at the processor's throughput instead of one chain's latency */
    for (Py_ssize_t t = T - 1; t >= first; t--) {
        const int starts_here = at[t] >= 0, more = t > first;
        if (Q == 2 && !starts_here && more) {   /* the usual step of two-state models, unrolled */
            for (Py_ssize_t n = 0; n < N; n++) {
                const double *bt = b + (n * T + t) * C * 2;
                const double *mt = m + (n * T + t) * C;
                double *un = u + n * C * 2, *Ln = L + n * C;
                unsigned char *bn = bad + n * C;
                for (Py_ssize_t c = 0; c < C; c++) {
                    const double *Ac = A + c * 4;
                    double v0 = bt[2 * c] * un[2 * c], v1 = bt[2 * c + 1] * un[2 * c + 1];
                    double u0 = Ac[0] * v0 + Ac[1] * v1, u1 = Ac[2] * v0 + Ac[3] * v1;
                    double sum = u0 + u1;
                    Ln[c] += mt[c];
                    un[2 * c] = u0;
                    un[2 * c + 1] = u1;
                    if (!(sum >= RESCALE_BELOW && sum <= 1.0 / RESCALE_BELOW)) {   /* rare */
                        bn[c] |= !(sum >= UNDERFLOW && sum <= DBL_MAX);
                        if (!bn[c]) {
                            un[2 * c] = u0 / sum;
                            un[2 * c + 1] = u1 / sum;
                            Ln[c] += log(sum);
                        }
                    }
                }
            }
            continue;
        }
        for (Py_ssize_t n = 0; n < N; n++) {
            const double *bt = b + (n * T + t) * C * Q;
            const double *mt = m + (n * T + t) * C;
            for (Py_ssize_t c = 0; c < C; c++) {
                Py_ssize_t i = n * C + c;
                double *ui = u + i * Q;
                double v[MAX_Q];
                for (Py_ssize_t q = 0; q < Q; q++)
                    v[q] = bt[c * Q + q] * ui[q];       /* v = b_t * beta_t */
                L[i] += mt[c];
                if (starts_here) {
                    const double *p = pis + (t * C + c) * Q;
                    double lik = 0.0;
                    for (Py_ssize_t q = 0; q < Q; q++)
                        lik += p[q] * v[q];
                    bad[i] |= !(lik >= UNDERFLOW && lik <= DBL_MAX && fabs(L[i]) <= DBL_MAX);
                    double val = log(lik) + L[i];
                    for (Py_ssize_t j = at[t]; j < nk; j++)
                        if (st[j] == t)
                            out[i * nk + j] = val;
                }
                if (more) {                             /* beta_{t-1} = A v */
                    const double *Ac = A + c * Q * Q;
                    double sum = 0.0;
                    for (Py_ssize_t r = 0; r < Q; r++) {
                        double acc = 0.0;
                        for (Py_ssize_t q = 0; q < Q; q++)
                            acc += Ac[r * Q + q] * v[q];
                        ui[r] = acc;
                        sum += acc;
                    }
                    if (!(sum >= RESCALE_BELOW && sum <= 1.0 / RESCALE_BELOW)) {   /* rare */
                        bad[i] |= !(sum >= UNDERFLOW && sum <= DBL_MAX);
                        if (!bad[i]) {
                            double f = 1.0 / sum;
                            for (Py_ssize_t q = 0; q < Q; q++)
                                ui[q] *= f;
                            L[i] += log(sum);
                        }
                    }
                }
            }
        }
    }
    for (Py_ssize_t i = 0; i < NC; i++)
        if (bad[i])
            for (Py_ssize_t j = 0; j < nk; j++)
                out[i * nk + j] = NAN;
    Py_END_ALLOW_THREADS
    PyMem_Free(u);
    PyMem_Free(bad);
    release(&V);
    Py_RETURN_NONE;
fail:
    release(&V);
    return NULL;
}

static PyMethodDef methods[] = {
    {"scale", scale, METH_VARARGS, "Per-step scales of log emissions (their maximum over the states)."},
    {"suffix", suffix, METH_VARARGS, "Suffix log-likelihoods of windows by a scaled backward recursion."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_hmm", NULL, -1, methods};

/* the limits, for the caller to choose the numpy recursion beyond them (models/scorer.py) */
PyMODINIT_FUNC PyInit__hmm(void) {
    PyObject *mod = PyModule_Create(&module);
    if (mod && (PyModule_AddIntConstant(mod, "MAX_STATES", MAX_Q) < 0 ||
                PyModule_AddIntConstant(mod, "MAX_STEPS", MAX_T) < 0 ||
                PyModule_AddIntConstant(mod, "MAX_SUFFIXES", MAX_K) < 0)) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
