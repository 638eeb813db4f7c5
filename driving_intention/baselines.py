"""The baselines of EVALUATION.md, on the same samples as the HMMs.

* `heuristic_predict`: an Autoware-style lateral rule -- a change of the offset to a lane line of
  more than 0.29 m towards it over the last 1.0 s, or a time to reach the line (offset / lateral
  speed over the last 1.0 s) under 5 s with the line within 1.0 m, predicts a change to that side;
  otherwise keep. Its "probabilities" are one-hot.
* `LogisticBaseline`: multinomial logistic regression (scikit-learn) on the flattened, standardised
  window features -- one model pooled over all prediction times (deployable: a live system does not
  know how far ahead a lane change is), or with ``per_horizon=True`` one model per h trained on that
  h's lane-change windows plus all keep windows (an oracle on h, for comparison only).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import columns
from .samples import HORIZONS_S, KEEP, LEFT, RIGHT, SampleSet

SHIFT_M = 0.29
LOOKBACK_S = 1.0
TTL_S = 5.0
NEAR_M = 1.0


def heuristic_predict(samples: SampleSet, step_s: float = 0.5) -> np.ndarray:
    cols = columns(samples.feature_set)
    d1 = samples.X[:, :, cols.index("d1")]
    d2 = samples.X[:, :, cols.index("d2")]
    k = int(round(LOOKBACK_S / step_s))
    # movement towards the left line = d1 decreasing. A step across a line makes d1 jump by a lane
    # width (it is measured in the new lane): unwrap it so the displacement stays continuous.
    width = d1 + d2
    step = np.diff(d1, axis=1)
    w = width[:, 1:]
    step = np.where(step > w / 2, step - w, np.where(step < -w / 2, step + w, step))
    moved = step[:, -k:].sum(axis=1)
    to_left = -moved
    to_right = moved
    v_left = to_left / LOOKBACK_S
    v_right = to_right / LOOKBACK_S
    with np.errstate(divide="ignore", invalid="ignore"):
        ttl_left = np.where(v_left > 0, d1[:, -1] / v_left, np.inf)
        ttl_right = np.where(v_right > 0, d2[:, -1] / v_right, np.inf)
    left = (to_left > SHIFT_M) | ((ttl_left < TTL_S) & (d1[:, -1] < NEAR_M))
    right = (to_right > SHIFT_M) | ((ttl_right < TTL_S) & (d2[:, -1] < NEAR_M))
    pred = np.full(len(samples), KEEP)
    both = left & right
    pred[left & ~both] = LEFT
    pred[right & ~both] = RIGHT
    pred[both] = np.where(to_left[both] >= to_right[both], LEFT, RIGHT)
    return np.eye(3)[pred]


@dataclass
class LogisticBaseline:
    per_horizon: bool = False
    C: float = 1.0
    max_iter: int = 2000

    def fit(self, samples: SampleSet) -> "LogisticBaseline":
        from sklearn.linear_model import LogisticRegression
        from sklearn.preprocessing import StandardScaler

        X = samples.X.reshape(len(samples), -1)
        self.scaler = StandardScaler().fit(X)
        Z = self.scaler.transform(X)
        if not self.per_horizon:
            self.models = {None: LogisticRegression(C=self.C, max_iter=self.max_iter).fit(Z, samples.y)}
        else:
            self.models = {}
            keep = samples.y == KEEP
            for h in HORIZONS_S:
                sel = keep | np.isclose(samples.h, h)
                self.models[h] = LogisticRegression(C=self.C, max_iter=self.max_iter).fit(Z[sel], samples.y[sel])
        return self

    def _proba(self, m, Z):
        p = np.zeros((Z.shape[0], 3))
        p[:, m.classes_] = m.predict_proba(Z)
        return p

    def predict_proba(self, samples: SampleSet, h: float | None = None) -> np.ndarray:
        if len(samples) == 0:
            return np.zeros((0, 3))
        Z = self.scaler.transform(samples.X.reshape(len(samples), -1))
        return self._proba(self.models[None if not self.per_horizon else h], Z)


def cv_pooled(samples: SampleSet, folds: int = 5, progress: bool = False, label: str = "",
              after_change=None) -> dict:
    """Cross-validation of the pooled LR (evaluation.cross_validate's report, per-fold figures kept;
    ``after_change``: also the after-change windows of the held-out groups)."""
    from .evaluation import cross_validate
    return cross_validate(samples, lambda tr: LogisticBaseline().fit(tr), folds=folds,
                          predict_fn=lambda m, te: m.predict_proba(te), progress=progress, label=label,
                          after_change=after_change)


def cv_per_horizon(samples: SampleSet, folds: int = 5) -> dict:
    """Cross-validation of the per-horizon LR (each horizon scored by its own model); the same keys
    as evaluation.cross_validate (without ``pooled``)."""
    from .evaluation import METRIC_KEYS, _nanlist, metrics
    from .samples import LABELS, fold_of

    fold = np.array([fold_of(g, folds) for g in samples.group])
    per = []   # [fold][h] -> metrics
    for k in range(folds):
        test = fold == k
        if not test.any():
            continue
        m = LogisticBaseline(per_horizon=True).fit(samples.subset(~test))
        te = samples.subset(test)
        per.append([metrics(te.at_horizon(h).y, m.predict_proba(te.at_horizon(h), h)) for h in HORIZONS_S])
    out = {"horizons_s": list(HORIZONS_S), "folds_k": folds, "split": "md5(group) mod k"}
    for key in METRIC_KEYS:
        v = np.array([[np.nan if r[key] is None else r[key] for r in f] for f in per], float)
        out[key] = {"mean": _nanlist(np.nanmean(v, 0)), "std": _nanlist(np.nanstd(v, 0))}
    out["recall"] = {}
    for lab in LABELS:
        v = np.array([[np.nan if r["recall"][lab] is None else r["recall"][lab] for r in f] for f in per], float)
        out["recall"][lab] = {"mean": _nanlist(np.nanmean(v, 0)), "std": _nanlist(np.nanstd(v, 0))}
    out["n"] = {lab: [int(sum(f[i]["n"][lab] for f in per)) for i in range(len(HORIZONS_S))] for lab in LABELS}
    out["confusion"] = [np.sum([f[i]["confusion"] for f in per], axis=0).tolist() for i in range(len(HORIZONS_S))]
    return out
