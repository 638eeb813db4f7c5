"""From the HMM components' log-likelihoods of a window to calibrated probabilities of the intentions.

Every decision first forms the *class log-likelihood* of each intention: the log of the mean
likelihood of its components (a mixture with equal weights; with one component per intention,
as in the paper, simply that HMM's log-likelihood). Then, by ``IntentionModel.decision["type"]``:

``bayes`` -- the paper's rule with class priors: p(c | window) = softmax_c(ll_c + log_prior_c).
    With log_prior = 0 this is the plain argmax of the likelihoods.

``logistic`` -- a multinomial logistic regression over *evidence features*: for each suffix length
    k in ``suffix_steps`` (e.g. 9, 3, 1: the whole window, its last 1.5 s, its last step) and each
    component m that is not the reference, ll_m(last k steps) - ll_ref(last k steps), where the
    reference is the (mixture of the) keep component(s). Arrays ``decision.W`` (3, D) and
    ``decision.b`` (3,); D = (C - n_keep) x len(suffix_steps). It is fitted on the training windows
    with the lane-change windows weighted so that the class balance is that of one prediction time
    (EVALUATION.md scores each horizon separately), which is what makes its probabilities
    calibrated for a horizon's mix of windows.

    Optional *context*: ``context_columns`` (indices into the feature row, e.g. the speed v, with
    ``context_names`` for the reader) whose values at each of the window's last ``context_steps``
    steps the regression reads next to the evidence, standardised by the arrays
    ``decision.ctx_mean`` / ``decision.ctx_scale`` and clipped to +-CTX_CLIP. A column the HMMs do
    not model can still inform the decision this way (README: the speed level carries most of what
    is known 2-3 s before a lane change on NGSIM). A missing step takes the mean of the window's
    present steps. With ``context_relative`` (true) the values are taken relative to the window's mean
    of the column (the decision reads how the speed changes over the window, not its level, which
    differs between roads). Then D = (C - n_keep) x len(suffix_steps) + len(context_columns) x context_steps.

    Optional *range* of the context (``context_range`` = [a, b], the quantiles it was taken at; arrays
    ``decision.ctx_lo`` / ``ctx_hi``, one value per context column): the decision reads its context only
    in a window whose every context value lies within [ctx_lo, ctx_hi] (the a .. b quantiles of its
    training values); any other window is decided by the *fallback*, a logistic regression over the
    evidence alone (arrays ``decision.fb_W`` (3, D_evidence), ``decision.fb_b`` (3,)). The speed level
    read on one road's speeds is not extrapolated to another road's: the model falls back to what
    holds on every road (README: issue 17).

    Optional *MLP members* (``mlp_members`` = n > 0): n small neural networks (one hidden layer of
    ReLU units, softmax output; arrays ``decision.mlp_in_mean`` / ``mlp_in_scale`` (D,) that
    standardise the features, ``mlp_W1`` (n, H, D), ``mlp_b1`` (n, H), ``mlp_W2`` (n, 3, H),
    ``mlp_b2`` (n, 3)) read the same features; the probabilities are the mean of the regression's
    and the members' mean: p = (p_logistic + mean_i p_mlp_i) / 2. The networks find what a linear
    read of the evidence misses (speed x lateral evidence, README), the regression keeps the
    short horizons steady.

Options of every type:

``topology_mask`` (bool) -- a vehicle on a lane with no left (right) neighbour in the driving
    direction cannot change to the left (right): that class gets probability 0 and the others are
    renormalised. Off the map (no lane known) nothing is masked.
"""
from __future__ import annotations

import numpy as np

from .model import N_CLASSES, ModelError

TYPES = ("bayes", "logistic")
T_MAX = 64
CTX_CLIP = 6.0      # context values beyond 6 standard deviations of the training windows count as 6


def validate_decision(model) -> None:
    d = model.decision
    if not isinstance(d, dict):
        raise ModelError("decision must be a mapping")
    kind = d.get("type")
    if kind not in TYPES:
        raise ModelError(f"decision type must be one of {TYPES}, got {kind!r}")
    if not isinstance(d.get("topology_mask", False), bool):
        raise ModelError("decision.topology_mask must be true or false")
    if kind == "logistic":
        ks = d.get("suffix_steps")
        if (not isinstance(ks, list) or not ks
                or not all(isinstance(k, int) and not isinstance(k, bool) and 1 <= k <= T_MAX for k in ks)):
            raise ModelError(f"decision.suffix_steps must be a non-empty list of step counts, got {ks!r}")
        _validate_context(model)
        _validate_range(model)
        D = n_features(model)
        _validate_mlp(model, D)
        W = model.decision_arrays.get("W")
        b = model.decision_arrays.get("b")
        if W is None or b is None:
            raise ModelError("a logistic decision needs the arrays decision.W and decision.b")
        W = np.asarray(W, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        if W.shape != (N_CLASSES, D) or b.shape != (N_CLASSES,):
            raise ModelError(f"decision.W has shape {W.shape} and decision.b {b.shape}, expected "
                             f"({N_CLASSES}, {D}) and ({N_CLASSES},)")
        if not (np.all(np.isfinite(W)) and np.all(np.isfinite(b))):
            raise ModelError("decision.W / decision.b have non-finite values")
        model.decision_arrays["W"], model.decision_arrays["b"] = W, b


def _validate_context(model) -> None:
    from ..features import columns as feature_columns

    d = model.decision
    cols = d.get("context_columns", [])
    if not cols:
        if "ctx_mean" in model.decision_arrays or "ctx_scale" in model.decision_arrays:
            raise ModelError("decision.ctx_mean / ctx_scale given without decision.context_columns")
        return
    try:
        names_all = feature_columns(model.feature_set)
    except ValueError as exc:
        raise ModelError(str(exc)) from None
    n_feat = len(names_all)
    if (not isinstance(cols, list)
            or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c < n_feat for c in cols)
            or len(set(cols)) != len(cols)):
        raise ModelError(f"decision.context_columns must be distinct column indices of the {n_feat} "
                         f"feature columns, got {cols!r}")
    names = d.get("context_names")
    if names is not None and names != [names_all[c] for c in cols]:
        raise ModelError(f"decision.context_names {names!r} are not the columns {cols} of {model.feature_set}")
    if not isinstance(d.get("context_relative", False), bool):
        raise ModelError("decision.context_relative must be true or false")
    k = d.get("context_steps")
    if not (isinstance(k, int) and not isinstance(k, bool) and 1 <= k <= T_MAX):
        raise ModelError(f"decision.context_steps must be a step count in 1..{T_MAX}, got {k!r}")
    for name in ("ctx_mean", "ctx_scale"):
        a = model.decision_arrays.get(name)
        if a is None:
            raise ModelError(f"a decision with context columns needs the array decision.{name}")
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (len(cols),) or not np.all(np.isfinite(a)):
            raise ModelError(f"decision.{name} must be {len(cols)} finite numbers, got shape {a.shape}")
        model.decision_arrays[name] = a
    if np.any(model.decision_arrays["ctx_scale"] <= 0):
        raise ModelError("decision.ctx_scale must be positive")


RANGE_ARRAYS = ("ctx_lo", "ctx_hi", "fb_W", "fb_b")


def is_quantile_pair(q) -> bool:
    """A context range as the settings and the model file give it: two quantiles [a, b], 0 <= a < b <= 1."""
    return (isinstance(q, list) and len(q) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        for x in q) and 0 <= q[0] < q[1] <= 1)


def _validate_range(model) -> None:
    d, arrays = model.decision, model.decision_arrays
    q = d.get("context_range")
    if q is None:
        extra = [k for k in RANGE_ARRAYS if k in arrays]
        if extra:
            raise ModelError(f"decision arrays {extra} given without decision.context_range")
        return
    if not is_quantile_pair(q):
        raise ModelError(f"decision.context_range must be two quantiles [a, b], 0 <= a < b <= 1, got {q!r}")
    nc = len(d.get("context_columns", []))
    if nc == 0:
        raise ModelError("decision.context_range needs decision.context_columns")
    want = {"ctx_lo": (nc,), "ctx_hi": (nc,), "fb_W": (N_CLASSES, n_evidence(model)), "fb_b": (N_CLASSES,)}
    for k in RANGE_ARRAYS:
        if k not in arrays:
            raise ModelError(f"a decision with a context range needs the array decision.{k}")
        a = np.asarray(arrays[k], dtype=np.float64)
        if a.shape != want[k] or not np.all(np.isfinite(a)):
            raise ModelError(f"decision.{k} must be finite with shape {want[k]}, got {a.shape}")
        arrays[k] = a
    if np.any(arrays["ctx_lo"] > arrays["ctx_hi"]):
        raise ModelError("decision.ctx_lo must not exceed decision.ctx_hi")


MLP_ARRAYS = ("mlp_in_mean", "mlp_in_scale", "mlp_W1", "mlp_b1", "mlp_W2", "mlp_b2")


def mlp_members(model) -> int:
    return int(model.decision.get("mlp_members", 0) or 0) if model.decision.get("type") == "logistic" else 0


def _validate_mlp(model, D: int) -> None:
    n = model.decision.get("mlp_members", 0)
    if not (isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= 16):
        raise ModelError(f"decision.mlp_members must be an integer in 0..16, got {n!r}")
    arrays = model.decision_arrays
    if n == 0:
        extra = [k for k in MLP_ARRAYS if k in arrays]
        if extra:
            raise ModelError(f"decision arrays {extra} given without decision.mlp_members")
        return
    missing = [k for k in MLP_ARRAYS if k not in arrays]
    if missing:
        raise ModelError(f"a decision with MLP members needs the arrays {['decision.' + k for k in missing]}")
    a = {k: np.asarray(arrays[k], dtype=np.float64) for k in MLP_ARRAYS}
    H = a["mlp_W1"].shape[1] if a["mlp_W1"].ndim == 3 else -1
    want = {"mlp_in_mean": (D,), "mlp_in_scale": (D,), "mlp_W1": (n, H, D), "mlp_b1": (n, H),
            "mlp_W2": (n, N_CLASSES, H), "mlp_b2": (n, N_CLASSES)}
    for k in MLP_ARRAYS:
        if H < 1 or a[k].shape != want[k]:
            raise ModelError(f"decision.{k} has shape {a[k].shape}, expected {want[k]} "
                             f"({n} members, D = {D} features)")
        if not np.all(np.isfinite(a[k])):
            raise ModelError(f"decision.{k} has non-finite values")
    if np.any(a["mlp_in_scale"] <= 0):
        raise ModelError("decision.mlp_in_scale must be positive")
    arrays.update(a)


_STACKED: dict = {}           # id(mlp_W1) -> (mlp_W1, the members' weights stacked for one product each)


def _stacked(A: dict):
    """The members' layers side by side: 1 / the input scale, W1 with b1 as its last row (D + 1, n H),
    W2 block-diagonal (n H, 3 n) and b2 (3 n): all members take one matrix product per layer."""
    W1 = A["mlp_W1"]
    hit = _STACKED.get(id(W1))
    if hit is not None and hit[0] is W1:
        return hit[1]
    n, H, D = W1.shape
    w2 = np.zeros((n * H, n * N_CLASSES))
    for m in range(n):
        w2[m * H:(m + 1) * H, m * N_CLASSES:(m + 1) * N_CLASSES] = A["mlp_W2"][m].T
    # the first layer's bias as one more input row (the features get a column of ones): one pass less
    w1 = np.vstack([W1.transpose(2, 0, 1).reshape(D, n * H), A["mlp_b1"].reshape(1, n * H)])
    st = (1.0 / A["mlp_in_scale"], w1, w2, A["mlp_b2"].reshape(n * N_CLASSES))
    if len(_STACKED) > 64:
        _STACKED.clear()
    _STACKED[id(W1)] = (W1, st)
    return st


def mlp_logits(model, f: np.ndarray) -> np.ndarray:
    """(N, D) decision features -> (n_members, N, 3) output logits of the MLP members."""
    A = model.decision_arrays
    inv, w1, w2, b2 = _stacked(A)
    N, D = f.shape
    x = np.empty((N, D + 1))
    np.subtract(f, A["mlp_in_mean"], out=x[:, :D])
    x[:, :D] *= inv
    x[:, D] = 1.0
    hidden = x @ w1                                                                     # (N, n H)
    np.maximum(hidden, 0.0, out=hidden)
    out = hidden @ w2 + b2                                                              # (N, 3 n)
    return out.reshape(N, -1, N_CLASSES).transpose(1, 0, 2)


def context_columns(model) -> list[int]:
    """Feature-row columns the decision reads directly (empty: evidence only)."""
    return [int(c) for c in model.decision.get("context_columns", [])] if model.decision.get("type") == "logistic" else []


def context_features(model, rows: np.ndarray | None, present: np.ndarray) -> np.ndarray:
    """Window feature rows (N, T, F_all) -> (N, len(context_columns) x context_steps) standardised
    context values, step-major; missing steps filled with the mean of the present ones."""
    cols = context_columns(model)
    if not cols:
        return np.zeros((np.shape(present)[0], 0))
    if rows is None:
        raise ValueError("this model's decision reads feature rows (context columns): pass rows")
    N = rows.shape[0]
    k = int(model.decision["context_steps"])
    rows = np.asarray(rows, dtype=np.float64)
    if rows.shape[1] < k:
        raise ValueError(f"the decision reads the last {k} steps of a window; got {rows.shape[1]}")
    r = context_values(model.decision, rows, present, model.decision_arrays["ctx_mean"])
    z = (r - model.decision_arrays["ctx_mean"]) / model.decision_arrays["ctx_scale"]
    return np.clip(z, -CTX_CLIP, CTX_CLIP).reshape(N, k * len(cols))


def context_values(decision: dict, rows: np.ndarray, present: np.ndarray, default=None) -> np.ndarray:
    """(N, k, nc) raw context values of the window's last k steps, missing steps filled with the mean of
    the present ones (``default`` where none is); with ``context_relative`` minus that mean, so the
    decision reads the profile of a column over the window (e.g. the speed change), not its level."""
    cols = [int(c) for c in decision["context_columns"]]
    k = int(decision["context_steps"])
    r = np.asarray(rows, dtype=np.float64)[:, -k:, :][:, :, cols]                         # (N, k, nc)
    ok = np.asarray(present, bool)[:, -k:, None] & np.isfinite(r)
    n = ok.sum(axis=1)                                                                   # (N, nc)
    mean = np.where(ok, r, 0.0).sum(axis=1) / np.maximum(n, 1)
    fill = np.where(n > 0, mean, 0.0 if default is None else default)
    r = np.where(ok, r, fill[:, None, :])
    if decision.get("context_relative", False):
        r = r - fill[:, None, :]
    return r


def suffix_steps(model, T: int) -> list[int]:
    if model.decision.get("type") == "logistic":
        return [min(int(k), T) for k in model.decision["suffix_steps"]]
    return [T]


def reference_components(model) -> np.ndarray:
    return np.flatnonzero(model.component_class == 2)


def evidence_components(model) -> np.ndarray:
    return np.flatnonzero(model.component_class != 2)


def n_evidence(model) -> int:
    """The evidence features of a logistic decision (the first of its features; the fallback reads these)."""
    return int(evidence_components(model).size * len(model.decision.get("suffix_steps", [])))


def n_features(model) -> int:
    return n_evidence(model) + len(model.decision.get("context_columns", [])) * int(model.decision.get("context_steps", 0) or 0)


def log_softmax(z: np.ndarray) -> np.ndarray:
    m = np.max(z, axis=-1, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    e = z - m
    return e - np.log(np.sum(np.exp(e), axis=-1, keepdims=True))


def softmax(z: np.ndarray) -> np.ndarray:
    """exp(log_softmax(z)) in fewer passes (a row of -inf only gives NaN, as there)."""
    m = np.max(z, axis=-1, keepdims=True)
    e = np.exp(z - np.where(np.isfinite(m), m, 0.0))
    e /= e.sum(axis=-1, keepdims=True)
    return e


def _lse(a, axis):
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return np.log(np.sum(np.exp(a - m), axis=axis)) + np.squeeze(m, axis=axis)


def class_loglik(model, ll: np.ndarray) -> np.ndarray:
    """(N, C) component log-likelihoods -> (N, 3): log of the mean likelihood per intention."""
    out = np.empty((ll.shape[0], N_CLASSES))
    for c in range(N_CLASSES):
        idx = np.flatnonzero(model.component_class == c)
        out[:, c] = ll[:, idx[0]] if idx.size == 1 else _lse(ll[:, idx], axis=1) - np.log(idx.size)
    return out


def features(model, ll_suffix: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
    """(N, C, nk) suffix log-likelihoods (+ context_features) -> (N, D) features of the logistic
    decision."""
    ref_idx = reference_components(model)
    ref = ll_suffix[:, ref_idx[0], :] if ref_idx.size == 1 else _lse(ll_suffix[:, ref_idx, :], 1) - np.log(ref_idx.size)
    ev = ll_suffix[:, evidence_components(model), :] - ref[:, None, :]
    ev = ev.reshape(ev.shape[0], -1)
    if context_columns(model):
        if context is None:
            raise ValueError("this model's decision reads feature rows (context columns): pass them")
        ev = np.concatenate([ev, context], axis=1)
    return ev


def decide(model, ll_suffix: np.ndarray, has_left: np.ndarray | None = None,
           has_right: np.ndarray | None = None, context: np.ndarray | None = None,
           info: dict | None = None) -> np.ndarray:
    """Probabilities (N, 3) in (left, right, keep) order from suffix log-likelihoods (N, C, nk).

    For ``bayes`` the last suffix is the whole window (nk = 1). Rows sum to 1 for finite input.
    ``info`` (a dict) receives ``context_read`` (N,) bool: the windows decided with the context (False:
    by the fallback), or None when the decision has no context range.
    """
    ll_suffix = np.asarray(ll_suffix, dtype=np.float64)
    mask = model.decision.get("topology_mask", False) and has_left is not None and has_right is not None
    # the topology mask as an additive term: -inf for a side without a lane
    add = None
    if mask:
        add = np.zeros((ll_suffix.shape[0], N_CLASSES))
        add[~np.asarray(has_left, bool), 0] = -np.inf
        add[~np.asarray(has_right, bool), 1] = -np.inf

    if model.decision["type"] == "bayes":
        z = class_loglik(model, ll_suffix[:, :, -1]) + model.log_prior[None, :]
        return np.exp(log_softmax(z if add is None else z + add))
    f = features(model, ll_suffix, context)
    inside = context_inside(model, f)
    if info is not None:
        info["context_read"] = inside
    if inside is None or inside.all():
        return _regression_and_members(model, f, add)
    # windows outside the context's training range: the fallback, on the evidence alone
    A = model.decision_arrays
    p = np.empty((f.shape[0], N_CLASSES))
    if inside.any():
        p[inside] = _regression_and_members(model, f[inside], None if add is None else add[inside])
    out = ~inside
    z = f[out, :A["fb_W"].shape[1]] @ A["fb_W"].T + A["fb_b"]
    p[out] = softmax(z if add is None else z + add[out])
    return p


def _regression_and_members(model, f: np.ndarray, add: np.ndarray | None) -> np.ndarray:
    def masked(z):
        return z if add is None else z + add

    p = softmax(masked(f @ model.decision_arrays["W"].T + model.decision_arrays["b"][None, :]))
    if mlp_members(model):
        p = 0.5 * (p + softmax(masked(mlp_logits(model, f))).mean(axis=0))
    return p


def context_inside(model, f: np.ndarray) -> np.ndarray | None:
    """(N,) True for the windows whose decision features f (N, D) hold context values all within the
    context's training range (``decision.ctx_lo`` .. ``ctx_hi``); None: the decision has no range (it reads
    its context in every window). Compared in the standardised, clipped units of the features: the same
    monotone operations on the bounds as on the values, so the comparison is that of the raw values."""
    d = model.decision
    if d.get("context_range") is None:
        return None
    A = model.decision_arrays
    nc, k = len(d["context_columns"]), int(d["context_steps"])
    lo = np.clip((A["ctx_lo"] - A["ctx_mean"]) / A["ctx_scale"], -CTX_CLIP, CTX_CLIP)
    hi = np.clip((A["ctx_hi"] - A["ctx_mean"]) / A["ctx_scale"], -CTX_CLIP, CTX_CLIP)
    z = f[:, f.shape[1] - nc * k:].reshape(f.shape[0], k, nc)
    return np.all((z >= lo) & (z <= hi), axis=(1, 2))


# ---------------------------------------------------------------------- time to the lane change
def component_horizons(model) -> np.ndarray | None:
    """(C,) the mean prediction time [s] of the band each component was trained on (NaN: keep, or a
    component over all horizons); None when no lane-change component has a band (the paper's one HMM
    per intention)."""
    comps = (model.meta or {}).get("training", {}).get("components")
    C = len(model.component_class)
    if not isinstance(comps, list) or len(comps) != C:
        return None
    h = np.full(C, np.nan)
    for m, c in enumerate(comps):
        hs = c.get("horizons_s") if isinstance(c, dict) else None
        if model.component_class[m] != 2 and isinstance(hs, list) and hs:
            h[m] = float(np.mean(hs))
    lc = np.asarray(model.component_class) != 2
    if not np.isfinite(h[lc]).any():
        return None
    # a class whose components do not all carry a band cannot give an expectation
    for c in (0, 1):
        sel = np.asarray(model.component_class) == c
        if sel.any() and not np.isfinite(h[sel]).all():
            h[sel] = np.nan
    return h


def time_to_change(model, horizons: np.ndarray | None, ll_whole: np.ndarray, prob: np.ndarray) -> np.ndarray:
    """(N,) expected time [s] until the line crossing of the most probable change: the mean of the
    bands' prediction times of that intention's components, weighted by each component's likelihood of
    the whole window (the per-band HMMs say how far ahead the window looks like). NaN where keep is
    the most probable intention, the probabilities are not finite, or the model has no bands."""
    N = len(prob)
    out = np.full(N, np.nan)
    if horizons is None or N == 0:
        return out
    ok = np.all(np.isfinite(prob), axis=1)
    best = np.argmax(np.where(np.isnan(prob), -1.0, prob), axis=1)
    cls = np.asarray(model.component_class)
    for c in (0, 1):
        sel = cls == c
        rows = ok & (best == c)
        if not rows.any() or not sel.any() or not np.isfinite(horizons[sel]).all():
            continue
        ll = ll_whole[rows][:, sel]
        m = np.max(ll, axis=1, keepdims=True)
        w = np.exp(ll - np.where(np.isfinite(m), m, 0.0))
        w_sum = w.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[rows] = (w @ horizons[sel]) / w_sum
    return out
