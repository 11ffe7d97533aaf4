#!/usr/bin/env bash
# OPD_PROTOCOL.md amendment 8: PPO from scratch on PushCube-v1 up to B50 = 1 024 000 env steps,
# seeds SEEDS (default "0 1 2") on core CORE, one resumable compare folder per seed (a rerun skips
# finished points); each seed's compare.json holds its points and their paired outcomes.
#   CORE=1 SEEDS="0 2" experiments/releases_gen2/ppo_scratch.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
G=runs/gen2 T=PushCube-v1
for s in ${SEEDS:-0 1 2}; do
  [ -f "$G/scratch_$T/seed$s/.done" ] && continue
  taskset -c "${CORE:-1}" .venv/bin/wamopd compare --task $T --release "$G/$T" --methods ppo_scratch \
    --ppo-budgets 160000 256000 400000 640000 1024000 --seeds 80 --banks 0 1 --cache "$G/cache_$T" \
    --seed "$s" --out "$G/scratch_$T/seed$s" > "$G/scratch_$T.seed$s.log" 2>&1
  touch "$G/scratch_$T/seed$s/.done"
done
