#!/bin/bash
# PROTOCOL.md. Usage: run.sh precache | train | heldout
# CORE picks the core (default 1). Outputs under runs/opd_drawsvg_shared/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/DrawSVG-v1/opd_shared
O=runs/opd_drawsvg_shared; C=runs/outcome_cache; mkdir -p "$O"
case "$1" in
precache)  # teacher and released on the 160 units, into this host's cache
  run python $P/heldout.py --task DrawSVG-v1 --recipe --train-seeds --runs "$O" \
    --out "$O/precache" --workers 1 --cache "$C" ;;
train) train_seeds $D $O shared_long ;;
heldout)
  W=${WORKERS:-2}
  $(python_for "$W") $P/heldout.py --task DrawSVG-v1 --recipe shared_long --runs "$O" \
    --out "$O/heldout" --workers "$W" --cache "$C"
  .venv/bin/python $P/analyse.py "$O/heldout/paired.json" --recipe shared_long \
    --out "$D/table_shared_long.json" | tee "$D/table_shared_long.md"
  A=""; for s in 0 1 2; do A="$A shared_long_s$s=$O/shared_long_s$s/selected/adapters.safetensors"; done
  for noise in shared independent; do
    X=$([ $noise = independent ] && echo "--teacher-row --draws 4" || echo "--teacher-noise shared")
    run python benchmarks/opd_disagreement.py --task DrawSVG-v1 --seeds 10 $X --adapters $A \
      --json "$D/disagreement_$noise.json" | tee "$D/disagreement_$noise.md"
  done ;;
esac
