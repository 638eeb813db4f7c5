#!/usr/bin/env bash
# Issue 17, item 3: surrounding traffic trained on the simulated corpus (12 SUMO roads, full traffic),
# scored on the real CommonRoad set (5-fold CV, the simulated windows in every training fold only:
# cv --train-extra) and on the 6 unseen simulated roads. All rows: feature set target+surround+speed.v2,
# otherwise config/train/default.yaml with the overrides below. JSON: docs/results/surround/.
#
#   ctx_v         control: the decision reads v everywhere (no range), its context part trained on all
#                 windows; HMMs as the default (theta d1 d2 vlat, real windows only: sim_hmm_share 0)
#   ctx_speed     ctx_v + speed_ratio_left / right in the decision's context
#   ctx_gaps      ctx_v + the 8 regions' dlon (gap to the nearest vehicle) + the speed ratios
#   hmm_surround  HMMs on theta d1 d2 vlat + the 16 surround columns, sim_hmm_share 1 (all windows);
#                 decision context v (every window, all windows)
#   hmm_surround_ctx_speed  hmm_surround + the decision context of ctx_speed
#   hmm_surround_gated      hmm_surround with the default's gate: v read only within the real training speeds
#                 by a part trained on real windows only (decision_context_range [0, 0.995], _real true)
#   ctx_v_s1      control of hmm_surround: ctx_v with sim_hmm_share 1 (HMMs on all windows, no surround)
#   <row>_cr      the same without the simulated corpus (CommonRoad only)
# The best row's model (and that of its control ctx_v_s1) is also trained on CommonRoad + corpus (cr_sim) and on both NGSIM sets + corpus
# (both_sim; the CSV set has no surrounding vehicles: its surround columns are virtual vehicles
# everywhere) and evaluated on the unseen roads (.cache/corpus_test).
# STEPS="ctx_v ctx_speed ..." runs a subset; each step is skipped when its JSON exists (FRESH=1 redoes).
# The lead's machine rule: run pinned, e.g. `taskset -c 1 scripts/surround_cv.sh` (n_jobs 1 below).
set -euo pipefail
cd "$(dirname "$0")/.."
set -f                        # no pathname expansion of the [..] lists below
DI=.venv/bin/driving-intention
OUT=docs/results/surround
M=.cache/surround
D=../shared/data
CR=$D/ngsim_us101_commonroad
mkdir -p "$OUT" "$M"
CAP="--max-windows 20000"
BASE="--config config/train/default.yaml --set feature_set=target+surround+speed.v2 --set n_jobs=${N_JOBS:-1}"
ALL="--set decision_context_range=null --set decision_context_real=false"   # context read everywhere, all windows
GAPS="front_dlon,rear_dlon,left_front_dlon,left_dlon,left_rear_dlon,right_front_dlon,right_dlon,right_rear_dlon"
SURR="front_dlon,front_dlat,rear_dlon,rear_dlat,left_front_dlon,left_front_dlat,left_dlon,left_dlat,left_rear_dlon,left_rear_dlat,right_front_dlon,right_front_dlat,right_dlon,right_dlat,right_rear_dlon,right_rear_dlat"
HMM_SURR="--set columns=[theta,d1,d2,vlat,$SURR] --set sim_hmm_share=1"
declare -A CFG=(
  [ctx_v]="$BASE $ALL"
  [ctx_speed]="$BASE $ALL --set decision_context=[v,speed_ratio_left,speed_ratio_right]"
  [ctx_gaps]="$BASE $ALL --set decision_context=[v,$GAPS,speed_ratio_left,speed_ratio_right]"
  [hmm_surround_gated]="$BASE $HMM_SURR"
  [ctx_v_s1]="$BASE $ALL --set sim_hmm_share=1"
  [hmm_surround]="$BASE $ALL $HMM_SURR"
  [hmm_surround_ctx_speed]="$BASE $ALL $HMM_SURR --set decision_context=[v,speed_ratio_left,speed_ratio_right]"
)
ROWS="ctx_v ctx_speed ctx_gaps ctx_v_s1 hmm_surround hmm_surround_ctx_speed hmm_surround_gated"
NOSIM="ctx_v hmm_surround"        # rows also run without the corpus (<row>_cr)
BEST=hmm_surround                 # the row whose model is trained on all data and scored on the unseen roads
step() { [[ -z "${STEPS:-}" || " $STEPS " == *" $1 "* ]]; }
need() { [[ -n "${FRESH:-}" || ! -s "$1" ]]; }
for r in $ROWS; do
  j=$OUT/${r}_on_commonroad.json
  if step "$r" && need "$j"; then $DI cv --data $CR ${CFG[$r]} --train-extra .cache/corpus_train $CAP --json "$j"; fi
done
for r in $NOSIM; do
  j=$OUT/${r}_cr_on_commonroad.json
  if step "${r}_cr" && need "$j"; then $DI cv --data $CR ${CFG[$r]} --json "$j"; fi
done
# the best row and its control (no surround, HMMs on all windows), trained on all windows of the named
# data, on the 6 unseen roads
for r in $BEST ctx_v_s1; do
  for tr in cr_sim both_sim; do
    step "$r:$tr" || continue
    case $tr in
      cr_sim)   data="--data $CR --data .cache/corpus_train $CAP" ;;
      both_sim) data="--data $D/ngsim_us101_vehicles --data $CR --data .cache/corpus_train $CAP" ;;
    esac
    model=$M/${r}_${tr}.npz
    if need "$model"; then $DI train $data ${CFG[$r]} --out "$model"; fi
    j=$OUT/${r}_${tr}_on_sim_test.json
    if need "$j"; then $DI evaluate --model "$model" --data .cache/corpus_test --json "$j"; fi
  done
done
