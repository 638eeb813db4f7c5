"""Continuous HMMs: hmmlearn GMMHMM (diagonal Gaussian mixtures) with the failure modes guarded.

hmmlearn's GMMHMM applies ``min_covar`` only when it initialises; its M-step has no variance floor,
so a mixture component that captures a few identical values collapses to zero variance and the
log-likelihood of everything else becomes -inf / NaN. A state that receives no posterior mass
gets 0/0 weights and means. `FlooredGMMHMM` repairs both after every M-step (variance floor,
previous parameters for unvisited components), and `finish` mixes a small epsilon into every
probability table so that no transition, start state or mixture weight is exactly zero: the
trained model gives a finite log-likelihood on any finite input.
"""
from __future__ import annotations

import types

import hmmlearn._emissions
import hmmlearn.utils
import numpy as np
from hmmlearn.hmm import GMMHMM

EPS_PROB = 1e-6


def _logsumexp(a, axis=None, keepdims=False):
    """numpy logsumexp, same results as scipy.special.logsumexp for real input.

    hmmlearn calls scipy's logsumexp tens of thousands of times per EM iteration on tiny arrays;
    since scipy 1.15 each call costs ~100 us of array-API dispatch, which made training 4x slower.
    """
    a = np.asarray(a)
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out if keepdims else np.squeeze(out, axis=axis) if axis is not None else out.reshape(())


# hmmlearn reaches logsumexp through the module attribute `special` of these two modules
_STOCK_SPECIAL = (hmmlearn._emissions.special, hmmlearn.utils.special)
_FAST_SPECIAL = types.SimpleNamespace(logsumexp=_logsumexp)
hmmlearn._emissions.special = _FAST_SPECIAL
hmmlearn.utils.special = _FAST_SPECIAL


class stock_hmmlearn:
    """Context manager: hmmlearn exactly as installed (scipy's logsumexp), e.g. for a fair benchmark."""

    def __enter__(self):
        hmmlearn._emissions.special, hmmlearn.utils.special = _STOCK_SPECIAL
        return self

    def __exit__(self, *exc):
        hmmlearn._emissions.special = hmmlearn.utils.special = _FAST_SPECIAL


class FlooredGMMHMM(GMMHMM):
    """GMMHMM whose M-step keeps covariances above ``var_floor`` and repairs empty components."""

    var_floor = 1e-2

    def _do_mstep(self, stats):
        old = (self.weights_.copy(), self.means_.copy(), self.covars_.copy())
        super()._do_mstep(stats)
        w, m, c = self.weights_, self.means_, self.covars_
        bad_w = ~np.all(np.isfinite(w), axis=1) | (w.sum(axis=1) <= 0)
        if bad_w.any():
            w[bad_w] = old[0][bad_w]
        bad_m = ~np.all(np.isfinite(m), axis=2)
        if bad_m.any():
            m[bad_m] = old[1][bad_m]
        bad_c = ~np.all(np.isfinite(c), axis=2)
        if bad_c.any():
            c[bad_c] = old[2][bad_c]
        self.covars_ = np.maximum(c, self.var_floor)
        self.weights_ = w / w.sum(axis=1, keepdims=True)
        self.means_ = m


def _mix(p: np.ndarray, eps: float = EPS_PROB) -> np.ndarray:
    p = np.where(np.isfinite(p), np.maximum(p, 0.0), 0.0)
    s = p.sum(axis=-1, keepdims=True)
    n = p.shape[-1]
    p = np.where(s > 0, p / np.where(s > 0, s, 1.0), 1.0 / n)
    return (1 - eps) * p + eps / n


def fit(z_windows: np.ndarray, n_states: int, n_mix: int, n_iter: int, tol: float, var_floor: float,
        seed: int) -> dict:
    """Fit one GMMHMM on standardised windows (n, T, F); return its (finished) parameters."""
    n, T, F = z_windows.shape
    np.random.seed(seed)  # GMMHMM._init draws from the global RNG for small clusters
    hmm = FlooredGMMHMM(n_components=n_states, n_mix=n_mix, covariance_type="diag", min_covar=var_floor,
                        n_iter=n_iter, tol=tol, random_state=seed, init_params="stmcw", params="stmcw")
    hmm.var_floor = var_floor
    hmm.fit(z_windows.reshape(n * T, F), lengths=[T] * n)
    params = finish({"startprob": hmm.startprob_, "transmat": hmm.transmat_, "weights": hmm.weights_,
                     "means": hmm.means_, "covars": hmm.covars_}, var_floor)
    params["n_iter_run"] = int(hmm.monitor_.iter)
    hist = list(hmm.monitor_.history)
    params["converged"] = bool(len(hist) >= 2 and hist[-1] - hist[-2] < tol)
    return params


def finish(p: dict, var_floor: float) -> dict:
    means = np.where(np.isfinite(p["means"]), p["means"], 0.0)
    covars = np.where(np.isfinite(p["covars"]), p["covars"], 1.0)
    return {"startprob": _mix(np.asarray(p["startprob"])), "transmat": _mix(np.asarray(p["transmat"])),
            "weights": _mix(np.asarray(p["weights"])), "means": means,
            "covars": np.maximum(covars, var_floor)}


def to_hmmlearn(model, c: int) -> GMMHMM:
    """The hmmlearn GMMHMM of intention c of an IntentionModel (for tests and benchmarks)."""
    Q, M, F = model.means.shape[1:]
    h = GMMHMM(n_components=Q, n_mix=M, covariance_type="diag", init_params="", params="")
    h.n_features = F
    h.startprob_ = model.startprob[c].copy()
    h.transmat_ = model.transmat[c].copy()
    h.weights_ = model.weights[c].copy()
    h.means_ = model.means[c].copy()
    h.covars_ = model.covars[c].copy()
    return h
