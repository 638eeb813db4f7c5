#!/usr/bin/env bash
# Issue 17: one model across roads. Builds the simulated corpora (cached), then trains and scores
# three configurations -- default (decision reads v), portable (no v), relative (decision reads v
# relative to its window mean) -- on NGSIM only, simulation only, both (20,000 simulated windows) and
# "even" (both, 6,500 simulated windows: as many as real ones in a CSV training fold), and tests them on
#   (a) the shared per-vehicle CSV set (5-fold CV; simulation only: all of it, it was never trained on),
#   (b) the shared CommonRoad set (likewise),
#   (c) simulated roads and seeds never used in training (corpus seed 200).
# The "weighted" rows (default only): both (20,000 simulated windows), the simulated windows weighted by
# source -- sim_weight in the decision's fit, sim_lc_weight their lane-change weight, sim_hmm_share the
# share of them the HMMs train on (0: the HMMs on NGSIM only) -- names w<sim_weight x 100>[h<share x 100>|r]
# [_lc<sim_lc_weight x 100>] (r: sim_hmm_share 0). Measured so far: (c) for all of them, (a) / (b) only for
# those at or above the portable model on (c) at every h (or within 0.003): STEPS="default:w20r_lc30 ...".
# Simulated data only ever enters training folds (cv --train-extra). JSON: docs/results/cross_domain/.
# "gated" (config/train/default.yaml, the bundled default since issue 17; gated:both is `train-default`): the
# decision reads v only from the slowest real training speed to the 99.5th percentile (decision_context_range),
# its v-reading part trained on NGSIM only (decision_context_real) as the HMMs (sim_hmm_share 0), every other
# window decided by a fallback on the HMM evidence alone, trained on NGSIM + simulation. Rows g05r / g02r: the
# range from the 0.5th / 0.2nd percentile (also at the low end) to the 99.5th / 99.8th; g05r_w30: the
# simulated windows at x0.3 in the fallback. Rows gi*: gated, and the simulated windows inside the real range
# train the v-reading part too (decision_context_sim_in_range) at sim_weight / sim_lc_weight (gi30_lc30: x0.3 / x0.3);
# _h15: only the simulated lane changes up to 1.5 s ahead (decision_context_sim_max_h).
# STEPS="..." runs a subset (names below); each step is skipped when its JSON exists (FRESH=1 redoes).
set -euo pipefail
cd "$(dirname "$0")/.."
DI=.venv/bin/driving-intention
OUT=docs/results/cross_domain
M=.cache/cross_domain
D=../shared/data
mkdir -p "$OUT" "$M"
$DI corpus --out .cache/corpus_train --roads 12 --minutes 4 --seed 100 --jobs 2
$DI corpus --out .cache/corpus_test --roads 6 --minutes 4 --seed 200 --jobs 2
N="--data $D/ngsim_us101_vehicles --data $D/ngsim_us101_commonroad"
CAP="--max-windows 20000"     # windows of the simulated corpus used in training (a uniform random subset)
EVEN="--max-windows 6500"     # "even": about as many simulated windows as a CSV training fold holds real ones
# "default": the default until issue 17 (config/train/v_everywhere.yaml: the decision reads v everywhere);
# "gated": config/train/default.yaml as it is now (v read only within the real training speeds, below)
declare -A CFG=([default]="--config config/train/v_everywhere.yaml"
                [gated]="--config config/train/default.yaml"
                [portable]="--config config/train/portable.yaml"
                [relative]="--config config/train/v_everywhere.yaml --set decision_context_relative=true")
declare -A SRC=([w30]="--set sim_weight=0.3" [w10]="--set sim_weight=0.1"
                [w30h30]="--set sim_weight=0.3 --set sim_hmm_share=0.3"
                [w100r]="--set sim_hmm_share=0" [w30r]="--set sim_weight=0.3 --set sim_hmm_share=0"
                [w5r]="--set sim_weight=0.05 --set sim_hmm_share=0"
                [w30r_lc50]="--set sim_weight=0.3 --set sim_hmm_share=0 --set sim_lc_weight=0.5"
                [w30r_lc30]="--set sim_weight=0.3 --set sim_hmm_share=0 --set sim_lc_weight=0.3"
                [w20r_lc30]="--set sim_weight=0.2 --set sim_hmm_share=0 --set sim_lc_weight=0.3"
                [w10r_lc50]="--set sim_weight=0.1 --set sim_hmm_share=0 --set sim_lc_weight=0.5"
                [w10r_lc25]="--set sim_weight=0.1 --set sim_hmm_share=0 --set sim_lc_weight=0.25"
                [w5r_lc50]="--set sim_weight=0.05 --set sim_hmm_share=0 --set sim_lc_weight=0.5"
                [g05r]="--set decision_context_range=[0.005,0.995] --set decision_context_real=true --set sim_hmm_share=0"
                [g02r]="--set decision_context_range=[0.002,0.998] --set decision_context_real=true --set sim_hmm_share=0"
                [g05r_w30]="--set decision_context_range=[0,0.995] --set decision_context_real=true --set sim_hmm_share=0 --set sim_weight=0.3"
                [gi100]="--set decision_context_range=[0,0.995] --set decision_context_real=true --set decision_context_sim_in_range=true --set sim_hmm_share=0"
                [gi30_lc30]="--set decision_context_range=[0,0.995] --set decision_context_real=true --set decision_context_sim_in_range=true --set sim_hmm_share=0 --set sim_weight=0.3 --set sim_lc_weight=0.3"
                [gi10_lc50]="--set decision_context_range=[0,0.995] --set decision_context_real=true --set decision_context_sim_in_range=true --set sim_hmm_share=0 --set sim_weight=0.1 --set sim_lc_weight=0.5"
                [gi30_lc50]="--set decision_context_range=[0,0.995] --set decision_context_real=true --set decision_context_sim_in_range=true --set sim_hmm_share=0 --set sim_weight=0.3 --set sim_lc_weight=0.5"
                [gi20_lc50]="--set decision_context_range=[0,0.995] --set decision_context_real=true --set decision_context_sim_in_range=true --set sim_hmm_share=0 --set sim_weight=0.2 --set sim_lc_weight=0.5"
                [gi50_lc30]="--set decision_context_range=[0,0.995] --set decision_context_real=true --set decision_context_sim_in_range=true --set sim_hmm_share=0 --set sim_weight=0.5 --set sim_lc_weight=0.3"
                [gi20_lc50_h15]="--set decision_context_range=[0,0.995] --set decision_context_real=true --set decision_context_sim_in_range=true --set sim_hmm_share=0 --set sim_weight=0.2 --set sim_lc_weight=0.5 --set decision_context_sim_max_h=1.5")
WEIGHTED="w30 w10 w30h30 w100r w30r w5r w30r_lc50 w30r_lc30 w20r_lc30 w10r_lc50 w10r_lc25 w5r_lc50 g05r g02r g05r_w30 gi100 gi30_lc30 gi10_lc50 gi30_lc50 gi20_lc50 gi50_lc30 gi20_lc50_h15"
step() { [[ -z "${STEPS:-}" || " $STEPS " == *" $1 "* ]]; }
need() { [[ -n "${FRESH:-}" || ! -s "$1" ]]; }
for tr in ngsim sim both even $WEIGHTED; do
  for c in relative portable default gated; do
    model=$M/${c}_${tr}.npz
    w="${SRC[$tr]:-}"                # the weighted rows: the default only
    [[ -n "$w" && $c != default ]] && continue
    [[ $c == gated && $tr != ngsim && $tr != both ]] && continue
    step "$c:$tr" || continue
    case $tr in
      ngsim) data="$N" ;;
      sim)   data="--data .cache/corpus_train $CAP" ;;
      both)  data="$N --data .cache/corpus_train $CAP" ;;
      even)  data="$N --data .cache/corpus_train $EVEN" ;;
      *)     data="$N --data .cache/corpus_train $CAP" ;;
    esac
    need "$model" && $DI train $data ${CFG[$c]} $w --out "$model"
    # (c) unseen simulated roads
    need "$OUT/${c}_${tr}_on_sim_test.json" && $DI evaluate --model "$model" --data .cache/corpus_test \
      --json "$OUT/${c}_${tr}_on_sim_test.json"
    for set in vehicles commonroad; do
      j="$OUT/${c}_${tr}_on_${set}.json"
      need "$j" || continue
      case $tr in
        ngsim) $DI cv --data $D/ngsim_us101_$set ${CFG[$c]} --json "$j" ;;
        both)  $DI cv --data $D/ngsim_us101_$set ${CFG[$c]} --train-extra .cache/corpus_train $CAP --json "$j" ;;
        even)  $DI cv --data $D/ngsim_us101_$set ${CFG[$c]} --train-extra .cache/corpus_train $EVEN --json "$j" ;;
        sim)   $DI evaluate --model "$model" --data $D/ngsim_us101_$set --json "$j" ;;
        *)     $DI cv --data $D/ngsim_us101_$set ${CFG[$c]} $w --train-extra .cache/corpus_train $CAP --json "$j" ;;
      esac
    done
  done
done
