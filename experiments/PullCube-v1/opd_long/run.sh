#!/bin/bash
# PROTOCOL.md. Usage: run.sh train | choose | heldout. CORE picks the core (default 1).
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PullCube-v1/opd_long
O=runs/opd_long
case "$1" in
train) train_seeds $D $O scaled_iter long_iter ;;
choose)
  .venv/bin/python $P/choose.py --runs "$O" --candidates scaled_iter long_iter --out-dir $D ;;
heldout)
  W=${WORKERS:-2}
  $(python_for "$W") $P/heldout.py --task PullCube-v1 \
    --recipe scaled_iter long_iter --runs "$O" --out "$O/heldout" --workers "$W" \
    --cache runs/outcome_cache
  for r in scaled_iter long_iter; do
    .venv/bin/python $P/analyse.py "$O/heldout/paired.json" --recipe "$r" \
      --out "$D/table_$r.json" | tee "$D/table_$r.md"
  done ;;
esac
