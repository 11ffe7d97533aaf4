#!/bin/bash
# Runs the protocol in PROTOCOL.md on one core; outputs under runs/opd/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
D=experiments/PullCube-v1/opd_recipes
CORE=${CORE:-1}
run() { OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c "$CORE" .venv/bin/"$@"; }
ADAPTERS=()
for r in paper scaled; do for s in 0 1 2; do
  out=runs/opd/${r}_s$s
  [ -f "$out/.done" ] || { run wamopd opd --config $D/${r}_s$s.json --out "$out" --overwrite > "$out.log" 2>&1; touch "$out/.done"; }
  last=$(ls -d "$out"/checkpoints/iter_* | sort | tail -1)
  ADAPTERS+=("${r}_s$s=$last/adapters.safetensors")
done; done
run python benchmarks/opd_disagreement.py --task PullCube-v1 --seeds 10 --draws 4 \
  --adapters "${ADAPTERS[@]}" --json $D/disagreement.json | tee $D/disagreement.txt
