#!/bin/bash
# PROTOCOL.md. Usage: run.sh precache | train RECIPE | heldout RECIPE...
# CORE picks the core (default 1). Outputs under runs/opd_drawsvg/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/DrawSVG-v1/opd_default
O=runs/opd_drawsvg; C=runs/outcome_cache; mkdir -p "$O"
case "$1" in
precache)  # teacher and released on the 160 units, into the cache
  run python $P/heldout.py --task DrawSVG-v1 --recipe --train-seeds --runs "$O" \
    --out "$O/precache" --workers 1 --cache "$C" \
    --seed-cache-from experiments/DrawSVG-v1/video_first_20k_teacher/heldout/paired.json ;;
train) train_seeds $D $O "$2" ;;
heldout)
  shift
  W=${WORKERS:-2}
  $(python_for "$W") $P/heldout.py --task DrawSVG-v1 --recipe "$@" --runs "$O" \
    --out "$O/heldout" --workers "$W" --cache "$C"
  for r in "$@"; do
    .venv/bin/python $P/analyse.py "$O/heldout/paired.json" --recipe "$r" \
      --out "$D/table_$r.json" | tee "$D/table_$r.md"
  done ;;
esac
