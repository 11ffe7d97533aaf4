#!/bin/bash
# PROTOCOL.md. Usage: run.sh refs | queue | summary
#   refs: teacher and released on the 160 units into runs/outcome_cache (2 workers);
#   queue: take the next unstarted job (OPD seeds 0-2, then PPO seeds 0-2) until none is
#   left; start it twice, CORE=0 and CORE=1. Outputs under runs/compare_pushcube_default/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PushCube-v1/compare_default
O=runs/compare_pushcube_default; mkdir -p "$O"
COMMON=(--task PushCube-v1 --seeds 80 --banks 0 1 --cache runs/outcome_cache)
OPD=(--methods opd_iterative --opd-recipe default --wam-budgets 1280 2560 5120 7680 10240)
PPO=(--methods ppo_scratch --ppo-budgets 10000 20000 30000 40000 50000 60000 80000 100000
     130000 160000)
job() {  # job NAME: one compare folder, pinned, with one wall-time line in driver.log
  local name=$1 start args
  case $name in opd_s*) args=("${OPD[@]}" --seed "${name#opd_s}") ;;
                ppo_s*) args=("${PPO[@]}" --seed "${name#ppo_s}") ;; esac
  start=$(date +%s)
  run wamopd compare "${COMMON[@]}" "${args[@]}" --out "$O/$name" > "$O/$name.log" 2>&1
  echo "$name $(( $(date +%s) - start )) s (core $CORE)" >> "$O/driver.log"
  touch "$O/$name/.done"
}
case "$1" in
refs) env OMP_NUM_THREADS=1 .venv/bin/wamopd compare "${COMMON[@]}" --refs-only --workers 2 \
        --out "$O/refs" > "$O/refs.log" 2>&1 ;;
queue) for name in opd_s0 opd_s1 opd_s2 ppo_s0 ppo_s1 ppo_s2; do
         mkdir "$O/.claim_$name" 2>/dev/null || continue  # the other core took it
         job "$name"
       done ;;
summary) .venv/bin/python $D/summarise.py --runs "$O" --out-dir $D ;;
esac
