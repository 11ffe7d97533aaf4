#!/bin/bash
# PROTOCOL.md's trainings (seed-major, one core), then the 160-unit held-out evaluation.
set -euo pipefail
cd "$(dirname "$0")/../../.."
D=experiments/PullCube-v1/opd_table
CORE=${CORE:-1}
run() { OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c "$CORE" .venv/bin/"$@"; }
mkdir -p runs/opd_table
for s in 0 1 2; do for r in scaled_iter_beta scaled_iter_refresh; do
  out=runs/opd_table/${r}_s$s
  [ -f "$out/.done" ] && continue
  start=$(date +%s)
  run wamopd opd --config $D/${r}_s$s.json --out "$out" --overwrite > "$out.log" 2>&1
  echo "${r}_s$s $(( $(date +%s) - start )) s" >> runs/opd_table/driver.log
  touch "$out/.done"
done; done
start=$(date +%s)
run python experiments/PullCube-v1/opd_default/heldout.py --task PullCube-v1 \
  --recipe scaled_iter_beta scaled_iter_refresh --runs runs/opd_table \
  --out runs/opd_table/heldout --workers 1 --cache runs/outcome_cache \
  > runs/opd_table/heldout.log 2>&1
echo "heldout $(( $(date +%s) - start )) s" >> runs/opd_table/driver.log
for r in scaled_iter_beta scaled_iter_refresh; do
  run python experiments/PullCube-v1/opd_default/analyse.py runs/opd_table/heldout/paired.json \
    --recipe $r --out $D/table_$r.json > $D/table_$r.md
done
