#!/bin/bash
# PROTOCOL.md. Usage: run.sh train | heldout. CORE picks the core (default 1).
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PushCube-v1/opd_long
O=runs/opd_long_push
case "$1" in
train) train_seeds $D $O long_iter ;;
heldout)
  W=${WORKERS:-2}
  $(python_for "$W") $P/heldout.py --task PushCube-v1 --recipe long_iter --runs "$O" \
    --out "$O/heldout" --workers "$W" --cache runs/outcome_cache
  .venv/bin/python $P/analyse.py "$O/heldout/paired.json" --recipe long_iter \
    --out "$D/table_long_iter.json" | tee "$D/table_long_iter.md" ;;
esac
