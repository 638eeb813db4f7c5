"""Metrics, calibration, cross-validation and plots, per prediction time (EVALUATION.md).

A report (the JSON of ``evaluate`` / ``replay``) has one list entry per horizon in ``horizons_s``:
``accuracy``, ``macro_f1``, ``balanced_accuracy``, ``recall`` {left, right, keep}, ``n`` {left,
right, keep}, ``confusion`` (3 x 3, rows = truth, columns = prediction, order left/right/keep),
``brier`` (multi-class Brier score) and ``ece`` (expected calibration error, 10 equal-width bins
over the top-class probability). A cross-validation report has the same keys, each as
{"mean": [...], "std": [...]} over folds, plus ``pooled`` (the metrics of all out-of-fold
predictions together) and ``folds``.

``after_change`` (evaluate and cv, when after-change windows are given; EVALUATION.md "Windows just
after a lane change"): per k = 1..4 (``after_s`` 0.5 ... 2.0 s after t_c) and ``pooled``, the share
of after-change windows predicted (argmax) as a change ``opposite`` to the preceding one, the share
predicted in the ``same`` direction and their count ``n``, per direction of the preceding change
(``by_change``) too; beside them ``keep_change_share``, the share of the headline set's ordinary keep
samples predicted as a change. In a CV report the shares are {"mean", "std"} over folds (each fold's
model on its own held-out after-change windows, fold_of(group)), the counts summed, and
``after_change["pooled"]`` holds the figures of all out-of-fold predictions together.

``second_change`` (evaluate and cv, when the samples know ``since_change_s``): the lane-change
samples of a vehicle that changed lanes at most SECOND_CHANGE_GAP_S before this change (t_c - the
previous t_c; an overtaking manoeuvre's change back, what training after-change windows as keep must
not suppress), against all other lane-change samples: per horizon the count and the share called in
the right direction (recall), and pooled over horizons; in a CV report from the out-of-fold
predictions.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .samples import AFTER_STEPS, HORIZONS_S, KEEP, LABELS, LEFT, RIGHT, STEP_S, SampleSet, fold_of

METRIC_KEYS = ("accuracy", "macro_f1", "balanced_accuracy", "brier", "ece")
SECOND_CHANGE_GAP_S = 10.0      # a lane change at most this long after the vehicle's previous one


def confusion(y: np.ndarray, pred: np.ndarray) -> np.ndarray:
    c = np.zeros((3, 3), dtype=np.int64)
    np.add.at(c, (y, pred), 1)
    return c


def ece(y: np.ndarray, prob: np.ndarray, bins: int = 10) -> float:
    if y.size == 0:
        return float("nan")
    conf = prob.max(axis=1)
    pred = prob.argmax(axis=1)
    correct = (pred == y).astype(float)
    edges = np.linspace(0, 1, bins + 1)
    idx = np.clip(np.digitize(conf, edges[1:-1], right=True), 0, bins - 1)
    total = 0.0
    for b in range(bins):
        sel = idx == b
        if sel.any():
            total += sel.sum() * abs(correct[sel].mean() - conf[sel].mean())
    return float(total / y.size)


def reliability(y: np.ndarray, prob: np.ndarray, bins: int = 10) -> dict:
    conf = prob.max(axis=1)
    correct = (prob.argmax(axis=1) == y).astype(float)
    edges = np.linspace(0, 1, bins + 1)
    idx = np.clip(np.digitize(conf, edges[1:-1], right=True), 0, bins - 1)
    out = {"bin_lower": edges[:-1].tolist(), "confidence": [], "accuracy": [], "count": []}
    for b in range(bins):
        sel = idx == b
        out["count"].append(int(sel.sum()))
        out["confidence"].append(float(conf[sel].mean()) if sel.any() else None)
        out["accuracy"].append(float(correct[sel].mean()) if sel.any() else None)
    return out


def metrics(y: np.ndarray, prob: np.ndarray) -> dict:
    """Metrics of one horizon; prob rows must be finite and sum to 1."""
    y = np.asarray(y, dtype=np.int64)
    prob = np.asarray(prob, dtype=np.float64)
    n = y.size
    pred = prob.argmax(axis=1) if n else np.zeros(0, dtype=np.int64)
    c = confusion(y, pred)
    support = c.sum(axis=1)
    predicted = c.sum(axis=0)
    tp = np.diag(c).astype(float)
    recall = np.where(support > 0, tp / np.maximum(support, 1), np.nan)
    precision = np.where(predicted > 0, tp / np.maximum(predicted, 1), 0.0)
    rz = np.nan_to_num(recall)
    f1 = np.where(precision + rz > 0, 2 * precision * rz / np.maximum(precision + rz, 1e-300), 0.0)
    onehot = np.eye(3)[y] if n else np.zeros((0, 3))
    return {
        "accuracy": float(tp.sum() / n) if n else float("nan"),
        "macro_f1": float(f1.mean()),
        "balanced_accuracy": float(np.nanmean(recall)) if np.any(support > 0) else float("nan"),
        "recall": {LABELS[i]: (None if np.isnan(recall[i]) else float(recall[i])) for i in range(3)},
        "n": {LABELS[i]: int(support[i]) for i in range(3)},
        "confusion": c.tolist(),
        "brier": float(np.mean(np.sum((prob - onehot) ** 2, axis=1))) if n else float("nan"),
        "ece": ece(y, prob),
    }


def report(samples: SampleSet, prob: np.ndarray, horizons=HORIZONS_S, extra: dict | None = None,
           unanswered: bool = False) -> dict:
    """Per-horizon metrics of predictions for a sample set (keep samples count at every horizon).

    A sample without finite probabilities raises, unless ``unanswered``: then it is left out of the metrics and
    counted (``n_unanswered``, per class and horizon ``n_unanswered_by``) -- a window observed through an error
    whose newest step lies off the map, which the node answers STATUS_OFF_MAP."""
    prob = np.asarray(prob, dtype=np.float64)
    if prob.shape != (len(samples), 3):
        raise ValueError(f"prob has shape {prob.shape}, expected ({len(samples)}, 3)")
    bad = ~np.all(np.isfinite(prob), axis=1)
    missing = None
    if bad.any():
        if not unanswered:
            raise ValueError(f"{int(bad.sum())} samples have no finite probabilities")
        missing = {"n_unanswered": int(bad.sum()),
                   "n_unanswered_by": {lab: [int(np.sum(bad & (samples.y == c) & ((samples.y == KEEP) | np.isclose(samples.h, h))))
                                             for h in horizons] for c, lab in enumerate(LABELS)}}
        samples, prob = samples.subset(~bad), prob[~bad]
    out = {"horizons_s": list(horizons)}
    per = []
    for h in horizons:
        sel = (samples.y == KEEP) | np.isclose(samples.h, h)
        per.append(metrics(samples.y[sel], prob[sel]))
    for key in ("accuracy", "macro_f1", "balanced_accuracy", "brier", "ece"):
        out[key] = [p[key] for p in per]
    out["recall"] = {lab: [p["recall"][lab] for p in per] for lab in LABELS}
    out["n"] = {lab: [p["n"][lab] for p in per] for lab in LABELS}
    out["confusion"] = [p["confusion"] for p in per]
    out["reliability"] = reliability(samples.y, prob)
    out["n_unanswered"] = 0
    if missing:
        out.update(missing)
    if extra:
        out.update(extra)
    return out


def predict(model, samples: SampleSet) -> np.ndarray:
    from .models.scorer import Scorer
    res = Scorer(model).score(samples.X, has_left=samples.has_left, has_right=samples.has_right)
    return res.prob


def evaluate_model(model, samples: SampleSet, data_desc=None, after_change=None, prob_out: dict | None = None) -> dict:
    """Report of a model on ``samples``; with ``after_change`` (an AfterChangeSet) also key
    ``after_change``. ``prob_out`` (a dict) receives "prob" (and "after_change_prob")."""
    t0 = time.time()
    prob = predict(model, samples)
    seconds = time.time() - t0
    rep = report(samples, prob, extra={
        "model": model.model_id(), "feature_set": model.feature_set, "data": data_desc or [],
        "n_samples": len(samples), "scoring_seconds": round(seconds, 3)}, unanswered=True)
    if prob_out is not None:
        prob_out["prob"] = prob
    if after_change is not None:
        pa = predict(model, after_change) if len(after_change) else np.zeros((0, 3))
        rep["after_change"] = after_change_report(after_change, pa, samples.y, prob)
        if prob_out is not None:
            prob_out["after_change_prob"] = pa
    if samples.since_change_s is not None:
        rep["second_change"] = second_change_report(samples, prob)
    return rep


def second_change_report(samples: SampleSet, prob: np.ndarray, max_gap_s: float = SECOND_CHANGE_GAP_S) -> dict:
    """Recall of the lane-change samples that follow another change of the same vehicle within
    ``max_gap_s`` (``second``) and of the others (``other``), per horizon and pooled (module docstring)."""
    prob = np.asarray(prob, dtype=np.float64)
    ok = np.all(np.isfinite(prob), axis=1)
    pred = prob.argmax(axis=1)
    lc = (samples.y != KEEP) & ok
    near = samples.since_change_s + samples.h <= max_gap_s + 1e-9    # t_c - previous t_c (NaN: none)
    second, other = lc & near, lc & ~near
    out = {"max_gap_s": max_gap_s, "horizons_s": list(HORIZONS_S)}
    for name, sel in (("second", second), ("other", other)):
        d = {"n": [], "recall": []}
        for h in HORIZONS_S:
            m = sel & np.isclose(samples.h, h)
            d["n"].append(int(m.sum()))
            d["recall"].append(float(np.mean(pred[m] == samples.y[m])) if m.any() else None)
        d["pooled"] = {"n": int(sel.sum()),
                       "recall": float(np.mean(pred[sel] == samples.y[sel])) if sel.any() else None}
        out[name] = d
    return out


def format_second_change(sc: dict) -> str:
    hs = sc["horizons_s"]
    lines = [f"lane changes at most {sc['max_gap_s']:g} s after the vehicle's previous one (overtaking), recall",
             "h [s]          " + " ".join(f"{h:>7.1f}" for h in hs) + f"{'pooled':>9}"]
    for key, lab in (("second", "second change"), ("other", "other changes")):
        d = sc[key]
        cells = " ".join("      -" if v is None else f"{v:>7.3f}" for v in d["recall"])
        pv = d["pooled"]["recall"]
        lines.append(f"{lab:<15}{cells}{'-' if pv is None else f'{pv:.3f}':>9}")
        lines.append(f"{'  n':<15}" + " ".join(f"{n:>7}" for n in d["n"]) + f"{d['pooled']['n']:>9}")
    return "\n".join(lines)


def _shares(pred: np.ndarray, change: np.ndarray) -> dict:
    n = int(pred.size)
    opp = np.where(change == LEFT, RIGHT, LEFT)
    return {"opposite": float(np.mean(pred == opp)) if n else None,
            "same": float(np.mean(pred == change)) if n else None, "n": n}


def after_change_report(ac, prob_ac: np.ndarray, keep_y=None, keep_prob=None, ks=AFTER_STEPS) -> dict:
    """Opposite / same-direction change shares of after-change windows per k and pooled.

    ``ac`` an AfterChangeSet, ``prob_ac`` its (n, 3) probabilities; ``keep_y`` / ``keep_prob`` the
    headline set's labels and probabilities, for the share of its keep samples predicted as a change.
    Rows of prob_ac that are not finite (windows no model scored) are left out.
    """
    prob_ac = np.asarray(prob_ac, dtype=np.float64).reshape(-1, 3)
    if prob_ac.shape[0] != len(ac):
        raise ValueError(f"prob has {prob_ac.shape[0]} rows, expected {len(ac)}")
    ok = np.all(np.isfinite(prob_ac), axis=1)
    pred = prob_ac.argmax(axis=1)
    out = {"after_s": [kk * STEP_S for kk in ks], "opposite": [], "same": [], "n": [],
           "n_unscored": int((~ok).sum())}
    for kk in ks:
        sel = ok & (ac.after_k == kk)
        r = _shares(pred[sel], ac.change[sel])
        for key in ("opposite", "same", "n"):
            out[key].append(r[key])
    out["pooled"] = _shares(pred[ok], ac.change[ok])
    out["by_change"] = {}
    for c in (LEFT, RIGHT):
        sel_c = ok & (ac.change == c)
        d = {"opposite": [], "same": [], "n": []}
        for kk in ks:
            m = sel_c & (ac.after_k == kk)
            r = _shares(pred[m], ac.change[m])
            for key in d:
                d[key].append(r[key])
        d["pooled"] = _shares(pred[sel_c], ac.change[sel_c])
        out["by_change"][LABELS[c]] = d
    if keep_y is not None:
        keep_prob = np.asarray(keep_prob, dtype=np.float64)
        sel = (np.asarray(keep_y) == KEEP) & np.all(np.isfinite(keep_prob), axis=1)
        out["keep_change_share"] = float(np.mean(keep_prob[sel].argmax(axis=1) != KEEP)) if sel.any() else None
        out["n_keep"] = int(sel.sum())
    return out


def _fold_stats(reps: list[dict]) -> dict:
    """mean / std over folds of after_change_report figures; counts summed."""
    def ms(vals):
        a = np.array([np.nan if v is None else v for v in vals], dtype=float)
        if not np.isfinite(a).any():
            return None, None
        return float(np.nanmean(a)), float(np.nanstd(a))
    r0 = reps[0]
    out = {"after_s": r0["after_s"]}
    for key in ("opposite", "same"):
        cols = [ms([r[key][i] for r in reps]) for i in range(len(r0["after_s"]))]
        out[key] = {"mean": [c[0] for c in cols], "std": [c[1] for c in cols]}
    out["n"] = [int(sum(r["n"][i] for r in reps)) for i in range(len(r0["after_s"]))]
    m_o, s_o = ms([r["pooled"]["opposite"] for r in reps])
    m_s, s_s = ms([r["pooled"]["same"] for r in reps])
    out["pooled_over_k"] = {"opposite": {"mean": m_o, "std": s_o}, "same": {"mean": m_s, "std": s_s},
                            "n": int(sum(r["pooled"]["n"] for r in reps))}
    if "keep_change_share" in r0:
        m, sd = ms([r.get("keep_change_share") for r in reps])
        out["keep_change_share"] = {"mean": m, "std": sd}
        out["n_keep"] = int(sum(r.get("n_keep", 0) for r in reps))
    return out


def cross_validate(samples: SampleSet, fit, folds: int = 5, progress: bool = False, label: str = "",
                   predict_fn=None, after_change=None, oof_out: dict | None = None, tests: dict | None = None) -> dict:
    """k-fold CV split by group (md5 of the group id mod k); ``fit(train_samples) -> model``.

    ``predict_fn(model, samples) -> prob`` defaults to the HMM scorer (so baselines can share this).
    ``after_change`` (an AfterChangeSet): each fold's model also scores the after-change windows of
    its held-out groups (never trained on, never in the headline metrics) -> key ``after_change``.
    ``oof_out`` (a dict) receives the out-of-fold probabilities: "prob" and "after_change_prob".
    Training copies (``samples.level`` >= 0: re-observed with a training error level) are trained on, never tested.
    ``tests`` ({name: (samples, after-change windows or None)}): other versions of the same windows (the data
    observed through an error, evaluate / cv ``--noise``) that each fold's model scores too -> key
    ``tests``, each entry a report of this one's form.
    """
    predict_fn = predict_fn or predict
    sets = {"": (samples, after_change)}
    sets.update(tests or {})
    acc = {name: _Folds(smp, ac, folds) for name, (smp, ac) in sets.items()}
    fold = np.array([fold_of(g, folds) for g in samples.group])
    it = range(folds)
    if progress:
        from .progress import bar as tqdm
        it = tqdm(it, desc=f"cv {label}".strip(), unit="fold", leave=False)
    t0 = time.time()
    for k in it:
        if not any(f.has(k) for f in acc.values()):
            continue
        model = fit(samples.subset(fold != k))
        for f in acc.values():
            f.score(k, model, predict_fn)
    out = acc[""].report(folds)
    if tests:
        out["tests"] = {name: acc[name].report(folds) for name in tests}
    if oof_out is not None:
        oof_out["prob"] = acc[""].oof
        if after_change is not None:
            oof_out["after_change_prob"] = acc[""].oof_ac
    out["seconds"] = round(time.time() - t0, 1)
    return out


class _Folds:
    """One sample set's out-of-fold scores and per-fold reports (cross_validate)."""

    def __init__(self, samples: SampleSet, after_change, folds: int):
        self.samples, self.ac = samples, after_change
        self.fold = np.array([fold_of(g, folds) for g in samples.group])
        self.evaluated = samples.evaluated
        self.oof = np.full((len(samples), 3), np.nan)
        self.reports, self.ac_reps = [], []
        if after_change is not None:
            self.ac_fold = np.array([fold_of(g, folds) for g in after_change.group], dtype=np.int64)
            self.ac_fold[~after_change.evaluated] = -1
            self.oof_ac = np.full((len(after_change), 3), np.nan)

    def has(self, k: int) -> bool:
        return bool(((self.fold == k) & self.evaluated).any())

    def score(self, k: int, model, predict_fn) -> None:
        smp = self.samples
        test = (self.fold == k) & self.evaluated
        if not test.any():
            return
        p = predict_fn(model, smp.subset(test))
        self.oof[test] = p
        self.reports.append(report(smp.subset(test), p, unanswered=True))
        if self.ac is not None:
            ac_test = self.ac_fold == k
            pa = predict_fn(model, self.ac.subset(ac_test)) if ac_test.any() else np.zeros((0, 3))
            self.oof_ac[ac_test] = pa
            self.ac_reps.append(after_change_report(self.ac.subset(ac_test), pa, smp.y[test], p))

    def report(self, folds: int) -> dict:
        smp, ev, oof, fold_reports = self.samples, self.evaluated, self.oof, self.reports
        out = {"horizons_s": list(HORIZONS_S), "folds_k": folds, "split": "md5(group) mod k"}
        for key in METRIC_KEYS:
            vals = np.array([[np.nan if v is None else v for v in r[key]] for r in fold_reports], dtype=float)
            out[key] = {"mean": _nanlist(np.nanmean(vals, axis=0)), "std": _nanlist(np.nanstd(vals, axis=0))}
        out["recall"] = {}
        for lab in LABELS:
            vals = np.array([[np.nan if v is None else v for v in r["recall"][lab]] for r in fold_reports], dtype=float)
            out["recall"][lab] = {"mean": _nanlist(np.nanmean(vals, axis=0)), "std": _nanlist(np.nanstd(vals, axis=0))}
        out["n"] = {lab: [int(sum(r["n"][lab][i] for r in fold_reports)) for i in range(len(HORIZONS_S))]
                    for lab in LABELS}
        out["confusion"] = [np.sum([r["confusion"][i] for r in fold_reports], axis=0).tolist()
                            for i in range(len(HORIZONS_S))]
        out["pooled"] = report(smp.subset(ev), oof[ev], unanswered=True)
        out["n_unanswered"] = out["pooled"]["n_unanswered"]
        out["folds"] = fold_reports
        if smp.since_change_s is not None:
            out["second_change"] = second_change_report(smp.subset(ev), oof[ev])
        if self.ac is not None:
            ac_out = _fold_stats(self.ac_reps)
            ev_ac = self.ac.evaluated
            ac_out["pooled"] = after_change_report(self.ac.subset(ev_ac), self.oof_ac[ev_ac], smp.y[ev], oof[ev])
            ac_out["folds"] = self.ac_reps
            out["after_change"] = ac_out
        return out


def _nanlist(a) -> list:
    return [None if not np.isfinite(v) else float(v) for v in a]


def write_json(obj: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1, default=_json_default))
    return path


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# ---------------------------------------------------------------------- plots
def _mean(v):
    return v["mean"] if isinstance(v, dict) else v


def _std(v):
    return v.get("std") if isinstance(v, dict) else None


def plot_report(rep: dict, outdir: str | Path, title: str = "") -> list[Path]:
    """accuracy / macro-F1 / balanced accuracy vs prediction time, confusion matrices, reliability."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    hs = rep["horizons_s"]
    files = []
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for key, lab in (("accuracy", "accuracy"), ("macro_f1", "macro-F1"), ("balanced_accuracy", "balanced accuracy")):
        m = np.array([np.nan if v is None else v for v in _mean(rep[key])], float)
        ax.plot(hs, m, marker="o", label=lab)
        s = _std(rep[key])
        if s is not None:
            s = np.array([np.nan if v is None else v for v in s], float)
            ax.fill_between(hs, m - s, m + s, alpha=0.15)
    ax.set_xlabel("prediction time h [s]")
    ax.set_ylabel("score")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    ax.set_title(title or "intention prediction vs prediction time")
    fig.tight_layout()
    files.append(outdir / "scores_vs_horizon.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(hs), figsize=(2.1 * len(hs), 2.6))
    for ax, h, c in zip(np.atleast_1d(axes), hs, rep["confusion"]):
        c = np.asarray(c, float)
        norm = c / np.maximum(c.sum(axis=1, keepdims=True), 1)
        ax.imshow(norm, vmin=0, vmax=1, cmap="Blues")
        for i in range(3):
            for j in range(3):
                ax.text(j, i, f"{int(c[i, j])}", ha="center", va="center", fontsize=7,
                        color="white" if norm[i, j] > 0.6 else "black")
        ax.set_xticks(range(3), ["L", "R", "K"])
        ax.set_yticks(range(3), ["L", "R", "K"])
        ax.set_title(f"h={h:.1f}s", fontsize=9)
    fig.suptitle("confusion (rows truth, columns predicted; colour = row share)", fontsize=9)
    fig.tight_layout()
    files.append(outdir / "confusion.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)

    rel = rep.get("reliability") or (rep.get("pooled") or {}).get("reliability")
    if rel:
        fig, ax = plt.subplots(figsize=(4.6, 4.2))
        conf = [c for c in rel["confidence"] if c is not None]
        acc = [a for a, c in zip(rel["accuracy"], rel["confidence"]) if c is not None]
        cnt = [n for n, c in zip(rel["count"], rel["confidence"]) if c is not None]
        ax.plot([0, 1], [0, 1], "k--", lw=1, label="perfect calibration")
        ax.scatter(conf, acc, s=[10 + 90 * n / max(max(cnt), 1) for n in cnt], zorder=3)
        ax.plot(conf, acc, marker="", lw=1)
        ece_v = rep.get("ece")
        e = _mean(ece_v) if ece_v is not None else None
        ax.set_title("reliability (all horizons)" + (f"; ECE per h {min(x for x in e if x is not None):.3f}"
                                                      f"-{max(x for x in e if x is not None):.3f}" if e else ""),
                     fontsize=9)
        ax.set_xlabel("predicted probability of the top class")
        ax.set_ylabel("observed accuracy")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
        fig.tight_layout()
        files.append(outdir / "reliability.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files


def format_table(rep: dict, keys=("accuracy", "macro_f1", "balanced_accuracy", "ece")) -> str:
    hs = rep["horizons_s"]
    lines = ["h [s]            " + " ".join(f"{h:>11.1f}" for h in hs)]
    for key in keys:
        v = rep[key]
        m = _mean(v)
        s = _std(v)
        cells = []
        for i in range(len(hs)):
            if m[i] is None:
                cells.append(f"{'-':>11}")
            elif s is not None and s[i] is not None:
                cells.append(f"{m[i]:>6.3f}±{s[i]:.3f}"[:11].rjust(11))
            else:
                cells.append(f"{m[i]:>11.3f}")
        lines.append(f"{key:<17}" + " ".join(cells))
    n = rep["n"]
    lines.append("n left/right/keep " + " ".join(f"{n['left'][i]:>3}/{n['right'][i]:>3}/{n['keep'][i]:<4}".rjust(11)
                                               for i in range(len(hs))))
    return "\n".join(lines)


def _cell(m, sd=None) -> str:
    if m is None:
        return f"{'-':>13}"
    if sd is not None:
        return f"{m:.3f}±{sd:.3f}".rjust(13)
    return f"{m:>13.3f}"


def format_beside(rep: dict) -> str:
    """The tables reported beside the headline metrics, those the report holds: the after-change windows
    (format_after_change) and the changes that follow another one (format_second_change)."""
    parts = []
    if rep.get("after_change"):
        parts.append(format_after_change(rep["after_change"]))
    if rep.get("second_change"):
        parts.append(format_second_change(rep["second_change"]))
    return "\n".join(parts)


def format_after_change(ac: dict) -> str:
    """The after-change table: per k and pooled, opposite / same-direction change shares and counts."""
    hs = ac["after_s"]
    lines = ["after-change windows (truth keep; not in the metrics above)",
             "t - t_c [s]    " + " ".join(f"{h:>13.1f}" for h in hs) + f"{'pooled':>14}"]
    pooled = ac.get("pooled_over_k") or ac["pooled"]
    for key, lab in (("opposite", "opposite dir"), ("same", "same dir")):
        v = ac[key]
        cells = [_cell(_mean(v)[i], (_std(v) or [None] * len(hs))[i]) for i in range(len(hs))]
        pv = pooled[key]
        cells.append(" " + _cell(_mean(pv) if isinstance(pv, dict) else pv, _std(pv) if isinstance(pv, dict) else None))
        lines.append(f"{lab:<15}" + " ".join(cells))
    n_pooled = pooled["n"]
    lines.append(f"{'n':<15}" + " ".join(f"{n:>13}" for n in ac["n"]) + f"{n_pooled:>14}")
    kc = ac.get("keep_change_share")
    if kc is not None:
        m, sd = (_mean(kc), _std(kc)) if isinstance(kc, dict) else (kc, None)
        if m is not None:
            spread = f" ± {sd:.3f}" if sd is not None else ""
            lines.append(f"ordinary keep samples predicted as a change: {m:.3f}{spread} (n {ac.get('n_keep')})")
    return "\n".join(lines)


def plot_after_change(samples: SampleSet, prob: np.ndarray, ac, prob_ac: np.ndarray, outdir: str | Path,
                      title: str = "", name: str = "around_lane_change.png") -> Path:
    """Mean and 10-90 % band of P(left), P(right), P(keep) against time relative to the lane change.

    Before t_c (t = -h, h = 3 ... 0.5 s): the lane-change samples of horizon h; t = 0: h = 0 (last step
    already in the new lane); after t_c (t = k x 0.5 s, k = 1 ... 4): the after-change windows. One panel
    per direction of the change. Rows with non-finite probabilities are left out.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    prob = np.asarray(prob, float)
    prob_ac = np.asarray(prob_ac, float).reshape(-1, 3)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    colours = ("tab:blue", "tab:red", "tab:gray")
    for ax, c in zip(axes, (LEFT, RIGHT)):
        ts, groups = [], []
        for h in sorted(HORIZONS_S, reverse=True):
            sel = (samples.y == c) & np.isclose(samples.h, h) & np.all(np.isfinite(prob), axis=1)
            ts.append(-h); groups.append(prob[sel])
        for kk in AFTER_STEPS:
            sel = (ac.change == c) & (ac.after_k == kk) & np.all(np.isfinite(prob_ac), axis=1)
            ts.append(kk * STEP_S); groups.append(prob_ac[sel])
        ts = np.array(ts)
        n = np.array([g.shape[0] for g in groups])
        for j, lab in enumerate(LABELS):
            m = np.array([g[:, j].mean() if g.shape[0] else np.nan for g in groups])
            lo = np.array([np.percentile(g[:, j], 10) if g.shape[0] else np.nan for g in groups])
            hi = np.array([np.percentile(g[:, j], 90) if g.shape[0] else np.nan for g in groups])
            ax.plot(ts, m, marker="o", color=colours[j], label=f"P({lab}) mean")
            ax.fill_between(ts, lo, hi, color=colours[j], alpha=0.15, lw=0)
        ax.axvline(0, color="k", lw=1, ls="--")
        ax.set_xlim(-3.2, 3.2)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xticks(np.arange(-3, 3.01, 0.5))
        ax.set_xlabel("time of the window's last step relative to the lane change t_c [s]")
        ax.set_title(f"{LABELS[c]} changes (n per step {n.min()}-{n.max()})", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("predicted probability (line: mean, band: 10-90 %)")
    axes[0].legend(loc="center left", fontsize=8)
    fig.suptitle((title + ": " if title else "") + "before t_c lane-change samples (t = -h), after t_c after-change "
                 "windows (defined up to +2.0 s)", fontsize=9)
    fig.tight_layout()
    path = outdir / name
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
