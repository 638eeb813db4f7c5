#!/usr/bin/env python3
"""Fold by fold: a cross-validated model (the JSON of ``driving-intention cv``) against pooled
logistic regression on the same folds (md5 of the vehicle / scene id mod k, EVALUATION.md).

    .venv/bin/python scripts/paired_folds.py --data ../shared/data/ngsim_us101_vehicles \
        --cv docs/results/default_cv_vehicles.json [--metric macro_f1]

Prints per prediction time the model's and LR's metric in every fold, the mean difference and in
how many folds the model is ahead: the fold spread of either alone (README tables) overstates the
uncertainty of their difference, because both are scored on the same folds.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from driving_intention.baselines import cv_pooled  # noqa: E402
from driving_intention.cli import load_samples  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--cv", required=True, type=Path, help="JSON of driving-intention cv (holds its folds)")
    ap.add_argument("--metric", default="macro_f1")
    a = ap.parse_args()
    model = json.loads(a.cv.read_text())
    k = int(model["folds_k"])
    samples, _ = load_samples([a.data], "target.v1", progress=False)
    lr = cv_pooled(samples, k)
    if len(model["folds"]) != len(lr["folds"]):
        print(f"the cv file has {len(model['folds'])} folds, LR {len(lr['folds'])}: not the same split", file=sys.stderr)
        return 2
    mf = np.array([f[a.metric] for f in model["folds"]], float)
    lf = np.array([f[a.metric] for f in lr["folds"]], float)
    print(f"{a.metric}, {k} folds: {model.get('label', a.cv.name)} vs logistic regression (pooled), {a.data.name}")
    print("h [s]  " + "  ".join(f"fold {i}      " for i in range(k)) + "  mean diff  ahead")
    for j, h in enumerate(model["horizons_s"]):
        cells = "  ".join(f"{m:.3f}/{v:.3f}" for m, v in zip(mf[:, j], lf[:, j]))
        d = mf[:, j] - lf[:, j]
        print(f"{h:4.1f}   {cells}  {np.nanmean(d):+.3f}     {int(np.sum(d > 0))} of {k}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
