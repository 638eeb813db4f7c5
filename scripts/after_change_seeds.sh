#!/usr/bin/env bash
# The CommonRoad set's 5-fold CV of the default with and without after_change_keep over training
# seeds 1 ... 4 (seed 0: docs/results/after_change/{default,without}_cv_commonroad.json), ~5 min.
# The folds are EVALUATION.md's (md5 of the scene id); the seed moves k-means / EM / the MLP members.
set -euo pipefail
cd "$(dirname "$0")/.."
out=docs/results/after_change/seeds
mkdir -p "$out"
for s in 1 2 3 4; do
  .venv/bin/driving-intention cv --data ../shared/data/ngsim_us101_commonroad --config config/train/v_everywhere.yaml \
    --set seed=$s --json "$out/default_cv_commonroad_seed$s.json"
  .venv/bin/driving-intention cv --data ../shared/data/ngsim_us101_commonroad --config config/train/v_everywhere.yaml \
    --set seed=$s --set after_change_keep=false --json "$out/without_cv_commonroad_seed$s.json"
done
