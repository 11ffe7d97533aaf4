#!/bin/bash
# PROTOCOL.md. Usage: run.sh train | heldout. CORE picks the core (default 1).
set -euo pipefail
cd "$(dirname "$0")/../../.."
D=experiments/PushCube-v1/opd_long
P=experiments/PullCube-v1/opd_default
O=runs/opd_long_push; mkdir -p "$O"
CORE=${CORE:-1}
run() { OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c "$CORE" .venv/bin/"$@"; }
case "$1" in
train)
  for s in 0 1 2; do
    out=$O/long_iter_s$s
    [ -f "$out/.done" ] && continue
    start=$(date +%s)
    run wamopd opd --config $D/long_iter_s$s.json --out "$out" --overwrite > "$out.log" 2>&1
    echo "long_iter_s$s $(( $(date +%s) - start )) s" >> "$O/driver.log"
    touch "$out/.done"
  done ;;
heldout)
  W=${WORKERS:-2}
  if [ "$W" = 1 ]; then PY="run python"; else PY="env OMP_NUM_THREADS=1 .venv/bin/python"; fi
  $PY $P/heldout.py --task PushCube-v1 --recipe long_iter --runs "$O" --out "$O/heldout" \
    --workers "$W" --cache runs/outcome_cache
  .venv/bin/python $P/analyse.py "$O/heldout/paired.json" --recipe long_iter \
    --out "$D/table_long_iter.json" | tee "$D/table_long_iter.md" ;;
esac
