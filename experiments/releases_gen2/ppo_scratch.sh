#!/usr/bin/env bash
# OPD_PROTOCOL.md amendment 8: PPO from scratch on PushCube-v1 up to B50 = 1 024 000 env steps,
# seeds SEEDS (default "0 1 2") on core CORE, one resumable compare folder per seed (a rerun skips
# finished points); each seed's compare.json holds its points and their paired outcomes.
#   CORE=1 SEEDS="0 2" experiments/releases_gen2/ppo_scratch.sh
# Amendment 18: BUDGETS="160000 256000 400000 640000 1024000 1382000" NAME=scratch50
#   REL=torchrl_wamopd/released/PushCube-v1 (a run ended part-way resumes).
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
G=runs/gen2 T=PushCube-v1 N=${NAME:-scratch}
for s in ${SEEDS:-0 1 2}; do
  [ -f "$G/${N}_$T/seed$s/.done" ] && continue
  taskset -c "${CORE:-1}" .venv/bin/wamopd compare --task $T --release "${REL:-$G/$T}" --methods ppo_scratch \
    --ppo-budgets ${BUDGETS:-160000 256000 400000 640000 1024000} --seeds 80 --banks 0 1 --cache "$G/cache_$T" \
    --seed "$s" --out "$G/${N}_$T/seed$s" > "$G/${N}_$T.seed$s.log" 2>&1
  touch "$G/${N}_$T/seed$s/.done"
done
