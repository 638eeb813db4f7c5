"""Lead time: how long before the crossing a predictor first calls a lane change, and keeps calling it.

Every real lane change of ``../shared/EVALUATION.md`` has one lane-change sample per prediction time
h = 0, 0.5, ..., 3.0 s for which its window exists (the window's last step at t_c - h; a change is
identified by its scene, its vehicle and t_c = t_end + h). A predictor *calls* a window a change when
its call (below) is left or right, and *calls it right* when that is the change's own direction.

**Lead time** of one change (``lead_s``): the largest h >= 0.5 s such that the change is called right at
every prediction time h' = 0.5, 1.0, ..., h (continuously from h on up to the crossing); 0 when it is
called right at h = 0 only (detection: the window's last step already in the new lane); not called
(NaN) otherwise. Whether h = 0 is called does not matter once 0.5 s is: a rule that stops calling a
change after the crossing (Autoware's does) still warned from h on. A horizon without a window (the
track began too late) or without an answer breaks the chain, so a lead time can be cut short by the
track's beginning: ``censored`` counts the changes called right at their largest horizon with a
window (the call may have begun earlier).
Beside it, ``first_call_s``: the largest h at which the change is called right at all (flickering
allowed) -- an upper bound of ``lead_s``.

**The call**:
* a deterministic rule (one-hot "probabilities", e.g. baselines.heuristic_predict): its argmax, as it is;
* a probabilistic predictor at a threshold ``t`` on P(change) = P(left) + P(right): a change when
  P(change) > t, in the direction of the larger of P(left), P(right); otherwise keep.
  ``keep_threshold`` picks t on the keep windows so that at most ``max_share`` (1 %) of them are called a
  change (the smallest such t among their P(change) values);
* without a threshold, a probabilistic predictor's argmax (its own decision).

``keep_false_alarm``: the share of keep samples called a change (left or right) by the same call.
"""
from __future__ import annotations

import numpy as np

from .samples import HORIZONS_S, KEEP, LABELS, LEFT, RIGHT, STEP_S, SampleSet, fold_of

NOT_CALLED = -1          # a call: LEFT, RIGHT, KEEP, or NOT_CALLED for a window without an answer
MAX_KEEP_SHARE = 0.01


def p_change(prob: np.ndarray) -> np.ndarray:
    """P(left) + P(right) per row (NaN where the row has no finite answer)."""
    prob = np.asarray(prob, dtype=np.float64).reshape(-1, 3)
    p = prob[:, LEFT] + prob[:, RIGHT]
    return np.where(np.all(np.isfinite(prob), axis=1), p, np.nan)


def keep_threshold(p_keep: np.ndarray, max_share: float = MAX_KEEP_SHARE) -> float:
    """The smallest threshold t among the keep windows' P(change) values (or 1.0) such that at most
    ``max_share`` of them have P(change) > t. Windows without an answer (NaN) count as not called."""
    p = np.asarray(p_keep, dtype=np.float64).ravel()
    n = p.size
    if n == 0:
        return 1.0
    if not 0.0 <= max_share < 1.0:
        raise ValueError(f"max_share must be in [0, 1), got {max_share}")
    allowed = int(np.floor(max_share * n + 1e-9))
    p = np.sort(np.where(np.isfinite(p), p, -np.inf))[::-1]       # descending
    # calling p > p[allowed] calls at most `allowed` windows (ties at p[allowed] are not called)
    t = float(p[allowed]) if allowed < n else -np.inf
    return max(t, 0.0) if np.isfinite(t) else 0.0


def calls(prob: np.ndarray, threshold: float | None = None) -> np.ndarray:
    """(n,) the call of each window: argmax (``threshold`` None) or a change when P(change) > threshold,
    in the direction of the larger of P(left), P(right) (ties: left); NOT_CALLED where no finite answer."""
    prob = np.asarray(prob, dtype=np.float64).reshape(-1, 3)
    ok = np.all(np.isfinite(prob), axis=1)
    safe = np.where(ok[:, None], prob, 0.0)
    if threshold is None:
        out = safe.argmax(axis=1)
    else:
        direction = np.where(safe[:, RIGHT] > safe[:, LEFT], RIGHT, LEFT)
        out = np.where(safe[:, LEFT] + safe[:, RIGHT] > threshold, direction, KEEP)
    return np.where(ok, out, NOT_CALLED).astype(np.int64)


def change_index(samples: SampleSet, step_s: float = STEP_S):
    """(index per sample into the list of changes, -1 for keep samples; the changes as (scene, vehicle,
    t_c, label) tuples in order of first appearance)."""
    idx = np.full(len(samples), -1, dtype=np.int64)
    keys: dict = {}
    for i in np.flatnonzero(samples.y != KEEP):
        t_c = int(round((samples.t_end[i] + samples.h[i]) / step_s))
        key = (str(samples.scene[i]), str(samples.vehicle[i]), t_c)
        if key not in keys:
            keys[key] = (len(keys), int(samples.y[i]))
        idx[i] = keys[key][0]
    changes = [(k[0], k[1], k[2] * step_s, lab) for k, (_, lab) in sorted(keys.items(), key=lambda kv: kv[1][0])]
    return idx, changes


def lead_times(samples: SampleSet, call: np.ndarray, horizons=HORIZONS_S) -> dict:
    """Per lane change of ``samples``: ``lead_s`` (continuous, NaN = not called), ``first_call_s`` (NaN =
    never called right), ``max_h_s`` (its largest horizon with a window), ``label``, ``called_at``
    ((n_changes, n_horizons) bool; False where there is no window) and ``changes`` (scene, vehicle, t_c,
    label)."""
    call = np.asarray(call, dtype=np.int64)
    if call.shape != (len(samples),):
        raise ValueError(f"call has shape {call.shape}, expected ({len(samples)},)")
    hs = np.asarray(horizons, dtype=np.float64)
    idx, changes = change_index(samples)
    n = len(changes)
    has = np.zeros((n, hs.size), dtype=bool)
    right = np.zeros((n, hs.size), dtype=bool)
    for i in np.flatnonzero(idx >= 0):
        j = np.flatnonzero(np.isclose(hs, samples.h[i]))
        if j.size == 0:
            continue
        has[idx[i], j[0]] = True
        right[idx[i], j[0]] = call[i] == samples.y[i]
    label = np.array([c[3] for c in changes], dtype=np.int64)
    lead = np.full(n, np.nan)
    first = np.full(n, np.nan)
    max_h = np.full(n, np.nan)
    order = np.argsort(hs)
    hs_sorted, right_sorted, has_sorted = hs[order], right[:, order], has[:, order]
    pos = hs_sorted > 1e-9
    for c in range(n):
        if has_sorted[c].any():
            max_h[c] = hs_sorted[has_sorted[c]].max()
        if right_sorted[c].any():
            first[c] = hs_sorted[right_sorted[c]].max()
        chain = right_sorted[c, pos]
        if chain.size and chain[0]:
            stop = np.flatnonzero(~chain)
            k = chain.size if stop.size == 0 else stop[0]
            lead[c] = hs_sorted[pos][k - 1]
        elif np.any(right_sorted[c, ~pos]):
            lead[c] = 0.0
    return {"horizons_s": [float(h) for h in hs], "lead_s": lead, "first_call_s": first, "max_h_s": max_h,
            "label": label, "called_at": right, "has_window": has, "changes": changes}


def _stats(v: np.ndarray) -> dict:
    v = v[np.isfinite(v)]
    return {"mean_s": float(v.mean()) if v.size else None, "median_s": float(np.median(v)) if v.size else None}


def summarize(lt: dict, call: np.ndarray | None = None, samples: SampleSet | None = None) -> dict:
    """Mean / median lead time over the changes called (``lead``; ``lead_mean_all_s``: the mean over all
    changes, one not called counting 0 s), the share of changes called (``share_called``: lead time
    defined; ``share_called_any``: called right at some h), censored changes, the same per
    direction (``by_label``) and for the changes with a window at every horizon (``all_windows``: never
censored), and with ``call`` and ``samples`` the keep windows' false-alarm rate."""
    lead, first, label = lt["lead_s"], lt["first_call_s"], lt["label"]
    n = lead.size

    def part(sel):
        m = int(sel.sum())
        called = sel & np.isfinite(lead)
        cens = called & np.isclose(lead, lt["max_h_s"]) & (lead > 0)
        return {"n_changes": m,
                "share_called": float(called.sum() / m) if m else None,
                "share_called_any": float((sel & np.isfinite(first)).sum() / m) if m else None,
                "lead": _stats(lead[sel]), "first_call": _stats(first[sel]),
                # the mean warning time over every change, a change not called counting 0 s
                "lead_mean_all_s": float(np.nan_to_num(lead[sel], nan=0.0).mean()) if m else None,
                "n_censored": int(cens.sum()),
                "lead_histogram": {f"{h:.1f}": int(np.sum(sel & np.isclose(lead, h))) for h in lt["horizons_s"]}}

    out = part(np.ones(n, dtype=bool))
    out["by_label"] = {LABELS[c]: part(label == c) for c in (LEFT, RIGHT)}
    # the changes with a window at every horizon: their lead time is never cut short by the track
    full = np.all(lt["has_window"], axis=1)
    out["all_windows"] = part(full)
    if call is not None and samples is not None:
        keep = samples.y == KEEP
        c = np.asarray(call)[keep]
        out["n_keep"] = int(keep.sum())
        out["keep_false_alarm"] = float(np.mean((c == LEFT) | (c == RIGHT))) if keep.any() else None
    return out


FOLD_KEYS = ("share_called", "lead_mean_s", "lead_mean_all_s", "keep_false_alarm")


def fold_summary(samples: SampleSet, call: np.ndarray, folds: int) -> dict:
    """The summary per fold of the split (md5(group) mod k; the call as given, e.g. at one pooled threshold):
    ``folds`` [{n_changes, share_called, lead_mean_s, lead_mean_all_s, keep_false_alarm}] and their mean
    and spread (std) over the folds that hold lane changes."""
    fold = np.array([fold_of(g, folds) for g in samples.group])
    per = []
    for k in range(folds):
        sel = fold == k
        if not sel.any():
            continue
        sub = samples.subset(sel)
        r = summarize(lead_times(sub, call[sel]), call[sel], sub)
        per.append({"fold": k, "n_changes": r["n_changes"], "share_called": r["share_called"],
                    "lead_mean_s": r["lead"]["mean_s"], "lead_mean_all_s": r["lead_mean_all_s"],
                    "keep_false_alarm": r.get("keep_false_alarm")})
    out = {"folds": per}
    for key in FOLD_KEYS:
        v = np.array([np.nan if f[key] is None else f[key] for f in per], dtype=np.float64)
        v = v[np.isfinite(v)]
        out[key] = {"mean": float(v.mean()) if v.size else None, "std": float(v.std()) if v.size else None}
    return out


def lead_time_report(samples: SampleSet, prob: np.ndarray, threshold: float | str | None = None,
                     max_keep_share: float = MAX_KEEP_SHARE, per_change: bool = False,
                     folds: int | None = None) -> dict:
    """Lead-time summary of predictions ``prob`` on ``samples``: ``threshold`` None = argmax (a rule as it
    is), a number = that threshold on P(change), "keep" = chosen on the keep windows (keep_threshold with
    ``max_keep_share``). With ``per_change`` also the per-change figures (key ``changes``); with ``folds``
    the same call summarised per fold (``by_fold``, fold_summary)."""
    prob = np.asarray(prob, dtype=np.float64).reshape(-1, 3)
    if prob.shape[0] != len(samples):
        raise ValueError(f"prob has {prob.shape[0]} rows, expected {len(samples)}")
    t = None
    if isinstance(threshold, str):
        if threshold != "keep":
            raise ValueError(f"threshold must be None, a number or 'keep', got {threshold!r}")
        t = keep_threshold(p_change(prob)[samples.y == KEEP], max_keep_share)
    elif threshold is not None:
        t = float(threshold)
    call = calls(prob, t)
    lt = lead_times(samples, call)
    out = {"threshold": t, "rule": "argmax" if t is None else "P(left) + P(right) > threshold",
           **summarize(lt, call, samples)}
    if isinstance(threshold, str):
        out["max_keep_share"] = max_keep_share
    if folds:
        out["by_fold"] = fold_summary(samples, call, folds)
    if per_change:
        out["changes"] = [{"scene": sc, "vehicle": v, "t_c": tc, "label": LABELS[lab],
                           "lead_s": None if not np.isfinite(ld) else float(ld),
                           "first_call_s": None if not np.isfinite(fc) else float(fc),
                           "max_h_s": None if not np.isfinite(mh) else float(mh)}
                          for (sc, v, tc, lab), ld, fc, mh in zip(lt["changes"], lt["lead_s"], lt["first_call_s"],
                                                                  lt["max_h_s"])]
    return out
