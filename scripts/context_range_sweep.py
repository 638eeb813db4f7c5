"""Issue 17: where should the default stop reading the speed level? A sweep of the upper bound of the
decision's context range (decision_context_range) for a gated model.

A gated model's two parts do not depend on the bound: the v-reading part trains on the real windows
(decision_context_real), the fallback on all windows. So one training (one CV) gives both parts'
probabilities for every window, and any bound is scored exactly by choosing, window by window, the
part the runtime would choose (every step's v within [lo, bound]); likewise any blend of the two parts'
probabilities inside the range (BLENDS: the weight of the v-reading part; fold means for the CV sets).
Scored on
  (a) the shared per-vehicle CSV set and (b) the CommonRoad set: 5-fold CV, pooled out of fold, the
      simulated corpus in every training fold (as scripts/cross_domain.sh's cv --train-extra);
  (c) the unseen simulated roads: the model trained on both NGSIM sets + the corpus.

    .venv/bin/python scripts/context_range_sweep.py --model .cache/cross_domain/gated_both.npz \
        --json docs/results/cross_domain/context_range_sweep.json       # ~10 min on one core

(the model: ``STEPS=gated:both scripts/cross_domain.sh``, the same as ``driving-intention train-default``;
the settings: config/train/default.yaml, whose range [0, 0.995] is the last row).
"""
from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import numpy as np

from driving_intention.cli import _settings, load_samples, training_set
from driving_intention.evaluation import predict, report
from driving_intention.features import columns
from driving_intention.models import load_model
from driving_intention.models.train import train
from driving_intention.progress import bar
from driving_intention.samples import fold_of

D = Path("../shared/data")
BOUNDS = (8.0, 10.0, 12.0, 14.0, 15.0, 16.0, 17.0, 18.0, 19.0, None)     # None: the model's own
BLENDS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.3)   # weight of the v-reading part inside the range (1: the default)


def _parts(model):
    """Two copies of a gated model: one that always reads the context, one that always falls back."""
    A = model.decision_arrays
    always, never = copy.deepcopy(model), copy.deepcopy(model)
    always.decision_arrays.update(ctx_lo=np.full_like(A["ctx_lo"], -1e12), ctx_hi=np.full_like(A["ctx_hi"], 1e12))
    never.decision_arrays.update(ctx_lo=np.full_like(A["ctx_lo"], -1e12), ctx_hi=np.full_like(A["ctx_hi"], -1e12))
    return always.validate(), never.validate()


def _both(model, samples):
    a, n = _parts(model)
    return np.stack([predict(a, samples), predict(n, samples)], axis=1)         # (N, 2, 3)


def _inside(samples, lo, hi):
    v = samples.X[:, :, columns(samples.feature_set).index("v")]
    return np.all(~np.isfinite(v) | ((v >= lo) & (v <= hi)), axis=1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, help="the gated model trained on both NGSIM sets + the corpus")
    ap.add_argument("--config", default="config/train/default.yaml")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--extra", default=".cache/corpus_train")
    ap.add_argument("--max-windows", type=int, default=20000)
    ap.add_argument("--test", default=".cache/corpus_test")
    ap.add_argument("--json", required=True)
    a = ap.parse_args()
    s = _settings(a.config, a.set)
    model = load_model(a.model)
    lo, own_hi = float(model.decision_arrays["ctx_lo"][0]), float(model.decision_arrays["ctx_hi"][0])
    ex, _, ex_ac = load_samples([a.extra], s.feature_set, s.region_params(), s.smooth_s, after_change=True,
                                max_windows=a.max_windows, progress=False)
    ex.group = np.array([f"extra:{g}" for g in ex.group], dtype=object)
    ex_ac.group = np.array([f"extra:{g}" for g in ex_ac.group], dtype=object)
    extra = training_set(ex, s, ex_ac)
    sets, folds = {}, {}
    for name in ("vehicles", "commonroad"):
        smp, _, ac = load_samples([D / f"ngsim_us101_{name}"], s.feature_set, s.region_params(), s.smooth_s,
                                  after_change=True, progress=False)
        fold = np.array([fold_of(g, 5) for g in smp.group])      # the split of evaluation.cross_validate
        p2 = np.full((len(smp), 2, 3), np.nan)
        for k in bar(range(5), desc=f"cv {name}", unit="fold"):
            te = fold == k
            p2[te] = _both(train(training_set(smp.subset(~te), s, ac, extra), s), smp.subset(te))
        sets[name] = (smp, p2)
        folds[name] = fold
    test, _ = load_samples([a.test], s.feature_set, s.region_params(), s.smooth_s, progress=False)
    sets["sim_test"] = (test, _both(model, test))
    out = {"model": str(a.model), "settings": a.set, "lo": lo, "bounds": {}}
    for hi in BOUNDS:
        key = f"{own_hi:.2f} (the model's own)" if hi is None else f"{hi:.1f}"
        hi = own_hi if hi is None else hi
        row = {}
        for name, (smp, p2) in sets.items():
            ins = _inside(smp, lo, hi)
            p = np.where(ins[:, None], p2[:, 0], p2[:, 1])
            row[name] = {"macro_f1": [round(x, 4) for x in report(smp, p)["macro_f1"]],
                         "share_fallback": round(float(1 - ins.mean()), 4)}
        out["bounds"][key] = row
        print(key, "  ".join(f"{n}: {' '.join(f'{x:.3f}' for x in r['macro_f1'])} (fallback {r['share_fallback']:.2f})"
                             for n, r in row.items()))
    for name, (smp, p2) in sets.items():
        # each part on all windows, and on the windows within the model's own range only
        ins = _inside(smp, lo, own_hi)
        sub = smp.subset(ins)
        out.setdefault("parts", {})[name] = {
            **{part: [round(x, 4) for x in report(smp, p2[:, i])["macro_f1"]]
               for i, part in enumerate(("context_always", "fallback_always"))},
            **{f"{part}_within_range": [round(x, 4) for x in report(sub, p2[ins, i])["macro_f1"]]
               for i, part in enumerate(("context", "fallback"))},
            "windows_within_range": int(ins.sum()), "windows": int(len(smp))}
        print(name, out["parts"][name])
    # inside the range, a blend of the two parts' probabilities instead of the v-reading part alone
    for w in BLENDS:
        row = {}
        for name, (smp, p2) in sets.items():
            ins = _inside(smp, lo, own_hi)
            p = np.where(ins[:, None], w * p2[:, 0] + (1.0 - w) * p2[:, 1], p2[:, 1])
            row[name] = {"macro_f1": [round(x, 4) for x in report(smp, p)["macro_f1"]]}
            if name in folds:             # fold means, as EVALUATION.md's CV figures
                f = folds[name]
                per = [[np.nan if x is None else x for x in report(smp.subset(f == k), p[f == k])["macro_f1"]]
                       for k in range(5)]                   # (as evaluation.cross_validate)
                row[name]["macro_f1_fold_mean"] = [round(float(x), 4) for x in np.nanmean(per, axis=0)]
        out.setdefault("blends", {})[f"{w:.1f}"] = row
        print(f"blend {w:.1f}", "  ".join(f"{n}: {' '.join(f'{x:.3f}' for x in r.get('macro_f1_fold_mean', r['macro_f1']))}"
                                         for n, r in row.items()))
    Path(a.json).write_text(json.dumps(out, indent=1))
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
