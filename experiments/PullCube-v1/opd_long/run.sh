#!/bin/bash
# PROTOCOL.md. Usage: run.sh train | choose | heldout. CORE picks the core (default 1).
set -euo pipefail
cd "$(dirname "$0")/../../.."
D=experiments/PullCube-v1/opd_long
P=experiments/PullCube-v1/opd_default
O=runs/opd_long; mkdir -p "$O"
CORE=${CORE:-1}
run() { OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c "$CORE" .venv/bin/"$@"; }
case "$1" in
train)
  for s in 0 1 2; do for r in scaled_iter long_iter; do
    out=$O/${r}_s$s
    [ -f "$out/.done" ] && continue
    start=$(date +%s)
    run wamopd opd --config $D/${r}_s$s.json --out "$out" --overwrite > "$out.log" 2>&1
    echo "${r}_s$s $(( $(date +%s) - start )) s" >> "$O/driver.log"
    touch "$out/.done"
  done; done ;;
choose)
  .venv/bin/python $P/choose.py --runs "$O" --candidates scaled_iter long_iter --out-dir $D ;;
heldout)
  W=${WORKERS:-2}
  if [ "$W" = 1 ]; then PY="run python"; else PY="env OMP_NUM_THREADS=1 .venv/bin/python"; fi
  $PY $P/heldout.py --task PullCube-v1 \
    --recipe scaled_iter long_iter --runs "$O" --out "$O/heldout" --workers "$W" \
    --cache runs/outcome_cache
  for r in scaled_iter long_iter; do
    .venv/bin/python $P/analyse.py "$O/heldout/paired.json" --recipe "$r" \
      --out "$D/table_$r.json" | tee "$D/table_$r.md"
  done ;;
esac
