#!/usr/bin/env bash
# The noisy-positions study (docs/noise/README.md): every figure there, re-run.
#   scripts/noise_study.sh [STEPS]      STEPS: any of cv before feeds paths tables (default: all)
# cv:     5-fold CV offline through the node's code, each of the three recipes (default, tracker, v2x) trained
#         once per fold and scored on the same windows clean and through each error level (cv --noise);
#         CSV set ~20 min per recipe, CommonRoad ~1 min
# before: the clean CV of the code before the estimator (48da386, the same recipe): docs/noise/cv_*_48da386.json
# feeds:  the same through the live node over DDS (feeds --feed ...: the held-out scenes as noisy bags);
#         CommonRoad ~15 min per recipe, CSV ~45 min (the default; the CSV set's tracker and v2x figures: cv)
# paths:  predicted paths and time to lane change through the errors (paths --noise), CommonRoad
# tables: docs/noise/*.md and *.png from the reports (scripts/noise_table.py)
# Reports go to .cache/noise/ (the tables read them from there). Loopback only: feeds applies ros_env.
set -euo pipefail
cd "$(dirname "$0")/.."
DI=.venv/bin/driving-intention
D=${DATA:-../shared/data}
C=.cache/noise
mkdir -p "$C" docs/noise
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
STEPS=${1:-"cv before feeds paths tables"}
step() { [[ " $STEPS " == *" $1 "* ]]; }
need() { [[ -n "${FRESH:-}" || ! -s "$1" ]]; }
LEVELS="--noise white0.3 --noise white1.0 --noise drift0.5 --noise drift1.0 --noise drift1.0_nocov"
declare -A CFG=([default]=config/train/default.yaml [tracker]=config/train/tracker.yaml [v2x]=config/train/v2x.yaml)

if step cv; then
  for set in vehicles commonroad; do
    for r in default tracker v2x; do
      j=$C/cv_${set}_$r.json
      need "$j" && $DI cv --data "$D/ngsim_us101_$set" --config "${CFG[$r]}" $LEVELS --json "$j"
    done
    # what the headings alone tell through a drifting error (the V2X recipe without d1, d2)
    j=$C/cv_${set}_v2x_heading_only.json
    need "$j" && $DI cv --data "$D/ngsim_us101_$set" --config config/train/v2x.yaml --set 'columns=[theta,vlat]' \
      --noise drift1.0 --json "$j"
  done
fi

if step before; then          # the clean feed with the code before the estimator (48da386: the same recipe)
  scripts/worktree_at.sh 48da386 .cache/noise_rev
  for set in vehicles commonroad; do
    j=$PWD/docs/noise/cv_${set}_48da386.json
    need "$j" && (cd .cache/noise_rev && PYTHONPATH=$PWD ../../.venv/bin/python -m driving_intention cv \
      --data "$(cd ../.. && realpath "$D")/ngsim_us101_$set" --config config/train/default.yaml --json "$j")
  done
  git worktree remove --force .cache/noise_rev
fi

if step feeds; then
  dom=61
  for set in commonroad vehicles; do
    for r in default tracker v2x; do
      f="--feed noise"                                          # exact and every level
      if [[ $set == vehicles ]]; then                           # the CSV set: the levels each recipe is for
        case $r in
          default) f="--feed exact --feed white0.3 --feed drift1.0" ;;
          tracker) continue ;;                                  # (its CSV figures: cv)
          v2x)     continue ;;                                  # (its CSV figures: cv)
        esac
      fi
      j=$C/feeds_${set}_$r.json
      need "$j" && $DI feeds --data "$D/ngsim_us101_$set" $f --config "${CFG[$r]}" --domain-id $dom \
        --out-dir "$C/feeds_${set}_$r" --json "$j"
      dom=$((dom + 1))
    done
  done
fi

if step paths; then
  set=commonroad
  for run in default:none default:white0.3 default:white1.0 default:drift1.0 tracker:white0.3 tracker:white1.0 \
             v2x:drift0.5 v2x:drift1.0; do
    r=${run%%:*}; lv=${run#*:}
    n=""; [[ $lv != none ]] && n="--noise $lv"
    j=$C/paths_${set}_${r}_$lv.json
    need "$j" && $DI paths --data "$D/ngsim_us101_$set" --config "${CFG[$r]}" $n --json "$j"
  done
fi

if step tables; then
  T=".venv/bin/python scripts/noise_table.py --out-dir docs/noise"
  $T --name cv_vehicles --run "default at 48da386=docs/noise/cv_vehicles_48da386.json" \
     --run "default=$C/cv_vehicles_default.json" --run "tracker=$C/cv_vehicles_tracker.json" \
     --run "v2x=$C/cv_vehicles_v2x.json" --run "v2x, headings only=$C/cv_vehicles_v2x_heading_only.json"
  $T --name cv_commonroad --run "default at 48da386=docs/noise/cv_commonroad_48da386.json" \
     --run "default=$C/cv_commonroad_default.json" --run "tracker=$C/cv_commonroad_tracker.json" \
     --run "v2x=$C/cv_commonroad_v2x.json"
  runs=()
  for set in commonroad vehicles; do
    for r in default tracker v2x; do
      [[ -s $C/feeds_${set}_$r.json ]] && runs+=(--run "$set, $r=$C/feeds_${set}_$r.json")
    done
  done
  $T --name node "${runs[@]}"
  p=()
  for f in "$C"/paths_commonroad_*.json; do
    b=$(basename "$f" .json); b=${b#paths_commonroad_}
    p+=(--paths "${b%%_*}, ${b#*_}=$f")
  done
  $T --name paths_commonroad "${p[@]}"
fi
