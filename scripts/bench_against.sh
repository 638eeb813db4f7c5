#!/usr/bin/env bash
# The node-cycle benchmark of this checkout against an earlier commit, run alternately on the same
# machine (the VM's speed drifts by 20-40 % within minutes: runs one after the other in pairs):
#   scripts/bench_against.sh REV [PAIRS] [OUT_DIR]
# REV is checked out as a git worktree under .cache/bench_rev (scripts/worktree_at.sh; the same .venv runs both: PYTHONPATH
# puts REV's package first). Each run: `bench --quick --only node_cycle`; the JSON of every run goes to
# OUT_DIR (default docs/bench/against_REV), the 200-vehicle lines are printed.
set -euo pipefail
cd "$(dirname "$0")/.."
REV=${1:?usage: scripts/bench_against.sh REV [PAIRS] [OUT_DIR]}
PAIRS=${2:-2}
OUT=${3:-docs/bench/against_$REV}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)                  # absolute: the REV runs write it from the worktree
PY=$PWD/.venv/bin/python
WT=.cache/bench_rev
mkdir -p "$OUT" .cache
scripts/worktree_at.sh "$REV" "$WT"      # REV's C extension built in place, as this checkout's
trap 'git worktree remove --force "$WT" >/dev/null 2>&1 || true' EXIT
for i in $(seq 1 "$PAIRS"); do
  (cd "$WT" && PYTHONPATH="$PWD" "$PY" -m driving_intention bench --quick --only node_cycle \
     --json "$OUT/rev_$i.json" | grep "n=200" | sed "s/^/$REV    /" | cut -c1-140)
  "$PY" -m driving_intention bench --quick --only node_cycle --json "$OUT/head_$i.json" \
    | grep "n=200" | sed "s/^/checkout   /" | cut -c1-140
done
"$PY" - "$OUT" "$PAIRS" <<'EOF'
import json, sys
out, pairs = sys.argv[1], int(sys.argv[2])
def rows(kind):
    return [next(r for r in json.load(open(f"{out}/{kind}_{i}.json"))["node_cycle"] if r["n"] == 200)
            for i in range(1, pairs + 1)]
for key in ("p50_ms", "p99_ms", "no_paths_p50_ms"):
    a = [r[key] for r in rows("rev")]
    b = [r[key] for r in rows("head")]
    print(f"200 vehicles {key:<16} REV {' '.join(f'{v:.2f}' for v in a)}  checkout {' '.join(f'{v:.2f}' for v in b)}"
          f"  ratio of means {sum(b) / sum(a):.2f}")
EOF
