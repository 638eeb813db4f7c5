"""Batch scorer: log-likelihoods of many windows under all intention HMMs at once (numpy only).

This is the runtime path of the node and of offline evaluation; hmmlearn is only used to train.
For a batch of windows X (N, T, F_all) of feature rows:

1. ``standardize``: pick the model's columns, z = (x - mean) / scale, clip to +-Z_CLIP;
2. ``log_emissions`` (per row, so the node can cache them): log b_{c,q}(z) for every intention
   model c and state q -- a diagonal GMM as two matrix products over all (c, q, m) at once, or
   the codebook's nearest code and the emission table;
3. ``forward``: the forward algorithm in log space over T steps for all N windows and C models
   together; a step that is missing (non-finite row, or masked) contributes log b = 0, i.e. it is
   marginalised out as an unobserved step of the chain;
4. ``decide`` (models/decision.py): probabilities per window, from the log-likelihoods of the
   whole window or (logistic decision) of its last k steps for each k in the decision's
   ``suffix_steps`` (earlier steps marginalised out), plus the feature columns the decision reads
   directly (``context_columns``).

`Scorer.score` equals hmmlearn's ``score`` of the same model on the same complete window to
floating-point accuracy (test/test_scorer.py checks 1e-8).

The suffix likelihoods' backward recursion runs compiled when the optional extension models/_hmm.c was
built (setup.py), as numpy products otherwise; the two agree to rounding (test/test_hmm_kernel.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import decision as dec
from .model import Z_CLIP, IntentionModel

try:
    from . import _hmm                     # the compiled backward recursion (optional)
except ImportError:                        # pragma: no cover - a build without a C compiler
    _hmm = None

LOG_2PI = np.log(2 * np.pi)
UNDERFLOW = 1e-250     # a scaled recursion's scale below this: the row is redone in log space
RESCALE_EVERY = 3      # suffix likelihoods: the backward variables are rescaled every this many steps
BLOCK_MAX_Q = 4        # suffix likelihoods: block-diagonal products up to this many states, batched beyond


@dataclass
class ScoreResult:
    loglik: np.ndarray        # (N, 3) class log-likelihoods of the whole window; NaN: no usable step
    prob: np.ndarray          # (N, 3); NaN rows where loglik is NaN
    steps_used: np.ndarray    # (N,) steps with a finite row
    ttlc: np.ndarray | None = None   # (N,) expected time to the line crossing [s] (decision.time_to_change)


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    out = np.log(np.sum(np.exp(a - m), axis=axis)) + np.squeeze(m, axis=axis)
    return out


class Scorer:
    def __init__(self, model: IntentionModel):
        self.model = model
        self.horizons = dec.component_horizons(model)         # per component: its band's prediction time
        self.compiled = _hmm is not None                      # the compiled recursion (False: numpy's)
        C, Q = model.startprob.shape
        self.C, self.Q = C, Q
        self.start = model.startprob                          # (C, Q)
        self.trans = model.transmat                           # (C, Q, Q)
        with np.errstate(divide="ignore"):
            self.log_start = np.log(model.startprob)
            self.log_trans = np.log(model.transmat)
        self.cols = np.asarray(model.column_index)
        self.mean = model.mean
        self.inv_scale = 1.0 / model.scale
        if model.kind == "continuous":
            M = model.weights.shape[2]
            self.M = M
            var = model.covars.reshape(C * Q * M, -1)                 # (CQM, F)
            mu = model.means.reshape(C * Q * M, -1)
            prec = 1.0 / var
            with np.errstate(divide="ignore"):
                logw = np.log(model.weights.reshape(-1))
            self._const = logw - 0.5 * (var.shape[1] * LOG_2PI + np.log(var).sum(1) + (mu * mu * prec).sum(1))
            self._prec_t = np.ascontiguousarray((-0.5 * prec).T)       # (F, CQM)
            self._pm_t = np.ascontiguousarray((mu * prec).T)          # (F, CQM)
        else:
            self.codebook = model.codebook
            self._cb_sq = (model.codebook ** 2).sum(1)
            with np.errstate(divide="ignore"):
                self.log_emis = np.log(model.emissionprob)            # (C, Q, K)

    # ------------------------------------------------------------------ stages
    def standardize(self, rows: np.ndarray) -> np.ndarray:
        z = (rows[..., self.cols] - self.mean) * self.inv_scale
        return np.clip(z, -Z_CLIP, Z_CLIP)

    def log_emissions(self, rows: np.ndarray) -> np.ndarray:
        """log b for rows (R, F_all) -> (R, C, Q); rows with a non-finite column give NaN."""
        rows = np.asarray(rows, dtype=np.float64)
        R = rows.shape[0]
        z = self.standardize(rows)
        bad = ~np.all(np.isfinite(z), axis=1)
        z = np.where(bad[:, None], 0.0, z)
        if self.model.kind == "continuous":
            comp = self._const + (z * z) @ self._prec_t + z @ self._pm_t      # (R, CQM)
            comp = comp.reshape(R, self.C, self.Q, self.M)
            out = _logsumexp(comp, axis=3)
        else:
            d = self._cb_sq[None, :] - 2.0 * z @ self.codebook.T                # (R, K) up to |z|^2
            code = np.argmin(d, axis=1)
            out = np.moveaxis(self.log_emis[:, :, code], 2, 0)                  # (R, C, Q)
        if bad.any():
            out = out.copy()
            out[bad] = np.nan
        return out

    def codes(self, rows: np.ndarray) -> np.ndarray:
        """Nearest codebook entry of each row (discrete models)."""
        z = self.standardize(np.asarray(rows, dtype=np.float64))
        return np.argmin(self._cb_sq[None, :] - 2.0 * z @ self.codebook.T, axis=1)

    def forward(self, logb: np.ndarray, present: np.ndarray | None = None,
                start: np.ndarray | None = None) -> np.ndarray:
        """Forward algorithm: logb (N, T, C, Q) -> log-likelihood (N, C).

        ``present`` (N, T) marks the steps to use; NaN emissions count as missing too.
        ``start`` (C, Q): the state distribution of the first step (default: startprob).
        Windows with no step at all give NaN. Runs the scaled forward recursion in probability
        space (each step's emissions divided by their maximum, alpha renormalised every step) and
        falls back to the log-space recursion for any row where that underflows.
        """
        N, T, C, Q = logb.shape
        with np.errstate(invalid="ignore", over="ignore"):
            ok = np.isfinite(logb.reshape(N, T, C * Q).sum(axis=2))       # finite sum <=> all finite here
        if present is not None:
            ok &= np.asarray(present, bool)
        lb = np.where(ok[:, :, None, None], logb, 0.0)
        # (T, C, N, Q) layout: every step is C batched (N x Q) @ (Q x Q) products, fast for any Q
        lbt = np.ascontiguousarray(lb.transpose(1, 2, 0, 3))
        m = lbt[..., 0].copy()
        for q in range(1, Q):
            np.maximum(m, lbt[..., q], out=m)
        b = np.exp(lbt - m[..., None])                                          # (T, C, N, Q) in (0, 1]
        pi = self.start if start is None else start
        ones = np.ones((Q, 1))
        A = self.trans                                                          # (C, Q, Q)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            alpha = pi[:, None, :] * b[0]
            sc = alpha @ ones
            small = sc[..., 0].min(axis=0) < UNDERFLOW                         # near underflow: redone
            alpha = alpha / sc
            logs = np.log(sc[..., 0])
            for t in range(1, T):
                alpha = (alpha @ A) * b[t]
                sc = alpha @ ones
                small |= sc[..., 0].min(axis=0) < UNDERFLOW
                alpha = alpha / sc
                logs += np.log(sc[..., 0])
        ll = (logs + m.sum(axis=0)).T                                           # (N, C)
        ll[small] = np.nan
        bad = ~np.isfinite(ll)
        if bad.any():
            rows = np.flatnonzero(bad.any(axis=1))
            ll[rows] = self._forward_log(lb[rows], pi)
        ll[~ok.any(axis=1)] = np.nan
        return np.ascontiguousarray(ll)

    def _forward_log(self, lb: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
        """The forward recursion in log space (robust to any range of emissions)."""
        T = lb.shape[1]
        with np.errstate(divide="ignore"):
            ls = self.log_start if start is None else np.log(start)
        alpha = ls[None] + lb[:, 0]                                              # (N, C, Q)
        lt = self.log_trans[None]                                                # (1, C, Q, Q)
        for t in range(1, T):
            alpha = _logsumexp(alpha[:, :, :, None] + lt, axis=2) + lb[:, t]
        return _logsumexp(alpha, axis=2)

    def _start_after(self, steps: int) -> np.ndarray:
        """startprob @ transmat^steps: the state distribution after ``steps`` unobserved steps."""
        cache = self.__dict__.setdefault("_start_cache", {})
        if steps not in cache:
            p = self.start.copy()
            for _ in range(steps):
                p = np.einsum("cq,cqr->cr", p, self.trans)
            cache[steps] = p
        return cache[steps]

    def suffix_loglik(self, logb: np.ndarray, present: np.ndarray, ks: list[int], finite: bool = False) -> np.ndarray:
        """Log-likelihoods of the last k steps for each k: (N, C, len(ks)).

        One scaled *backward* recursion from the last step gives them all: the suffix that starts at
        step t has likelihood pi_t . (b_t * beta_t), where pi_t = startprob @ A^t is the state
        distribution after t unobserved steps. Rows that underflow are redone in log space.
        ``finite``: every ``present`` step has finite emissions (checked by the caller).
        """
        N, T, C, Q = logb.shape
        ks = [min(int(k), T) for k in ks]
        uniq = list(dict.fromkeys(ks))
        if len(uniq) < len(ks):            # a suffix asked for twice: computed once
            res = self.suffix_loglik(logb, present, uniq, finite)
            return np.ascontiguousarray(res[:, :, [uniq.index(k) for k in ks]])
        if finite and present is not None:
            ok = np.asarray(present, bool)
        else:
            with np.errstate(invalid="ignore", over="ignore"):
                ok = np.isfinite(logb.reshape(N, T, C * Q).sum(axis=2))
            if present is not None:
                ok &= np.asarray(present, bool)
        if self.compiled and _hmm is not None and Q <= _hmm.MAX_STATES and T <= _hmm.MAX_STEPS \
                and len(ks) <= _hmm.MAX_SUFFIXES:             # (beyond the kernel's limits: numpy's recursion)
            res = self._suffix_compiled(logb, ok, ks)
        elif Q <= BLOCK_MAX_Q:
            res = self._suffix_block(logb, ok, ks)
        else:
            res = self._suffix_batched(logb, ok, ks)
        bad = ~np.all(np.isfinite(res), axis=(1, 2))
        lb = None
        for j, k in enumerate(ks):
            none = ~ok[:, T - k:].any(axis=1)
            res[none, :, j] = np.nan
            redo = bad & ~none
            if redo.any():
                if lb is None:
                    lb = np.where(ok[:, :, None, None], logb, 0.0)
                rows = np.flatnonzero(redo)
                res[rows, :, j] = self._forward_log(lb[rows, T - k:], self._start_after(T - k))
        return res

    def _pis(self, T: int) -> np.ndarray:
        """(T, C, Q): the state distribution after t unobserved steps, for t = 0 ... T-1."""
        cache = self.__dict__.setdefault("_start_cache", {})
        if ("all", T) not in cache:
            cache[("all", T)] = np.ascontiguousarray(np.stack([self._start_after(t) for t in range(T)]))
        return cache[("all", T)]

    def _suffix_compiled(self, logb: np.ndarray, ok: np.ndarray, ks: list[int]) -> np.ndarray:
        """The backward recursion of `_suffix_block` in models/_hmm.c: the kernel scales each step's
        emissions to a maximum of 1 (a step not used: log b = 0), numpy takes the exp in one vectorised
        pass, the kernel runs the recursions of all (window, component) pairs step by step."""
        N, T, C, Q = logb.shape
        lb = np.ascontiguousarray(logb, dtype=np.float64)
        b = np.empty_like(lb)
        m = np.empty((N, T, C))
        _hmm.scale(lb, np.ascontiguousarray(ok, dtype=bool), b, m, N, T, C, Q)
        with np.errstate(invalid="ignore", over="ignore"):
            np.exp(b, out=b)
        out = np.empty((N, C, len(ks)))
        _hmm.suffix(b, m, np.ascontiguousarray(self.trans, dtype=np.float64), self._pis(T),
                    np.array([T - k for k in ks], dtype=np.int64), out, N, T, C, Q)
        return out

    def _blocks(self):
        """The C transition matrices as one block-diagonal (CQ, CQ) matrix acting on rows of
        (component, state) values, and the (CQ, C) matrix that sums each component's states."""
        if "_block_mats" not in self.__dict__:
            C, Q = self.C, self.Q
            bd = np.zeros((C * Q, C * Q))
            sm = np.zeros((C * Q, C))
            for c in range(C):
                bd[c * Q:(c + 1) * Q, c * Q:(c + 1) * Q] = self.trans[c].T     # u[r] = sum_q A[r, q] v[q]
                sm[c * Q:(c + 1) * Q, c] = 1.0
            self._block_mats = (bd, sm)
        return self._block_mats

    def _suffix_block(self, logb: np.ndarray, ok: np.ndarray, ks: list[int]) -> np.ndarray:
        """The backward recursion with the windows in rows and (component, state) in columns: per step
        one (N, CQ) x (CQ, CQ) product with the block-diagonal transitions (few states: few numpy calls
        on long rows beat C small products per step)."""
        N, T, C, Q = logb.shape
        m = logb[..., 0].copy()                                                 # (N, T, C): per-step scale
        for q in range(1, Q):
            np.maximum(m, logb[..., q], out=m)
        every = bool(ok.all())
        if not every:
            m[~ok] = 0.0
        b = np.empty((N, T, C, Q))
        for q in range(Q):
            np.subtract(logb[..., q], m, out=b[..., q])
        with np.errstate(invalid="ignore"):
            np.exp(b, out=b)
        b = b.reshape(N, T, C * Q)
        if not every:
            b[~ok] = 1.0                                                        # a missing step: log b = 0
        bd, sm = self._blocks()
        starts = {T - k: j for j, k in enumerate(ks)}
        first = min(starts)
        out = np.empty((N, C, len(ks)))
        small = np.zeros(N, bool)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            u = None
            logC = np.zeros((N, C))
            for t in range(T - 1, first - 1, -1):
                v = b[:, t] if u is None else b[:, t] * u
                if t in starts:
                    pi = self._start_after(t).reshape(C * Q)
                    lik = (v * pi) @ sm
                    small |= lik.min(axis=1) < UNDERFLOW
                    out[:, :, starts[t]] = np.log(lik) + m[:, t] + logC
                if t > first:
                    u = v @ bd
                    logC += m[:, t]
                    if (T - t) % RESCALE_EVERY == 0:     # rescaled every few steps; a row whose scale came
                        sc = u @ sm                      # near underflow is redone in log space (NaN here)
                        small |= sc.min(axis=1) < UNDERFLOW
                        u /= np.repeat(sc, Q, axis=1)
                        logC += np.log(sc)
        out[small] = np.nan
        return out

    def _suffix_batched(self, logb: np.ndarray, ok: np.ndarray, ks: list[int]) -> np.ndarray:
        """The same recursion as C batched (N, Q) x (Q, Q) products per step (many states)."""
        N, T, C, Q = logb.shape
        lb = np.where(ok[:, :, None, None], logb, 0.0)
        lbt = np.ascontiguousarray(lb.transpose(1, 2, 0, 3))                    # (T, C, N, Q)
        m = lbt[..., 0].copy()
        for q in range(1, Q):
            np.maximum(m, lbt[..., q], out=m)
        b = np.exp(lbt - m[..., None])
        At = np.ascontiguousarray(np.swapaxes(self.trans, 1, 2))                # (C, Q, Q): v @ A^T = A v
        ones = np.ones((Q, 1))
        starts = {T - k: j for j, k in enumerate(ks)}
        out = np.empty((len(ks), C, N))
        small = np.zeros(N, bool)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            u = np.ones((C, N, Q))
            logC = np.zeros((C, N))
            for t in range(T - 1, -1, -1):
                v = b[t] * u
                if t in starts:
                    pi = self._start_after(t)                                   # (C, Q)
                    lik = ((v * pi[:, None, :]) @ ones)[..., 0]
                    small |= lik.min(axis=0) < UNDERFLOW
                    out[starts[t]] = np.log(lik) + m[t] + logC
                if t > 0 and t > min(starts):
                    u = v @ At
                    sc = u @ ones
                    small |= sc[..., 0].min(axis=0) < UNDERFLOW
                    u = u / sc
                    logC = logC + np.log(sc[..., 0]) + m[t]
        out[:, :, small] = np.nan                                               # redone in log space
        return np.moveaxis(out, 0, 2).transpose(1, 0, 2).copy()                 # (N, C, nk)

    def decide_logb(self, logb: np.ndarray, present: np.ndarray | None = None, has_left=None, has_right=None,
                    rows: np.ndarray | None = None, extra: dict | None = None, finite: bool = False):
        """Class log-likelihoods (N, 3) and probabilities (N, 3) of windows given as log-emissions.

        ``rows`` (N, T, F_all): the windows' feature rows, needed when the decision reads context
        columns (``decision.context_columns``). Rows without a usable step in the whole window (or
        in a suffix the decision reads) are NaN. ``extra`` (a dict) receives ``ttlc`` (N,): the
        expected time to the line crossing (decision.time_to_change), and ``context_read`` (N,) bool:
        the rows the decision read its context for (False: decided by its fallback, or not decided), or
        None for a decision without a context range. ``finite``: the caller vouches that
        every ``present`` step has finite emissions (the node's windows: not checked again).
        """
        N, T = logb.shape[:2]
        if finite and present is not None:
            ok = np.asarray(present, bool)
        else:
            ok = np.all(np.isfinite(logb), axis=(2, 3))
            if present is not None:
                ok &= np.asarray(present, bool)
        ks = dec.suffix_steps(self.model, T)
        lls = self.suffix_loglik(logb, ok, ks, finite=True)
        whole = lls[:, :, ks.index(T)] if T in ks else self.forward(logb, ok)
        cll = dec.class_loglik(self.model, whole)
        good = np.all(np.isfinite(lls), axis=(1, 2))
        ctx = dec.context_features(self.model, rows, ok) if dec.context_columns(self.model) else None
        prob = np.full((N, 3), np.nan)
        info: dict = {}
        if good.any():
            hl = None if has_left is None else np.asarray(has_left, bool)[good]
            hr = None if has_right is None else np.asarray(has_right, bool)[good]
            prob[good] = dec.decide(self.model, lls[good], hl, hr, None if ctx is None else ctx[good], info=info)
        cll[~good] = np.nan
        if extra is not None:
            extra["ttlc"] = dec.time_to_change(self.model, self.horizons, whole, prob)
            read = None
            if self.model.decision.get("context_range") is not None:
                read = np.zeros(N, dtype=bool)
                if info.get("context_read") is not None:
                    read[good] = info["context_read"]
            extra["context_read"] = read
        return cll, prob, ok.sum(axis=1)

    # ------------------------------------------------------------------ all together
    def loglik(self, X: np.ndarray, present: np.ndarray | None = None) -> np.ndarray:
        """Component log-likelihoods (N, C) of whole windows (what hmmlearn's score gives)."""
        X = np.asarray(X, dtype=np.float64)
        N, T, F = X.shape
        logb = self.log_emissions(X.reshape(N * T, F)).reshape(N, T, self.C, self.Q)
        return self.forward(logb, present)

    def score(self, X: np.ndarray, present: np.ndarray | None = None, has_left=None, has_right=None,
              chunk: int = 4096) -> ScoreResult:
        X = np.asarray(X, dtype=np.float64)
        N, T, F = X.shape
        parts = []
        for a in range(0, max(N, 1), chunk):
            b = min(N, a + chunk)
            logb = self.log_emissions(X[a:b].reshape((b - a) * T, F)).reshape(b - a, T, self.C, self.Q)
            pr = None if present is None else np.asarray(present)[a:b]
            hl = None if has_left is None else np.asarray(has_left)[a:b]
            hr = None if has_right is None else np.asarray(has_right)[a:b]
            ex: dict = {}
            parts.append(self.decide_logb(logb, pr, hl, hr, rows=X[a:b], extra=ex) + (ex["ttlc"],))
        if not parts or N == 0:
            return ScoreResult(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0))
        return ScoreResult(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                           np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts]))
