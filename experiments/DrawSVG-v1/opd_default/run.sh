#!/bin/bash
# PROTOCOL.md. Usage: run.sh precache | train RECIPE | heldout RECIPE...
# CORE picks the core (default 0). Outputs under runs/opd_drawsvg/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
D=experiments/DrawSVG-v1/opd_default
P=experiments/PullCube-v1/opd_default
O=runs/opd_drawsvg; C=runs/outcome_cache; mkdir -p "$O"
CORE=${CORE:-0}
run() { OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c "$CORE" .venv/bin/"$@"; }
case "$1" in
precache)  # teacher and released on the 160 units, into the cache
  run python $P/heldout.py --task DrawSVG-v1 --recipe --train-seeds --runs "$O" \
    --out "$O/precache" --workers 1 --cache "$C" \
    --seed-cache-from experiments/DrawSVG-v1/video_first_20k_teacher/heldout/paired.json ;;
train)
  for s in 0 1 2; do
    out=$O/${2}_s$s
    [ -f "$out/.done" ] && continue
    start=$(date +%s)
    run wamopd opd --config $D/${2}_s$s.json --out "$out" --overwrite > "$out.log" 2>&1
    echo "${2}_s$s $(( $(date +%s) - start )) s" >> "$O/driver.log"
    touch "$out/.done"
  done ;;
heldout)
  shift
  W=${WORKERS:-2}
  if [ "$W" = 1 ]; then PY="run python"; else PY="env OMP_NUM_THREADS=1 .venv/bin/python"; fi
  $PY $P/heldout.py --task DrawSVG-v1 --recipe "$@" --runs "$O" \
    --out "$O/heldout" --workers "$W" --cache "$C"
  for r in "$@"; do
    .venv/bin/python $P/analyse.py "$O/heldout/paired.json" --recipe "$r" \
      --out "$D/table_$r.json" | tee "$D/table_$r.md"
  done ;;
esac
