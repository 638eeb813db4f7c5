#!/usr/bin/env bash
# A git revision checked out as a detached worktree for side-by-side runs (scripts/bench_against.sh,
# scripts/cycle_instructions.py), with its compiled parts built in place as `pip install -e .` builds them
# for this checkout (ros/_wire.c, where the revision has it): without them a revision would run its Python
# fallbacks and be compared unfairly.   scripts/worktree_at.sh REV DIR
set -euo pipefail
cd "$(dirname "$0")/.."
REV=${1:?usage: scripts/worktree_at.sh REV DIR}
WT=${2:?usage: scripts/worktree_at.sh REV DIR}
PY=$PWD/.venv/bin/python
git worktree remove --force "$WT" >/dev/null 2>&1 || rm -rf "$WT"
git worktree add --detach "$WT" "$REV" >/dev/null
if [ -f "$WT/driving_intention/ros/_wire.c" ]; then
  (cd "$WT" && "$PY" setup.py -q build_ext --inplace >/dev/null 2>&1) \
    || echo "worktree_at.sh: $REV's C extension did not build; it runs its Python fallback" >&2
fi
