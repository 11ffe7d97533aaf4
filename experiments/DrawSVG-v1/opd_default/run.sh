#!/bin/bash
# PROTOCOL.md. Usage: run.sh precache | train RECIPE | heldout RECIPE...
# CORE picks the core (default 1). Outputs under runs/opd_drawsvg/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/DrawSVG-v1/opd_default
O=runs/opd_drawsvg; C=runs/outcome_cache; mkdir -p "$O"
# SEED_CACHE: a paired.json to seed the cache from (same host only; amendment 3 sets none)
SEED_CACHE=${SEED_CACHE-experiments/DrawSVG-v1/video_first_20k_teacher/heldout/paired.json}
[ "$SEED_CACHE" = none ] && SEED_CACHE=
case "$1" in
precache)  # teacher and released on the 160 units, into the cache
  run python $P/heldout.py --task DrawSVG-v1 --recipe --train-seeds --runs "$O" \
    --out "$O/precache" --workers 1 --cache "$C" \
    ${SEED_CACHE:+--seed-cache-from "$SEED_CACHE"} ;;
train) train_seeds $D $O "$2" ;;
heldout)
  shift
  W=${WORKERS:-2}
  # SCENES: held-out scenes (default 80, i.e. 160 units); other counts get their own
  # output folder and tables (amendment 4: 40 scenes = 80 units)
  S=${SCENES:-80}; X=$([ "$S" = 80 ] || echo "_$((2 * S))u")
  $(python_for "$W") $P/heldout.py --task DrawSVG-v1 --recipe "$@" --runs "$O" \
    --seeds "$S" --out "$O/heldout$X" --workers "$W" --cache "$C"
  for r in "$@"; do
    .venv/bin/python $P/analyse.py "$O/heldout$X/paired.json" --recipe "$r" \
      --out "$D/table_$r$X.json" | tee "$D/table_$r$X.md"
  done ;;
esac
