#!/bin/bash
# Runs PROTOCOL.md's candidate trainings seed-major on one core; outputs under runs/opd_default/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
D=experiments/PullCube-v1/opd_default
CORE=${CORE:-0}
run() { OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c "$CORE" .venv/bin/"$@"; }
mkdir -p runs/opd_default
for s in 0 1 2; do for r in paper scaled scaled_shared scaled_action scaled_iter; do
  out=runs/opd_default/${r}_s$s
  [ -f "$out/.done" ] && continue
  start=$(date +%s)
  run wamopd opd --config $D/${r}_s$s.json --out "$out" --overwrite > "$out.log" 2>&1
  echo "${r}_s$s $(( $(date +%s) - start )) s" >> runs/opd_default/driver.log
  touch "$out/.done"
done; done
